"""Frames on parts, the rigid connection between two frames, and prescribed coordinates.

A frame gives a point r(q) and a matrix A(q) = [a1 a2 a3] with first and second derivatives on
the coordinates it reads. For a beam's control point A = [d1 d2 d3] (linear in q); for the bob
r = r_S + A_IK p and A = A_IK (Cardan, nonlinear); a fixed frame reads nothing.

The rigid connection keeps both frames as they are in the reference configuration
(docs/model.md#clamp-and-joints):
``r1 - r2 = 0`` and the skew part of ``X = W A2^T A1`` vanishes, with ``W = (A2^T A1)^-1`` at the
reference, so X = I there exactly even though the beam's directors are only weakly orthonormal.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .base import FIRST_TRIPLE, NO_ROTATIONS, NO_TRIPLES, Part
from .rigid_body import RigidBodyCardan, body_point, body_point_second, body_pose, mm, mv, relative_rotation

BEAM_NODE, BODY_POINT, FIXED = 0, 1, 2      # the frame kinds of :func:`_frame`


@nb.njit(cache=True, nogil=True)
def _pose(kind, q, p, r_fixed, A_fixed):
    """(r, A) of a frame of ``kind`` at its coordinates q: a beam's control point (A = [d1 d2 d3], linear
    in q), a body point at offset p (:func:`body_pose`) or a fixed frame (r_fixed, A_fixed)."""
    if kind == BEAM_NODE:
        A = np.empty((3, 3))
        for i in range(3):
            for x in range(3):
                A[x, i] = q[3 + 3 * i + x]
        return q[0:3].copy(), A
    if kind == BODY_POINT:
        return body_pose(q, p)
    return r_fixed.copy(), A_fixed.copy()


@nb.njit(cache=True, nogil=True)
def _frame(kind, q, p, r_fixed, A_fixed):
    """(r, r_q, A, A_q): :func:`_pose` with the first derivatives (:func:`body_point` for a body point)."""
    if kind == BODY_POINT:
        return body_point(q, p)
    r, A = _pose(kind, q, p, r_fixed, A_fixed)
    if kind == FIXED:
        return r, np.zeros((3, 0)), A, np.zeros((3, 3, 0))
    r_q = np.zeros((3, 12))
    A_q = np.zeros((3, 3, 12))
    for i in range(3):
        r_q[i, i] = 1.0
        for x in range(3):
            A_q[x, i, 3 + 3 * i + x] = 1.0
    return r, r_q, A, A_q


def _evaluated(spec, q):
    """A frame's (r, r_q, None, A, A_q, None) from :func:`_frame` (the frames' ``evaluate`` without
    second derivatives)."""
    r, r_q, A, A_q = _frame(spec[0], np.ascontiguousarray(q, dtype=np.float64), *spec[1:])
    return r, r_q, None, A, A_q, None


class BeamNodeFrame:
    """The control point ``node`` of a beam (its value at xi = 0 or 1 for an open knot vector)."""

    def __init__(self, beam, node: int):
        self.part, self.local = beam, beam.node_dofs(node)
        self.n = 12
        self.spec = (BEAM_NODE, np.zeros(3), np.zeros(3), np.eye(3))     # the arguments of _frame

    def evaluate(self, q, second: bool = False):
        """r, r_q, r_qq, A, A_q, A_qq (None for vanishing second derivatives, and for all of them
        unless ``second``)."""
        return _evaluated(self.spec, q)

    def rotation(self, q_ref, q):
        return self.part.node_rotations(q_ref, q)[0]


class BodyFrame:
    """A point fixed in a rigid body at body-frame offset ``p`` from its centre of mass."""

    def __init__(self, body: RigidBodyCardan, p=(0.0, 0.0, 0.0)):
        self.part, self.local = body, np.arange(6)
        self.p = np.asarray(p, dtype=float)
        self.n = 6
        self.spec = (BODY_POINT, self.p, np.zeros(3), np.eye(3))

    def evaluate(self, q, second: bool = False):
        if second:
            return body_point_second(np.ascontiguousarray(q, dtype=np.float64), self.p)
        return _evaluated(self.spec, q)

    def rotation(self, q_ref, q):
        return relative_rotation(np.ascontiguousarray(q_ref[3:6], dtype=np.float64),
                                 np.ascontiguousarray(q[3:6], dtype=np.float64))


class FixedFrame:
    """A frame fixed in space (the clamp)."""

    part = None
    local = np.zeros(0, dtype=np.int64)
    n = 0

    def __init__(self, r, A):
        self.r, self.A = np.asarray(r, float), np.asarray(A, float)
        self.spec = (FIXED, np.zeros(3), np.ascontiguousarray(self.r), np.ascontiguousarray(self.A))

    def evaluate(self, q, second: bool = False):
        return _evaluated(self.spec, q)

    def rotation(self, q_ref, q):
        return np.eye(3)


@nb.njit(cache=True, nogil=True, inline="always")
def _gap(r1, A1, r2, WA2T):
    """g = (r1 - r2, skew_rows(WA2T A1)) (:func:`_connection`)."""
    X = mm(WA2T, A1)
    g = np.empty(6)
    for i in range(3):
        g[i] = r1[i] - r2[i]
    g[3], g[4], g[5] = X[2, 1] - X[1, 2], X[0, 2] - X[2, 0], X[1, 0] - X[0, 1]
    return g


@nb.njit(cache=True, nogil=True)
def _connection(r1, r1q, A1, A1q, r2, r2q, A2, A2q, W):
    """g = (r1 - r2, skew_rows(W A2^T A1)) and dg/dq (6, n1 + n2), frame 1's coordinates first, with
    skew_rows(X) = [X32 - X23, X13 - X31, X21 - X12] (1-based)."""
    n1, n2 = r1q.shape[1], r2q.shape[1]
    WA2T = mm(W, A2.T)
    g = _gap(r1, A1, r2, WA2T)
    G = np.zeros((6, n1 + n2))
    G[:3, :n1] = r1q
    G[:3, n1:] = -r2q
    G[3:] = _rotation_rows(WA2T, A1q, W, A2q, A1)
    return g, G


@nb.njit(cache=True, nogil=True)
def _connection_at(q, n1, k1, p1, rf1, Af1, k2, p2, rf2, Af2, W):
    """:func:`_connection` of the frames (:func:`_frame`) at q, frame 1's coordinates first."""
    r1, r1q, A1, A1q = _frame(k1, q[:n1], p1, rf1, Af1)
    r2, r2q, A2, A2q = _frame(k2, q[n1:], p2, rf2, Af2)
    return _connection(r1, r1q, A1, A1q, r2, r2q, A2, A2q, W)


