"""Step-size control on a grid of halvings of the nominal step.

A control advances a state by one nominal step ``dt`` through the integrator's two functions, which
it is given (docs/model.md#step-size-control): ``attempt(s, h, final)`` (one step of size h, raising
:class:`StepFailed` when Newton fails; ``final``: no smaller step will be tried, so the attempt may
spend what it takes) and ``local_error(s0, s1, h)`` (an estimate in metres). It
knows nothing else of the integrator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


class StepFailed(RuntimeError):
    """A time step failed: the message names t, the residual and the step size."""

    def __init__(self, t: float, residual: float, dt: float, reason: str):
        self.t, self.residual, self.dt, self.reason = t, residual, dt, reason
        super().__init__(f"time step failed at t = {t:.6g} s (dt = {dt:.3g} s): {reason}, "
                         f"scaled residual {residual:.3g}")

    def __reduce__(self):            # pickles whole: a run on another process raises it here
        return type(self), (self.t, self.residual, self.dt, self.reason)


class _State(Protocol):
    t: float


Attempt = Callable[[_State, float, bool], _State]
LocalError = Callable[[_State, _State, float], float]


@dataclass(frozen=True)
class HalvingOptions:
    """``error_tolerance`` [m]: a substep whose local error estimate exceeds it is redone at half the
    size (None: only failed Newton iterations split steps); ``max_halvings``: the finest substep is
    dt / 2**max_halvings (0: a fixed step whose failure raises); ``coarsen_after``: accepted substeps
    in a row before the step grows again; ``distrust_time`` [s]: how long an estimate that halving did
    not halve is ignored."""

    error_tolerance: float | None = None
    max_halvings: int = 5
    coarsen_after: int = 8
    distrust_time: float = 0.1

    def __post_init__(self):
        tol = self.error_tolerance
        if tol is not None and not (math.isfinite(tol) and tol > 0):
            raise ValueError(f"error_tolerance = {tol!r} is out of range: must be > 0 (or None)")
        if not (isinstance(self.max_halvings, int) and 0 <= self.max_halvings <= 20):
            raise ValueError(f"max_halvings = {self.max_halvings!r} is out of range: must be an integer in [0, 20]")


class Halving:
    """One nominal step as 2**level substeps of dt / 2**level, the level adapting from step to step.

    The level starts at the last step's. A substep whose Newton iteration fails, or whose local
    error exceeds the tolerance, is redone at the next finer level (down to dt / 2**max_halvings,
    where a failure raises :class:`StepFailed` naming the nominal step). After ``coarsen_after``
    accepted substeps in a row the level goes up again where the grid allows it; if the first substep
    at the coarser level fails too, the next try waits twice as long (up to 64 times). An estimate
    that does not fall by half when the step is halved does not measure a truncation error (a
    high-frequency vibration that the finer step resolves instead of damping it): the estimate is
    then ignored for ``distrust_time`` of simulated time, in which only failed Newton iterations
    split steps. The states returned always lie on the dt grid.
    """

    def __init__(self, options: HalvingOptions = HalvingOptions()):
        self.options = options
        self.level = self._good = 0
        self._wait, self._coarsened = options.coarsen_after, False
        self._rejected_error = None        # (level, estimate) of the last rejection by the estimate
        self._distrust_until = -math.inf
        self.substeps = 0                  # substeps taken (steps split into halves, quarters, ...)
        self.rejected = 0                  # converged substeps rejected by the local error estimate

    def advance(self, attempt: Attempt, local_error: LocalError, s: _State, dt: float) -> _State:
        o = self.options
        full = 1 << o.max_halvings               # the step in units of the finest substep
        pos, level, t_goal = 0, self.level, s.t + dt
        while pos < full:
            size = full >> level
            h = dt / (1 << level)
            tol = o.error_tolerance if s.t >= self._distrust_until else None
            try:
                s1 = attempt(s, h, level >= o.max_halvings)
                err = local_error(s, s1, h) if tol is not None else 0.0
                ok = tol is None or level >= o.max_halvings or not err > tol
            except StepFailed as exc:
                if level >= o.max_halvings:
                    if level == 0:
                        raise
                    raise StepFailed(t_goal, exc.residual, dt,
                                     f"no substep down to dt / {full} converged at t = {exc.t:.6g} s") from None
                ok, err = False, math.nan
            if self._coarsened:          # the first substep after the step grew: back off if it failed
                self._wait = o.coarsen_after if ok else min(2 * self._wait, 64 * o.coarsen_after)
                self._coarsened = False
            if not ok:
                if math.isfinite(err):
                    self.rejected += 1
                    self._rejected_error = (level + 1, err)
                level += 1
                self._good = 0
                continue
            if tol is not None and self._rejected_error is not None:
                refined_at, coarse_err = self._rejected_error
                self._rejected_error = None
                if level == refined_at and err > 0.5 * coarse_err:
                    self._distrust_until = s1.t + o.distrust_time
            s, pos = s1, pos + size
            if level:
                self.substeps += 1
                self._good += 1
                if self._good >= self._wait and pos % (2 * size) == 0:
                    level -= 1
                    self._good = 0
                    self._coarsened = True
        self.level = level
        return s
