"""The live pipeline behind ``wilberviz serve``, without any GUI.

A :class:`Worker` thread computes one run ahead of playback (at most ``ahead`` simulated seconds) and
puts its frames into a buffer; :class:`LiveSession` owns the current worker and a playback clock that
advances with wall time times the playback rate, never past the newest finished frame. The GUI thread
only calls :meth:`LiveSession.advance`, which takes finished frames and never waits on a solve.
A restart replaces the worker (and its buffer): frames of the old run are never shown after it.

>>> LiveSettings(eccentricity=0.01).validate()
>>> LiveSettings(eccentricity=0.01, displacement=0.5).validate()
Traceback (most recent call last):
...
wilberviz.live.LiveError: displacement = 500 mm is out of range: must lie in [-60, 120] mm
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from wilberviz.solver.pendulum.bob import mass_properties
from wilberviz.solver.pendulum.model import ALPHA, Pendulum, StaticState, Tuning, Z, statics_key, tuning
from wilberviz.solver.pendulum.params import ParameterError, Parameters
from wilberviz.solver.solvers.generalized_alpha import StepError
from wilberviz.solver.solvers.statics import ConvergenceError
from wilberviz.solver.studies.lumped import LumpedModel, identify
from wilberviz.solver.studies.simulation import Frame, Run, RunSettings, SimulationError, pulled_down

LIVE_DT = 2.5e-3           # [s] see benchmarks/live.py: the bob's path stays within 1 mm of dt 5e-4
DISPLACEMENT_RANGE = (-0.06, 0.12)     # [m] pulled down (+) or pushed up (-) from the equilibrium
TWIST_RANGE = (-math.pi, math.pi)      # [rad]
RATES = (0.25, 4.0)
RATE_WINDOW = 3.0          # [s] of wall time over which the playing speed achieved is measured
AHEAD = 60.0               # [s] of simulated time buffered at most (~0.8 MB per second at 128 elements):
                           # while the lecturer pauses, the solver banks up to a minute of real-time playback


class LiveError(ValueError):
    """A live setting out of range; the message is one line."""


@dataclass(frozen=True)
class LiveSettings:
    """What the app's controls choose (SI units, radians)."""

    eccentricity: float                  # e [m]
    start: str = "equilibrium"           # or "unloaded" (the paper's release)
    displacement: float = 0.03           # [m] pulled down from the equilibrium
    twist: float = 0.0                   # [rad] turned from the equilibrium
    dt: float = LIVE_DT
    rho_inf: float = 0.5
    fps: float = 60.0
    t_end: float = 3600.0                # a live run stops after an hour of simulated time

    def validate(self) -> None:
        lo, hi = DISPLACEMENT_RANGE
        if not (math.isfinite(self.displacement) and lo <= self.displacement <= hi):
            raise LiveError(f"displacement = {self.displacement * 1e3:g} mm is out of range: "
                            f"must lie in [{lo * 1e3:g}, {hi * 1e3:g}] mm")
        lo, hi = TWIST_RANGE
        if not (math.isfinite(self.twist) and lo <= self.twist <= hi):
            raise LiveError(f"twist = {math.degrees(self.twist):g} deg is out of range: must lie in "
                            f"[{math.degrees(lo):g}, {math.degrees(hi):g}] deg")
        self.run_settings().validate()

    def run_settings(self) -> RunSettings:
        return RunSettings(t_end=self.t_end, dt=self.dt, rho_inf=self.rho_inf, start=self.start,
                           displacement=self.displacement if self.start == "equilibrium" else 0.0,
                           twist=self.twist if self.start == "equilibrium" else 0.0, fps=self.fps)


