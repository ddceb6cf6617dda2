"""Generalized-alpha on a textbook DAE: the rigid pendulum in Cartesian coordinates.

q = (x, y), M = m I, h = (0, -m g), g(q) = (x^2 + y^2 - L^2) / (2 L) = 0. The reference is the
angle ODE theta'' = -(g/L) sin theta, integrated to 1e-12 by an explicit Runge-Kutta method.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from wilberviz.solver.solvers.generalized_alpha import (
    GeneralizedAlpha,
    NewtonOptions,
    Scales,
    StepError,
    _anderson,
    halving_control,
    parameters,
)


class CartesianPendulum:
    nla = 1
    nq = 2

    def __init__(self, m=1.0, L=1.0, grav=9.81):
        self.m, self.L, self.grav = m, L, grav
        self.length_coordinates = np.array([True, True])

    def M(self, t, q):
        return sp.identity(2, format="csr") * self.m

    def h(self, t, q, u):
        return np.array([0.0, -self.m * self.grav])

    def g(self, t, q):
        return np.array([(q @ q - self.L**2) / (2 * self.L)])

    def g_q(self, t, q):
        return sp.csr_matrix(q[None, :] / self.L)

    def residual(self, t, q, u, a, la):
        return self.m * a - self.h(t, q, u) - q / self.L * la[0], self.g(t, q)

    def iteration_matrix(self, t, q, u, a, la, cM, cK, cD):       # K = d(-W la)/dq = -la/L I, D = 0
        G = self.g_q(t, q)
        return sp.bmat([[(cM * self.m - cK * la[0] / self.L) * sp.identity(2), -G.T], [G, None]], format="csc")


THETA0, T_END = 1.0, 1.0
SCALES = Scales(force=9.81, length=1.0, mass=1.0)     # the pendulum's weight, length and mass


def reference(t_end=T_END, grav=9.81, L=1.0):
    sol = solve_ivp(lambda t, y: [y[1], -grav / L * np.sin(y[0])], (0, t_end), [THETA0, 0.0],
                    method="DOP853", rtol=1e-12, atol=1e-12)
    th = sol.y[0, -1]
    return np.array([L * np.sin(th), -L * np.cos(th)])


def integrate(dt, rho_inf=0.5, t_end=T_END):
    dae = CartesianPendulum()
    ig = GeneralizedAlpha(dae, dt, rho_inf, newton=NewtonOptions(qtol=1e-14, rtol=1e-12, gtol=1e-13), scales=SCALES)
    q0 = np.array([np.sin(THETA0), -np.cos(THETA0)])
    s = ig.initial_state(0.0, q0, np.zeros(2))
    states = [s] + list(ig.integrate(s, t_end))
    return dae, states


def test_parameters_from_rho_inf():
    am, af, gamma, beta = parameters(0.5)
    assert np.allclose([am, af, gamma, beta], [0.0, 1 / 3, 5 / 6, (4 / 3) ** 2 / 4])
    am, af, gamma, beta = parameters(1.0)       # trapezoidal rule
    assert np.allclose([am, af, gamma, beta], [0.5, 0.5, 0.5, 0.25])
    with pytest.raises(ValueError, match="rho_inf"):
        parameters(1.5)


def test_consistent_initial_state():
    dae, states = integrate(1e-2, t_end=1e-2)
    s0 = states[0]
    # at rest the rod force balances the weight's radial part: la = m g cos(theta0) L / L ... (sign: W la pulls)
    tangential = np.array([np.cos(THETA0), np.sin(THETA0)])
    assert abs(s0.udot @ tangential + 9.81 * np.sin(THETA0)) < 1e-12     # a_t = -g sin theta
    assert abs(s0.udot @ s0.q) < 1e-12                                   # no radial acceleration at rest


@pytest.mark.parametrize("rho_inf", [0.5, 0.9])
def test_second_order_convergence_and_constraint(rho_inf):
    ref = reference()
    errors = []
    for dt in (1e-2, 5e-3, 2.5e-3):
        dae, states = integrate(dt, rho_inf)
        assert abs(states[-1].t - T_END) < 1e-12
        errors.append(np.linalg.norm(states[-1].q - ref))
        assert max(abs(dae.g(0, s.q)[0]) for s in states) < 1e-12       # position constraint kept
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 1.8) & (orders < 2.3)), orders


def test_trapezoidal_limit_conserves_energy():
    dae, states = integrate(1e-2, rho_inf=1.0, t_end=5.0)
    E = np.array([0.5 * s.u @ s.u + 9.81 * s.q[1] for s in states])
    work = 9.81 * (1 - np.cos(THETA0))              # gravity work from release to the bottom
    # without numerical damping index-3 velocities carry a two-step oscillation (Arnold & Bruls):
    # bounded, 0.3 % of the work here, and without drift over 2.5 periods
    assert np.ptp(E) < 5e-3 * work
    q = len(E) // 4
    assert abs(E[-q:].mean() - E[:q].mean()) < 1e-3 * work
    dae, states = integrate(1e-2, rho_inf=0.0, t_end=5.0)
    E = np.array([0.5 * s.u @ s.u + 9.81 * s.q[1] for s in states])
    assert np.all(E <= E[0] + 1e-12) and E[-1] < E[0] - 1e-3 * work   # dissipative: never above the start


def test_stopping_test_estimates_the_error_left():
    # plain simplified Newton (no Anderson) on a kept matrix contracts linearly; the iteration stops
    # once theta/(1 - theta) |dx| <= qtol (Hairer & Wanner), against the same steps converged to 1e-14
    dae = CartesianPendulum()
    qtol = 1e-8
    loose = GeneralizedAlpha(dae, 2e-2, 0.5, newton=NewtonOptions(qtol=qtol, rtol=1e-14, gtol=1e-3, anderson=0),
                             scales=SCALES)
    tight = GeneralizedAlpha(dae, 2e-2, 0.5, newton=NewtonOptions(qtol=1e-14, rtol=1e-14, gtol=1e-14), scales=SCALES)
    s = tight.initial_state(0.0, np.array([np.sin(THETA0), -np.cos(THETA0)]), np.zeros(2))
    errors = []
    for _ in range(50):
        a = loose.step(s)
        tight.reset()
        b = tight.step(s)
        errors.append(np.abs((np.r_[a.udot, a.la] - np.r_[b.udot, b.la]) * loose.weights()).max())
        s = b
    # the estimate is first order in the variation of theta between iterations: within a factor 2,
    # and it stops early rather than iterating far below the tolerance
    assert qtol / 100 < max(errors) < 2 * qtol


def test_anderson_update_is_the_least_squares_mix():
    # against numpy's least squares: gam = argmin |w f - dF^T gam|, x_new = x + f - dG^T gam
    rng = np.random.default_rng(1)
    n, m = 40, 4
    x, f, f_prev, gx_prev, w = (rng.standard_normal(n) for _ in range(5))
    w = np.abs(w) + 0.1
    dF, dG = rng.standard_normal((m, n)), rng.standard_normal((m, n))
    gram = dF @ dF.T                                                               # of the rows kept
    x_new, gx, step = _anderson(x, f, w, f_prev, gx_prev, dF, dG, gram, 3, 2)    # 3 pairs, the newest in row 2
    assert np.allclose(dF[2], (f - f_prev) * w) and np.allclose(dG[2], x + f - gx_prev)
    gam = np.linalg.lstsq(dF[:3].T, f * w, rcond=None)[0]
    assert np.allclose(x_new, x + f - dG[:3].T @ gam, rtol=1e-10, atol=1e-12)
    assert np.isclose(step, np.abs((x_new - x) * w).max())
    assert np.allclose(gram[:3, :3], dF[:3] @ dF[:3].T)                          # its new row kept
    x_new, _, _ = _anderson(x, f, w, f, x, dF, dG, gram, -1, 0)              # no history: the plain step
    assert np.array_equal(x_new, x + f)


def test_a_failed_step_is_retried_only_where_it_cannot_be_split():
    # an impossible tolerance makes every attempt fail; counting factorizations tells the retry
    # (a fresh double-precision matrix, refreshed whenever it stalls) from a plain failure
    dae = CartesianPendulum()
    ig = GeneralizedAlpha(dae, 1e-2, 0.5, newton=NewtonOptions(max_iter=1, qtol=1e-30, rtol=1e-30, gtol=1e-30))
    s = ig.initial_state(0.0, np.array([np.sin(THETA0), -np.cos(THETA0)]), np.zeros(2))
    with pytest.raises(StepError, match="in 1 iterations"):
        ig.attempt(s, 1e-2, final=False)
    assert ig.stats.factorizations == 1          # the start's factorization only: no retry
    with pytest.raises(StepError, match=r"in 1 \+ 2 iterations"):
        ig.attempt(s, 1e-2, final=True)
    assert ig.stats.factorizations >= 2          # the retry factored the matrix again


def test_failed_step_names_time_residual_and_step():
    dae = CartesianPendulum()
    ig = GeneralizedAlpha(dae, 1e-2, 0.5, newton=NewtonOptions(max_iter=1, qtol=1e-30, rtol=1e-30, gtol=1e-30))
    s = ig.initial_state(0.0, np.array([np.sin(THETA0), -np.cos(THETA0)]), np.zeros(2))
    with pytest.raises(StepError, match=r"t = 0\.01 s \(dt = 0\.01 s\).*residual"):
        ig.step(s)


def test_bad_step_size():
    with pytest.raises(ValueError, match="dt"):
        GeneralizedAlpha(CartesianPendulum(), 0.0)


def test_error_control_splits_steps_and_returns_to_the_nominal_step():
    # the local error estimate dt^2 |beta - 1/6| |a_{n+1} - a_n| varies along the swing; with a
    # tolerance at its median about half the steps are split, the result stays on the dt grid and
    # the step grows back where it can; with the tolerance at its minimum nearly every step is
    # halved, so the second-order error drops to about a quarter (asserted: below 0.35)
    dt, q0 = 2e-2, np.array([np.sin(THETA0), -np.cos(THETA0)])

    def run(tol):
        ig = GeneralizedAlpha(CartesianPendulum(), dt, 0.5, newton=NewtonOptions(qtol=1e-14, rtol=1e-12, gtol=1e-13),
                              scales=SCALES, control=halving_control(tol))
        s0 = ig.initial_state(0.0, q0, np.zeros(2))
        states, levels, errs = [s0], [], []
        for s in ig.integrate(s0, T_END):
            errs.append(ig.local_error(states[-1], s))
            states.append(s)
            levels.append(ig.control.level)
        return ig, states, levels, errs

    free, states, _, errs = run(None)
    tol = float(np.median(errs))
    ig, controlled, levels, _ = run(tol)
    ref = reference()
    assert [round(s.t / dt, 9) for s in controlled] == list(range(len(controlled)))
    assert abs(controlled[-1].t - T_END) < 1e-12
    assert ig.stats.rejected > 0 and ig.stats.substeps > 0 and free.stats.substeps == 0
    first = next(i for i, lv in enumerate(levels) if lv > 0)
    assert 0 in levels[first:]                       # back to the nominal step after a split
    _, fine, _, _ = run(float(np.min(errs)))
    assert np.linalg.norm(fine[-1].q - ref) < 0.35 * np.linalg.norm(states[-1].q - ref)


def test_bad_error_tolerance():
    with pytest.raises(ValueError, match="error_tolerance"):
        halving_control(0.0)


def test_bad_newton_options_are_named():
    with pytest.raises(ValueError, match=r"refresh_ahead = -1 is out of range: must be >= 0"):
        NewtonOptions(refresh_ahead=-1)
    with pytest.raises(ValueError, match=r"stall_refresh = nan is out of range: must be >= 0"):
        NewtonOptions(stall_refresh=float("nan"))
    with pytest.raises(ValueError, match=r"anderson = -1 is out of range"):
        NewtonOptions(anderson=-1)
