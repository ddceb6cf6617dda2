"""The live pipeline behind ``wilberviz serve``, without any GUI.

A :class:`Worker` thread computes one run ahead of playback (at most ``ahead`` simulated seconds) into
the run's :class:`Timeline`, which keeps its frames compactly for scrubbing: at least the last
``BEHIND`` seconds before the playback clock stay there (a failed step keeps them too).
:class:`LiveSession` owns the current worker and a playback clock that advances with wall time times
the playback rate, never past the newest finished frame, and that can be moved anywhere in the
timeline (:meth:`LiveSession.seek`). The GUI thread only calls :meth:`LiveSession.advance` and reads
the timeline, which hold finished frames and never wait on a solve. A restart replaces the worker
(and its timeline): frames of the old run are never shown after it.

With a :class:`~wilberviz.runcache.RunCache`, a worker whose run was computed before loads its frames at
once and goes on with the solver from the entry's last state; a run is written to the cache when it
reaches ``CACHE_SECONDS`` and when it stops or fails with at least ``MIN_CACHE_SECONDS`` more than
the cache held.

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
import zipfile
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from wilberviz.solver.pendulum.bob import mass_properties
from wilberviz.solver.pendulum.model import ALPHA, Pendulum, StaticState, Tuning, Z, statics_key, tuning
from wilberviz.solver.pendulum.params import ParameterError, Parameters
from wilberviz.solver.solvers.generalized_alpha import State, StepError
from wilberviz.solver.solvers.statics import ConvergenceError
from wilberviz.solver.studies.clearance import coil_clearance
from wilberviz.solver.studies.lumped import LumpedModel, identify
from wilberviz.solver.studies.simulation import Frame, Run, RunSettings, SimulationError, pulled_down

from .allocator import trim_malloc

LIVE_DT = 2.5e-3           # [s] see benchmarks/live.py: the bob's path stays within 1 mm of dt 5e-4
DISPLACEMENT_RANGE = (-0.06, 0.12)     # [m] pulled down (+) or pushed up (-) from the equilibrium
TWIST_RANGE = (-math.pi, math.pi)      # [rad]
RATES = (0.25, 4.0)
RATE_WINDOW = 3.0          # [s] of wall time over which the playing speed achieved is measured
AHEAD = 60.0               # [s] of simulated time computed ahead of the clock at most: while the lecturer
                           # pauses, the solver banks up to a minute of real-time playback
BEHIND = 120.0             # [s] of simulated time kept behind the clock at least (the timeline)
CACHE_SECONDS = 120.0      # [s] a run's first seconds written to the run cache (at most the timeline's)
MIN_CACHE_SECONDS = 1.0    # [s] a run stopped before this long is not cached
CLEARANCE_BATCH = 64       # frames per call of the clearance kernel
INTERPENETRATION = 1e-5    # [m] a clearance below minus this is coils passing through each other (the unloaded
                           # helix of a spring whose pitch is its wire's diameter touches: -0.05 um)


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

    @property
    def frame_interval(self) -> float:
        """[s] between two frames (a whole number of time steps)."""
        return self.run_settings().frame_every * self.dt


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


class Timeline:
    """The frames of one run, kept for scrubbing: a ring of at most ``capacity`` frames in arrays
    allocated at the first frame (a page is only used once written). Per frame: its step and time, the
    bob's pose (float64), the spring's control points (float32: 131 x 12 x 4 B = 6.3 kB at 128 elements,
    within 0.1 um of the float64 ones), the energies, the Newton iterations and constraint residual, and
    the coil clearance [m] with where it is (xi_a, xi_b; NaN until computed).

    Frames are numbered by ``serial`` in the order they came (0 is the run's first when it starts at
    t = 0); the ring holds serials ``[first, total)``. Thread safe: one writer, many readers."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self._lock = threading.Lock()
        self._a: dict | None = None
        self._n = 0
        self._total = 0
        self._clear_next = 0                # the next serial whose clearance is not claimed yet
        self.energy_keys: tuple[str, ...] = ()
        self.z_equilibrium = 0.0
        self.base_step: int | None = None   # step of serial 0

    def _alloc(self, nbasis: int, keys: tuple[str, ...]) -> None:
        cap = self.capacity
        self.energy_keys = tuple(keys)
        self._a = {"t": np.empty(cap), "step": np.empty(cap, np.int64), "bob": np.empty((cap, 6)),
                   "spring": np.empty((cap, nbasis, 12), np.float32), "energies": np.empty((cap, len(keys))),
                   "newton": np.empty(cap, np.int32), "residual": np.empty(cap),
                   "clearance": np.full((cap, 3), np.nan)}

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays once full."""
        return 0 if self._a is None else sum(a.nbytes for a in self._a.values())

    def __len__(self) -> int:
        return self._n

    @property
    def first(self) -> int:
        return self._total - self._n

    @property
    def total(self) -> int:
        return self._total

    # -- writing -----------------------------------------------------------------------------------
    def append(self, frame: Frame) -> int:
        """Keep ``frame`` (dropping the oldest if full); its serial."""
        with self._lock:
            if self._a is None:
                self._alloc(frame.spring.shape[0], tuple(frame.energies))
                self.z_equilibrium = frame.z_equilibrium
                self.base_step = frame.step
            k = self._total
            p = k % self.capacity
            a = self._a
            a["t"][p], a["step"][p], a["bob"][p] = frame.t, frame.step, frame.bob
            a["spring"][p] = frame.spring
            a["energies"][p] = [frame.energies[key] for key in self.energy_keys]
            a["newton"][p], a["residual"][p] = frame.newton_iterations, frame.constraint_residual
            a["clearance"][p] = np.nan
            self._total += 1
            self._n = min(self._n + 1, self.capacity)
            self._clear_next = max(self._clear_next, self.first)
            return k

    def load(self, entry, z_equilibrium: float) -> None:
        """Take the frames of a run cache entry (:class:`wilberviz.runcache.CachedRun`) as serials from 0,
        the spring read straight into the ring (no second copy of it in memory)."""
        arrays, n = entry.arrays, entry.frames
        with self._lock:
            if n > self.capacity:
                raise ValueError(f"{n} frames do not fit a timeline of {self.capacity}")
            self._alloc(entry.spring_shape[1], tuple(arrays["energy_keys"]))
            entry.spring(self._a["spring"][:n])
            for k in ("t", "step", "bob", "energies", "newton", "residual", "clearance"):
                self._a[k][:n] = arrays[k]
            self.z_equilibrium, self.base_step = z_equilibrium, int(arrays["step"][0])
            self._n = self._total = n
            self._clear_next = 0

    # -- reading -----------------------------------------------------------------------------------
    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) time kept [s], or None before the first frame."""
        with self._lock:
            if not self._n:
                return None
            t = self._a["t"]
            return float(t[self.first % self.capacity]), float(t[(self._total - 1) % self.capacity])

    @property
    def has_start(self) -> bool:
        """Whether the run's first frame (step 0) is still kept."""
        return self._n > 0 and self.first == 0 and self.base_step == 0

    def _search(self, t: float, side: str = "right") -> int:
        """The serial where ``t`` would be inserted among the kept frames' times (lock held)."""
        T, cap, first, n = self._a["t"], self.capacity, self.first, self._n
        p0 = first % cap
        if p0 + n <= cap:
            return first + int(np.searchsorted(T[p0:p0 + n], t, side))
        older = T[p0:]
        k = int(np.searchsorted(older, t, side))
        if k < len(older):
            return first + k
        return first + len(older) + int(np.searchsorted(T[:p0 + n - cap], t, side))

    def nearest(self, t: float) -> int | None:
        """The serial of the kept frame nearest ``t`` (None if none)."""
        with self._lock:
            if not self._n:
                return None
            k = min(max(self._search(t, "left"), self.first), self._total - 1)
            T, cap = self._a["t"], self.capacity
            if k > self.first and abs(T[(k - 1) % cap] - t) <= abs(T[k % cap] - t):
                k -= 1
            return k

    def time(self, serial: int) -> float:
        with self._lock:
            return float(self._a["t"][serial % self.capacity])

    def _frame(self, k: int) -> Frame:
        a, p = self._a, k % self.capacity
        return Frame(int(a["step"][p]), float(a["t"][p]), a["bob"][p].copy(), a["spring"][p].astype(float),
                     dict(zip(self.energy_keys, a["energies"][p].tolist())), int(a["newton"][p]),
                     float(a["residual"][p]), self.z_equilibrium)

    def frame(self, serial: int) -> Frame:
        """The frame ``serial`` (clamped to the frames kept)."""
        with self._lock:
            return self._frame(min(max(serial, self.first), self._total - 1))

    def frames_between(self, after: float, upto: float, limit: int = 2000, oldest: bool = False) -> list[Frame]:
        """The kept frames with ``after < t <= upto``, oldest first; at most ``limit`` of them, the
        newest (a clock that jumped shows where it is) or with ``oldest`` the oldest (a writer that
        catches up)."""
        with self._lock:
            if not self._n:
                return []
            k0, k1 = self._search(after, "right"), self._search(upto + 1e-12, "right")
            ks = range(k0, min(k1, k0 + limit)) if oldest else range(max(k0, k1 - limit), k1)
            return [self._frame(k) for k in ks]

    def clearance(self, serial: int) -> tuple[float, float, float]:
        """(clearance [m], xi_a, xi_b) of frame ``serial`` (NaN until computed)."""
        with self._lock:
            c = self._a["clearance"][serial % self.capacity]
            return float(c[0]), float(c[1]), float(c[2])

    def columns(self, t0: float, t1: float, stride: int = 1) -> dict:
        """The kept frames with ``t0 <= t <= t1`` whose serial is a multiple of ``stride`` (so that a
        window that slides keeps its points), as arrays: ``t``, ``bob`` (n, 6), ``energies`` (a dict of
        (n,) arrays), ``clearance`` (n, 3)."""
        with self._lock:
            if not self._n:
                return {"t": np.zeros(0), "bob": np.zeros((0, 6)), "energies": {}, "clearance": np.zeros((0, 3))}
            k0, k1 = self._search(t0, "left"), self._search(t1 + 1e-12, "right")
            p = np.arange(k0 + (-k0) % stride, k1, stride) % self.capacity
            a = self._a
            E = a["energies"][p]
            return {"t": a["t"][p], "bob": a["bob"][p], "energies": {key: E[:, i] for i, key in
                                                                      enumerate(self.energy_keys)},
                    "clearance": a["clearance"][p]}

    def arrays(self, upto: int | None = None) -> dict:
        """Copies of the kept frames up to serial ``upto`` (inclusive; default the newest), oldest
        first, in the run cache's layout."""
        with self._lock:
            last = self._total - 1 if upto is None else min(upto, self._total - 1)
            p = np.arange(self.first, last + 1) % self.capacity
            out = {k: v[p] for k, v in self._a.items()}
            out["energy_keys"] = self.energy_keys
            return out

    # -- the clearance -----------------------------------------------------------------------------
    def claim_clearance(self, limit: int) -> tuple[np.ndarray, np.ndarray]:
        """Serials (up to ``limit``) whose clearance nobody computes yet, and their control points."""
        with self._lock:
            k0 = max(self._clear_next, self.first)
            k = np.arange(k0, min(self._total, k0 + limit))
            self._clear_next = k0 + len(k)
            p = k % self.capacity
            return k, (self._a["spring"][p].astype(float) if len(k) else np.zeros((0, 0, 12)))

    def set_clearance(self, serials: np.ndarray, values: np.ndarray) -> None:
        with self._lock:
            keep = serials >= self.first                  # (not dropped meanwhile)
            self._a["clearance"][serials[keep] % self.capacity] = values[keep]


