"""A one-line progress bar on stderr: simulated time, steps per second, ETA."""

from __future__ import annotations

import sys
import time


class Progress:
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
