"""`tune`'s result on the FE model against the FE linearization at the eccentricity it finds."""

import pytest

from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.modes import bounce_twist_pair, normal_modes
from wilberviz.solver.studies.tune import tune_nuts


@pytest.mark.slow
def test_tuned_beat_is_the_linearized_modes_beat():
    # 100 elements (a coarser mesh than the paper's, and faster): there the FE beat at the tuned e is
    # 1.8 times the lumped model's, which a closing run of 1.2 lumped beats did not reach
    params = Parameters().with_values(discretization={"elements": 100})
    res = tune_nuts(params)
    lo, hi = bounce_twist_pair(normal_modes(Pendulum(params.with_values(bob={"eccentricity": res.eccentricity})),
                                            Pendulum(params).static_equilibrium()))
    linear_beat = 1.0 / (hi.frequency_hz - lo.frequency_hz)
    assert res.beat_period is not None
    # 3 %: the 5 mm release shifts the two frequencies by a few 1e-3 of their 0.08 Hz split, and the
    # smoothed maximum is placed within a few hundredths of the half beat (measured: 0.2 %)
    assert res.beat_period == pytest.approx(linear_beat, rel=0.03)
    # at tune the lumped theory moves all the energy; the FE runs' share is measured on the lumped
    # model's uncoupled oscillators, which the FE pendulum matches to a few per cent (99.2 % at 128 elements)
    assert res.exchange_fraction > 0.95
    assert res.exchange_fraction > res.paper_exchange_fraction + 0.3      # the paper's nuts are far from tune
