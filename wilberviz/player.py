"""The player of ``wilberviz serve``: shows the physics thread's finished frames at wall-clock speed.

About ``FRAME_HZ`` times a second the player applies a control change that has rested (a debounced
restart), advances the session's playback clock (:meth:`~wilberviz.live.LiveSession.advance`, which
hands over finished frames and never waits on a solve), keeps them in the plots' history, writes them
to a recording if one is on, and pushes the newest to the scene; ``PLOT_HZ`` times a second it updates
the readouts and plots. A failed time step is announced once per run.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from wilberviz.solver.pendulum.model import ALPHA, Z
from wilberviz.solver.studies.simulation import Frame

from .controls import Debounce
from .live import LiveSession
from .readouts import History, Readouts
from .scene import Scene

FRAME_HZ, PLOT_HZ = 30.0, 5.0


class Player(threading.Thread):
    """The player thread. ``shown`` holds (generation, t) of the last frames pushed (for tests) and
    ``pushed`` counts them; ``initial`` is (z, twist) [m, rad] from the equilibrium at t = 0 of the run
    shown."""

    def __init__(self, session: LiveSession, scene: Scene, readouts: Readouts, pending: Debounce,
                 restart: Callable[..., int | None], notify: Callable[..., None], log: Callable[[str], None]):
        super().__init__(name="wilberviz-player", daemon=True)
        self.session, self.scene, self.readouts, self.pending = session, scene, readouts, pending
        self.restart, self.notify, self.log = restart, notify, log
        self.history = History(session.live.fps)
        self.shown: list[tuple[int, float]] = []
        self.pushed = 0
        self.frame: Frame | None = None          # the last frame shown
        self.initial: tuple[float, float] | None = None
        self._recording = None                   # (logger, generation) while the Record toggle is on
        self._record_lock = threading.Lock()
        self._reported: set[int] = set()
        self._halt = threading.Event()

    def new_run(self) -> None:
        """Forget the plotted history of the run before a restart."""
        self.history.clear()
        self.initial = None

    def record(self, logger, generation: int) -> None:
        """Write the frames of run ``generation`` to ``logger`` (a :class:`~wilberviz.record.RrdLogger`)."""
        with self._record_lock:
            self._recording = (logger, generation)

    def stop_recording(self):
        """The logger that was recording (not closed), or None."""
        with self._record_lock:
            rec, self._recording = self._recording, None
        return None if rec is None else rec[0]

    @property
    def recording(self) -> bool:
        return self._recording is not None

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
        if w.status == "failed" and w.generation not in self._reported:
            self._reported.add(w.generation)
            self.notify("Simulation stopped", f"{w.error}. Showing the last good state; change a control or press "
                        "Restart", error=True)
        if frames and w.generation == gen:
            with self._record_lock:
                logger = self._recording[0] if self._recording and self._recording[1] == gen else None
                for f in frames:
                    self.history.add(f, w.z_eq, w.alpha_eq, w.E_eq)
                    if f.step == 0:
                        self.initial = (f.bob[Z] - w.z_eq, f.bob[ALPHA] - w.alpha_eq)
                    if logger is not None:
                        logger(f)
            f = frames[-1]
            self.scene.show(f, s.params)
            self.frame = f
            self.shown.append((gen, f.t))
            self.pushed += 1
            del self.shown[:-1000]
        if plots:
            self.readouts.show(w, self.history, self.frame, self.initial)