@nb.njit(cache=True, nogil=True)
def _connection_g(q, n1, k1, p1, rf1, Af1, k2, p2, rf2, Af2, W):
    """g of :func:`_connection` alone (the frames' poses, no Jacobian)."""
    r1, A1 = _pose(k1, q[:n1], p1, rf1, Af1)
    r2, A2 = _pose(k2, q[n1:], p2, rf2, Af2)
    return _gap(r1, A1, r2, mm(W, A2.T))


@nb.njit(cache=True, nogil=True)
def _connection_residual(q, la, n1, k1, p1, rf1, Af1, k2, p2, rf2, Af2, W):
    """(-g_q^T la, g) of the connection at q: its share of the Newton residual in one call."""
    g, G = _connection_at(q, n1, k1, p1, rf1, Af1, k2, p2, rf2, Af2, W)
    return -mv(G.T, la), g


@nb.njit(cache=True, nogil=True)
def _rotation_rows(WA2T, A1q, W, A2q, A1):
    """d/dq of skew_rows(X), X = W A2^T A1: (3, n1 + n2), first for frame 1's coordinates, then frame 2's."""
    n1, n2 = A1q.shape[2], A2q.shape[2]
    G = np.zeros((3, n1 + n2))
    X = np.zeros((3, 3))
    for m in range(n1 + n2):
        for i in range(3):
            for k in range(3):
                s = 0.0
                if m < n1:
                    for j in range(3):
                        s += WA2T[i, j] * A1q[j, k, m]
                else:
                    for j in range(3):
                        for l in range(3):
                            s += W[i, j] * A2q[l, j, m - n1] * A1[l, k]
                X[i, k] = s
        G[0, m] = X[2, 1] - X[1, 2]
        G[1, m] = X[0, 2] - X[2, 0]
        G[2, m] = X[1, 0] - X[0, 1]
    return G


