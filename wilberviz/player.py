"""The player of ``wilberviz serve``: shows the physics thread's finished frames at wall-clock speed.

About ``FRAME_HZ`` times a second the player applies a control change that has rested (a debounced
restart), advances the session's playback clock (:meth:`~wilberviz.live.LiveSession.advance`, which
hands over finished frames and never waits on a solve) and pushes the newest frame to the scene, with
the coils that pass through each other drawn red (:class:`CoilContact`) in the same atomic message;
``PLOT_HZ`` times a second it updates the readouts and plots from the run's timeline. A failed time
step is announced once per run. A recording is written by its own thread (:class:`Recorder`) from the
timeline, from where it started (the run's start if asked) up to the frame shown.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np
import viser

from wilberviz.solver.discretization.bspline import Mesh, basis
from wilberviz.solver.pendulum.model import ALPHA, Z
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import Frame

from .controls import Debounce
from .live import INTERPENETRATION, LiveSession, Worker
from .meshes import Tube
from .readouts import Readouts
from .scene import Scene

FRAME_HZ, PLOT_HZ = 30.0, 5.0
CONTACT_COLOR = (235, 30, 30)
CONTACT_SAMPLES, CONTACT_SIDES = 33, 8      # per coil drawn red
CONTACT_RADIUS = 1.35                       # the red coils' radius over the drawn wire's (drawn over it)


class CoilContact:
    """The two coils whose centrelines come closer than the wire's diameter (by more than
    ``INTERPENETRATION``; the model has no contact: the wire passes through itself there), drawn as a
    red tube one coil long around each of the two closest points, a little thicker than the spring;
    hidden while the coils are clear. Its update goes into the caller's atomic block beside the
    spring's (:meth:`show`)."""

    def __init__(self, server: viser.ViserServer, params: Parameters, scene: Scene):
        self.server, self.scene = server, scene
        self.set_params(params)
        self.tube = one = Tube(CONTACT_SAMPLES, CONTACT_SIDES)
        faces = np.concatenate([one.faces, one.faces + CONTACT_SAMPLES * CONTACT_SIDES])
        self.handle = server.scene.add_mesh_simple("/coil_contact", np.zeros((2 * CONTACT_SAMPLES * CONTACT_SIDES, 3),
                                                                             np.float32), faces,
                                                   color=CONTACT_COLOR, flat_shading=False, visible=False)
        self.shown: tuple[float, float] | None = None     # (xi_a, xi_b) drawn red, None if hidden

    def set_params(self, params: Parameters) -> None:
        d = params.discretization
        self.mesh = Mesh(d.elements, d.degree)
        self.half = 0.5 / params.spring.coils            # half a coil of the wire's parameter
        self.radius = params.spring.wire_diameter / 2

    def vertices(self, spring: np.ndarray, xi_a: float, xi_b: float) -> np.ndarray:
        """The red tubes' vertices: one coil of wire centred at each of ``xi_a``, ``xi_b``."""
        xs = [np.clip(np.linspace(x - self.half, x + self.half, CONTACT_SAMPLES), 0.0, 1.0) for x in (xi_a, xi_b)]
        vals = basis(self.mesh.knots, self.mesh.degree, np.concatenate(xs)) @ spring
        r, d = vals[:, 0:3], vals[:, 3:12].reshape(-1, 3, 3)
        radius = CONTACT_RADIUS * self.radius * self.scene.thickness
        n = CONTACT_SAMPLES
        return np.concatenate([self.tube.vertices(r[:n], d[:n], radius), self.tube.vertices(r[n:], d[n:], radius)])

    def show(self, frame: Frame, clearance: tuple[float, float, float]) -> None:
        c, xa, xb = clearance
        if c < -INTERPENETRATION and math.isfinite(xa) and math.isfinite(xb):
            self.handle.vertices = self.vertices(frame.spring, xa, xb)
            if self.shown is None:
                self.handle.visible = True
            self.shown = (xa, xb)
        elif self.shown is not None:
            self.handle.visible = False
            self.shown = None


