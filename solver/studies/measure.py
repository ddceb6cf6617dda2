"""What one run of a study measures: a full FE run and, on it, the figures of ``wilberviz paper``
(beat period, largest fraction of energy moved into twisting, phase shift between the envelopes:
:func:`.analysis.beat_summary` with the loaded spring's k and delta, as for Fig. 3), the two
frequencies fitted to the bounce (:func:`.analysis.fit_two_modes`) beside the lumped model's, the
clearance between the coils (:mod:`.clearance`), the linear tuning at the equilibrium and over the
swing, and what the run cost (wall time, Newton statistics).

The linear tuning over the swing: the nut eccentricity whose inertia equals ``delta m / k`` with
k and delta the means of the tangent stiffnesses at the swing's two turning points, the spring
held statically ``displacement`` below and above the equilibrium (turned by the start's twist):
how the linear estimate moves as the spring stiffens with the stretch. Starts from the equilibrium
only (after the paper's release the swing is the whole static stretch).

:func:`measure_run` is what a study's worker calls; it knows nothing of the engine that calls it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from ..pendulum.bob import eccentricity_for_inertia
from ..pendulum.model import ALPHA, Pendulum, Z, tangent_stiffness, tuning
from ..pendulum.params import Parameters
from ..solvers.generalized_alpha import StepError
from ..solvers.statics import ConvergenceError, StaticState
from .analysis import beat_summary, fit_two_modes
from .clearance import coil_clearance
from .lumped import identify
from .simulation import Run, RunSettings, SimulationError, collect, pulled_down

#: the figures :func:`measure_run` returns, in the order of a results table (units in the names)
FIGURES = (
    "beat_period_s", "exchange_fraction", "phase_shift_pi", "f_lower_hz", "f_upper_hz", "frequency_fit_rms_mm",
    "lumped_lower_hz", "lumped_upper_hz", "lumped_exchange_fraction", "lumped_beat_period_s",
    "clearance_min_mm", "clearance_t_s", "clearance_xi_a", "clearance_xi_b", "wire_diameter_mm", "coils_touch",
    "static_stretch_mm", "k_N_per_m", "delta_Nm_per_rad", "tuning_eccentricity_mm",
    "swing_k_N_per_m", "swing_delta_Nm_per_rad", "swing_tuning_eccentricity_mm",
    "t_reached_s", "steps", "newton_iterations", "newton_per_step", "factorizations", "substeps", "rejected",
    "run_s", "wall_s",
)


def swing_tuning(model: Pendulum, eq: StaticState, displacement: float,
                 twist: float) -> tuple[float, float, float | None]:
    """(k [N/m], delta [N m/rad], e [m] or None) of the linear tuning over the swing (module docstring):
    the tangent stiffnesses at the equilibrium moved by -``displacement`` and +``displacement`` [m]
    (and -``twist``, +``twist`` [rad]), their means, and the e whose inertia is ``delta m / k``."""
    Ks = []
    for sign in (1.0, -1.0):
        held, _ = model.prescribed_state(eq, -sign * displacement, sign * twist)
        # the held state as the base of the tangent: the pendulum's own multipliers (the holding forces dropped)
        Ks.append(tangent_stiffness(model, StaticState(held.q, held.la[:-2])))
    K = 0.5 * (Ks[0] + Ks[1])
    k, delta = float(K[0, 0]), float(K[1, 1])
    return k, delta, eccentricity_for_inertia(model.params.bob, delta * model.mass_properties.mass / k)


def _mm(x: float | None) -> float | None:
    return None if x is None else 1e3 * x


def measure_run(params: Parameters, settings: RunSettings, stop: Callable[[], bool] | None = None,
                clearance_per_coil: int = 48) -> tuple[dict, BaseException | None]:
    """Run ``params`` with ``settings`` and measure it (module docstring): (figures, error).

    ``figures`` has every key of :data:`FIGURES` (None where a figure does not exist: no beat within the
    run, an eccentricity off the screw). A failed time step is returned as ``error`` beside the figures
    of the run up to it (its clearance, cost and reach; the beat figures need the whole run and are None);
    bad settings or a failed static solve raise :class:`.simulation.SimulationError`; a ``stop()`` that
    turns true (checked between steps) raises KeyboardInterrupt."""
    t_start = time.perf_counter()
    out: dict = dict.fromkeys(FIGURES)
    settings.validate()
    model = Pendulum(params)
    p = model.params
    try:
        eq = model.static_equilibrium()
    except ConvergenceError as exc:
        raise SimulationError(f"static equilibrium failed: {exc}") from None
    start_q = None
    if settings.start == "equilibrium":
        start_q = pulled_down(model, eq, settings.displacement, settings.twist)
    run = Run(model, settings, equilibrium=eq, start_q=start_q)
    try:
        tune = tuning(model, eq)
    except ConvergenceError as exc:
        raise SimulationError(f"tangent stiffness at the equilibrium failed: {exc}") from None
    lumped = identify(model, tune)
    mp = model.mass_properties
    qb0, qb_eq = model.bob_coordinates(model.system.q0), model.bob_coordinates(eq.q)
    out.update(k_N_per_m=tune.k, delta_Nm_per_rad=tune.delta, tuning_eccentricity_mm=_mm(tune.eccentricity),
               static_stretch_mm=1e3 * float(qb0[Z] - qb_eq[Z]), wire_diameter_mm=1e3 * p.spring.wire_diameter,
               lumped_lower_hz=lumped.frequencies[0], lumped_upper_hz=lumped.frequencies[1],
               lumped_exchange_fraction=lumped.exchange_fraction, lumped_beat_period_s=lumped.beat_period)
    if settings.start == "equilibrium" and (settings.displacement or settings.twist):
        try:
            k, delta, e = swing_tuning(model, eq, settings.displacement, settings.twist)
            out.update(swing_k_N_per_m=k, swing_delta_Nm_per_rad=delta, swing_tuning_eccentricity_mm=_mm(e))
        except ConvergenceError:
            pass                         # a figure beside the run, not a reason to drop it

    traj, error = collect(run, stop=stop)
    if isinstance(error, KeyboardInterrupt):
        raise error
    st = traj.stats
    steps = max(1, st["steps"])
    out.update(t_reached_s=float(traj.t[-1]), steps=int(st["steps"]), newton_iterations=int(st["newton_iterations"]),
               newton_per_step=st["newton_iterations"] / steps, factorizations=int(st["factorizations"]),
               substeps=int(st["substeps"]), rejected=int(st["rejected"]), run_s=traj.wall_seconds)

    if len(traj.frame_steps):
        cl = coil_clearance(model, traj.spring_frames, per_coil=clearance_per_coil)
        f, d, xa, xb = cl.smallest()
        out.update(clearance_min_mm=1e3 * d, clearance_t_s=float(traj.t[traj.frame_steps[f]]),
                   clearance_xi_a=xa, clearance_xi_b=xb, coils_touch=bool(d < p.spring.wire_diameter))

    if error is None and len(traj.t) > 3:
        t, z, alpha = traj.t, traj.column("z"), traj.column("alpha")
        carrier = 2 * math.pi / math.sqrt(tune.k / mp.mass)
        s = beat_summary(t, z, alpha, np.gradient(z, t), np.gradient(alpha, t), qb_eq[Z], qb_eq[ALPHA],
                         mp.mass, mp.Theta[2, 2], tune.k, tune.delta, carrier)
        out.update(beat_period_s=s.beat_period_s, exchange_fraction=s.energy_fraction_to_twist,
                   phase_shift_pi=s.phase_shift_pi)
        try:
            w, rms = fit_two_modes(t, z - qb_eq[Z], lumped.omegas)
            out.update(f_lower_hz=float(w[0] / (2 * math.pi)), f_upper_hz=float(w[1] / (2 * math.pi)),
                       frequency_fit_rms_mm=1e3 * rms)
        except (ValueError, np.linalg.LinAlgError):
            pass
    out["wall_s"] = time.perf_counter() - t_start
    if error is not None and not isinstance(error, StepError):
        raise error
    return out, error
