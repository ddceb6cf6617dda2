"""How a study hands out its independent FE computations, without knowing who runs them.

A *run map* is a callable ``run_map(fn, items) -> list`` that returns ``[fn(x) for x in items]`` in
order, with an attribute ``workers``: how many items it computes at once (a study sizes its batches
by it). ``fn`` and the items must pickle when the map sends them to other processes: module-level
functions, :func:`functools.partial` of them, numbers and plain data (parameters, static states,
lumped models), not a :class:`~wilberviz.solver.pendulum.model.Pendulum`. A map whose workers are
yet to be forked from this process at its first call says so by a true attribute
``forks_at_first_call``: what this process loads before that call (numba's kernels) they then have.

``solver/`` knows no engine: :data:`serial` computes here, one item after the other; the app's
``wilberviz.engine.DaskMap`` computes on a Dask cluster.

>>> serial(abs, [-2, 3]), serial.workers
([2, 3], 1)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol


class RunMap(Protocol):
    workers: int

    def __call__(self, fn: Callable, items: Sequence) -> list: ...


class Serial:
    """The run map of one process: the items one after the other."""

    workers = 1
    forks_at_first_call = False

    def __call__(self, fn: Callable, items: Sequence) -> list:
        return [fn(x) for x in items]


serial = Serial()