_NO_R_QQ = np.zeros((3, 0, 0))
_NO_A_QQ = np.zeros((3, 3, 0, 0))


@nb.njit(cache=True, nogil=True)
def _connection_hessian(la, W, r1qq, A1, A1q, A1qq, r2qq, A2, A2q, A2qq):
    """d(g_q^T la)/dq (n1 + n2, n1 + n2) of :func:`_connection`, frame 1's coordinates first: with
    Lambda = skew_adjoint(la[3:]) and LW = W^T Lambda (sum_ab Lambda_ab X_ab = sum_jb LW_jb (A2^T A1)_jb),
    la[:3] . (r1_qq - r2_qq) + sum_jbl LW_jb d^2(A2_lj A1_lb). An empty r_qq / A_qq (0 x 0 coordinate
    axes) is a frame linear in its coordinates."""
    n1, n2 = A1q.shape[2], A2q.shape[2]
    n = n1 + n2
    L = np.zeros((3, 3))
    L[2, 1], L[1, 2] = la[3], -la[3]
    L[0, 2], L[2, 0] = la[4], -la[4]
    L[1, 0], L[0, 1] = la[5], -la[5]
    LW = W.T @ L
    K = np.zeros((n, n))
    if r1qq.shape[1] == n1 and n1 > 0:
        for m in range(n1):
            for k in range(n1):
                K[m, k] += la[0] * r1qq[0, m, k] + la[1] * r1qq[1, m, k] + la[2] * r1qq[2, m, k]
    if r2qq.shape[1] == n2 and n2 > 0:
        for m in range(n2):
            for k in range(n2):
                K[n1 + m, n1 + k] -= la[0] * r2qq[0, m, k] + la[1] * r2qq[1, m, k] + la[2] * r2qq[2, m, k]
    # mixed: sum LW_jb A2q_lj,k A1q_lb,m
    P = np.zeros((3, 3, n2))                 # P[l, b, k] = sum_j LW_jb A2q_lj,k
    for l in range(3):
        for b in range(3):
            for k in range(n2):
                P[l, b, k] = LW[0, b] * A2q[l, 0, k] + LW[1, b] * A2q[l, 1, k] + LW[2, b] * A2q[l, 2, k]
    for m in range(n1):
        for k in range(n2):
            s = 0.0
            for l in range(3):
                for b in range(3):
                    s += P[l, b, k] * A1q[l, b, m]
            K[m, n1 + k] += s
            K[n1 + k, m] += s
    if A1qq.shape[2] == n1 and n1 > 0:
        _add_second_derivatives(K, A2 @ LW, A1qq, 0)        # (A2 LW)[l, b] = sum_j A2_lj LW_jb
    if A2qq.shape[2] == n2 and n2 > 0:
        _add_second_derivatives(K, A1 @ LW.T, A2qq, n1)     # (A1 LW^T)[l, j] = sum_b A1_lb LW_jb
    return K


@nb.njit(cache=True, nogil=True)
def _add_second_derivatives(K, B, Aqq, off):
    """K[off + m, off + k] += sum_lb B[l, b] Aqq[l, b, m, k]: a frame's second derivatives weighted."""
    n = Aqq.shape[2]
    for m in range(n):
        for k in range(n):
            s = 0.0
            for l in range(3):
                for b in range(3):
                    s += B[l, b] * Aqq[l, b, m, k]
            K[off + m, off + k] += s


