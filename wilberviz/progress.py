"""Running a simulation from the command line: a progress bar on stderr and Ctrl-C between time steps.

:func:`run_with_progress` is the one path by which every command (``simulate``, ``record``, ``paper``)
prepares a run, computes it with the bar and gets back what was computed, also after Ctrl-C or a
failed time step; the command then says what its output holds.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import Frame, Run, RunSettings, Trajectory, collect


class Progress:
    """A one-line progress bar: simulated time, steps per second, ETA."""

    def __init__(self, t_end: float, steps: int, label: str = "simulating", stream=sys.stderr, every: float = 0.25):
        self.t_end, self.steps, self.label, self.stream, self.every = t_end, steps, label, stream, every
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.enabled = True

    def __call__(self, t: float, step: int) -> None:
        now = time.perf_counter()
        if now - self._last < self.every and step < self.steps:
            return
        self._last = now
        wall = now - self.t0
        rate = step / wall if wall > 0 else 0.0
        eta = (self.steps - step) / rate if rate > 0 else float("nan")
        frac = min(1.0, t / self.t_end) if self.t_end else 1.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        self.stream.write(f"\r{self.label} [{bar}] t = {t:7.3f} / {self.t_end:g} s  {rate:7.0f} steps/s  "
                          f"ETA {eta:6.0f} s ")
        self.stream.flush()

    def close(self) -> None:
        wall = time.perf_counter() - self.t0
        self.stream.write(f"\n{self.label}: done in {wall:.1f} s\n")
        self.stream.flush()


_interrupted: threading.Event | None = None      # the flag of the active ctrl_c_between_steps, if any


@contextmanager
def ctrl_c_between_steps() -> Iterator[Callable[[], bool]]:
    """While active, Ctrl-C (SIGINT) sets a flag that the run checks between time steps, instead of
    raising KeyboardInterrupt wherever Python happens to be (inside a compiled kernel it would come
    out as a SystemError). Yields the flag's ``is_set``. Nested uses share the outer flag (a command
    that makes several runs catches Ctrl-C between them too); off the main thread, where no signal
    handler can be set, the flag never turns."""
    global _interrupted
    if _interrupted is not None:
        yield _interrupted.is_set
        return
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    hit = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda signum, frame: hit.set())
    _interrupted = hit
    try:
        yield hit.is_set
    finally:
        _interrupted = None
        signal.signal(signal.SIGINT, previous)


class FrameSink(Protocol):
    """Takes every frame of a run (e.g. :class:`wilberviz.record.RrdLogger`); closed at the end."""

    def __call__(self, frame: Frame) -> None: ...
    def close(self) -> None: ...


@dataclass
class Finished:
    """What :func:`run_with_progress` computed. ``error`` is None for a complete run, a
    KeyboardInterrupt after Ctrl-C, a StepError after a failed step; ``trajectory`` then holds every
    converged step up to it. ``sink`` is the (closed) sink that took the frames, if any."""

    model: Pendulum
    run: Run
    trajectory: Trajectory
    error: BaseException | None
    sink: FrameSink | None = None


def run_with_progress(params: Parameters, settings: RunSettings, label: str = "simulating",
                      sink: Callable[[Run], FrameSink] | None = None) -> Finished:
    """Prepare the run of ``params`` with ``settings`` (static equilibrium, initial state), compute it
    with a progress bar on stderr and Ctrl-C checked between steps, and return it. ``sink(run)``, if
    given, is opened once the run is prepared; it gets every frame and is closed at the end, also
    after Ctrl-C or a failed step. A run that cannot be prepared raises
    :class:`~wilberviz.solver.studies.simulation.SimulationError`."""
    model = Pendulum(params)
    run = Run(model, settings)
    on_frame = sink(run) if sink is not None else None
    bar = Progress(settings.t_end, settings.steps, label)
    try:
        with ctrl_c_between_steps() as interrupted:
            trajectory, error = collect(run, progress=bar, on_frame=on_frame, stop=interrupted)
    finally:
        if on_frame is not None:
            on_frame.close()
    bar.close()
    return Finished(model, run, trajectory, error, on_frame)
