"""Uniform open B-spline bases on [0, 1]: knots, element-wise Gauss-point tables, least squares.

The basis functions are evaluated by the Cox-de Boor recursion (Piegl & Tiller, *The NURBS Book*,
algorithm A2.2), and arranged per element for the compiled kernels, computed once. (scipy's
``BSpline.design_matrix`` gives the same matrix, but importing its module - with scipy.special -
cost every command that builds a model 0.2-0.5 s: ``tests/test_bspline.py`` compares the two.)

>>> mesh = Mesh(elements=4, degree=3)
>>> mesh.nbasis
7
>>> bool(np.allclose(mesh.N.sum(axis=-1), 1.0))     # partition of unity
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def open_uniform_knots(elements: int, degree: int) -> np.ndarray:
    """Open (clamped) uniform knot vector of ``elements`` spans on [0, 1]."""
    inner = np.linspace(0.0, 1.0, elements + 1)
    return np.concatenate([np.zeros(degree), inner, np.ones(degree)])


def basis(knots: np.ndarray, degree: int, x: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Dense matrix B[i, a] = d^k N_a / dx^k (x_i) of all basis functions, k = ``derivative``.

    Derivatives follow from the degree p-1 basis on the inner knots,
    N'_{a,p} = p/(t_{a+p}-t_a) N_{a,p-1} - p/(t_{a+p+1}-t_{a+1}) N_{a+1,p-1}.
    """
    x = np.clip(np.asarray(x, dtype=float), knots[0], knots[-1])
    n = len(knots) - degree - 1
    if derivative == 0:
        return _design_matrix(knots, degree, x)
    # coefficient map from N_{., p} to N_{., p-1} on knots[1:-1]
    lower = basis(knots[1:-1], degree - 1, x, derivative - 1)
    diff = np.zeros((n - 1, n))
    for a in range(n - 1):
        span = knots[a + degree + 1] - knots[a + 1]
        if span > 0:
            diff[a, a + 1] = degree / span
            diff[a, a] = -degree / span
    return lower @ diff


def _design_matrix(knots: np.ndarray, degree: int, x: np.ndarray) -> np.ndarray:
    """B[i, a] = N_{a,p}(x_i) by the Cox-de Boor recursion, all points at once.

    x_i lies in the span [t_k, t_{k+1}) with p <= k < n (the last span closed at its right end),
    where only N_{k-p}, ..., N_k are nonzero; they follow from N_{k,0} = 1 in p rounds of
    N_{., j} from N_{., j-1} (Piegl & Tiller, A2.2).
    """
    t, p = knots, degree
    n = len(t) - p - 1
    k = np.clip(np.searchsorted(t, x, side="right") - 1, p, n - 1)
    N = np.zeros((len(x), p + 1))
    N[:, 0] = 1.0
    left = np.zeros((len(x), p + 1))
    right = np.zeros((len(x), p + 1))
    for j in range(1, p + 1):
        left[:, j] = x - t[k + 1 - j]
        right[:, j] = t[k + j] - x
        saved = np.zeros(len(x))
        for r in range(j):
            temp = N[:, r] / (right[:, r + 1] + left[:, j - r])
            N[:, r] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        N[:, j] = saved
    B = np.zeros((len(x), n))
    B[np.arange(len(x))[:, None], k[:, None] - p + np.arange(p + 1)[None, :]] = N
    return B


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


@dataclass
class Quadrature:
    """Element-wise quadrature tables: ``xi[e, g]``, weights ``w[e, g]`` (in xi, zero for padding),
    values ``N[e, g, a]`` and xi-derivatives ``dN[e, g, a]`` of the p+1 functions active on element e."""

    xi: np.ndarray
    w: np.ndarray
    N: np.ndarray
    dN: np.ndarray

    @property
    def points(self) -> int:
        return self.w.shape[1]


@dataclass
class Mesh:
    """Element tables of a uniform open B-spline basis: what the kernels need, built once.

    Attributes: ``knots``; ``nbasis`` control points; ``elnodes[e]`` the p+1 basis indices active on
    element e; ``quadrature`` the (p+1)-point Gauss rule, whose tables are also ``xi``, ``w``, ``N``
    and ``dN``.
    """

    elements: int
    degree: int = 3
    gauss_points: int | None = None

    def __post_init__(self) -> None:
        p, ne = self.degree, self.elements
        self.gauss_points = self.gauss_points or p + 1
        self.knots = open_uniform_knots(ne, p)
        self.nbasis = ne + p
        self.elnodes = np.arange(ne)[:, None] + np.arange(p + 1)[None, :]
        self.quadrature = self.rule(np.full(ne, self.gauss_points))
        q = self.quadrature
        self.xi, self.w, self.N, self.dN = q.xi, q.w, q.N, q.dN

    def rule(self, points: np.ndarray) -> Quadrature:
        """Gauss-Legendre with ``points[e]`` points on element e (tables padded with zero weights)."""
        ne, p = self.elements, self.degree
        ng = int(points.max())
        h = 1.0 / ne
        xi = np.zeros((ne, ng))
        w = np.zeros((ne, ng))
        for n in np.unique(points):
            gx, gw = gauss_legendre(int(n))
            els = np.flatnonzero(points == n)
            xi[els, :n] = (els[:, None] + gx[None, :]) * h
            xi[els, n:] = xi[els, :1]
            w[els, :n] = gw * h
        flat = xi.ravel()
        B0 = basis(self.knots, p, flat)
        B1 = basis(self.knots, p, flat, 1)
        cols = self.elnodes[np.repeat(np.arange(ne), ng)]
        idx = np.arange(ne * ng)[:, None]
        N = np.ascontiguousarray(B0[idx, cols].reshape(ne, ng, p + 1))
        dN = np.ascontiguousarray(B1[idx, cols].reshape(ne, ng, p + 1))
        return Quadrature(xi, w, N, dN)

    def reduced_rule(self) -> Quadrature:
        """One Gauss point per element plus p - 1 more shared by the two end elements.

        That is nbasis - 1 points: as many as the coefficients of a derivative r' of the spline, so
        strains of r' sampled there have no spurious (hourglass) modes, yet impose only about one
        condition per control point and field: used for the axial and shear strains, it keeps the
        Timoshenko beam free of membrane and shear locking (see :mod:`wilberviz.solver.parts.beam`).
        """
        ne, extra = self.elements, self.degree - 1
        points = np.ones(ne, dtype=int)
        points[0] += (extra + 1) // 2
        points[-1] += extra // 2
        if ne == 1:
            points[0] = 1 + extra
        return self.rule(points)

    def evaluate(self, coeffs: np.ndarray, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Values (or derivatives) at ``x`` of the spline with control points ``coeffs`` (nbasis, ...)."""
        B = basis(self.knots, self.degree, x, derivative)
        return np.tensordot(B, coeffs, axes=(1, 0))

    def fit(self, x: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Least-squares control points for samples ``values[i]`` at ``x[i]`` (paper, ref. [3])."""
        B = basis(self.knots, self.degree, x)
        coeffs, *_ = np.linalg.lstsq(B, values.reshape(len(x), -1), rcond=None)
        return coeffs.reshape((self.nbasis,) + values.shape[1:])