def clearance_rows(model: Pendulum, springs: np.ndarray) -> np.ndarray:
    """(n, 3): the coil clearance [m] (the wire's centrelines' least distance less its diameter, negative
    where the wire passes through itself) and where it is (xi_a, xi_b) of control points (n, nbasis, 12)."""
    if not len(springs):
        return np.zeros((0, 3))
    c = coil_clearance(model, springs)
    return np.column_stack([c.distance - model.params.spring.wire_diameter, c.xi])


def timeline_capacity(live: LiveSettings, ahead: float) -> int:
    """Frames that hold ``BEHIND`` seconds before the clock and ``ahead`` after it."""
    return int(math.ceil((BEHIND + ahead) / live.frame_interval)) + 4


class Worker(threading.Thread):
    """Computes one run into its :class:`Timeline`, at most ``ahead`` simulated seconds ahead of the
    consumer's clock (and stops at ``stop_after`` [s] if given). ``status`` is "preparing", "running",
    "finished", "stopped" or "failed" (then ``error`` holds the one-line reason). ``source`` is
    "cache" if the run's first ``cached_seconds`` came from ``cache``, else "solver"."""

    def __init__(self, generation: int, params: Parameters, live: LiveSettings, statics: Statics, ahead: float = AHEAD,
                 cache=None, stop_after: float | None = None):
        super().__init__(name=f"wilberviz-worker-{generation}", daemon=True)
        self.generation, self.params, self.live, self.statics, self.ahead = generation, params, live, statics, ahead
        self.cache, self.stop_after = cache, stop_after
        self.status, self.error = "preparing", None
        self.source, self.cached_seconds = "solver", 0.0
        self.saved: str | None = None          # the cache file last written
        self.model: Pendulum | None = None
        self.z_eq = self.alpha_eq = 0.0
        self.E_eq: dict = {}
        self.started_wall = time.perf_counter()
        self.first_frame_wall: float | None = None
        self.compute_seconds = 0.0          # wall time spent stepping (excludes waiting on the consumer)
        self.t_computed = 0.0
        self._t_resumed = 0.0
        self.timeline = Timeline(timeline_capacity(live, ahead) if stop_after is None
                                 else int(math.ceil(stop_after / live.frame_interval)) + 4)
        self._cond = threading.Condition()
        self._halt = threading.Event()
        self._consumer_t = 0.0
        self._last: tuple[State, int] | None = None     # the state at the newest frame, and its step
        self._failed_step = False
        self._clearance_done = False
        self._cache_frames = 0               # frames the cache held when the run started
        self._cached_upto = -1               # the newest serial written to the cache at CACHE_SECONDS

    # -- worker side -----------------------------------------------------------------------------
    def run(self) -> None:
        clearance = None
        try:
            entry = self._from_cache()
            self.model = model = Pendulum(self.params)
            if entry is not None and entry.state is None:    # a run that failed: the same frames, the same end
                self.status, self.error = "failed", entry.meta.get("error") or "the run failed"
                return
            eq = self.statics.equilibrium(model)
            if entry is None:
                qb = model.bob_coordinates(eq.q)
                self.z_eq, self.alpha_eq = float(qb[Z]), float(qb[ALPHA])
                self.E_eq = model.system.energies(0.0, eq.q, np.zeros_like(eq.q))
                start_q = self.statics.start_q(model, self.live)
            else:
                start_q = entry.state.q if self.live.start == "equilibrium" else None   # (no static solve)
            run = Run(model, self.live.run_settings(), equilibrium=eq, start_q=start_q)
            state, step = (entry.state, entry.state_step) if entry is not None else (run.state0, 0)
            self._t_resumed = state.t
            clearance = threading.Thread(target=self._clearance_loop, args=(model,), daemon=True,
                                         name=f"wilberviz-clearance-{self.generation}")
            clearance.start()
            self.status = "running"
            tick = time.perf_counter()
            for frame, s in self._frames(run, state, step):
                self.compute_seconds += time.perf_counter() - tick
                self.t_computed = frame.t
                serial = self.timeline.append(frame)
                self._last = (s, frame.step)
                with self._cond:
                    if self.first_frame_wall is None:
                        self.first_frame_wall = time.perf_counter()
                    self._cond.notify_all()
                if self._cached_upto < 0 and frame.t >= CACHE_SECONDS - 1e-9:
                    self._save(serial, s, frame.step)
                if self.stop_after is not None and frame.t >= self.stop_after - 1e-9:
                    break
                with self._cond:
                    while frame.t - self._consumer_t > self.ahead and not self._halt.is_set():
                        self._cond.wait(0.1)
                tick = time.perf_counter()
            self.status = "stopped" if self._halt.is_set() else "finished"
        except (StepError, SimulationError, ParameterError, ConvergenceError) as exc:
            self.status, self.error = "failed", str(exc)
            self._failed_step = isinstance(exc, StepError)
        except Exception as exc:                 # never kill the server: report and keep the last frames
            traceback.print_exc()
            self.status, self.error = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            if clearance is not None:
                self._clearance_done = True
                clearance.join()
            try:
                self._save_at_end()
            except Exception:                    # a cache that cannot be written is never an error
                traceback.print_exc()

    def _frames(self, run: Run, state: State, step: int):
        """(frame, state) every ``frame_every`` steps from ``state`` at ``step`` (itself first if it is
        the run's start): :meth:`Run.frames` for a viewer, from a state where a cached run ended."""
        model, st = run.model, run.settings
        every = st.frame_every

        def frame(s: State, n: int) -> Frame:
            row, E = run.record(s)
            return Frame(n, s.t, row[1:7].copy(), model.beam_coordinates(s.q), E, s.iterations, s.residual,
                         run.z_equilibrium)

        s, n = state, step
        if n == 0:
            yield frame(s, 0), s
        while n < st.steps and not self._halt.is_set():
            s = run.integrator.step(s)
            n += 1
            if n % every == 0:
                yield frame(s, n), s

    def _clearance_loop(self, model: Pendulum) -> None:
        """The coil clearance of each new frame, beside the solver (the kernel releases the GIL)."""
        tl = self.timeline
        while True:
            serials, springs = tl.claim_clearance(CLEARANCE_BATCH)
            if len(serials):
                tl.set_clearance(serials, clearance_rows(model, springs))
            elif self._clearance_done:
                return
            else:
                time.sleep(0.05)

    # -- the run cache -----------------------------------------------------------------------------
    def _from_cache(self):
        if self.cache is None:
            return None
        entry = self.cache.load(self.params, self.live.run_settings())
        if entry is None or entry.frames > self.timeline.capacity:
            return None
        m = entry.meta
        try:
            self.timeline.load(entry, float(m["z_eq"]))     # (the frames' z_equilibrium is the bob's at rest)
        except (OSError, ValueError, zipfile.BadZipFile):  # (gone bad since it was opened: computed instead)
            self.timeline = Timeline(self.timeline.capacity)
            return None
        self.z_eq, self.alpha_eq, self.E_eq = float(m["z_eq"]), float(m["alpha_eq"]), dict(m["E_eq"])
        self.source, self.cached_seconds = "cache", entry.seconds
        self.t_computed = self._t_resumed = entry.seconds
        self._cached_upto = entry.frames - 1 if entry.seconds >= CACHE_SECONDS - 1e-9 else -1
        self._cache_frames = entry.frames
        self.status = "running"
        with self._cond:
            self.first_frame_wall = time.perf_counter()
            self._cond.notify_all()
        return entry

    def _save(self, upto: int, state: State | None, step: int | None) -> None:
        """Write the frames up to serial ``upto`` (and where the solver goes on) to the run cache."""
        if self.cache is None or not self.timeline.has_start or upto + 1 <= self._cache_frames:
            return
        arrays = self.timeline.arrays(upto)
        missing = np.isnan(arrays["clearance"][:, 0])
        if missing.any() and self.model is not None:     # (frames the clearance thread has not reached)
            arrays["clearance"][missing] = clearance_rows(self.model, arrays["spring"][missing].astype(float))
        meta = {"seconds": float(arrays["t"][-1]), "z_eq": self.z_eq, "alpha_eq": self.alpha_eq,
                "E_eq": {k: float(v) for k, v in self.E_eq.items()},
                "error": self.error if state is None else None}
        path = self.cache.save(self.params, self.live.run_settings(), arrays, meta, state, step)
        if path is not None:
            self.saved, self._cached_upto = str(path), upto

    def _save_at_end(self) -> None:
        """Cache what was computed once the run has stopped, finished or failed at a step."""
        tl = self.timeline
        if self.cache is None or self._cached_upto >= 0 or not tl.has_start:
            return
        span = tl.span()
        if span is None or span[1] < MIN_CACHE_SECONDS or tl.total - self._cache_frames < MIN_CACHE_SECONDS / (
                self.live.frame_interval):
            return
        if self.status == "failed":
            if self._failed_step:
                self._save(tl.total - 1, None, None)
        elif self._last is not None:
            state, step = self._last
            self._save(tl.total - 1, state, step)

    # -- consumer side ---------------------------------------------------------------------------
    def consumer(self, t: float) -> None:
        """Tell the worker where the clock is (it computes at most ``ahead`` beyond it)."""
        with self._cond:
            self._consumer_t = t
            self._cond.notify_all()

    def newest_time(self) -> float | None:
        span = self.timeline.span()
        return None if span is None else span[1]

    def stop(self, join: bool = False, timeout: float = 10.0) -> None:
        self._halt.set()
        with self._cond:
            self._cond.notify_all()
        if join and self.is_alive():
            self.join(timeout)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds the solver computed per wall second spent stepping (not counting the cache's)."""
        return (self.t_computed - self._t_resumed) / self.compute_seconds if self.compute_seconds > 0 else 0.0


class LiveSession:
    """The one pendulum every viewer sees: the current worker, the playback clock and restarts.
    ``cache``: a :class:`~wilberviz.runcache.RunCache` (None: every run is computed)."""

    def __init__(self, params: Parameters, live: LiveSettings, statics: Statics | None = None, ahead: float = AHEAD,
                 cache=None):
        live.validate()
        self.params, self.live = params, live
        self.statics = statics or Statics()
        self.ahead = ahead
        self.cache = cache
        self.playing = True
        self.rate = 1.0
        self.t = 0.0                 # playback clock [s of simulated time]
        self.waiting = False         # True while the clock waits for the worker
        self.generation = 0
        self._played: deque[tuple[float, float]] = deque()     # (wall dt, simulated dt) of recent advances
        self._lock = threading.Lock()
        self._last_t = -math.inf     # time of the newest frame handed out by advance
        self._seeked = False
        self._retired: list[Worker] = []     # stopped workers that may still finish a static solve
        self.worker = self._spawn()

    def _spawn(self) -> Worker:
        w = Worker(self.generation, self.params, self.live, self.statics, self.ahead, cache=self.cache)
        w.start()
        return w

    @property
    def timeline(self) -> Timeline:
        return self.worker.timeline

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
            self._last_t = -math.inf
            self._seeked = False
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

    def clock(self) -> tuple[int, float]:
        """(generation, playback time) read together."""
        with self._lock:
            return self.generation, self.t

    def advance(self, wall_dt: float) -> tuple[int, list[Frame]]:
        """Move the clock by ``wall_dt`` seconds of wall time (if playing) and take the frames it
        passed: (generation, frames); after :meth:`seek`, the frame sought. The clock never runs past
        the newest finished frame."""
        with self._lock:
            w, gen = self.worker, self.generation
            tl = w.timeline
            span = tl.span()
            if self.playing and not self._seeked:
                t0 = self.t
                target = self.t + wall_dt * self.rate
                if span is None:
                    # nothing computed yet: hold the clock
                    self.waiting = w.status in ("preparing", "running")
                else:
                    self.waiting = span[1] < target
                    self.t = min(target, span[1])
                if w.status != "preparing":
                    self._played.append((wall_dt, self.t - t0))
                    wall = sum(a for a, _ in self._played)
                    while self._played and wall - self._played[0][0] >= RATE_WINDOW:
                        wall -= self._played.popleft()[0]
            elif not self.playing:
                self._played.clear()
            if self._seeked:
                k = tl.nearest(self.t)
                frames = [] if k is None else [tl.frame(k)]
                self._seeked = False
            else:
                frames = tl.frames_between(self._last_t, self.t)
            if frames:
                self._last_t = frames[-1].t
            alive = [r for r in self._retired if r.is_alive()]
            if len(alive) < len(self._retired):
                self._retired = alive          # their timelines freed, and handed back to the system
                trim_malloc()
            t = self.t
        w.consumer(t)
        return gen, frames

    def seek(self, t: float) -> float | None:
        """Move the clock to the kept frame nearest ``t`` [s] (playing or paused); its time, or None
        before the first frame. The next :meth:`advance` hands it over."""
        with self._lock:
            tl = self.worker.timeline
            k = tl.nearest(t)
            if k is None:
                return None
            return self._seek_to(tl, k)

    def step_frames(self, n: int) -> float | None:
        """Pause and move the clock ``n`` frames (back if negative) within the frames kept."""
        with self._lock:
            self.playing = False
            tl = self.worker.timeline
            k = tl.nearest(self.t)
            if k is None:
                return None
            return self._seek_to(tl, min(max(k + n, tl.first), tl.total - 1))

    def _seek_to(self, tl: Timeline, serial: int) -> float:
        self.t = tl.time(serial)
        self._last_t = self.t
        self._seeked = True
        self._played.clear()
        self.worker.consumer(self.t)
        return self.t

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
