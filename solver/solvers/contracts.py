"""What the solvers see: the constrained mechanical system and the linear solver, as Protocols.

The integrator and the statics know nothing about beams or pendulums; any object with these
functions will do (:class:`wilberviz.solver.system.System`, or a two-line textbook DAE in the tests).
The equations are ``M(q) u' = h(t, q, u) + W(q) la``, ``g(q) = 0``, ``q' = u``, with W = g_q^T
(docs/model.md#equations-of-motion).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp


@runtime_checkable
class ConstrainedSystem(Protocol):
    """A DAE of index 3 in the form above; matrices are scipy.sparse.

    ``length_coordinates`` (bool per coordinate; the others are dimensionless, e.g. directors and
    angles) sets the units in which increments are measured; all True if the system has none.
    """

    nq: int
    nla: int

    def M(self, t: float, q: np.ndarray) -> sp.spmatrix: ...

    def h(self, t: float, q: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def g(self, t: float, q: np.ndarray) -> np.ndarray: ...

    def g_q(self, t: float, q: np.ndarray) -> sp.spmatrix: ...

    def residual(self, t: float, q: np.ndarray, u: np.ndarray, a: np.ndarray,
                 la: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(M(q) a - h(t, q, u) - W(q) la, g(q))``: what an implicit integrator evaluates per iteration."""
        ...

    def iteration_matrix(self, t: float, q: np.ndarray, u: np.ndarray, a: np.ndarray, la: np.ndarray,
                         cM: float, cK: float, cD: float) -> sp.csc_matrix:
        """``[[cM M + cK d(M a - h - W la)/dq - cD dh/du, -W], [W^T, 0]]`` (CSC). A system may take an
        optional keyword ``stress_q``, a configuration whose stresses the geometric stiffness takes (for
        a matrix made at an extrapolated q: NewtonOptions.refresh_ahead)."""
        ...


@runtime_checkable
class Corotating(Protocol):
    """A system that says how its vectors turn between two configurations: an orthogonal map P
    (``P.apply(x, transpose=False)``) with J(q) ~ P J(q_ref) P^T, exact for a rigid rotation of
    everything, and ``P.solve(lu, b)`` = P J(q_ref)^-1 P^T b with ``lu`` J(q_ref)'s
    :class:`LinearSolver` (:class:`wilberviz.solver.system.Corotation`). It lets an old
    factorization of the iteration matrix follow a body that turns."""

    def corotation(self, q_ref: np.ndarray, q: np.ndarray): ...


class LinearSolver(Protocol):
    """An LU of sparse matrices that share one pattern (:class:`wilberviz.solver.solvers.blocktri.BlockTriLU`,
    :class:`wilberviz.solver.solvers.linalg.BandLU`). ``factor(J, single)`` raises RuntimeError for a
    singular J; with ``single`` it may factor in float32 where its check passes."""

    def factor(self, J: sp.spmatrix, single: bool = False) -> None: ...

    def solve(self, b: np.ndarray) -> np.ndarray: ...


class LinearSolverFactory(Protocol):
    """Makes one :class:`LinearSolver`; ``weights`` scale the unknowns in its float32 check (an
    integrator keeps one solver per step size: each holds its own factorization)."""

    def __call__(self, weights: np.ndarray | None = None) -> LinearSolver: ...
