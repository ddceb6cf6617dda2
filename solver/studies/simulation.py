"""Time simulation of the pendulum: initial states, the step loop as a stream, and the trajectory.

One code path serves every consumer: :meth:`Run.frames` yields a :class:`Frame` every ``frame_every``
steps while it computes, so a viewer can play a run that is still running; :func:`collect` keeps the
stream as a :class:`Trajectory` (per step: the bob's pose, the energies, Newton iterations and
constraint residual; per frame: the spring's control points).
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from ..pendulum.model import Pendulum, Z
from ..pendulum.params import Bounds
from ..solvers.generalized_alpha import GeneralizedAlpha, Scales, State, StepError, halving_control
from ..solvers.statics import ConvergenceError
from .clearance import coil_clearance

START_MODES = ("unloaded", "equilibrium")
ENERGY_KEYS = ("E_kin_trans", "E_kin_rot", "E_kin_spring", "E_strain", "E_grav", "E_total")
STEP_COLUMNS = ("t", "x", "y", "z", "alpha", "beta", "gamma") + ENERGY_KEYS + ("newton_iterations",)


class SimulationError(RuntimeError):
    """Bad run settings or a failed run; the message is one line. For a bad setting, ``setting`` names
    the :class:`RunSettings` field and ``bounds`` holds its valid range (a :class:`Bounds`; None where
    the setting is not a number), so that a caller can say it in its own words and units."""

    def __init__(self, message: str, setting: str | None = None, bounds: Bounds | None = None):
        super().__init__(message)
        self.setting, self.bounds = setting, bounds


@dataclass(frozen=True)
class RunSettings:
    """A run: the paper's by default (released at rest from the unloaded helix, dt 5e-4, 20 s).

    ``error_tolerance`` [m]: a step whose local error estimate
    (:meth:`wilberviz.solver.solvers.generalized_alpha.GeneralizedAlpha.local_error`) exceeds it is split
    into substeps (docs/model.md#step-size-control). The default, 3e-5 m, lies above every estimate of a
    smooth run at the app's step and catches the spring vibrations after the paper's release that the
    large step cannot follow (how it was chosen: docs/performance.md, "Every setting of the app"). It
    acts only with numerical damping (rho_inf < 1): the undamped scheme keeps the spring's highest
    modes, whose acceleration jitter the estimate would take for error. None: no error control.
    """

    t_end: float = 20.0
    dt: float = 5e-4
    rho_inf: float = 0.5
    start: str = "unloaded"
    displacement: float = 0.0       # [m] pulled down from the static equilibrium (start = equilibrium)
    twist: float = 0.0              # [rad] turned from the static equilibrium (start = equilibrium)
    fps: float = 60.0               # stored spring frames per simulated second
    error_tolerance: float | None = 3e-5   # [m] local error estimate above which a step is split (see above)

    def validate(self) -> None:
        """Raise :class:`SimulationError` (with the setting's :class:`Bounds`) for the first setting out
        of range (SI units, radians)."""
        def check(b: Bounds) -> None:
            if not b.contains(b.value):
                raise SimulationError(str(b), b.name, b)

        check(Bounds("dt", self.dt, 0.0, None, unit="s"))
        check(Bounds("t_end", self.t_end, 0.0, None, unit="s"))
        check(Bounds("dt", self.dt, 0.0, self.t_end, unit="s", why="at most t_end"))
        check(Bounds("rho_inf", self.rho_inf, 0.0, 1.0, lo_open=False))
        if self.start not in START_MODES:
            modes = ", ".join(START_MODES)
            raise SimulationError(f"start = {self.start!r} is not a start mode: must be one of {modes}",
                                  "start")
        check(Bounds("displacement", self.displacement, -0.2, 0.2, lo_open=False, unit="m"))
        check(Bounds("twist", self.twist, -4 * math.pi, 4 * math.pi, lo_open=False, unit="rad",
                     why="two turns either way"))
        if self.error_tolerance is not None:
            check(Bounds("error_tolerance", self.error_tolerance, 0.0, None, unit="m"))
        check(Bounds("fps", self.fps, 0.0, 1.0 / self.dt, why="at most one frame per time step, 1/dt"))

    @property
    def steps(self) -> int:
        return int(round(self.t_end / self.dt))

    @property
    def frame_every(self) -> int:
        return max(1, int(round(1.0 / (self.fps * self.dt))))


@dataclass
class Frame:
    """The state a viewer needs at one instant (SI units, radians)."""

    step: int
    t: float
    bob: np.ndarray            # (x, y, z, alpha, beta, gamma): centre of mass and Cardan angles
    spring: np.ndarray         # (nbasis, 12) control points [r, d1, d2, d3]
    energies: dict
    newton_iterations: int
    constraint_residual: float
    z_equilibrium: float       # bob height at the static equilibrium (for displacement read-outs)


@dataclass
class Trajectory:
    settings: RunSettings
    steps: np.ndarray                     # (n + 1, len(STEP_COLUMNS))
    constraint_residual: np.ndarray       # (n + 1,)
    frame_steps: np.ndarray               # step index of each stored frame
    spring_frames: np.ndarray             # (frames, nbasis, 12)
    z_equilibrium: float
    wall_seconds: float = 0.0
    stats: dict = field(default_factory=dict)
    clearance: np.ndarray | None = None   # (frames,) [m] between the coils less the wire diameter: add_clearance

    def column(self, name: str) -> np.ndarray:
        return self.steps[:, STEP_COLUMNS.index(name)]

    def add_clearance(self, model: Pendulum) -> np.ndarray:
        """The clearance between the coils in each stored frame [m]: the least centreline distance of
        wire points half a coil or more apart, less the wire diameter (:mod:`.clearance`); negative
        where the wire, which has no contact, passes through itself. Kept for the writers."""
        cl = coil_clearance(model, self.spring_frames)
        self.clearance = cl.distance - model.params.spring.wire_diameter
        return self.clearance

    def _step_clearance(self) -> np.ndarray:
        """The clearance per step row: the frame's at the frames' steps, NaN between them."""
        out = np.full(len(self.steps), np.nan)
        out[self.frame_steps] = self.clearance
        return out

    @property
    def t(self) -> np.ndarray:
        return self.column("t")

    def write_csv(self, path) -> None:
        """One row per step, :data:`STEP_COLUMNS`, and ``clearance`` [m] where it was computed (at the
        stored frames; empty between them)."""
        fmt = ["%.6f"] + ["%.10e"] * (len(STEP_COLUMNS) - 2) + ["%d"]
        if self.clearance is None:
            np.savetxt(path, self.steps, delimiter=",", header=",".join(STEP_COLUMNS), comments="", fmt=fmt)
            return
        lines = io.StringIO()
        np.savetxt(lines, self.steps, delimiter=",", fmt=fmt)
        cl = ["" if np.isnan(c) else f"{c:.6e}" for c in self._step_clearance()]
        with open(path, "w") as f:
            f.write(",".join(STEP_COLUMNS) + ",clearance\n")
            f.writelines(f"{row},{c}\n" for row, c in zip(lines.getvalue().splitlines(), cl))

    def write_npz(self, path) -> None:
        """The step rows, the constraint residuals, the spring frames and their steps, and where
        computed the frames' ``clearance`` [m]."""
        extra = {} if self.clearance is None else {"clearance": self.clearance}
        np.savez_compressed(path, columns=np.array(STEP_COLUMNS), steps=self.steps,
                            constraint_residual=self.constraint_residual, frame_steps=self.frame_steps,
                            spring_frames=self.spring_frames, z_equilibrium=self.z_equilibrium, **extra)


def pulled_down(model: Pendulum, equilibrium, displacement: float, twist: float) -> np.ndarray:
    """The static configuration with the bob held ``displacement`` [m] below and ``twist`` [rad] turned
    from the equilibrium (the start ``equilibrium``); a failed static solve raises SimulationError."""
    try:
        state, _ = model.prescribed_state(equilibrium, -displacement, twist)
    except ConvergenceError as exc:
        raise SimulationError(f"pulled-down start state failed: {exc}") from None
    return state.q


class Run:
    """A prepared run of ``model``: its initial state, the integrator and the equilibrium height."""

    def __init__(self, model: Pendulum, settings: RunSettings, equilibrium=None, start_q: np.ndarray | None = None):
        """``equilibrium`` and, for ``start = equilibrium``, the pulled-down start configuration
        ``start_q`` may be passed in when already known (they depend on the statics only, not on the
        bob's inertia; the app keeps them across restarts)."""
        settings.validate()
        self.model, self.settings = model, settings
        system = model.system
        try:
            self.equilibrium = equilibrium or model.static_equilibrium()
        except ConvergenceError as exc:
            raise SimulationError(f"static equilibrium failed: {exc}") from None
        self.z_equilibrium = float(model.bob_coordinates(self.equilibrium.q)[Z])
        if settings.start == "unloaded":
            q0 = system.q0.copy()
        elif start_q is not None:
            q0 = np.array(start_q, dtype=float)
        else:
            q0 = pulled_down(model, self.equilibrium, settings.displacement, settings.twist)
        tol = settings.error_tolerance if settings.rho_inf < 1 else None
        self.integrator = GeneralizedAlpha(system, settings.dt, settings.rho_inf,
                                           scales=Scales(model.force_scale, model.length_scale, model.mass_scale),
                                           control=halving_control(tol))
        self.state0 = self.integrator.initial_state(0.0, q0, np.zeros(system.nq))

    def record(self, s: State) -> tuple[np.ndarray, dict]:
        """The step row (STEP_COLUMNS) of state ``s``."""
        model = self.model
        E = model.system.energies(s.t, s.q, s.u)
        E["E_total"] = sum(E[k] for k in ENERGY_KEYS[:-1])
        row = np.empty(len(STEP_COLUMNS))
        row[0], row[1:7], row[-1] = s.t, model.bob_coordinates(s.q), s.iterations
        row[7:-1] = [E[k] for k in ENERGY_KEYS]
        return row, E

    def frames(self, every: int | None = None, stop: Callable[[], bool] | None = None,
               rows: bool = True) -> Iterator[tuple[np.ndarray | None, float, Frame | None]]:
        """Yield (step row, constraint residual, frame or None) for t = 0 and every step after it.
        With ``rows=False`` (a viewer that needs frames only) the row is None between frames and the
        energies are evaluated at the frames only."""
        model, st = self.model, self.settings
        every = every or st.frame_every
        s = self.state0
        for n in range(st.steps + 1):
            if n:
                if stop is not None and stop():
                    return
                s = self.integrator.step(s)
            at_frame = n % every == 0
            if not (rows or at_frame):
                yield None, s.residual, None
                continue
            row, E = self.record(s)
            frame = None
            if at_frame:
                frame = Frame(n, s.t, row[1:7].copy(), model.beam_coordinates(s.q), E, s.iterations,
                              s.residual, self.z_equilibrium)
            yield row, s.residual, frame


def collect(run: Run, progress: Callable[[float, int], None] | None = None,
            on_frame: Callable[[Frame], None] | None = None,
            stop: Callable[[], bool] | None = None) -> tuple[Trajectory, BaseException | None]:
    """Run ``run`` to its end and keep everything. A failed step, Ctrl-C or ``stop()`` turning true
    (checked between steps; then a KeyboardInterrupt is returned) ends the run early: the trajectory
    then holds every converged step, and the exception is returned beside it."""
    t0 = time.perf_counter()
    settings = run.settings
    n = settings.steps
    rows = np.zeros((n + 1, len(STEP_COLUMNS)))
    resid = np.zeros(n + 1)
    nb = run.model.beam.nnodes
    spring = np.empty((n // settings.frame_every + 1, nb, 12))     # (filled in place: no list to copy)
    fsteps = []
    k = -1
    error = None
    try:
        for k, (row, res, frame) in enumerate(run.frames(stop=stop)):
            rows[k], resid[k] = row, res
            if frame is not None:
                spring[len(fsteps)] = frame.spring
                fsteps.append(frame.step)
                if on_frame is not None:
                    on_frame(frame)
                if progress is not None:
                    progress(frame.t, frame.step)
    except (StepError, KeyboardInterrupt) as exc:
        error = exc
    if error is None and stop is not None and stop() and k < n:
        error = KeyboardInterrupt()
    st = run.integrator.stats
    traj = Trajectory(settings, rows[:k + 1], resid[:k + 1], np.array(fsteps, dtype=int),
                      spring[:len(fsteps)], run.z_equilibrium, time.perf_counter() - t0,
                      dict(steps=st.steps, newton_iterations=st.iterations, factorizations=st.factorizations,
                           substeps=st.substeps, rejected=st.rejected))
    return traj, error


def simulate(model: Pendulum, settings: RunSettings, progress: Callable[[float, int], None] | None = None,
             on_frame: Callable[[Frame], None] | None = None, run: Run | None = None) -> Trajectory:
    """Run to the end and return the trajectory; a failed step raises :class:`StepError`."""
    traj, error = collect(run or Run(model, settings), progress, on_frame)
    if error is not None:
        raise error
    return traj
