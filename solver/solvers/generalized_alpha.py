"""Generalized-alpha for constrained mechanical systems of index 3 (Arnold & Bruls 2007, the paper's [6]).

The integrator knows nothing about beams. It sees a DAE ``M(q) u' = h(t, q, u) + W(q) la``,
``g(q) = 0``, ``q' = u``, through these functions of a ``dae`` object:

``nq, nla, M(t, q), Mu(t, q, a) = M(q) a, Mu_q(t, q, a) = d(M(q) a)/dq, h(t, q, u), h_q(t, q, u), h_u(t, q, u), g(t, q), g_q(t, q),
W_la(t, q, la), W_la_q(t, q, la)`` (matrices as scipy.sparse), and optionally
``length_coordinates`` (bool per coordinate; others are dimensionless, e.g. directors and angles),
``residual(t, q, u, a, la)`` = ``(M a - h - W la, g)`` in one pass and ``iteration_matrix`` (see
:meth:`solver.system.System.iteration_matrix`).

Scheme, with the spectral radius at infinity rho_inf (notes, item 7)::

    alpha_m = (2 rho_inf - 1)/(rho_inf + 1), alpha_f = rho_inf/(rho_inf + 1),
    gamma = 1/2 + alpha_f - alpha_m, beta = (gamma + 1/2)^2 / 4
    (1 - alpha_m) a_{n+1} + alpha_m a_n = (1 - alpha_f) v'_{n+1} + alpha_f v'_n
    q_{n+1} = q_n + dt u_n + dt^2 (1/2 - beta) a_n + dt^2 beta a_{n+1}
    u_{n+1} = u_n + dt (1 - gamma) a_n + dt gamma a_{n+1}
    M(q_{n+1}) v'_{n+1} = h(q_{n+1}, u_{n+1}) + W(q_{n+1}) la_{n+1},   g(q_{n+1}) = 0

Newton runs on (v'_{n+1}, la_{n+1}); the constraint rows are divided by beta' = dt^2 beta (1 - alpha_f)
/ (1 - alpha_m), which makes the iteration matrix ``[[M + beta' K + gamma' D, -W], [G, 0]]``
well scaled for every dt. The matrix is exact; its LU factorization is kept across iterations and
steps while Newton contracts, and refreshed when it does not - or, at the start of a step, once the
extra iterations the old matrix costs outweigh a new one (``factorization_cost``). A DAE that says how
its vectors turn (``corotation(q_ref, q)``, an orthogonal P with J(q) ~ P J(q_ref) P^T) lets an old
factorization follow a spring that twists by several radians: without it the pendulum needs a new
matrix nearly every step once it spins, with it one every few dozen (while the bob does not also
wobble). Anderson acceleration of the simplified Newton iteration (a small least-squares problem per
iteration) keeps the iteration converging with an older matrix. The matrix is factored and solved in
single precision where a refinement check passes (``single_precision_solves``, see
:mod:`solver.linalg`): half the memory read per solve, the same converged steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .blocktri import BlockTriLU


@nb.njit(cache=True, nogil=True)
def _newmark(q0, u0, a0, udot0, udot, am, af, beta, gamma, dt):
    """(a, q, u) at the new step from its v' (the scheme's first three lines, module docstring)."""
    n = q0.shape[0]
    a, q, u = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        ai = (af * udot0[i] - am * a0[i] + (1 - af) * udot[i]) / (1 - am)
        a[i] = ai
        q[i] = q0[i] + dt * u0[i] + dt * dt * ((0.5 - beta) * a0[i] + beta * ai)
        u[i] = u0[i] + dt * ((1 - gamma) * a0[i] + gamma * ai)
    return a, q, u


@nb.njit(cache=True, nogil=True)
def _spd_solve(A, b):
    """(x with A x = b, True) for a small symmetric positive definite A by Cholesky (A is overwritten);
    (b, False) if a pivot is not positive (A numerically singular)."""
    k = b.shape[0]
    for j in range(k):
        for i in range(j):
            A[j, j] -= A[j, i] * A[j, i]
        if not A[j, j] > 0.0:
            return b, False
        A[j, j] = np.sqrt(A[j, j])
        for r in range(j + 1, k):
            for i in range(j):
                A[r, j] -= A[r, i] * A[j, i]
            A[r, j] /= A[j, j]
    x = b.copy()
    for j in range(k):
        for i in range(j):
            x[j] -= A[j, i] * x[i]
        x[j] /= A[j, j]
    for j in range(k - 1, -1, -1):
        for i in range(j + 1, k):
            x[j] -= A[i, j] * x[i]
        x[j] /= A[j, j]
    return x, True


@nb.njit(cache=True, nogil=True)
def _anderson(x, f, w, f_prev, gx_prev, dF, dG, stored, slot):
    """Anderson-mixed update of the fixed-point map x -> g(x) = x + f (Walker & Ni 2011).

    With ``stored`` >= 0 the pair (w (f - f_prev), g(x) - g_prev) goes into row ``slot`` of the ring
    buffers dF, dG, and the ``stored`` pairs kept there give x_new = g(x) - dG^T gam with gam the
    least-squares fit of w f by dF^T (Tikhonov 1e-14 trace); ``stored`` < 0 gives x_new = g(x).
    Returns (x_new, g(x), the weighted max norm of x_new - x).
    """
    n = x.shape[0]
    gx = x + f
    x_new = gx.copy()
    if stored >= 0:
        for i in range(n):
            dF[slot, i] = (f[i] - f_prev[i]) * w[i]
            dG[slot, i] = gx[i] - gx_prev[i]
        k = stored
        A = np.zeros((k, k))
        b = np.zeros(k)
        for r in range(k):
            for c in range(r, k):
                v = 0.0
                for i in range(n):
                    v += dF[r, i] * dF[c, i]
                A[r, c] = v
                A[c, r] = v
            v = 0.0
            for i in range(n):
                v += dF[r, i] * f[i] * w[i]
            b[r] = v
        tr = 0.0
        for r in range(k):
            tr += A[r, r]
        if tr > 0.0:                   # (else no differences at all: an iteration that stopped moving)
            for r in range(k):
                A[r, r] += 1e-14 * tr
            gam, ok = _spd_solve(A, b)
            if ok:
                for r in range(k):
                    for i in range(n):
                        x_new[i] -= gam[r] * dG[r, i]
    step = 0.0
    for i in range(n):
        v = abs((x_new[i] - x[i]) * w[i])
        if not v <= step:          # NaN propagates
            step = v
    return x_new, gx, step


@nb.njit(cache=True, nogil=True)
def _newton_rhs(R, g, row_scale, beta_p):
    """(-[R; g / beta'], max |R row_scale|, max |g|): the Newton right-hand side with the constraint
    rows scaled (module docstring) and the two residual norms of the stopping test, in one pass."""
    nq, nla = R.shape[0], g.shape[0]
    rhs = np.empty(nq + nla)
    fr = gr = 0.0
    for i in range(nq):
        rhs[i] = -R[i]
        v = abs(R[i] * row_scale[i])
        if not v <= fr:          # NaN propagates
            fr = v
    for i in range(nla):
        rhs[nq + i] = -g[i] / beta_p
        v = abs(g[i])
        if not v <= gr:
            gr = v
    return rhs, fr, gr


@nb.njit(cache=True, nogil=True)
def _max_weighted_difference(x, y, w):
    """max_i |w_i (x_i - y_i)| (NaN propagates)."""
    m = 0.0
    for i in range(x.shape[0]):
        v = abs(w[i] * (x[i] - y[i]))
        if not v <= m:
            m = v
    return m


class StepError(RuntimeError):
    """A time step failed: the message names t, the residual and the step size."""

    def __init__(self, t: float, residual: float, dt: float, reason: str):
        self.t, self.residual, self.dt = t, residual, dt
        super().__init__(f"time step failed at t = {t:.6g} s (dt = {dt:.3g} s): {reason}, "
                         f"scaled residual {residual:.3g}")


def parameters(rho_inf: float) -> tuple[float, float, float, float]:
    """(alpha_m, alpha_f, gamma, beta) from the spectral radius at infinity."""
    if not 0.0 <= rho_inf <= 1.0:
        raise ValueError(f"rho_inf = {rho_inf:g} is out of range: must lie in [0, 1]")
    am = (2 * rho_inf - 1) / (rho_inf + 1)
    af = rho_inf / (rho_inf + 1)
    gamma = 0.5 + af - am
    beta = 0.25 * (gamma + 0.5) ** 2
    return am, af, gamma, beta


@dataclass
class State:
    t: float
    q: np.ndarray
    u: np.ndarray
    a: np.ndarray            # Newmark pseudo-acceleration
    udot: np.ndarray         # true acceleration v'
    la: np.ndarray
    iterations: int = 0
    residual: float = 0.0    # max |g| at the converged step


@dataclass
class Stats:
    steps: int = 0
    iterations: int = 0
    factorizations: int = 0
    jacobians: int = 0
    substeps: int = 0      # half (quarter, ...) steps taken where a full step failed or was rejected
    rejected: int = 0      # converged steps rejected by the local error estimate (then split)


class GeneralizedAlpha:
    """Index-3 generalized-alpha integrator for ``dae``.

    ``force_scale`` [N] and ``length_scale`` [m] make the convergence test consistent in units.
    A step has converged when every constraint is below ``gtol`` and either the Newton increment,
    measured as a displacement (beta' times the acceleration increment, dimensionless coordinates
    times ``length_scale``; multipliers as beta' la / m), is below ``qtol`` [m] - or the error left
    after it, estimated from the observed contraction theta of the last two increments as
    theta / (1 - theta) times the increment (for theta < 1/2; the stopping test of simplified Newton
    in Hairer & Wanner, Solving ODEs II, IV.8) - or every force row (moment rows divided by
    ``length_scale``) is below ``rtol * force_scale``. The increment test is
    the one that matters for a slender beam: a nanometre of axial strain already costs EA/l * 1e-9 N.

    The kept matrix is refreshed mid-step when an increment exceeds ``contraction`` times the one
    before. With Anderson acceleration an iteration that contracts slowly still ends within a few
    iterations, which cost far less than a factorization: for the paper's run (at qtol 1e-8) 0.8
    instead of 0.5 halves the factorizations (11863 to 5602) for 3.60 instead of 3.31 iterations per
    step.
    ``qtol`` = 100 nm: on the paper's run, 1e-7 instead of 1e-8 moves the bob by at most 0.023 mm and
    0.066 deg over the 20 s, 5 % and 2 % of what halving dt changes (0.46 mm, 2.7 deg), for 3.27
    instead of 3.60 iterations and 4642 instead of 5595 factorizations.
    ``single_precision_solves``: factor and solve the iteration matrix in float32 where the check of
    the linear solver passes (:class:`solver.blocktri.BlockTriLU`, or a :class:`solver.linalg.BandLU`
    given as ``linear_solver``; a retried step always uses float64).
    """

    def __init__(self, dae, dt: float, rho_inf: float = 0.5, force_scale: float = 1.0, length_scale: float = 1.0,
                 rtol: float = 1e-6, gtol: float = 1e-10, max_iter: int = 12, contraction: float = 0.8,
                 anderson: int = 4, qtol: float = 1e-7, predictor: str = "quadratic",
                 max_halvings: int = 5, factorization_cost: float = 10.0, single_precision_solves: bool = True,
                 error_tolerance: float | None = None, linear_solver=BlockTriLU):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is out of range: must be > 0")
        self.dae = dae
        self.dt = float(dt)
        self.rho_inf = rho_inf
        self.am, self.af, self.gamma, self.beta = parameters(rho_inf)
        self.rtol, self.gtol, self.max_iter, self.contraction = rtol, gtol, max_iter, contraction
        self.force_scale = force_scale
        self.length_scale = length_scale
        lengths = getattr(dae, "length_coordinates", None)
        lengths = np.ones(dae.nq, bool) if lengths is None else np.asarray(lengths, bool)
        self.row_scale = np.where(lengths, 1.0, 1.0 / length_scale) / force_scale
        self.stats = Stats()
        self._lu = None
        self._band = None           # kept across factorizations: the ordering is computed once
        self.anderson = anderson
        self.qtol = qtol
        if predictor not in ("constant", "linear", "quadratic"):
            raise ValueError(f"predictor = {predictor!r}: must be 'constant', 'linear' or 'quadratic'")
        self.predictor = predictor
        self._prev = None
        self.max_halvings = max_halvings
        self.linear_solver = linear_solver     # a class: (weights=...) -> .factor(J, single), .solve(b)
        if error_tolerance is not None and not (np.isfinite(error_tolerance) and error_tolerance > 0):
            raise ValueError(f"error_tolerance = {error_tolerance!r} is out of range: must be > 0 (or None)")
        self.error_tolerance = error_tolerance
        self.coarsen_after = 8       # accepted substeps in a row before the step grows again
        self.distrust_time = 0.1     # [s] the error estimate is ignored this long where halving did not help
        self._level = self._good = 0
        self._wait, self._coarsened = self.coarsen_after, False
        self._rejected_error = None  # (level, estimate) of the last rejection by the estimate
        self._distrust_until = -np.inf
        self.factorization_cost = factorization_cost   # [Newton iterations]; 0: refresh only when stalled
        self.single_precision_solves = single_precision_solves   # see solver.linalg (never in a retried step)
        self._retrying = False
        self._last_iterations = self._factored_at = 0
        self._half = None
        self._corotate = hasattr(dae, "corotation")
        self._coord_scale = np.where(lengths, 1.0, length_scale)
        self._set_step(self.dt)

    def _set_step(self, dt: float) -> None:
        """beta', gamma' and the weights that measure increments as displacements [m]: beta' times
        accelerations (dimensionless coordinates times the length scale) and beta' la / m, with the
        mass m = force_scale / g."""
        self.dt = dt
        f = (1 - self.af) / (1 - self.am)
        self.beta_p = dt**2 * self.beta * f
        self.gamma_p = dt * self.gamma * f
        mass_scale = self.force_scale / 9.81
        self._aa_weight = np.r_[self.beta_p * self._coord_scale, np.full(self.dae.nla, self.beta_p / mass_scale)]

    # -- initial state ----------------------------------------------------------------------------
    def initial_state(self, t0: float, q0: np.ndarray, u0: np.ndarray) -> State:
        """Consistent accelerations and multipliers at t0 from ``[[M, -W], [G, 0]] [v', la] = [h, -g_qq(u, u)]``.

        The mass matrix alone may be singular (massless directors); this saddle-point matrix is not.
        The velocity term of the acceleration-level constraint is taken by a central difference of
        G(q) u along u (it vanishes for a start at rest).
        """
        dae = self.dae
        M = dae.M(t0, q0)
        G = dae.g_q(t0, q0)
        hq = dae.h(t0, q0, u0)
        unorm = np.abs(u0).max() if len(u0) else 0.0
        if unorm > 0:
            eps = 1e-7 / unorm
            curv = (dae.g_q(t0, q0 + eps * u0) @ u0 - dae.g_q(t0, q0 - eps * u0) @ u0) / (2 * eps)
        else:
            curv = np.zeros(dae.nla)
        K = sp.bmat([[M, -G.T], [G, None]], format="csc")
        x = spla.splu(K).solve(np.r_[hq, -curv])
        udot = x[:dae.nq]
        return State(t0, q0.copy(), u0.copy(), udot.copy(), udot, x[dae.nq:], 0, float(np.abs(dae.g(t0, q0)).max(initial=0)))

    # -- one step -------------------------------------------------------------------------------
    def _kinematics(self, s: State, udot):
        return _newmark(s.q, s.u, s.a, s.udot, np.ascontiguousarray(udot), self.am, self.af, self.beta, self.gamma,
                        self.dt)

    def _residual(self, t, q, u, udot, la):
        dae = self.dae
        if hasattr(dae, "residual"):
            return dae.residual(t, q, u, udot, la)
        R = dae.Mu(t, q, udot) - dae.h(t, q, u) - dae.W_la(t, q, la)
        g = dae.g(t, q)
        return R, g

    def iteration_matrix(self, t, q, u, udot, la) -> sp.csc_matrix:
        """``[[M + beta' K + gamma' D, -W], [G, 0]]`` with K = d(Ma - h - W la)/dq, D = -dh/du."""
        dae = self.dae
        if hasattr(dae, "iteration_matrix"):
            return dae.iteration_matrix(t, q, u, udot, la, 1.0, self.beta_p, self.gamma_p)
        Kq = dae.Mu_q(t, q, udot) - dae.h_q(t, q, u) - dae.W_la_q(t, q, la)
        S = dae.M(t, q) + self.beta_p * Kq - self.gamma_p * dae.h_u(t, q, u)
        G = dae.g_q(t, q)
        return sp.bmat([[S, -G.T], [G, None]], format="csc")

    def _factorize(self, t, q, u, udot, la):
        """Refresh the factorization at the given iterate (kept with the q it was built at)."""
        J = self.iteration_matrix(t, q, u, udot, la)
        self.stats.jacobians += 1
        self.stats.factorizations += 1
        self._factored_at = self.stats.steps
        try:
            lu = self.linear_solver(weights=self._aa_weight) if self._band is None else self._band
            lu.factor(J, single=self.single_precision_solves and not self._retrying)
            self._band = lu
            self._lu = (lu, q.copy())
        except RuntimeError as exc:             # the LU: "Factor is exactly singular"
            self._lu = None
            raise StepError(t, np.inf, self.dt, f"the iteration matrix is singular ({exc})") from None

    def _factorize_at(self, s: State, t: float, x: np.ndarray) -> None:
        """Refresh the factorization at the iterate x = (v', la) of the step from ``s`` to ``t``."""
        nq = self.dae.nq
        _, q, u = self._kinematics(s, x[:nq])
        self._factorize(t, q, u, x[:nq], x[nq:])

    def _worth_refreshing(self) -> bool:
        """Refresh the kept matrix at the start of this step? Its cost is ``factorization_cost`` Newton
        iterations; the matrix costs (last step's iterations - 2, what a fresh one needs) extra per step
        now, after serving ``age`` steps. For an extra cost growing linearly with age the cost per step
        is least for a refresh once extra * age reaches twice the factorization's cost."""
        age = self.stats.steps - self._factored_at
        return bool(self.factorization_cost) and (self._last_iterations - 2) * age >= 2 * self.factorization_cost

    def _solve(self, q, rhs, P=None):
        """Newton increment with the kept factorization, turned to the current configuration when the
        DAE knows how its vectors rotate: J(q)^-1 ~ P J(q_ref)^-1 P^T (see System.corotation).
        Returns the increment and P (reused for the other iterations of the step)."""
        lu, q_ref = self._lu
        if not self._corotate:
            return lu.solve(rhs), None
        if P is None:
            P = self.dae.corotation(q_ref, q)
        return P.apply(lu.solve(P.apply(rhs, transpose=True))), P

    def local_error(self, s0: State, s1: State) -> float:
        """Estimated local error [m] of the step from ``s0`` to ``s1``: ``dt^2 |beta - 1/6|`` times the
        largest change of the Newmark acceleration ``a`` (dimensionless coordinates times the length
        scale), the leading term of the displacement's truncation error (Geradin & Cardona, Flexible
        Multibody Dynamics, 2001, sec. 12.4)."""
        da = _max_weighted_difference(s1.a, s0.a, self._coord_scale)
        return self.dt**2 * abs(self.beta - 1.0 / 6.0) * da

    def step(self, s: State) -> State:
        """One step of size dt from ``s``, as 2**level substeps of dt / 2**level.

        The level starts at the last step's. A substep whose Newton iteration fails, or (with
        ``error_tolerance``) whose :meth:`local_error` exceeds the tolerance, is redone at the next
        finer level (down to dt / 2**max_halvings, where a failure raises :class:`StepError` naming the
        caller's step). After ``coarsen_after`` accepted substeps in a row the level goes up again
        where the grid allows it; if the first substep at the coarser level fails too, the next try
        waits twice as long (up to 64 times). An estimate that does not fall by half when the step
        is halved does not measure a truncation error (a high-frequency vibration of the spring
        that the finer step resolves instead of damping it): the estimate is then ignored for
        ``distrust_time`` of simulated time, in which only failed Newton iterations split steps.
        The states returned always lie on the dt grid."""
        full = 1 << self.max_halvings            # the step in units of the finest substep
        pos, level, t_goal = 0, self._level, s.t + self.dt
        while pos < full:
            size = full >> level
            integ = self._at_level(level)
            tol = self.error_tolerance if s.t >= self._distrust_until else None
            try:
                s1 = integ._step(s)
                err = integ.local_error(s, s1) if tol is not None else 0.0
                ok = tol is None or level >= self.max_halvings or not err > tol
            except StepError as exc:
                if level >= self.max_halvings:
                    if level == 0:
                        raise
                    raise StepError(t_goal, exc.residual, self.dt,
                                    f"no substep down to dt / {full} converged at t = {exc.t:.6g} s") from None
                ok, err = False, np.nan
            if self._coarsened:          # the first substep after the step grew: back off if it failed
                self._wait = self.coarsen_after if ok else min(2 * self._wait, 64 * self.coarsen_after)
                self._coarsened = False
            if not ok:
                if np.isfinite(err):
                    self.stats.rejected += 1
                    self.stats.steps -= 1
                    self._rejected_error = (level + 1, err)
                level += 1
                self._good = 0
                continue
            if tol is not None and self._rejected_error is not None:
                refined_at, coarse_err = self._rejected_error
                self._rejected_error = None
                if level == refined_at and err > 0.5 * coarse_err:
                    self._distrust_until = s1.t + self.distrust_time
            s, pos = s1, pos + size
            if level:
                self.stats.substeps += 1
                self._good += 1
                if self._good >= self._wait and pos % (2 * size) == 0:
                    level -= 1
                    self._good = 0
                    self._coarsened = True
        self._level = level
        return s

    def _at_level(self, level: int) -> "GeneralizedAlpha":
        """The integrator of step dt / 2**level (each keeps its own factorization)."""
        integ = self
        for _ in range(level):
            integ = integ._half_integrator()
        return integ

    def _half_integrator(self) -> "GeneralizedAlpha":
        if self._half is None:
            h = GeneralizedAlpha.__new__(GeneralizedAlpha)
            h.__dict__.update({k: v for k, v in self.__dict__.items() if k not in ("_lu", "_half", "_band")})
            h._set_step(self.dt / 2)
            h._lu = h._half = h._band = None
            h._prev = None
            h.stats = self.stats
            self._half = h
        return self._half

    def _step(self, s: State) -> State:
        """One step of exactly dt from ``s``; raises :class:`StepError` if Newton fails.

        Simplified Newton with Anderson acceleration (memory ``anderson``): the factorization is reused
        across iterations and steps while the scaled error contracts by ``contraction`` per iteration;
        otherwise it is refreshed at the current iterate. A step that
        fails is retried once from the predictor with a fresh matrix, twice the iterations and the
        matrix refreshed whenever the contraction stalls (Newton proper), and solves in double precision.
        """
        t = s.t + self.dt
        fr = gr = np.nan
        for retry in (False, True):
            self._retrying = retry
            try:
                if retry or self._lu is None:
                    self._factorize_at(s, t, np.concatenate((s.udot, s.la)))
                elif self._worth_refreshing():
                    self._factorize_at(s, t, self._predict(s))
                result, fr, gr = self._newton(s, t, fresh=retry, full=retry)
            except StepError:
                if retry:
                    raise
                continue
            if result is not None:
                # (v', la) of the last steps, newest first, for the next predictor
                older = self._prev[1][:1] if self._prev is not None and self._prev[0] == s.t else []
                self._prev = (result.t, [np.concatenate((s.udot, s.la))] + older)
                self._last_iterations = result.iterations
                return result
        self._lu = None
        finite = np.isfinite(fr) and np.isfinite(gr)
        raise StepError(t, max(fr / self.rtol, gr / self.gtol) if finite else np.nan, self.dt,
                        f"Newton did not converge in {self.max_iter} + {2 * self.max_iter} iterations" if finite
                        else "NaN in the residual")

    def _predict(self, s: State) -> np.ndarray:
        """Start of the iteration: (v', la) of the last step ("constant"), or extrapolated from the last
        two ("linear") or three ("quadratic") steps."""
        x = np.concatenate((s.udot, s.la))
        prev = self._prev
        h = prev[1] if prev is not None and prev[0] == s.t else []
        if self.predictor == "quadratic" and len(h) >= 2:
            return 3.0 * x - 3.0 * h[0] + h[1]
        if self.predictor in ("linear", "quadratic") and h:
            return 2.0 * x - h[0]
        return x

    def _newton(self, s: State, t: float, fresh: bool, full: bool = False):
        nq = self.dae.nq
        x = self._predict(s) if not full else np.concatenate((s.udot, s.la))
        n_aa = max(self.anderson, 1)
        dF, dG = np.empty((n_aa, len(x))), np.empty((n_aa, len(x)))
        stored = slot = 0
        f_prev = gx_prev = P = None
        prev = np.inf
        fr = gr = np.nan
        max_iter = self.max_iter if not full else 2 * self.max_iter
        for it in range(max_iter + 1):
            udot, la = x[:nq], x[nq:]
            a, q, u = self._kinematics(s, udot)
            R, g = self._residual(t, q, u, udot, la)
            rhs, fr, gr = _newton_rhs(R, g, self.row_scale, self.beta_p)
            if not (np.isfinite(fr) and np.isfinite(gr)):
                return None, fr, gr
            if fr <= self.rtol and gr <= self.gtol:
                return self._accept(t, q, u, a, udot, la, it, gr), fr, gr
            if it == max_iter:
                break
            f, P = self._solve(q, rhs, P)
            if self.anderson and f_prev is not None:
                stored = min(stored + 1, self.anderson)
                x_new, gx, step = _anderson(x, f, self._aa_weight, f_prev, gx_prev, dF, dG, stored, slot)
                slot = (slot + 1) % self.anderson
            else:
                x_new, gx, step = _anderson(x, f, self._aa_weight, f, x, dF, dG, -1, 0)
            if not np.isfinite(step) or step > self.length_scale:
                return None, fr, gr         # an increment as large as the model itself: diverging
            f_prev, gx_prev = f, gx
            x = x_new
            theta = step / prev if it > 0 else 1.0        # the observed contraction
            if step <= self.qtol or (theta < 0.5 and theta / (1 - theta) * step <= self.qtol):
                # converged on the increment: accept x; its constraint residual is cheap to check
                udot, la = x[:nq], x[nq:]
                a, q, u = self._kinematics(s, udot)
                gr = float(np.abs(self.dae.g(t, q)).max(initial=0))
                if gr <= self.gtol:
                    return self._accept(t, q, u, a, udot, la, it + 1, gr), fr, gr
            elif it > 0 and step > self.contraction * prev and step > 10 * self.qtol and (full or not fresh):
                # the old matrix no longer contracts (a failed attempt refreshes it as often as needed)
                self._factorize_at(s, t, x)
                fresh = True
                stored = slot = 0
                f_prev = P = None
            prev = step
        return None, fr, gr

    def _accept(self, t, q, u, a, udot, la, iterations, gr) -> State:
        self.stats.steps += 1
        self.stats.iterations += iterations
        return State(t, q, u, a, udot.copy(), la.copy(), iterations, gr)

    def integrate(self, s: State, t_end: float) -> Iterator[State]:
        """Steps from ``s`` until ``t_end`` (inclusive up to rounding), yielding each new state."""
        if not (np.isfinite(t_end) and t_end > s.t):
            raise ValueError(f"t_end = {t_end!r} is out of range: must be > {s.t:g}")
        n = int(round((t_end - s.t) / self.dt))
        for _ in range(n):
            s = self.step(s)
            yield s