class RigidConnection(Part):
    """Six constraints welding ``frame1`` to ``frame2`` in their reference relative pose."""

    name = "rigid connection"
    nla = 6

    def __init__(self, frame1, frame2, q1_ref: np.ndarray, q2_ref: np.ndarray, name: str | None = None):
        self.f1, self.f2 = frame1, frame2
        self.name = name or self.name
        r1, _, _, A1, _, _ = frame1.evaluate(q1_ref)
        r2, _, _, A2, _, _ = frame2.evaluate(q2_ref)
        if np.linalg.norm(r1 - r2) > 1e-9:
            gap = np.linalg.norm(r1 - r2)
            raise ValueError(f"{self.name}: the frames do not coincide in the reference ({gap:.3g} m)")
        self.W = np.linalg.inv(A2.T @ A1)
        n1, n2 = frame1.n, frame2.n
        self._n1 = n1
        self._specs = (*frame1.spec, *frame2.spec, self.W)
        rr, cc = np.meshgrid(np.arange(6), np.arange(n1 + n2), indexing="ij")
        self._pat_g = (rr.ravel(), cc.ravel())
        rr, cc = np.meshgrid(np.arange(n1 + n2), np.arange(n1 + n2), indexing="ij")
        self._pat_qq = (rr.ravel(), cc.ravel())

    def connections(self):
        return [(f.part, f.local) for f in (self.f1, self.f2) if f.part is not None]

    def _eval(self, q, second: bool = False):
        """Both frames at q, with second derivatives if ``second`` (only W_la_q needs them)."""
        n1 = self._n1
        return self.f1.evaluate(q[:n1], second), self.f2.evaluate(q[n1:], second)

    def corotation(self, q_ref, q):
        n1 = self._n1
        R = self.f1.rotation(q_ref[:n1], q[:n1])
        return NO_TRIPLES, NO_ROTATIONS, FIRST_TRIPLE, R[None]

    def _g_and_jacobian(self, q):
        """(g, dg/dq) at q in one compiled pass."""
        return _connection_at(np.ascontiguousarray(q, dtype=np.float64), self._n1, *self._specs)

    def g(self, t, q):
        return _connection_g(np.ascontiguousarray(q, dtype=np.float64), self._n1, *self._specs)

    def _g_q_dense(self, q):
        return self._g_and_jacobian(q)[1]

    def g_q(self, t, q):
        return self._pat_g[0], self._pat_g[1], self._g_q_dense(q).ravel()

    def W_la(self, t, q, la):
        return self._g_q_dense(q).T @ la

    def residual(self, t, q, u, a, la, load: float = 1.0):
        return _connection_residual(np.ascontiguousarray(q, dtype=np.float64),
                                    np.ascontiguousarray(la, dtype=np.float64), self._n1, *self._specs)

    def W_la_q(self, t, q, la):
        (r1, r1q, r1qq, A1, A1q, A1qq), (r2, r2q, r2qq, A2, A2q, A2qq) = self._eval(q, second=True)
        def c(x, empty):
            return empty if x is None else np.ascontiguousarray(x, dtype=np.float64)

        K = _connection_hessian(np.ascontiguousarray(la, dtype=np.float64), self.W,
                                c(r1qq, _NO_R_QQ), c(A1, None), c(A1q, None), c(A1qq, _NO_A_QQ),
                                c(r2qq, _NO_R_QQ), c(A2, None), c(A2q, None), c(A2qq, _NO_A_QQ))
        return self._pat_qq[0], self._pat_qq[1], K.ravel()

    def iteration_terms(self, t, q, u, a, la, cM, cK, cD, load=1.0, stress_q=None):
        """-cK d(g_q^T la)/dq as one compiled block, and g_q (the default without the zero terms)."""
        return [(*self.W_la_q(t, q, la), -cK)], self.g_q(t, q)


class PrescribedCoordinates(Part):
    """g = q[idx] - target: holds chosen coordinates of a part (the pulled-down, twisted bob).

    Its multipliers are the generalized forces needed to hold them: at a static equilibrium
    ``la = dV/dq[idx]`` (V the potential energy with the other coordinates relaxed).
    """

    name = "prescribed"

    def __init__(self, part: Part, local_indices, target):
        self.part = part
        self.local = np.asarray(local_indices, dtype=np.int64)
        self.nla = len(self.local)
        self.target = np.asarray(target, dtype=float).copy()
        self._pat = (np.arange(self.nla), np.arange(self.nla))

    def connections(self):
        return [(self.part, self.local)]

    def g(self, t, q):
        return q - self.target

    def g_q(self, t, q):
        return self._pat[0], self._pat[1], np.ones(self.nla)

    def W_la(self, t, q, la):
        return la.copy()