class Statics:
    """Static equilibria, tunings and lumped models, computed once per
    :func:`~wilberviz.solver.pendulum.model.statics_key` (thread safe): moving the nuts does not change
    the equilibrium, so a restart after the slider needs no static solve."""

    def __init__(self):
        self._lock = threading.Lock()
        self._eq: dict = {}
        self._tuning: dict = {}
        self._lumped: dict = {}
        self._start: dict = {}

    def equilibrium(self, model: Pendulum) -> StaticState:
        key = statics_key(model.params)
        with self._lock:
            if key not in self._eq:
                self._eq[key] = model.static_equilibrium()
            return self._eq[key]

    def tuning(self, model: Pendulum) -> Tuning:
        key = statics_key(model.params)
        eq = self.equilibrium(model)
        with self._lock:
            if key not in self._tuning:
                self._tuning[key] = tune = tuning(model, eq)
                self._lumped[key] = (identify(model, tune), model.mass_properties.Theta[2, 2])
            return self._tuning[key]

    def start_q(self, model: Pendulum, live: LiveSettings) -> np.ndarray | None:
        """The pulled-down, turned start configuration of ``live`` (None for the paper's release),
        computed once per statics, displacement and twist: the nut slider needs no static solve."""
        if live.start != "equilibrium":
            return None
        key = (statics_key(model.params), live.displacement, live.twist)
        eq = self.equilibrium(model)
        with self._lock:
            if key not in self._start:
                if len(self._start) >= 32:                    # a dragged displacement slider: keep the last few
                    self._start.pop(next(iter(self._start)))
                self._start[key] = pulled_down(model, eq, live.displacement, live.twist)
            return self._start[key]

    def cached_tuning(self, params: Parameters) -> Tuning | None:
        return self._tuning.get(statics_key(params))

    def lumped(self, params: Parameters) -> LumpedModel | None:
        """The lumped model of ``params`` once its tuning is known (else None): identified once per
        statics, with the bob's inertia of ``params``' nuts (:meth:`LumpedModel.with_bob_inertia`)."""
        entry = self._lumped.get(statics_key(params))
        if entry is None:
            return None
        L, I_bob = entry
        return L.with_bob_inertia(I_bob, mass_properties(params.bob).Theta[2, 2])


class Worker(threading.Thread):
    """Computes one run into a buffer of frames, at most ``ahead`` simulated seconds ahead of the
    consumer's clock. ``status`` is "preparing", "running", "finished", "stopped" or "failed"
    (then ``error`` holds the one-line reason)."""

    def __init__(self, generation: int, params: Parameters, live: LiveSettings, statics: Statics, ahead: float = AHEAD):
        super().__init__(name=f"wilberviz-worker-{generation}", daemon=True)
        self.generation, self.params, self.live, self.statics, self.ahead = generation, params, live, statics, ahead
        self.status, self.error = "preparing", None
        self.model: Pendulum | None = None
        self.z_eq = self.alpha_eq = 0.0
        self.E_eq: dict = {}
        self.started_wall = time.perf_counter()
        self.first_frame_wall: float | None = None
        self.compute_seconds = 0.0          # wall time spent stepping (excludes waiting on the consumer)
        self.t_computed = 0.0
        self._buffer: deque[Frame] = deque()
        self._cond = threading.Condition()
        self._halt = threading.Event()
        self._consumer_t = 0.0

    # -- worker side -----------------------------------------------------------------------------
    def run(self) -> None:
        try:
            self.model = model = Pendulum(self.params)
            eq = self.statics.equilibrium(model)
            qb = model.bob_coordinates(eq.q)
            self.z_eq, self.alpha_eq = float(qb[Z]), float(qb[ALPHA])
            self.E_eq = model.system.energies(0.0, eq.q, np.zeros_like(eq.q))
            run = Run(model, self.live.run_settings(), equilibrium=eq, start_q=self.statics.start_q(model, self.live))
            self.status = "running"
            tick = time.perf_counter()
            for _row, _res, frame in run.frames(stop=self._halt.is_set, rows=False):
                if frame is None:
                    continue
                self.compute_seconds += time.perf_counter() - tick
                self.t_computed = frame.t
                with self._cond:
                    self._buffer.append(frame)
                    if self.first_frame_wall is None:
                        self.first_frame_wall = time.perf_counter()
                    self._cond.notify_all()
                    while frame.t - self._consumer_t > self.ahead and not self._halt.is_set():
                        self._cond.wait(0.1)
                tick = time.perf_counter()
            self.status = "stopped" if self._halt.is_set() else "finished"
        except (StepError, SimulationError, ParameterError, ConvergenceError) as exc:
            self.status, self.error = "failed", str(exc)
        except Exception as exc:                 # never kill the server: report and keep the last frames
            traceback.print_exc()
            self.status, self.error = "failed", f"{type(exc).__name__}: {exc}"

    # -- consumer side ---------------------------------------------------------------------------
    def take(self, t: float) -> list[Frame]:
        """Frames with time <= t, oldest first, removed from the buffer; tells the worker the clock."""
        out = []
        with self._cond:
            self._consumer_t = t
            while self._buffer and self._buffer[0].t <= t + 1e-12:
                out.append(self._buffer.popleft())
            self._cond.notify_all()
        return out

    def newest_time(self) -> float | None:
        with self._cond:
            return self._buffer[-1].t if self._buffer else None

    def stop(self, join: bool = False, timeout: float = 10.0) -> None:
        self._halt.set()
        with self._cond:
            self._cond.notify_all()
        if join and self.is_alive():
            self.join(timeout)

    @property
    def realtime_factor(self) -> float:
        return self.t_computed / self.compute_seconds if self.compute_seconds > 0 else 0.0


