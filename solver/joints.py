"""Frames on parts, the rigid connection between two frames, and prescribed coordinates.

A frame gives a point r(q) and a matrix A(q) = [a1 a2 a3] with first and second derivatives on
the coordinates it reads. For a beam's control point A = [d1 d2 d3] (linear in q); for the bob
r = r_S + A_IK p and A = A_IK (Cardan, nonlinear); a fixed frame reads nothing.

The rigid connection keeps both frames as they are in the reference configuration (notes, item 3):
``r1 - r2 = 0`` and the skew part of ``X = W A2^T A1`` vanishes, with ``W = (A2^T A1)^-1`` at the
reference, so X = I there exactly even though the beam's directors are only weakly orthonormal.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .rigid_body import RigidBodyCardan, body_point, cardan_derivatives, cardan_matrix
from .system import Part


class BeamNodeFrame:
    """The control point ``node`` of a beam (its value at xi = 0 or 1 for an open knot vector)."""

    def __init__(self, beam, node: int):
        self.part, self.local = beam, beam.node_dofs(node)
        self.n = 12
        self.r_q = np.zeros((3, 12))
        self.r_q[:, 0:3] = np.eye(3)
        self.A_q = np.zeros((3, 3, 12))
        for i in range(3):
            for x in range(3):
                self.A_q[x, i, 3 + 3 * i + x] = 1.0

    def evaluate(self, q, second: bool = False):
        """r, r_q, r_qq, A, A_q, A_qq (None for vanishing second derivatives, and for all of them
        unless ``second``)."""
        return q[0:3], self.r_q, None, q[3:12].reshape(3, 3).T, self.A_q, None

    def rotation(self, q_ref, q):
        return self.part.node_rotations(q_ref, q)[0]


class BodyFrame:
    """A point fixed in a rigid body at body-frame offset ``p`` from its centre of mass."""

    def __init__(self, body: RigidBodyCardan, p=(0.0, 0.0, 0.0)):
        self.part, self.local = body, np.arange(6)
        self.p = np.asarray(p, dtype=float)
        self.n = 6

    def evaluate(self, q, second: bool = False):
        r, r_q, A, A_q = body_point(np.ascontiguousarray(q, dtype=np.float64), self.p)
        if not second:
            return r, r_q, None, A, A_q, None
        A_tt = cardan_derivatives(q[3:6])[2]
        r_qq = np.zeros((3, 6, 6))
        r_qq[:, 3:, 3:] = np.tensordot(A_tt, self.p, axes=([1], [0]))
        A_qq = np.zeros((3, 3, 6, 6))
        A_qq[:, :, 3:, 3:] = A_tt
        return r, r_q, r_qq, A, A_q, A_qq

    def rotation(self, q_ref, q):
        return cardan_matrix(q[3:6]) @ cardan_matrix(q_ref[3:6]).T


class FixedFrame:
    """A frame fixed in space (the clamp)."""

    part = None
    local = np.zeros(0, dtype=np.int64)
    n = 0

    def __init__(self, r, A):
        self.r, self.A = np.asarray(r, float), np.asarray(A, float)

    def evaluate(self, q, second: bool = False):
        return self.r, np.zeros((3, 0)), None, self.A, np.zeros((3, 3, 0)), None

    def rotation(self, q_ref, q):
        return np.eye(3)


def _skew_adjoint(la):
    """Lambda with sum_ab Lambda_ab X_ab = la . skew_rows(X), skew_rows(X) = [X32 - X23, X13 - X31, X21 - X12]."""
    L = np.zeros((3, 3))
    L[2, 1], L[1, 2] = la[0], -la[0]
    L[0, 2], L[2, 0] = la[1], -la[1]
    L[1, 0], L[0, 1] = la[2], -la[2]
    return L


@nb.njit(cache=True, nogil=True)
def _connection(r1, r1q, A1, A1q, r2, r2q, A2, A2q, W):
    """g = (r1 - r2, skew_rows(W A2^T A1)) and dg/dq (6, n1 + n2), frame 1's coordinates first, with
    skew_rows(X) = [X32 - X23, X13 - X31, X21 - X12] (1-based)."""
    n1, n2 = r1q.shape[1], r2q.shape[1]
    WA2T = W @ A2.T
    X = WA2T @ A1
    g = np.empty(6)
    for i in range(3):
        g[i] = r1[i] - r2[i]
    g[3], g[4], g[5] = X[2, 1] - X[1, 2], X[0, 2] - X[2, 0], X[1, 0] - X[0, 1]
    G = np.zeros((6, n1 + n2))
    G[:3, :n1] = r1q
    G[:3, n1:] = -r2q
    G[3:] = _rotation_rows(WA2T, A1q, W, A2q, A1)
    return g, G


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
            raise ValueError(f"{self.name}: the frames do not coincide in the reference ({np.linalg.norm(r1 - r2):.3g} m)")
        self.W = np.linalg.inv(A2.T @ A1)
        n1, n2 = frame1.n, frame2.n
        self._n1 = n1
        rr, cc = np.meshgrid(np.arange(6), np.arange(n1 + n2), indexing="ij")
        self._pat_g = (rr.ravel(), cc.ravel())
        rr, cc = np.meshgrid(np.arange(n1 + n2), np.arange(n1 + n2), indexing="ij")
        self._pat_qq = (rr.ravel(), cc.ravel())

    def assembler_callback(self):
        parts = []
        for f in (self.f1, self.f2):
            if f.part is not None:
                parts.append(f.part.my_qDOF[f.local])
        self.qDOF = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def _eval(self, q, second: bool = False):
        """Both frames at q, with second derivatives if ``second`` (only W_la_q needs them)."""
        n1 = self._n1
        return self.f1.evaluate(q[:n1], second), self.f2.evaluate(q[n1:], second)

    def corotation(self, q_ref, q):
        n1 = self._n1
        R = self.f1.rotation(q_ref[:n1], q[:n1])
        return np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3, 3)), np.array([[0, 1, 2]]), R[None]

    def _g_and_jacobian(self, q):
        """(g, dg/dq) at q, kept for the last q: the residual asks for g and g_q^T la at the same q."""
        key = q.tobytes()                  # (18 numbers: cheaper to compare than np.array_equal)
        cache = getattr(self, "_cache_gG", None)
        if cache is not None and cache[0] == key:
            return cache[1]
        (r1, r1q, _, A1, A1q, _), (r2, r2q, _, A2, A2q, _) = self._eval(q)
        c = np.ascontiguousarray
        g, G = _connection(c(r1, dtype=float), c(r1q, dtype=float), c(A1, dtype=float), c(A1q, dtype=float),
                           c(r2, dtype=float), c(r2q, dtype=float), c(A2, dtype=float), c(A2q, dtype=float), self.W)
        self._cache_gG = (key, (g, G))
        return g, G

    def g(self, t, q):
        return self._g_and_jacobian(q)[0]

    def _g_q_dense(self, q):
        return self._g_and_jacobian(q)[1]

    def g_q(self, t, q):
        return self._pat_g[0], self._pat_g[1], self._g_q_dense(q).ravel()

    def W_la(self, t, q, la):
        return self._g_q_dense(q).T @ la

    def residual(self, t, q, u, a, la, load: float = 1.0):
        g, G = self._g_and_jacobian(q)
        return -(G.T @ la), g

    def W_la_q(self, t, q, la):
        (r1, r1q, r1qq, A1, A1q, A1qq), (r2, r2q, r2qq, A2, A2q, A2qq) = self._eval(q, second=True)
        n1, n = self._n1, len(q)
        K = np.zeros((n, n))
        lp, L = la[:3], _skew_adjoint(la[3:])
        if r1qq is not None:
            K[:n1, :n1] += np.einsum("i,imn->mn", lp, r1qq)
        if r2qq is not None:
            K[n1:, n1:] -= np.einsum("i,imn->mn", lp, r2qq)
        # X = W A2^T A1; sum_ab L_ab X_ab = tr(L^T W A2^T A1)
        LW = self.W.T @ L                                    # (LW)_jb = sum_a W_aj L_ab
        # mixed: d/dq1 d/dq2: sum L_ab W_aj A2q_lj,n A1q_lb,m
        K12 = np.einsum("jb,ljn,lbm->mn", LW, A2q, A1q)
        K[:n1, n1:] += K12
        K[n1:, :n1] += K12.T
        if A1qq is not None:
            K[:n1, :n1] += np.einsum("jb,lj,lbmn->mn", LW, A2, A1qq)
        if A2qq is not None:
            K[n1:, n1:] += np.einsum("jb,ljmn,lb->mn", LW, A2qq, A1)
        return self._pat_qq[0], self._pat_qq[1], K.ravel()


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

    def assembler_callback(self):
        self.qDOF = self.part.my_qDOF[self.local]

    def g(self, t, q):
        return q - self.target

    def g_q(self, t, q):
        return self._pat[0], self._pat[1], np.ones(self.nla)

    def W_la(self, t, q, la):
        return la.copy()
