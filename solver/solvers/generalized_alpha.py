"""Generalized-alpha for constrained mechanical systems of index 3 (Arnold & Bruls 2007, the paper's [6]).

The integrator knows nothing about beams: it sees a :class:`~wilberviz.solver.solvers.contracts.ConstrainedSystem`
``M(q) u' = h(t, q, u) + W(q) la``, ``g(q) = 0``, ``q' = u`` and a step size; it is given its options
(:class:`NewtonOptions`, :class:`Scales`), a linear solver (a
:class:`~wilberviz.solver.solvers.contracts.LinearSolverFactory`) and a step-size control
(:mod:`wilberviz.solver.solvers.step_control`). The scheme, with the spectral radius at infinity
rho_inf (docs/model.md#generalized-alpha-scheme)::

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
extra iterations the old matrix costs outweigh a new one (``factorization_cost``). A system that says
how its vectors turn (:class:`~wilberviz.solver.solvers.contracts.Corotating`) lets an old
factorization follow a spring that twists by several radians. Anderson acceleration of the
simplified Newton iteration (a small least-squares problem per iteration) keeps the iteration
converging with an older matrix. The matrix is factored and solved in single precision where the
linear solver's refinement check passes (``single_precision_solves``; a retried step always uses
float64); docs/model.md#newton-iteration. The measured effect of each of these choices is in
docs/performance.md (#why-these-linear-solvers and "Earlier findings").
"""

from __future__ import annotations

import inspect
from collections.abc import Iterator
from dataclasses import dataclass

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .blocktri import BlockTriLU
from .contracts import ConstrainedSystem, Corotating, LinearSolverFactory
from .prediction import PREDICTORS, History, spd_solve
from .step_control import Halving, HalvingOptions, StepFailed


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


@nb.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _dot(x, y):
    """x . y (summed in any order: vectorized)."""
    v = 0.0
    for i in range(x.shape[0]):
        v += x[i] * y[i]
    return v


@nb.njit(cache=True, nogil=True)
def _anderson(x, f, w, f_prev, gx_prev, dF, dG, gram, stored, slot):
    """Anderson-mixed update of the fixed-point map x -> g(x) = x + f (Walker & Ni 2011).

    With ``stored`` >= 0 the pair (w (f - f_prev), g(x) - g_prev) goes into row ``slot`` of the ring
    buffers dF, dG (and its products with the other ``stored`` rows into the Gram matrix ``gram`` =
    dF dF^T, kept from call to call), and the ``stored`` pairs kept there give x_new = g(x) - dG^T gam
    with gam the least-squares fit of w f by dF^T (Tikhonov 1e-14 trace); ``stored`` < 0 gives x_new =
    g(x). Returns (x_new, g(x), the weighted max norm of x_new - x).
    """
    n = x.shape[0]
    gx = x + f
    x_new = gx.copy()
    if stored >= 0:
        wf = f * w
        for i in range(n):
            dF[slot, i] = (f[i] - f_prev[i]) * w[i]
            dG[slot, i] = gx[i] - gx_prev[i]
        k = stored
        for r in range(k):
            gram[slot, r] = gram[r, slot] = _dot(dF[slot], dF[r])
        A = gram[:k, :k].copy()
        b = np.zeros(k)
        for r in range(k):
            b[r] = _dot(dF[r], wf)
        tr = 0.0
        for r in range(k):
            tr += A[r, r]
        if tr > 0.0:                   # (else no differences at all: an iteration that stopped moving)
            for r in range(k):
                A[r, r] += 1e-14 * tr
            gam, ok = spd_solve(A, b)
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


StepError = StepFailed      # the name the rest of the project catches


def parameters(rho_inf: float) -> tuple[float, float, float, float]:
    """(alpha_m, alpha_f, gamma, beta) from the spectral radius at infinity (module docstring)."""
    if not 0.0 <= rho_inf <= 1.0:
        raise ValueError(f"rho_inf = {rho_inf:g} is out of range: must lie in [0, 1]")
    am = (2 * rho_inf - 1) / (rho_inf + 1)
    af = rho_inf / (rho_inf + 1)
    gamma = 0.5 + af - am
    beta = 0.25 * (gamma + 0.5) ** 2
    return am, af, gamma, beta


