"""A spatial rigid body parametrized by Cardan angles z-x'-y'' (the paper's bob).

Coordinates q = (x, y, z, alpha, beta, gamma): the centre of mass and the angles of
``A_IK = R_z(alpha) R_x(beta) R_y(gamma)`` (body to inertial frame, from e_x = e1, e_y = e2,
e_z = e3). Velocities are u = q'. With the body angular velocity ``omega = H(beta, gamma) theta'``
the virtual work of the inertia forces is ``-dr.m r'' - H dtheta . (Theta omega' + omega x Theta omega)``,
so ``M = diag(m I, H^T Theta H)`` and ``h = -H^T (Theta H' theta' + omega x Theta omega)``.
The angles are singular only at beta = +-pi/2; the first angle alpha is never wrapped.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..discretization.assembly import dense_pattern
from .base import FIRST_TRIPLE, NO_ROTATIONS, NO_TRIPLES, Part


@nb.njit(cache=True)
def _elementary(axis, angle):
    """The rotation about ``axis`` (0 = x, 1 = y, 2 = z) and its first two angle derivatives, (3, 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((3, 3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[0, axis, axis] = 1.0
    # order 0, 1, 2: [[c, -s], [s, c]], [[-s, -c], [c, -s]], [[-c, s], [-s, -c]] on the (i, j) plane
    vals = ((c, -s, s, c), (-s, -c, c, -s), (-c, s, -s, -c))
    for o in range(3):
        R[o, i, i], R[o, i, j], R[o, j, i], R[o, j, j] = vals[o]
    return R


@nb.njit(cache=True, nogil=True, inline="always")
def mm(A, B):
    """A @ B for small matrices by loops (numba's @ calls BLAS, about a microsecond a call at 3 x 3)."""
    n, k, m = A.shape[0], A.shape[1], B.shape[1]
    C = np.zeros((n, m))
    for i in range(n):
        for l in range(k):
            a = A[i, l]
            for j in range(m):
                C[i, j] += a * B[l, j]
    return C


@nb.njit(cache=True, nogil=True, inline="always")
def mv(A, x):
    """A @ x for a small matrix by loops (:func:`mm`; A^T x is ``mv(A.T, x)``)."""
    y = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        for l in range(A.shape[1]):
            y[i] += A[i, l] * x[l]
    return y


@nb.njit(cache=True)
def _cardan(alpha, beta, gamma):
    Z = _elementary(2, alpha)
    X = _elementary(0, beta)
    Y = _elementary(1, gamma)
    A = Z[0] @ X[0] @ Y[0]
    A_t = np.zeros((3, 3, 3))
    A_tt = np.zeros((3, 3, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            o = np.zeros(3, dtype=np.int64)
            o[i] += 1
            o[j] += 1
            D = Z[o[0]] @ X[o[1]] @ Y[o[2]]
            A_tt[:, :, i, j] = D
            A_tt[:, :, j, i] = D
        o = np.zeros(3, dtype=np.int64)
        o[i] = 1
        A_t[:, :, i] = Z[o[0]] @ X[o[1]] @ Y[o[2]]
    return A, A_t, A_tt


@nb.njit(cache=True, nogil=True)
def body_point(q, p):
    """r = r_S + A p and A = A_IK of the body point at body-frame offset p, with r_q (3, 6) and
    A_q (3, 3, 6): the first derivatives only (what constraints and their Jacobians need)."""
    Z = _elementary(2, q[3])
    X = _elementary(0, q[4])
    Y = _elementary(1, q[5])
    ZX = mm(Z[0], X[0])
    A = mm(ZX, Y[0])
    A_q = np.zeros((3, 3, 6))
    A_q[:, :, 3] = mm(mm(Z[1], X[0]), Y[0])
    A_q[:, :, 4] = mm(mm(Z[0], X[1]), Y[0])
    A_q[:, :, 5] = mm(ZX, Y[1])
    r = q[0:3] + mv(A, p)
    r_q = np.zeros((3, 6))
    for i in range(3):
        r_q[i, i] = 1.0
        for m in range(3, 6):
            r_q[i, m] = A_q[i, 0, m] * p[0] + A_q[i, 1, m] * p[1] + A_q[i, 2, m] * p[2]
    return r, r_q, A, A_q


@nb.njit(cache=True, nogil=True)
def body_point_second(q, p):
    """:func:`body_point` with the second derivatives: r, r_q (3, 6), r_qq (3, 6, 6), A, A_q (3, 3, 6) and
    A_qq (3, 3, 6, 6) (nonzero on the angles only: r_qq = A_qq p)."""
    A, A_t, A_tt = _cardan(q[3], q[4], q[5])
    r = q[0:3] + A @ p
    r_q = np.zeros((3, 6))
    A_q = np.zeros((3, 3, 6))
    r_qq = np.zeros((3, 6, 6))
    A_qq = np.zeros((3, 3, 6, 6))
    for i in range(3):
        r_q[i, i] = 1.0
        for k in range(3):
            for m in range(3):
                A_q[i, k, 3 + m] = A_t[i, k, m]
                for n in range(3):
                    A_qq[i, k, 3 + m, 3 + n] = A_tt[i, k, m, n]
        for m in range(3):
            r_q[i, 3 + m] = A_t[i, 0, m] * p[0] + A_t[i, 1, m] * p[1] + A_t[i, 2, m] * p[2]
            for n in range(3):
                r_qq[i, 3 + m, 3 + n] = A_tt[i, 0, m, n] * p[0] + A_tt[i, 1, m, n] * p[1] + A_tt[i, 2, m, n] * p[2]
    return r, r_q, r_qq, A, A_q, A_qq


@nb.njit(cache=True, nogil=True)
def _cardan_matrix(theta):
    """A_IK(alpha, beta, gamma) = R_z(alpha) R_x(beta) R_y(gamma) alone (no derivatives)."""
    ca, sa = np.cos(theta[0]), np.sin(theta[0])
    cb, sb = np.cos(theta[1]), np.sin(theta[1])
    cg, sg = np.cos(theta[2]), np.sin(theta[2])
    A = np.empty((3, 3))
    A[0, 0] = ca * cg - sa * sb * sg
    A[0, 1] = -sa * cb
    A[0, 2] = ca * sg + sa * sb * cg
    A[1, 0] = sa * cg + ca * sb * sg
    A[1, 1] = ca * cb
    A[1, 2] = sa * sg - ca * sb * cg
    A[2, 0] = -cb * sg
    A[2, 1] = sb
    A[2, 2] = cb * cg
    return A


@nb.njit(cache=True, nogil=True)
def body_pose(q, p):
    """r = r_S + A p and A = A_IK of the body point at offset p: :func:`body_point` without derivatives."""
    A = _cardan_matrix(q[3:6])
    return q[0:3] + mv(A, p), A


@nb.njit(cache=True, nogil=True)
def relative_rotation(theta_ref, theta):
    """A_IK(theta) A_IK(theta_ref)^T: the rotation that turns the body from theta_ref to theta."""
    return mm(_cardan_matrix(theta), _cardan_matrix(theta_ref).T)


def cardan_matrix(theta: np.ndarray) -> np.ndarray:
    """A_IK(alpha, beta, gamma) = R_z(alpha) R_x(beta) R_y(gamma)."""
    return _cardan_matrix(np.asarray(theta, dtype=np.float64))


def angles_from_matrix(A: np.ndarray, alpha_prev: float | None = None) -> np.ndarray:
    """Cardan angles z-x'-y'' of a rotation matrix; alpha continued from ``alpha_prev`` (no wrap)."""
    beta = np.arcsin(np.clip(A[2, 1], -1.0, 1.0))
    alpha = np.arctan2(-A[0, 1], A[1, 1])
    gamma = np.arctan2(-A[2, 0], A[2, 2])
    if alpha_prev is not None:
        alpha += 2 * np.pi * np.round((alpha_prev - alpha) / (2 * np.pi))
    return np.array([alpha, beta, gamma])


def _H(theta):
    """omega_body = H theta', with dH/dtheta (3, 3, 3) and d2H/dtheta2 (3, 3, 3, 3)."""
    return _H_compiled(float(theta[1]), float(theta[2]))


@nb.njit(cache=True)
def _H_compiled(b, g):
    sb, cb, sg, cg = np.sin(b), np.cos(b), np.sin(g), np.cos(g)
    H = np.array([[-sg * cb, cg, 0.0], [sb, 0.0, 1.0], [cg * cb, sg, 0.0]])
    H_t = np.zeros((3, 3, 3))
    H_t[:, 0, 1] = (sg * sb, cb, -cg * sb)                  # d/dbeta
    H_t[:, 0, 2] = (-cg * cb, 0.0, -sg * cb)                # d/dgamma, first column
    H_t[:, 1, 2] = (-sg, 0.0, cg)                           # d/dgamma, second column
    H_tt = np.zeros((3, 3, 3, 3))
    H_tt[:, 0, 1, 1] = (sg * cb, -sb, -cg * cb)
    H_tt[:, 0, 1, 2] = (cg * sb, 0.0, sg * sb)
    H_tt[:, 0, 2, 1] = (cg * sb, 0.0, sg * sb)
    H_tt[:, 0, 2, 2] = (sg * cb, 0.0, -cg * cb)
    H_tt[:, 1, 2, 2] = (-cg, 0.0, -sg)
    return H, H_t, H_tt


@nb.njit(cache=True, nogil=True)
def _gyro_terms(H, H_t, ut, Theta):
    """(omega, H', Theta omega, v) with omega = H theta', H' = dH/dt and
    v = Theta H' theta' + omega x Theta omega, the vector of h = -H^T v (module docstring)."""
    om = mv(H, ut)
    Hdot = np.zeros((3, 3))
    for k in range(3):
        Hdot += H_t[:, :, k] * ut[k]
    Tom = mv(Theta, om)
    v = mv(Theta, mv(Hdot, ut))
    v[0] += om[1] * Tom[2] - om[2] * Tom[1]
    v[1] += om[2] * Tom[0] - om[0] * Tom[2]
    v[2] += om[0] * Tom[1] - om[1] * Tom[0]
    return om, Hdot, Tom, v


@nb.njit(cache=True)
def _gyroscopic(b, g, ut, Theta):
    """-H^T (Theta H' theta' + omega x Theta omega): the rotational part of h (module docstring)."""
    H, H_t, _ = _H_compiled(b, g)
    v = _gyro_terms(H, H_t, ut, Theta)[3]
    out = np.zeros(6)
    out[3:] = -(H.T @ v)
    return out


@nb.njit(cache=True, nogil=True)
def _residual(q, u, a, mass, Theta, gravity, load):
    """M a - h - load f_load in one call: (m (a_r - load g), H^T (Theta (H a_theta + H' theta')
    + omega x Theta omega)) (module docstring)."""
    H, H_t, _ = _H_compiled(q[4], q[5])
    v = mv(Theta, mv(H, a[3:6])) + _gyro_terms(H, H_t, u[3:6], Theta)[3]
    R = np.empty(6)
    for i in range(3):
        R[i] = mass * (a[i] - load * gravity[i])
    R[3:] = mv(H.T, v)
    return R


@nb.njit(cache=True, nogil=True)
def _energies(q, u, mass, Theta, gravity):
    """(translational, rotational kinetic, gravitational energy): m v.v / 2, omega.Theta omega / 2 with
    omega = H theta', -m g.r_S."""
    om = mv(_H_compiled(q[4], q[5])[0], u[3:6])
    Tom = mv(Theta, om)
    et = er = eg = 0.0
    for i in range(3):
        et += u[i] * u[i]
        er += om[i] * Tom[i]
        eg -= gravity[i] * q[i]
    return np.array([0.5 * mass * et, 0.5 * er, mass * eg])


@nb.njit(cache=True, nogil=True)
def _newton_block(q, u, a, mass, Theta, cM, cK, cD):
    """The bob's share of the Newton matrix in one call, (6, 6): ``cM M + cK (Mu_q - h_q) - cD h_u``
    with M = diag(m I, H^T Theta H), Mu_q = d(H^T Theta H a_theta)/dtheta and h = -H^T v,
    v = Theta H' theta' + omega x Theta omega (module docstring); the same formulas as the
    methods M, Mu_q, h_q and h_u."""
    H, H_t, H_tt = _H_compiled(q[4], q[5])
    ut = u[3:6]
    at = a[3:6]
    om, Hdot, Tom, v = _gyro_terms(H, H_t, ut, Theta)
    # C = d(om x Theta om)/d om = skew(om) Theta - skew(Theta om)
    C = np.empty((3, 3))
    for j in range(3):
        C[0, j] = om[1] * Theta[2, j] - om[2] * Theta[1, j]
        C[1, j] = om[2] * Theta[0, j] - om[0] * Theta[2, j]
        C[2, j] = om[0] * Theta[1, j] - om[1] * Theta[0, j]
    C[0, 1] += Tom[2]
    C[0, 2] -= Tom[1]
    C[1, 0] -= Tom[2]
    C[1, 2] += Tom[0]
    C[2, 0] += Tom[1]
    C[2, 1] -= Tom[0]
    TH = Theta @ H
    THa = TH @ at
    HTT = H.T @ Theta
    out = np.zeros((6, 6))
    for i in range(3):
        out[i, i] = cM * mass
    Mr = H.T @ TH
    dHu = np.zeros((3, 3))                   # d(Hdot u)/du
    for i in range(3):
        for k in range(3):
            s = Hdot[i, k]
            for j in range(3):
                s += H_t[i, j, k] * ut[j]
            dHu[i, k] = s
    Dhu = -(HTT @ dHu + H.T @ (C @ H))
    for k in range(3):
        Hk = np.ascontiguousarray(H_t[:, :, k])
        Hka = Hk @ at
        Hku = Hk @ ut
        dHdu = np.zeros(3)                   # d(Hdot u)/dtheta_k
        for i in range(3):
            s = 0.0
            for j in range(3):
                for l in range(3):
                    s += H_tt[i, j, l, k] * ut[l] * ut[j]
            dHdu[i] = s
        Dmu = Hk.T @ THa + HTT @ Hka
        Dhq = -(Hk.T @ v + H.T @ (Theta @ dHdu + C @ Hku))
        for i in range(3):
            out[3 + i, 3 + k] = cM * Mr[i, k] + cK * (Dmu[i] - Dhq[i]) - cD * Dhu[i, k]
    return out


def skew(v):
    """The matrix of v x (.)."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def spatial_H(theta: np.ndarray) -> np.ndarray:
    """omega_spatial = A H theta' = H_s theta': columns e_z, R_z e_x, R_z R_x e_y."""
    a, b, _ = theta
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    return np.array([[0.0, ca, -sa * cb], [0.0, sa, ca * cb], [1.0, 0.0, sb]])


def spatial_H_derivative(theta: np.ndarray) -> np.ndarray:
    """dH_s/dtheta_k as (3, 3, 3)."""
    a, b, _ = theta
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    D = np.zeros((3, 3, 3))
    D[:, :, 0] = [[0, -sa, -ca * cb], [0, ca, -sa * cb], [0, 0, 0]]
    D[:, :, 1] = [[0, 0, sa * sb], [0, 0, -ca * sb], [0, 0, cb]]
    return D


class RigidBodyCardan(Part):
    """The bob: mass ``m`` and inertia ``Theta`` (body frame, about the centre of mass)."""

    name = "bob"
    nq = 6
    length_coordinates = np.array([True, True, True, False, False, False])

    def __init__(self, mass: float, Theta: np.ndarray, q0: np.ndarray, u0=None, gravity=(0.0, 0.0, 0.0)):
        self.mass = float(mass)
        self.Theta = np.asarray(Theta, dtype=float)
        self.q0 = np.asarray(q0, dtype=float).copy()
        self.u0 = np.zeros(6) if u0 is None else np.asarray(u0, dtype=float).copy()
        self.gravity = np.asarray(gravity, dtype=float)
        self._pat = dense_pattern(6, 6)
        self._pat_rot = dense_pattern(3, 3)
        self._pat_rot = (self._pat_rot[0] + 3, self._pat_rot[1] + 3)

    def A_IK(self, q):
        return cardan_matrix(q[3:6])

    def angular_velocity(self, q, u):
        """Body-frame angular velocity omega = H theta'."""
        return _H(q[3:6])[0] @ u[3:6]

    def M(self, t, q):
        H = _H(q[3:6])[0]
        M = np.zeros((6, 6))
        M[:3, :3] = self.mass * np.eye(3)
        M[3:, 3:] = H.T @ self.Theta @ H
        return self._pat[0], self._pat[1], M.ravel()

    def Mu(self, t, q, a):
        """M(q) a = (m a_r, H^T Theta H a_theta) without assembling M."""
        H = _H(q[3:6])[0]
        return np.concatenate((self.mass * a[0:3], H.T @ (self.Theta @ (H @ a[3:6]))))

    def Mu_q(self, t, q, a):
        H, H_t, _ = _H(q[3:6])
        at = a[3:6]
        D = (np.einsum("jik,jl,l->ik", H_t, self.Theta, H @ at)
             + H.T @ self.Theta @ np.einsum("ilk,l->ik", H_t, at))
        return self._pat_rot[0], self._pat_rot[1], D.ravel()

    def _gyro(self, q, u):
        H, H_t, H_tt = _H(q[3:6])
        ut = u[3:6]
        om = H @ ut
        Hdot = np.einsum("ijk,k->ij", H_t, ut)
        Th = self.Theta
        v = Th @ (Hdot @ ut) + np.cross(om, Th @ om)
        return H, H_t, H_tt, ut, om, Hdot, v

    def h(self, t, q, u):
        return _gyroscopic(float(q[4]), float(q[5]), np.ascontiguousarray(u[3:6], dtype=np.float64), self.Theta)

    def h_u(self, t, q, u):
        H, H_t, _, ut, om, Hdot, _ = self._gyro(q, u)
        Th = self.Theta
        dHdu_u = np.einsum("ijk,j->ik", H_t, ut) + Hdot          # d(Hdot u)/du
        C = skew(om) @ Th - skew(Th @ om)                        # d(om x Th om)/d om
        D = -(H.T @ (Th @ dHdu_u + C @ H))
        return self._pat_rot[0], self._pat_rot[1], D.ravel()

    def h_q(self, t, q, u):
        H, H_t, H_tt, ut, om, Hdot, v = self._gyro(q, u)
        Th = self.Theta
        C = skew(om) @ Th - skew(Th @ om)
        D = np.zeros((3, 3))
        for k in range(3):
            Hk = H_t[:, :, k]
            d_Hdot_u = np.einsum("ijl,l,j->i", H_tt[:, :, :, k], ut, ut)
            D[:, k] = -(Hk.T @ v + H.T @ (Th @ d_Hdot_u + C @ (Hk @ ut)))
        return self._pat_rot[0], self._pat_rot[1], D.ravel()

    def f_load(self, t, q):
        return np.concatenate((self.mass * self.gravity, np.zeros(3)))

    def iteration_terms(self, t, q, u, a, la, cM, cK, cD, load=1.0, stress_q=None):
        """``cM M + cK (Mu_q - h_q) - cD h_u`` as one compiled 6 x 6 block (f_load_q vanishes)."""
        c = np.ascontiguousarray
        A = _newton_block(c(q, dtype=np.float64), c(u, dtype=np.float64), c(a, dtype=np.float64), self.mass,
                          self.Theta, float(cM), float(cK), float(cD))
        return [(self._pat[0], self._pat[1], A.reshape(-1), 1.0)], None

    def residual(self, t, q, u, a, la, load: float = 1.0):
        """M a - h - load f_load in one compiled call (the Part default composes four functions)."""
        c = np.ascontiguousarray
        return _residual(c(q, dtype=np.float64), c(u, dtype=np.float64), c(a, dtype=np.float64), self.mass,
                         self.Theta, self.gravity, float(load)), None

    def corotation(self, q_ref, q):
        R = relative_rotation(np.ascontiguousarray(q_ref[3:6], dtype=np.float64),
                              np.ascontiguousarray(q[3:6], dtype=np.float64))
        return FIRST_TRIPLE, R[None], NO_TRIPLES, NO_ROTATIONS

    def energies(self, t, q, u):
        E = _energies(np.ascontiguousarray(q, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
                      self.mass, self.Theta, self.gravity)
        return {"E_kin_trans": E[0], "E_kin_rot": E[1], "E_grav": E[2]}
