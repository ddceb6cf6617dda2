"""Reference configurations: least-squares B-spline fits of a curve and its frame (paper, after
eq. (1)), projected onto the weak orthonormality constraints (eq. (4)) so the reference is exact.

>>> from wilberviz.solver.discretization.bspline import Mesh
>>> mesh = Mesh(8)
>>> Q, rep = fit_reference(mesh, straight_line(1.0))
>>> rep.centreline_error < 1e-12 and rep.constraint_residual < 1e-12
True
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..discretization.bspline import Mesh
from ._beam_kernels import ortho_constraints
from .beam import CrossSection, DirectorBeam
from .fit_report import FitReport

CurveFrame = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def helix(radius: float, coils: float, height: float) -> CurveFrame:
    """Helix (1) with rise ``height`` over xi in [0, 1] and its Serret-Frenet frame.

    Returns a function xi -> (r (n, 3), D (n, 3, 3)) with D[:, :, 0..2] = tangent, principal
    normal (towards the axis), binormal.
    """

    def f(xi):
        xi = np.asarray(xi, dtype=float)
        phi = 2 * np.pi * coils * xi
        dphi = 2 * np.pi * coils
        c, s = np.cos(phi), np.sin(phi)
        r = np.stack([radius * c, radius * s, height * xi], axis=-1)
        S = np.hypot(radius * dphi, height)
        T = np.stack([-radius * dphi * s, radius * dphi * c, np.full_like(xi, height)], axis=-1) / S
        N = np.stack([-c, -s, np.zeros_like(xi)], axis=-1)
        B = np.stack([height * s, -height * c, np.full_like(xi, radius * dphi)], axis=-1) / S
        return r, np.stack([T, N, B], axis=-1)

    return f


def straight_line(length: float) -> CurveFrame:
    """A straight beam along e1 with directors (e1, e2, e3)."""

    def f(xi):
        xi = np.asarray(xi, dtype=float)
        r = np.zeros((len(xi), 3))
        r[:, 0] = length * xi
        return r, np.broadcast_to(np.eye(3), (len(xi), 3, 3)).copy()

    return f


def project_directors(mesh: Mesh, Q: np.ndarray, tol: float = 1e-14, max_iter: int = 20) -> tuple[np.ndarray, int]:
    """Nearest director control points (least squares) that satisfy the weak constraints (4)."""
    beam = DirectorBeam(mesh, CrossSection.circular(1e-3, 1.0, 1.0, 1.0), Q)
    q_fit = beam.q0.copy()
    q = q_fit.copy()
    la = np.zeros(beam.nla)
    nq = beam.nq
    for it in range(1, max_iter + 1):
        g = beam.g(0, q)
        r_obj = (q - q_fit) + beam.W_la(0, q, la)
        if np.abs(g).max() < tol and np.abs(r_obj).max() < 1e-12:
            return q.reshape(Q.shape), it - 1
        rr, cc, vv = beam.g_q(0, q)
        G = sp.csr_matrix((vv, (rr, cc)), shape=(beam.nla, nq))
        rr, cc, vv = beam.W_la_q(0, q, la)
        H = sp.eye(nq) + sp.csr_matrix((vv, (rr, cc)), shape=(nq, nq))
        Kkt = sp.bmat([[H, G.T], [G, None]], format="csc")
        dx = spla.spsolve(Kkt, -np.r_[r_obj, g])
        q += dx[:nq]
        la += dx[nq:]
    g = beam.g(0, q)
    if np.abs(g).max() > 1e-11:
        raise RuntimeError(f"director projection did not converge: max |g| = {np.abs(g).max():.3g}")
    return q.reshape(Q.shape), max_iter


def fit_reference(mesh: Mesh, curve: CurveFrame, samples_per_element: int = 10) -> tuple[np.ndarray, FitReport]:
    """Control points (nbasis, 12) = [r, d1, d2, d3] fitted by least squares, then projected."""
    xi = np.linspace(0.0, 1.0, mesh.elements * samples_per_element + 1)
    r_s, D_s = curve(xi)
    Q = np.zeros((mesh.nbasis, 12))
    Q[:, 0:3] = mesh.fit(xi, r_s)
    for i in range(3):
        Q[:, 3 + 3 * i: 6 + 3 * i] = mesh.fit(xi, D_s[:, :, i])
    Q, iters = project_directors(mesh, Q)
    # errors on a finer, shifted sampling
    xf = np.linspace(0.0, 1.0, mesh.elements * 4 * samples_per_element + 1)
    r_f, D_f = curve(xf)
    vals = mesh.evaluate(Q, xf)
    e_r = np.linalg.norm(vals[:, 0:3] - r_f, axis=1).max()
    e_d = max(np.linalg.norm(vals[:, 3 + 3 * i:6 + 3 * i] - D_f[:, :, i], axis=1).max() for i in range(3))
    eldof = (12 * mesh.elnodes[:, :, None] + np.arange(12)).reshape(mesh.elements, -1)
    g = ortho_constraints(np.ascontiguousarray(Q.ravel()), eldof, mesh.N, mesh.w, 6 * mesh.nbasis)
    return Q, FitReport(float(e_r), float(e_d), float(np.abs(g).max()), iters)
