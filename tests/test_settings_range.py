"""Every setting of the app's slider ranges runs: the paper's release and the pulled-down start at
e = 3, 7.75, 15, 22 and 30 mm, at the app's live step, 2 s each (the 20 s table is
``benchmarks/settings_table.py``). Each run must converge at every step, with the constraints kept.
"""

import numpy as np
import pytest

from wilberviz.live import LIVE_DT
from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import Run, RunSettings, collect, pulled_down

ECCENTRICITIES_MM = (3.0, 7.75, 15.0, 22.0, 30.0)


@pytest.fixture(scope="module")
def statics():
    """The equilibrium and the 30 mm pulled-down start: the nuts change the bob's inertia only, so
    every e shares them."""
    model = Pendulum(Parameters())
    eq = model.static_equilibrium()
    return eq, pulled_down(model, eq, 0.03, 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("start", ["unloaded", "equilibrium"])
@pytest.mark.parametrize("e_mm", ECCENTRICITIES_MM)
def test_every_step_converges_at_the_live_step(statics, e_mm, start):
    eq, q_pulled = statics
    model = Pendulum(Parameters().with_values(bob={"eccentricity": e_mm * 1e-3}))
    settings = RunSettings(t_end=2.0, dt=LIVE_DT, start=start, displacement=0.03 if start == "equilibrium" else 0.0)
    traj, error = collect(Run(model, settings, equilibrium=eq, start_q=q_pulled if start == "equilibrium" else None))
    assert error is None, f"e = {e_mm} mm, {start}: {error}"
    assert traj.t[-1] == pytest.approx(2.0) and len(traj.t) == settings.steps + 1
    # the constraints hold to the integrator's gtol (1e-10) at every step
    assert traj.constraint_residual.max() < 1e-9
    assert np.isfinite(traj.steps).all()