@dataclass(frozen=True)
class Scales:
    """Units of the convergence test: ``force`` [N], ``length`` [m] and ``mass`` [kg] of the system
    (moment rows are divided by ``length``, dimensionless coordinates multiplied by it; multipliers
    are measured as beta' la / mass, a displacement)."""

    force: float = 1.0
    length: float = 1.0
    mass: float = 1.0

    def __post_init__(self):
        for name in ("force", "length", "mass"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Scales.{name} = {v!r} is out of range: must be > 0")


@dataclass(frozen=True)
class NewtonOptions:
    """The simplified Newton iteration of a step.

    A step has converged when every constraint is below ``gtol`` and either the Newton increment,
    measured as a displacement (beta' times the acceleration increment, dimensionless coordinates
    times the length scale; multipliers as beta' la / mass), is below ``qtol`` [m] - or the error left
    after it, estimated from the observed contraction theta of the last two increments as
    theta / (1 - theta) times the increment (for theta < 1/2; the stopping test of simplified Newton
    in Hairer & Wanner, Solving ODEs II, IV.8) - or every force row (moment rows divided by the length
    scale) is below ``rtol`` times the force scale. The increment test is the one that matters for a
    slender beam: a nanometre of axial strain already costs EA/l * 1e-9 N.

    The kept matrix is refreshed mid-step when an increment above 10 qtol exceeds ``contraction``
    times the one before, and at the start of a step once it costs more than ``factorization_cost``
    iterations' worth (0: only when stalled). The first such stall of a step below ``stall_refresh``
    times qtol, near the solution, passes (not in a retried step): the kept matrix and Anderson
    acceleration mostly finish the step in about as many iterations, where a fresh matrix cost more
    than it saved; a second stall refreshes (docs/performance.md, "Seventh session of 2026-12-24").
    A start-of-step refresh is made for the configuration ``refresh_ahead`` steps past the step's end,
    at most half as many as the old matrix served (extrapolated, with the last step's stresses, where
    the system's iteration matrix takes ``stress_q``; 0: at the step's start), so that the matrix goes
    stale on both sides of the point it is exact at (docs/performance.md, "Session of 2026-12-24").
    ``anderson``: the memory of Anderson acceleration (0: plain simplified Newton). ``predictor``: the
    start of the iteration from the last steps
    (:class:`~wilberviz.solver.solvers.prediction.History`: "constant", "linear", "quadratic", or
    "autoregressive": a recurrence fitted to the last steps, which follows the spring's vibration;
    not the default: starting where the vibration would go on, the damped scheme gains energy,
    docs/performance.md).
    ``single_precision_solves``: factor in float32 where the linear solver's check passes.
    """

    rtol: float = 1e-6
    gtol: float = 1e-10
    qtol: float = 1e-7
    max_iter: int = 12
    contraction: float = 0.8
    anderson: int = 4
    predictor: str = "quadratic"
    factorization_cost: float = 10.0
    single_precision_solves: bool = True
    refresh_ahead: float = 1.0
    stall_refresh: float = 100.0

    def __post_init__(self):
        if self.predictor not in PREDICTORS:
            raise ValueError(f"predictor = {self.predictor!r}: must be one of {', '.join(PREDICTORS)}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"max_iter = {self.max_iter!r} is out of range: must be an integer >= 1")
        if not (isinstance(self.anderson, int) and self.anderson >= 0):
            raise ValueError(f"anderson = {self.anderson!r} is out of range: must be an integer >= 0")
        if not (np.isfinite(self.refresh_ahead) and self.refresh_ahead >= 0):
            raise ValueError(f"refresh_ahead = {self.refresh_ahead!r} is out of range: must be >= 0")
        if not (np.isfinite(self.stall_refresh) and self.stall_refresh >= 0):
            raise ValueError(f"stall_refresh = {self.stall_refresh!r} is out of range: must be >= 0")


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


@dataclass(frozen=True)
class Stats:
    steps: int = 0           # accepted steps and substeps
    iterations: int = 0
    factorizations: int = 0
    jacobians: int = 0
    substeps: int = 0        # half (quarter, ...) steps taken where a full step failed or was rejected
    rejected: int = 0        # converged steps rejected by the local error estimate (then split)


class _StepSize:
    """What the integrator keeps for one step size h: the scheme's coefficients beta' and gamma',
    the weights that measure increments as displacements, its own linear solver with the kept
    factorization (and the q it was built at), and the last steps' (v', la) for the predictor."""

    def __init__(self, h: float, coefficients, coord_scale: np.ndarray, nla: int, mass: float,
                 predictor: str = "quadratic"):
        am, af, _, beta, gamma = coefficients
        f = (1 - af) / (1 - am)
        self.h = h
        self.beta_p = h**2 * beta * f
        self.gamma_p = h * gamma * f
        self.weights = np.r_[self.beta_p * coord_scale, np.full(nla, self.beta_p / mass)]
        self.lu = None               # the linear solver (its ordering is kept across factorizations)
        self.factored_q = None       # q of the kept factorization; None: no valid factorization
        self.factored_at = 0         # the step count when it was made
        self.last_iterations = 0
        self.history = History(self.weights, recurrence=predictor == "autoregressive")   # the last (v', la)


class GeneralizedAlpha:
    """Index-3 generalized-alpha integrator for ``system`` (module docstring) with nominal step ``dt``.

    ``newton``: the iteration and its stopping test (:class:`NewtonOptions`); ``scales``: its units
    (:class:`Scales`); ``linear_solver``: makes the LU of the iteration matrix, one per step size in use
    (default :class:`~wilberviz.solver.solvers.blocktri.BlockTriLU`); ``control``: the step-size
    control (default :class:`~wilberviz.solver.solvers.step_control.Halving` without an error
    tolerance: only steps whose Newton iteration fails are split).
    """

    def __init__(self, system: ConstrainedSystem, dt: float, rho_inf: float = 0.5,
                 newton: NewtonOptions = NewtonOptions(), scales: Scales = Scales(),
                 linear_solver: LinearSolverFactory = BlockTriLU, control=None):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is out of range: must be > 0")
        if not isinstance(system, ConstrainedSystem):
            raise TypeError("system must provide nq, nla, M, h, g, g_q, residual and iteration_matrix "
                            "(wilberviz.solver.solvers.contracts.ConstrainedSystem)")
        self.system = system
        self.dt = float(dt)
        self.rho_inf = rho_inf
        self.am, self.af, self.gamma, self.beta = parameters(rho_inf)
        self.newton, self.scales = newton, scales
        self.linear_solver = linear_solver
        self.control = control if control is not None else Halving()
        lengths = getattr(system, "length_coordinates", None)
        lengths = np.ones(system.nq, bool) if lengths is None else np.asarray(lengths, bool)
        self.row_scale = np.where(lengths, 1.0, 1.0 / scales.length) / scales.force
        self._coord_scale = np.where(lengths, 1.0, scales.length)
        self._corotate = isinstance(system, Corotating)
        self._stress_q = "stress_q" in inspect.signature(system.iteration_matrix).parameters
        self._sizes: dict[float, _StepSize] = {}
        self._converged = self._iterations = self._factorizations = 0

    @property
    def stats(self) -> Stats:
        c = self.control
        return Stats(self._converged - c.rejected, self._iterations, self._factorizations, self._factorizations,
                     c.substeps, c.rejected)

    def reset(self) -> None:
        """Forget the kept factorizations and the predictor's history: the next step starts afresh."""
        self._sizes.clear()

    def weights(self, h: float | None = None) -> np.ndarray:
        """The weights that measure increments of (v', la) as displacements [m] at step size ``h``
        (default dt): beta' per coordinate (times the length scale for dimensionless ones) and
        beta' / mass per multiplier."""
        return self._size(self.dt if h is None else h).weights

    def _size(self, h: float) -> _StepSize:
        k = self._sizes.get(h)
        if k is None:
            k = self._sizes[h] = _StepSize(h, (self.am, self.af, None, self.beta, self.gamma), self._coord_scale,
                                           self.system.nla, self.scales.mass, self.newton.predictor)
        return k

    # -- initial state ----------------------------------------------------------------------------
    def initial_state(self, t0: float, q0: np.ndarray, u0: np.ndarray) -> State:
        """Consistent accelerations and multipliers at t0 from ``[[M, -W], [G, 0]] [v', la] = [h, -g_qq(u, u)]``
        (docs/model.md#initial-states).

        The mass matrix alone may be singular (massless directors); this saddle-point matrix is not.
        The velocity term of the acceleration-level constraint is taken by a central difference of
        G(q) u along u (it vanishes for a start at rest).
        """
        sys_ = self.system
        M = sys_.M(t0, q0)
        G = sys_.g_q(t0, q0)
        hq = sys_.h(t0, q0, u0)
        unorm = np.abs(u0).max() if len(u0) else 0.0
        if unorm > 0:
            eps = 1e-7 / unorm
            curv = (sys_.g_q(t0, q0 + eps * u0) @ u0 - sys_.g_q(t0, q0 - eps * u0) @ u0) / (2 * eps)
        else:
            curv = np.zeros(sys_.nla)
        K = sp.bmat([[M, -G.T], [G, None]], format="csc")
        x = spla.splu(K).solve(np.r_[hq, -curv])
        udot = x[:sys_.nq]
        return State(t0, q0.copy(), u0.copy(), udot.copy(), udot, x[sys_.nq:], 0,
                     float(np.abs(sys_.g(t0, q0)).max(initial=0)))

    # -- steps ------------------------------------------------------------------------------------
    def step(self, s: State) -> State:
        """One nominal step dt from ``s`` (through the step-size control, which may split it)."""
        return self.control.advance(self.attempt, self.local_error, s, self.dt)

    def integrate(self, s: State, t_end: float) -> Iterator[State]:
        """Steps from ``s`` until ``t_end`` (inclusive up to rounding), yielding each new state."""
        if not (np.isfinite(t_end) and t_end > s.t):
            raise ValueError(f"t_end = {t_end!r} is out of range: must be > {s.t:g}")
        n = int(round((t_end - s.t) / self.dt))
        for _ in range(n):
            s = self.step(s)
            yield s

    def local_error(self, s0: State, s1: State, h: float | None = None) -> float:
        """Estimated local error [m] of the step of size ``h`` (default dt) from ``s0`` to ``s1``:
        ``h^2 |beta - 1/6|`` times the largest change of the Newmark acceleration ``a`` (dimensionless
        coordinates times the length scale), the leading term of the displacement's truncation error
        (Geradin & Cardona, Flexible Multibody Dynamics, 2001, sec. 12.4)."""
        h = self.dt if h is None else h
        da = _max_weighted_difference(s1.a, s0.a, self._coord_scale)
        return h**2 * abs(self.beta - 1.0 / 6.0) * da

    def attempt(self, s: State, h: float, final: bool = True) -> State:
        """One step of exactly ``h`` from ``s``; raises :class:`StepFailed` if Newton fails.

        Simplified Newton with Anderson acceleration: the factorization is reused across iterations and
        steps while the scaled error contracts by ``contraction`` per iteration; otherwise it is
        refreshed at the current iterate. If ``final`` (the step control will not split the step
        further), a step that fails is retried once from the last state's (v', la) with a fresh
        matrix, twice the iterations, the matrix refreshed whenever the contraction stalls (Newton
        proper), and solves in double precision; otherwise it fails at once and the control splits it,
        which costs less than that retry (docs/model.md#newton-iteration).
        """
        k = self._size(h)
        t = s.t + h
        fr = gr = np.nan
        for retry in (False, True) if final else (False,):
            try:
                if retry or k.factored_q is None:
                    self._factorize_at(k, s, t, np.concatenate((s.udot, s.la)), double=retry)
                elif self._worth_refreshing(k):
                    self._factorize_at(k, s, t, self._predict(k, s), ahead=self._refresh_ahead(k))
                result, fr, gr = self._iterate(k, s, t, fresh=retry, full=retry)
            except StepFailed:
                if retry or not final:
                    raise
                continue
            if result is not None:
                k.history.push(s.t, np.concatenate((s.udot, s.la)), result.t,
                               np.concatenate((result.udot, result.la)))
                k.last_iterations = result.iterations
                return result
        if final:
            k.factored_q = None       # (a split step keeps the matrix: the larger step comes back later)
        finite = np.isfinite(fr) and np.isfinite(gr)
        o = self.newton
        iterations = f"{o.max_iter} + {2 * o.max_iter}" if final else f"{o.max_iter}"
        raise StepFailed(t, max(fr / o.rtol, gr / o.gtol) if finite else np.nan, h,
                         f"Newton did not converge in {iterations} iterations" if finite else "NaN in the residual")

    # -- the parts of a step ----------------------------------------------------------------------
    def _kinematics(self, k: _StepSize, s: State, udot):
        return _newmark(s.q, s.u, s.a, s.udot, np.ascontiguousarray(udot), self.am, self.af, self.beta, self.gamma,
                        k.h)

    def iteration_matrix(self, t, q, u, udot, la, h: float | None = None) -> sp.csc_matrix:
        """``[[M + beta' K + gamma' D, -W], [G, 0]]`` with K = d(Ma - h - W la)/dq, D = -dh/du, at step
        size ``h`` (default dt)."""
        k = self._size(self.dt if h is None else h)
        return self.system.iteration_matrix(t, q, u, udot, la, 1.0, k.beta_p, k.gamma_p)

    def _factorize_at(self, k: _StepSize, s: State, t: float, x: np.ndarray, double: bool = False,
                      ahead: float = 0.0) -> None:
        """Refresh the factorization of step size ``k`` at the iterate x = (v', la) of the step from
        ``s`` to ``t`` (in float64 if ``double``) - or, ``ahead`` > 0, at the configuration ``ahead``
        steps past t, q(t_s + H) ~ q_s + H u_s + H^2/2 v'_s, with the stresses of ``s`` (the
        extrapolation's strain errors would dwarf the stresses; :meth:`Part.iteration_terms`)."""
        nq = self.system.nq
        udot, la = x[:nq], x[nq:]
        if ahead > 0:
            H = (1 + ahead) * k.h
            q = s.q + H * s.u + (0.5 * H * H) * s.udot
            u = s.u + H * s.udot
            J = self.system.iteration_matrix(t + ahead * k.h, q, u, udot, la, 1.0, k.beta_p, k.gamma_p,
                                             stress_q=s.q)
        else:
            _, q, u = self._kinematics(k, s, udot)
            J = self.iteration_matrix(t, q, u, udot, la, k.h)
        self._factorizations += 1
        k.factored_at = self._converged - self.control.rejected
        try:
            if k.lu is None:
                k.lu = self.linear_solver(weights=k.weights)
            k.lu.factor(J, single=self.newton.single_precision_solves and not double)
            k.factored_q = q.copy()
        except RuntimeError as exc:             # the LU: "Factor is exactly singular"
            k.factored_q = None
            raise StepFailed(t, np.inf, k.h, f"the iteration matrix is singular ({exc})") from None

    def _worth_refreshing(self, k: _StepSize) -> bool:
        """Refresh the kept matrix at the start of this step? Its cost is ``factorization_cost`` Newton
        iterations; the matrix costs (last step's iterations - 2, what a fresh one needs) extra per step
        now, after serving ``age`` steps. For an extra cost growing linearly with age the cost per step
        is least for a refresh once extra * age reaches twice the factorization's cost."""
        cost = self.newton.factorization_cost
        return bool(cost) and (k.last_iterations - 2) * self._matrix_age(k) >= 2 * cost

    def _matrix_age(self, k: _StepSize) -> int:
        """The accepted steps since step size k's kept matrix was made."""
        return self._converged - self.control.rejected - k.factored_at

    def _refresh_ahead(self, k: _StepSize) -> float:
        """How many steps past this one a start-of-step refresh is made for (NewtonOptions.refresh_ahead:
        at most half the steps the old matrix served, the expected use of the new one; 0 without
        ``stress_q``)."""
        if not self._stress_q:
            return 0.0
        return min(self.newton.refresh_ahead, 0.5 * self._matrix_age(k))

    def _solve(self, k: _StepSize, q, rhs, P=None):
        """Newton increment with the kept factorization, turned to the current configuration when the
        system knows how its vectors rotate: J(q)^-1 ~ P J(q_ref)^-1 P^T. Returns the increment and P
        (reused for the other iterations of the step)."""
        if not self._corotate:
            return k.lu.solve(rhs), None
        if P is None:
            P = self.system.corotation(k.factored_q, q)
        return P.solve(k.lu, rhs), P

    def _predict(self, k: _StepSize, s: State) -> np.ndarray:
        """Start of the iteration: (v', la) extrapolated from the last steps of this size
        (:class:`~wilberviz.solver.solvers.prediction.History`)."""
        return k.history.predict(s.t, np.concatenate((s.udot, s.la)), self.newton.predictor)

    def _iterate(self, k: _StepSize, s: State, t: float, fresh: bool, full: bool = False):
        """The Newton iteration of the step from ``s`` to ``t``: (the new state or None, the last force
        and constraint residuals). ``full``: the retry (more iterations, the matrix refreshed whenever
        the contraction stalls)."""
        o, sys_ = self.newton, self.system
        nq = sys_.nq
        x = self._predict(k, s) if not full else np.concatenate((s.udot, s.la))
        n_aa = max(o.anderson, 1)
        dF, dG, gram = np.empty((n_aa, len(x))), np.empty((n_aa, len(x))), np.empty((n_aa, n_aa))
        stored = slot = 0
        f_prev = gx_prev = P = None
        prev = np.inf
        fr = gr = np.nan
        max_iter = o.max_iter if not full else 2 * o.max_iter
        passed = False               # a stall near the solution went on (NewtonOptions.stall_refresh)
        for it in range(max_iter + 1):
            udot, la = x[:nq], x[nq:]
            a, q, u = self._kinematics(k, s, udot)
            R, g = sys_.residual(t, q, u, udot, la)
            rhs, fr, gr = _newton_rhs(R, g, self.row_scale, k.beta_p)
            if not (np.isfinite(fr) and np.isfinite(gr)):
                return None, fr, gr
            if fr <= o.rtol and gr <= o.gtol:
                return self._accept(t, q, u, a, udot, la, it, gr), fr, gr
            if it == max_iter:
                break
            f, P = self._solve(k, q, rhs, P)
            if o.anderson and f_prev is not None:
                stored = min(stored + 1, o.anderson)
                x_new, gx, step = _anderson(x, f, k.weights, f_prev, gx_prev, dF, dG, gram, stored, slot)
                slot = (slot + 1) % o.anderson
            else:
                x_new, gx, step = _anderson(x, f, k.weights, f, x, dF, dG, gram, -1, 0)
            if not np.isfinite(step) or step > self.scales.length:
                return None, fr, gr         # an increment as large as the model itself: diverging
            f_prev, gx_prev = f, gx
            x = x_new
            theta = step / prev if it > 0 else 1.0        # the observed contraction
            if step <= o.qtol or (theta < 0.5 and theta / (1 - theta) * step <= o.qtol):
                # converged on the increment: accept x; its constraint residual is cheap to check
                udot, la = x[:nq], x[nq:]
                a, q, u = self._kinematics(k, s, udot)
                gr = float(np.abs(sys_.g(t, q)).max(initial=0))
                if gr <= o.gtol:
                    return self._accept(t, q, u, a, udot, la, it + 1, gr), fr, gr
            elif it > 0 and step > o.contraction * prev and step > 10 * o.qtol and (full or not fresh):
                if not (full or passed) and step <= o.stall_refresh * o.qtol:
                    passed = True            # the first stall near the solution: go on with the matrix
                else:
                    # the old matrix no longer contracts (a failed attempt refreshes it as often as needed)
                    self._factorize_at(k, s, t, x, double=full)
                    fresh = True
                    stored = slot = 0
                    f_prev = P = None
            prev = step
        return None, fr, gr

    def _accept(self, t, q, u, a, udot, la, iterations, gr) -> State:
        self._converged += 1
        self._iterations += iterations
        return State(t, q, u, a, udot.copy(), la.copy(), iterations, gr)


def halving_control(error_tolerance: float | None = None, **options) -> Halving:
    """A :class:`~wilberviz.solver.solvers.step_control.Halving` control with these options."""
    return Halving(HalvingOptions(error_tolerance=error_tolerance, **options))


__all__ = ["GeneralizedAlpha", "NewtonOptions", "Scales", "State", "Stats", "StepError", "StepFailed",
           "Halving", "HalvingOptions", "halving_control", "parameters"]