class LiveSession:
    """The one pendulum every viewer sees: the current worker, the playback clock and restarts."""

    def __init__(self, params: Parameters, live: LiveSettings, statics: Statics | None = None, ahead: float = AHEAD):
        live.validate()
        self.params, self.live = params, live
        self.statics = statics or Statics()
        self.ahead = ahead
        self.playing = True
        self.rate = 1.0
        self.t = 0.0                 # playback clock [s of simulated time]
        self.waiting = False         # True while the clock waits for the worker
        self.generation = 0
        self._played: deque[tuple[float, float]] = deque()     # (wall dt, simulated dt) of recent advances
        self._lock = threading.Lock()
        self._retired: list[Worker] = []     # stopped workers that may still finish a static solve
        self.worker = self._spawn()

    def _spawn(self) -> Worker:
        w = Worker(self.generation, self.params, self.live, self.statics, self.ahead)
        w.start()
        return w

    def restart(self, params: Parameters | None = None, live: LiveSettings | None = None) -> int:
        """A fresh run with new parameters and settings (validated first: bad ones raise and keep the
        current run). The old worker is told to stop and is not waited for."""
        params = params or self.params
        live = live or self.live
        live.validate()
        with self._lock:
            self.worker.stop()
            self._retired = [w for w in self._retired if w.is_alive()] + [self.worker]
            self.params, self.live = params, live
            self.generation += 1
            self.t = 0.0
            self._played.clear()
            self.worker = self._spawn()
            return self.generation

    def with_changes(self, eccentricity: float | None = None, **live_changes) -> tuple[Parameters, LiveSettings]:
        """The current parameters and settings with some values replaced (validated)."""
        params = self.params
        if eccentricity is not None:
            params = params.with_values(bob={"eccentricity": eccentricity})
        live = replace(self.live, eccentricity=params.bob.eccentricity, **live_changes)
        live.validate()
        return params, live

    def set_rate(self, rate: float) -> float:
        """Playback rate, clamped to [0.25, 4]."""
        self.rate = float(min(max(rate, RATES[0]), RATES[1]))
        return self.rate

    def advance(self, wall_dt: float) -> tuple[int, list[Frame]]:
        """Move the clock by ``wall_dt`` seconds of wall time (if playing) and take the frames it
        passed: (generation, frames). The clock never runs past the newest finished frame."""
        with self._lock:
            w, gen = self.worker, self.generation
            if self.playing:
                t0 = self.t
                target = self.t + wall_dt * self.rate
                newest = w.newest_time()
                if newest is None:
                    # nothing buffered: hold the clock at the last frame taken
                    self.waiting = w.status in ("preparing", "running")
                else:
                    self.waiting = newest < target
                    self.t = min(target, newest)
                if w.status != "preparing":
                    self._played.append((wall_dt, self.t - t0))
                    wall = sum(a for a, _ in self._played)
                    while self._played and wall - self._played[0][0] >= RATE_WINDOW:
                        wall -= self._played.popleft()[0]
            else:
                self._played.clear()
            frames = w.take(self.t)
        return gen, frames

    def achieved_rate(self) -> float | None:
        """The playing speed achieved over the last ``RATE_WINDOW`` seconds of playing (simulated
        seconds per wall second; below :attr:`rate` while the solver cannot keep up), or None before a
        second of it (paused, preparing, just restarted)."""
        with self._lock:
            wall = sum(a for a, _ in self._played)
            sim = sum(b for _, b in self._played)
        return sim / wall if wall >= 1.0 else None

    def buffered(self) -> float:
        """Simulated seconds computed beyond the playback clock."""
        newest = self.worker.newest_time()
        return 0.0 if newest is None else max(0.0, newest - self.t)

    def stop(self) -> None:
        """Stop the current worker and wait for every worker this session started."""
        for w in self._retired + [self.worker]:
            w.stop(join=True, timeout=30.0)