class Recorder(threading.Thread):
    """Writes run ``generation``'s frames from the session's timeline to ``logger`` (a
    :class:`~wilberviz.record.RrdLogger`), oldest first: those after ``after`` [s] up to the frame shown,
    then on as the run plays (a frame is written once, also when the clock is moved back). Stops writing
    when the session restarts; :meth:`finish` writes up to the frame shown and returns the logger."""

    def __init__(self, logger, session: LiveSession, worker: Worker, after: float):
        super().__init__(name=f"wilberviz-recorder-{worker.generation}", daemon=True)
        self.logger, self.session, self.generation = logger, session, worker.generation
        self.timeline = worker.timeline
        self.after = after
        self._halt = threading.Event()
        self._lock = threading.Lock()
        self._upto = after

    def _write(self) -> int:
        with self._lock:
            gen, t = self.session.clock()
            if gen == self.generation:
                self._upto = max(self._upto, t)
            frames = self.timeline.frames_between(self.after, self._upto, limit=240, oldest=True)
            for f in frames:
                self.logger(f)
                self.after = f.t
            return len(frames)

    def run(self) -> None:
        while not self._halt.is_set():
            if self._write() < 240:
                self._halt.wait(0.1)

    def finish(self):
        self._halt.set()
        self.join(30.0)
        while self._write():
            pass
        return self.logger


class Player(threading.Thread):
    """The player thread. ``shown`` holds (generation, t) of the last frames pushed (for tests) and
    ``pushed`` counts them; ``initial`` is (z, twist) [m, rad] from the equilibrium at t = 0 of the run
    shown."""

    def __init__(self, session: LiveSession, scene: Scene, readouts: Readouts, pending: Debounce,
                 restart: Callable[..., int | None], notify: Callable[..., None], log: Callable[[str], None]):
        super().__init__(name="wilberviz-player", daemon=True)
        self.session, self.scene, self.readouts, self.pending = session, scene, readouts, pending
        self.restart, self.notify, self.log = restart, notify, log
        self.contact = CoilContact(scene.server, session.params, scene)
        self.shown: list[tuple[int, float]] = []
        self.pushed = 0
        self.frame: Frame | None = None          # the last frame shown
        self.frame_generation = -1               # ... and its run
        self.initial: tuple[float, float] | None = None
        self._recorder: Recorder | None = None
        self._record_lock = threading.Lock()
        self._reported: set[int] = set()
        self._halt = threading.Event()

    def new_run(self) -> None:
        """Forget what belonged to the run before a restart."""
        self.initial = None

    def record(self, logger, worker: Worker, after: float) -> None:
        """Write the frames of ``worker``'s run after ``after`` [s] to ``logger`` (:class:`Recorder`)."""
        with self._record_lock:
            self._recorder = Recorder(logger, self.session, worker, after)
            self._recorder.start()

    def stop_recording(self):
        """The logger that was recording (every frame up to the one shown written, not closed), or None."""
        with self._record_lock:
            rec, self._recorder = self._recorder, None
        return None if rec is None else rec.finish()

    @property
    def recording(self) -> bool:
        return self._recorder is not None

    # -- the thread ------------------------------------------------------------------------------
    def run(self) -> None:
        last = time.monotonic()
        next_plot = 0.0
        while not self._halt.is_set():
            now = time.monotonic()
            try:
                self.tick(now - last, now >= next_plot)
            except Exception as exc:       # a broken frame must not stop the player
                self.log(f"player: {type(exc).__name__}: {exc}")
            if now >= next_plot:
                next_plot = now + 1.0 / PLOT_HZ
            last = now
            self._halt.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - now)))

    def stop(self, timeout: float = 5.0) -> None:
        self._halt.set()
        self.join(timeout)

    def tick(self, wall_dt: float, plots: bool) -> None:
        """One step of the player: ``wall_dt`` seconds of wall time have passed since the last."""
        changes = self.pending.due()
        if changes is not None:
            self.restart(**changes)
        s = self.session
        gen, frames = s.advance(wall_dt)
        w = s.worker
        tl = w.timeline
        if w.status == "failed" and w.generation not in self._reported:
            self._reported.add(w.generation)
            self.notify("Simulation stopped", f"{w.error}. Showing the last good state; scrub the timeline back, "
                        "change a control or press Restart", error=True)
        if self.initial is None and w.generation == gen and tl.has_start:
            f0 = tl.frame(tl.first)
            self.initial = (f0.bob[Z] - w.z_eq, f0.bob[ALPHA] - w.alpha_eq)
        if frames and w.generation == gen:
            f = frames[-1]
            k = tl.nearest(f.t)
            with self.scene.server.atomic():           # the spring, the bob and the red coils together
                self.scene.show(f, s.params)
                self.contact.show(f, tl.clearance(k))
            self.scene.server.flush()
            self.frame, self.frame_generation = f, gen
            self.shown.append((gen, f.t))
            self.pushed += 1
            del self.shown[:-1000]
        if plots:       # (until the new run's first frame, the last one shown is of the run before: not its readout)
            self.readouts.show(w, self.frame if self.frame_generation == w.generation else None, self.initial)
