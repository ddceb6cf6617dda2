"""Static equilibrium: Newton on forces and constraints, with continuation in a load parameter.

Equations: ``h(q, 0) + load f_load(q) + W(q) la = 0`` and ``g(q) = 0``; the Jacobian is exact
(internal-force and load Jacobians, constraint Jacobian, and d(W la)/dq). Force residuals are
measured in newtons: rows of dimensionless coordinates (directors, angles; their forces are in N m)
are divided by a reference length.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .blocktri import BlockTriLU

if TYPE_CHECKING:                       # the statics see a system through its functions only
    from ..system import System


class ConvergenceError(RuntimeError):
    """Newton did not converge; the message names the load parameter and the residual."""


@dataclass
class StaticState:
    q: np.ndarray
    la: np.ndarray
    iterations: int = 0
    force_residual: float = 0.0       # max scaled force residual [N]
    constraint_residual: float = 0.0  # max |g| (orthonormality: dimensionless; joints: m and -)
    load_steps: int = 0
    history: list = field(default_factory=list)


def kkt_solve(K: sp.spmatrix, rhs: np.ndarray) -> np.ndarray:
    """Solve a sparse saddle-point system with SuperLU (threshold partial pivoting copes with the
    zero block; equilibrating rows and columns first changes nothing here)."""
    return spla.splu(K.tocsc(), permc_spec="COLAMD").solve(rhs)


class _KKTSolver:
    """The Newton matrices of one static solve share a pattern: the block-tridiagonal LU of the
    integrator (:class:`wilberviz.solver.solvers.blocktri.BlockTriLU`, double precision, partial pivoting;
    the ordering is computed once), several times faster than SuperLU
    (docs/performance.md#why-these-linear-solvers); SuperLU where it finds the matrix singular."""

    def __init__(self):
        self._lu = BlockTriLU()

    def __call__(self, K: sp.spmatrix, rhs: np.ndarray) -> np.ndarray:
        try:
            self._lu.factor(K)
        except RuntimeError:
            return kkt_solve(K, rhs)
        return self._lu.solve(rhs)


class StaticSolver:
    """Newton's method on the static equations of ``system``.

    ``force_scale`` [N] and ``length_scale`` [m] set the units of the convergence test:
    converged when every force row is below ``rtol * force_scale`` (moment rows divided by
    ``length_scale``) and every constraint below ``gtol``.
    """

    def __init__(self, system: System, force_scale: float, length_scale: float,
                 rtol: float = 1e-9, gtol: float = 1e-12, max_iter: int = 25):
        self.sys = system
        self.rtol, self.gtol, self.max_iter = rtol, gtol, max_iter
        self.force_scale = force_scale
        self.length_scale = length_scale
        self.row_scale = np.where(system.length_coordinates, 1.0, 1.0 / length_scale)
        self.coord_scale = np.where(system.length_coordinates, 1.0, length_scale)   # increments in m
        self._kkt = _KKTSolver()

    def residual(self, q, la, load: float = 1.0, system: System | None = None):
        """``(h + load f_load + W la, g)`` at rest: minus the system's one-pass residual with no
        acceleration (``system``: one with the same coordinates, e.g. with a prescribed target)."""
        s = system or self.sys
        zero = np.zeros(s.nq)
        R, g = s.residual(0.0, q, zero, zero, la, load)
        return -R, g

    def jacobian(self, q, la, load: float = 1.0, system: System | None = None):
        """``[[-(dh/dq + load df_load/dq + d(W la)/dq), -W], [G, 0]]``: the system's one-pass Newton
        matrix with no mass and no damping term (its force rows carry the opposite sign, see
        :meth:`newton`)."""
        s = system or self.sys
        zero = np.zeros(s.nq)
        return s.iteration_matrix(0.0, q, zero, zero, la, 0.0, 1.0, 0.0, load)

    def newton(self, q, la, load: float = 1.0, system: System | None = None, where: str = "",
               max_increment: float | None = None, max_iter: int | None = None) -> StaticState:
        """Newton's method from (q, la) on ``system`` (default: the solver's) at ``load``. Converged
        when the residuals meet the tolerances, or, for very stiff parts whose rounding floor lies
        above them, when the increment has fallen below 1e-12 of the length scale with the force
        residual under sqrt(rtol) of the force scale. ``where`` names the point of a continuation in
        the error message. ``max_increment`` [m]: each increment is shortened so that no coordinate
        moves further (dimensionless ones times the length scale): a damped Newton for a start far
        from the solution. ``max_iter``: the solver's unless given."""
        q, la = q.copy(), la.copy()
        nq = self.sys.nq
        step = np.inf
        where = where or f"at load {load:.4g}"
        max_iter = self.max_iter if max_iter is None else max_iter
        for it in range(max_iter + 1):
            with np.errstate(over="ignore", invalid="ignore"):     # a diverging iterate is caught just below
                R, g = self.residual(q, la, load, system)
                fr = float(np.abs(R * self.row_scale).max())
                gr = float(np.abs(g).max()) if len(g) else 0.0
            if not (np.isfinite(fr) and np.isfinite(gr)):
                raise ConvergenceError(f"static Newton produced NaN {where}")
            stalled = step <= 1e-12 * self.length_scale and fr <= np.sqrt(self.rtol) * self.force_scale
            if gr <= self.gtol and (fr <= self.rtol * self.force_scale or stalled):
                return StaticState(q, la, it, fr, gr)
            if it == max_iter:
                break
            dx = self._kkt(self.jacobian(q, la, load, system), np.concatenate((R, -g)))
            step = float(np.abs(dx[:nq] * self.coord_scale).max())
            if max_increment is not None and step > max_increment:
                dx *= max_increment / step
                step = max_increment
            q += dx[:nq]
            la += dx[nq:]
        raise ConvergenceError(f"static Newton did not converge {where}: force residual "
                               f"{fr:.3g} N, constraint residual {gr:.3g} after {max_iter} iterations")

    def continuation(self, q, la, at: Callable[[float], tuple[System, float]], s0: float = 0.0, s1: float = 1.0,
                     first_step: float = 0.1, min_step: float = 1e-4, parameter: str = "load") -> StaticState:
        """Follow the equilibrium while a parameter moves from s0 to s1: ``at(s)`` gives the system and
        its load at s (a system with the solver's coordinates). ``parameter`` names s in messages.

        The increment grows after easy steps and is halved after a failed one.
        """
        s, ds = s0, first_step * (s1 - s0)
        steps, total_it = 0, 0
        history = []
        state = StaticState(q.copy(), la.copy())
        prev = None                                  # (s, q, la) of the state before ``state``
        while (s1 - s) * np.sign(s1 - s0) > 1e-15:
            s_new = s + ds
            if (s1 - s_new) * np.sign(s1 - s0) < 0:
                s_new = s1
            system, load = at(s_new)
            q_pred, la_pred = state.q, state.la
            if prev is not None:                     # secant predictor along the equilibrium path
                f = (s_new - s) / (s - prev[0])
                q_pred = state.q + f * (state.q - prev[1])
                la_pred = state.la + f * (state.la - prev[2])
            try:
                trial = self.newton(q_pred, la_pred, load, system, where=f"at {parameter} {s_new:.4g}")
            except (ConvergenceError, RuntimeError, np.linalg.LinAlgError) as exc:
                ds *= 0.5
                if abs(ds) < min_step * abs(s1 - s0):
                    raise ConvergenceError(f"continuation stalled at {parameter} {s:.4g} (increment {ds:.3g}): "
                                           f"{exc}") from None
                continue
            prev = (s, state.q, state.la)
            s, state = s_new, trial
            steps += 1
            total_it += trial.iterations
            history.append((s, trial.iterations))
            if trial.iterations <= 6:
                ds *= 1.5
        state.iterations, state.load_steps, state.history = total_it, steps, history
        return state
