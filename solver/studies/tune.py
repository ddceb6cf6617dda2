"""Tuning the nuts for complete energy exchange, and launching normal modes.

:func:`tune_nuts`: a first estimate from the linearization (the e whose inertia equalizes the
uncoupled frequencies of the lumped model identified from the FE model), refined on the FE model by
a one-dimensional search on e that maximizes the fraction of energy moved from bouncing into twisting
in short runs released from the equilibrium pulled down a little. The search (:func:`batched_maximum`)
evaluates several eccentricities at once, as many as the run map computes side by side
(:mod:`.parallel`), and ends with the vertex of the parabola through the best run and its neighbours.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from ..pendulum.bob import eccentricity_for_inertia, mass_properties
from ..pendulum.model import ALPHA, Pendulum, Z, tuning
from ..pendulum.params import Parameters
from ..solvers.statics import StaticState
from .analysis import first_peak, moving_average, twist_share, uncoupled_energies_of_motion
from .lumped import LumpedModel, identify
from .parallel import RunMap, serial
from .simulation import Run, RunSettings, pulled_down

PAPER_INERTIA_ZZ = 1.247e-4       # [kg m^2] the paper's bob (e = 7.75 mm)
RELEASE_DISPLACEMENT = 5e-3       # [m] the tuning runs' release below the equilibrium
# [s] the search's time step, twice the closing runs' (the live step): 200 steps a carrier period; its
# vertex lies 0.7 um from the one found at 2.5e-3 (14.8998 against 14.9005 mm), within the search's
# own 1 um, and a run takes 1.4-1.5 s instead of 2.0 s (docs/performance.md)
SEARCH_DT = 5e-3


@dataclass
class ExchangeRun:
    eccentricity: float           # [m]
    inertia_zz: float
    exchange_fraction: float      # max over the run of E_twist / (E_bounce + E_twist)
    beat_period: float | None     # [s] twice the time from the release to the twist share's first maximum
    t_end: float


# the closing runs' end at the latest, in the lumped model's beats at tune: the FE pendulum's beat at its
# tuned e is longer (1.36 of them at 128 elements, 1.78 at 100: the FE linearization's split agrees with
# it), and its first exchange maximum must pass by a carrier period of smoothing before it is seen
CLOSING_BEATS = 2.5


def exchange_run(params: Parameters, eq: StaticState, e: float, lumped: LumpedModel, t_end: float,
                 displacement: float = RELEASE_DISPLACEMENT, dt: float = 2.5e-3, until_peak: bool = False,
                 start_q: np.ndarray | None = None) -> ExchangeRun:
    """Release the FE pendulum with eccentricity ``e`` from the equilibrium pulled down by
    ``displacement`` and measure the energy moved into twisting: the energies of the uncoupled
    oscillators (:func:`.analysis.uncoupled_energies_of_motion` with the lumped model's m, k, delta
    and its I moved to the nuts at ``e``), their ratio at its largest, and the time of that largest
    (half a beat). With ``until_peak`` the run ends once that largest value has passed (at ``t_end``
    at the latest): what comes after it in a longer run changes neither figure before the beat's end.
    ``start_q``: the pulled-down configuration where already computed (:func:`.simulation.pulled_down`;
    it depends on the statics only, not on e). A failed step raises
    :class:`~wilberviz.solver.solvers.generalized_alpha.StepError`."""
    model = Pendulum(params.with_values(bob={"eccentricity": e}))
    run = Run(model, RunSettings(t_end=t_end, dt=dt, start="equilibrium", displacement=displacement), equilibrium=eq,
              start_q=start_q)
    qb_eq = model.bob_coordinates(eq.q)
    I_eff = lumped.with_bob_inertia(mass_properties(params.bob).Theta[2, 2], model.mass_properties.Theta[2, 2]).I
    n_smooth = max(1, int(round(1.0 / (lumped.frequencies[0] * dt))))       # a carrier period in steps
    steps, check = run.settings.steps, max(1, n_smooth // 8)
    path = np.empty((steps + 1, 3))                                        # t, z, alpha of every step
    s = run.state0
    for n in range(steps + 1):
        if n:
            s = run.integrator.step(s)
        qb = model.bob_coordinates(s.q)
        path[n] = s.t, qb[Z] - qb_eq[Z], qb[ALPHA] - qb_eq[ALPHA]
        if until_peak and n % check == 0 and _share_maximum(path[: n + 1], lumped, I_eff, n_smooth)[1] is not None:
            path = path[: n + 1]
            break
    smooth, peak = _share_maximum(path, lumped, I_eff, n_smooth)
    beat = None if peak is None else 2 * float(path[peak, 0])      # release at a bounce maximum: first twist max = T/2
    return ExchangeRun(e, model.mass_properties.Theta[2, 2], float(smooth.max()), beat, float(path[-1, 0]))


def _share_maximum(path: np.ndarray, lumped: LumpedModel, I_eff: float, n: int) -> tuple[np.ndarray, int | None]:
    """The twist share of the motion ``path`` (rows t, z, alpha about the equilibrium), smoothed over
    ``n`` steps (a carrier period: the split between the two uncoupled energies oscillates with it),
    and the step of its first maximum standing out by a tenth of its range (None while there is none;
    the last n steps, which the smoothing sees only in part, are not searched)."""
    t, z, a = path.T
    if len(t) < 2:
        return np.zeros(len(t)), None
    vz, va = np.gradient(z, t), np.gradient(a, t)
    ratio = twist_share(*uncoupled_energies_of_motion(z, vz, a, va, lumped.m, I_eff, lumped.k, lumped.delta))
    smooth = moving_average(ratio, n)
    return smooth, first_peak(smooth[: len(t) - n], 0.1 * np.ptp(smooth))


@dataclass
class TuneResult:
    eccentricity: float                # [m]
    inertia_zz: float                  # [kg m^2]
    beat_period: float | None          # [s]
    exchange_fraction: float
    paper_inertia_zz: float
    paper_exchange_fraction: float
    estimate: float                    # [m] the linear estimate of e
    lumped: LumpedModel
    lumped_paper_exchange_fraction: float
    runs: list = field(default_factory=list)

    def to_json(self) -> dict:
        return {"eccentricity_mm": self.eccentricity * 1e3, "inertia_zz_kgm2": self.inertia_zz,
                "beat_period_s": self.beat_period, "exchange_fraction": self.exchange_fraction,
                "paper_inertia_zz_kgm2": self.paper_inertia_zz, "paper_exchange_fraction": self.paper_exchange_fraction,
                "estimate_eccentricity_mm": self.estimate * 1e3,
                "lumped_exchange_fraction_at_paper_inertia": self.lumped_paper_exchange_fraction,
                "fe_runs": len(self.runs)}


def linear_estimate(model: Pendulum, lumped: LumpedModel) -> float | None:
    """The e at which the lumped model's uncoupled frequencies are equal (the bob's share of the
    effective tuning inertia)."""
    I_bob = lumped.tuning_inertia - (lumped.I - model.mass_properties.Theta[2, 2])
    return eccentricity_for_inertia(model.params.bob, I_bob)


def vertex(x0: float, f0: float, x1: float, f1: float, x2: float, f2: float) -> float:
    """The x of the largest value of the parabola through (x0, f0), (x1, f1), (x2, f2) with
    x0 < x1 < x2 and f1 >= f0, f2, kept within [x0, x2] (x1 where the three do not bend down).

    >>> vertex(0.0, 0.0, 1.0, 1.0, 3.0, 1.0)
    2.0
    """
    a, b = (x1 - x0) * (f1 - f2), (x1 - x2) * (f1 - f0)
    den = a - b
    if not den > 0:
        return x1
    x = x1 - 0.5 * ((x1 - x0) * a - (x1 - x2) * b) / den
    return min(max(x, x0), x2)


def batched_maximum(f_batch: Callable[[list[float]], Sequence[float]], lo: float, hi: float, points: int,
                    spacing: float, max_rounds: int = 20) -> tuple[float, dict[float, float]]:
    """The x in [lo, hi] where a smooth single-peaked f is largest, and {x: f(x)} of every evaluation.

    Each round evaluates f at ``points`` equally spaced interior points of the bracket at once
    (``f_batch(xs)``: one batch of side-by-side runs; a point evaluated before is not evaluated
    again, which with an odd count is the best point, in the middle), then narrows the bracket to the
    best point's nearest evaluated neighbours (the window's ends where it has none), so a round
    shrinks it by 2 / (points + 1). Rounds go on until their points lie at most ``spacing`` apart
    with the best point between two evaluated ones; the answer is then the vertex of the parabola
    through the three (:func:`vertex`). Where the best point stays the outermost evaluated (the
    largest value at or beyond the window's end), rounds go on until the points lie a quarter of
    ``spacing`` apart, and the answer is that point.

    >>> x, seen = batched_maximum(lambda xs: [-(x - 0.3) ** 2 for x in xs], 0.0, 1.0, 4, 0.05)
    >>> round(x, 12), len(seen)
    (0.3, 12)
    """
    seen: dict[float, float] = {}
    a, b = lo, hi
    for _ in range(max_rounds):
        h = (b - a) / (points + 1)
        xs = [x for x in (a + h * i for i in range(1, points + 1)) if not _near(x, seen, 1e-9 * h)]
        seen.update(zip(xs, (float(v) for v in f_batch(xs))))
        best = max(seen, key=seen.get)
        left = [x for x in seen if x < best]
        right = [x for x in seen if x > best]
        a, b = (max(left) if left else lo), (min(right) if right else hi)
        if h <= spacing and (left and right or h <= spacing / 4):
            break
    if not left or not right:
        return best, seen
    return vertex(a, seen[a], best, seen[best], b, seen[b]), seen


def _near(x: float, seen, tol: float) -> bool:
    return any(abs(x - y) <= tol for y in seen)


def tune_nuts(params: Parameters | None = None, window: float = 1.5e-3, spacing: float = 7.5e-4,
              progress: Callable[[str], None] | None = None, run_map: RunMap = serial) -> TuneResult:
    """Find the nut eccentricity of complete exchange (module docstring). ``window`` [m] bounds the
    search on either side of the linear estimate; the search's last runs lie ``spacing`` [m] apart
    or closer (:func:`batched_maximum`). Each round is one batch of ``run_map``: three runs on a
    single worker; on more, a whole number of runs per worker and at least four, an even count, so
    that no run of a round repeats the best one before it. With the default window and spacing one
    round does where its best run lies between two others (on two workers: four runs 0.6 mm apart):
    the short runs' exchange is a parabola in e to within 3e-5 over the window (fitted to 15 runs of
    the paper's spring), whose vertex three runs 0.6-0.75 mm apart place within 1 um
    (docs/performance.md). The search's runs step at :data:`SEARCH_DT`, the two closing runs at the
    live step, each ending after its exchange's first maximum."""
    say = progress or (lambda msg: None)
    model = Pendulum(params)
    p = model.params
    eq = model.static_equilibrium()
    tune = tuning(model, eq)
    lumped = identify(model, tune)
    e0 = linear_estimate(model, lumped)
    if e0 is None:
        raise ValueError("no nut position on the screw gives the tuning inertia")
    lo_e, hi_e = p.bob.eccentricity_range
    lo, hi = max(lo_e, e0 - window), min(hi_e, e0 + window)
    t_short = 0.65 * lumped.beat_period          # half a beat at tune, with margin
    w = run_map.workers
    points = 3 if w == 1 else w * math.ceil(4 / w)
    say(f"linear estimate e = {e0 * 1e3:.3f} mm; searching [{lo * 1e3:.2f}, {hi * 1e3:.2f}] mm "
        f"with {t_short:.1f} s FE runs, {points} at a time")
    runs: list[ExchangeRun] = []
    release = partial(exchange_run, p, eq, lumped=lumped, start_q=pulled_down(model, eq, RELEASE_DISPLACEMENT, 0.0))
    if getattr(run_map, "forks_at_first_call", False):
        # four steps here first (0.1 s): a map that forks its workers at its first call (the app's
        # local cluster) hands them the kernels those load, 1-2 s of each worker's first run
        release(e0, t_end=0.01)

    def batch(es: list[float]) -> list[float]:
        done = run_map(partial(release, t_end=t_short, dt=SEARCH_DT), es)
        for r in done:
            say(f"  e = {r.eccentricity * 1e3:.3f} mm: {100 * r.exchange_fraction:.2f} % of the energy moved "
                "into twisting")
        runs.extend(done)
        return [r.exchange_fraction for r in done]

    e_best, _ = batched_maximum(batch, lo, hi, points, spacing)
    # the tuned run to its exchange's maximum (half a beat): beat period and exchange; and the paper's
    # inertia beside it
    e_paper = eccentricity_for_inertia(p.bob, PAPER_INERTIA_ZZ)
    final, paper = run_map(partial(release, t_end=CLOSING_BEATS * lumped.beat_period, until_peak=True),
                           [e_best, e_paper])
    runs += [final, paper]
    say(f"tuned e = {e_best * 1e3:.3f} mm: {100 * final.exchange_fraction:.2f} %; "
        f"paper inertia (e = {e_paper * 1e3:.2f} mm): {100 * paper.exchange_fraction:.2f} %")
    lumped_paper = lumped.with_bob_inertia(model.mass_properties.Theta[2, 2], PAPER_INERTIA_ZZ)
    return TuneResult(e_best, final.inertia_zz, final.beat_period, final.exchange_fraction, PAPER_INERTIA_ZZ,
                      paper.exchange_fraction, e0, lumped, lumped_paper.exchange_fraction, runs)


def mode_start(lumped: LumpedModel, which: int, amplitude: float = 0.02,
               max_twist: float | None = None) -> tuple[float, float]:
    """(displacement [m] pulled down, twist [rad]) that release the pendulum along normal mode
    ``which`` (0: the lower, 1: the upper) of the lumped model, with ``amplitude`` of vertical motion,
    or less where the twist would exceed ``max_twist`` [rad]."""
    phi = lumped.mode_shapes[:, which]
    s = amplitude / abs(phi[0])
    if max_twist is not None:
        s = min(s, max_twist / abs(phi[1]))
    z, th = s * phi
    if z > 0:                      # release pulled down: z < 0
        z, th = -z, -th
    return float(-z), float(th)


def modal_energies(lumped: LumpedModel, z: np.ndarray, theta: np.ndarray, zdot: np.ndarray,
                   thetadot: np.ndarray) -> np.ndarray:
    """(2, n) energies in the lumped model's two normal modes of a motion (z, theta) about the equilibrium."""
    Phi = lumped.mode_shapes
    w = np.array(lumped.omegas)
    inv = np.linalg.inv(Phi)
    eta = inv @ np.vstack([z, theta])
    etad = inv @ np.vstack([zdot, thetadot])
    return 0.5 * (etad**2 + (w[:, None] * eta) ** 2)
