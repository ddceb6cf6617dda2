"""Sparse LU for the integrator's Newton matrices: LAPACK band LU in a bandwidth-reducing order.

A beam discretized along its length gives a banded Newton matrix once its unknowns (coordinates and
multipliers alike) are ordered along the beam. :func:`band_ordering` finds such an order from the
sparsity pattern alone (reverse Cuthill-McKee, then a few sweeps that place every unknown at the mean
position of its neighbours, which interleaves the multipliers with the coordinates they constrain);
:class:`BandLU` computes it once per pattern and factors every matrix of that pattern with LAPACK's
``dgbtrf`` (partial pivoting), several times faster than SuperLU on the same matrix (the figures:
docs/performance.md#why-these-linear-solvers). Matrices whose band would be much larger than their
nonzeros fall back to SuperLU in the same order.

Single precision (``factor(J, single=True)``): the band is factored in float32 (``sgbtrf``) and solved
in float32 (``sgbtrs``), which reads half the memory - at the pendulum's size the float64 band is 4 MB,
and a solve is bound by reading it - and factors faster. This is for the solves of a simplified
Newton iteration, whose residual stays in double precision: the rounding is one more small error of
the iteration matrix, which changes the contraction, not the converged solution. The first solve after
each factorization checks it with one step of iterative refinement (residual in float64): if the
correction exceeds ``single_tolerance`` of the solution (max norm weighted by ``weights``), J is
factored again in double precision for the rest of its solves. The default 0.05 adds at most about
that much to the iteration's contraction, against the 0.8 at which the integrator refreshes its
matrix (the correction at the pendulum's matrix: docs/performance.md#why-these-linear-solvers).
"""

from __future__ import annotations

import ctypes

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import cython_lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee


def _lapack_function(name: str, *argtypes):
    """A routine of SciPy's own LAPACK, called through ctypes (in place, no wrapper copies; the call
    releases the GIL, so other threads - the app's GUI - keep running meanwhile)."""
    capsule = cython_lapack.__pyx_capi__[name]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype, get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    return ctypes.CFUNCTYPE(None, *argtypes)(get_pointer(capsule, get_name(capsule)))


_INT = ctypes.POINTER(ctypes.c_int)
_GBTRF_ARGS = (_INT, _INT, _INT, _INT, ctypes.c_void_p, _INT, ctypes.c_void_p, _INT)
_gbtrf = {np.dtype(np.float64): _lapack_function("dgbtrf", *_GBTRF_ARGS),
          np.dtype(np.float32): _lapack_function("sgbtrf", *_GBTRF_ARGS)}


def _band_factor(ab: np.ndarray, kl: int, ku: int) -> tuple[np.ndarray, int]:
    """LAPACK dgbtrf (sgbtrf for float32) in place on the Fortran-ordered band array ``ab``; (LAPACK's
    1-based pivots, info)."""
    ldab, n = ab.shape
    piv = np.zeros(n, dtype=np.int32)
    c = ctypes.c_int
    info = c(0)
    _gbtrf[ab.dtype](ctypes.byref(c(n)), ctypes.byref(c(n)), ctypes.byref(c(kl)), ctypes.byref(c(ku)),
                     ab.ctypes.data, ctypes.byref(c(ldab)), piv.ctypes.data, ctypes.byref(info))
    return piv, info.value


_GBTRS_ARGS = (ctypes.c_char_p, _INT, _INT, _INT, _INT, ctypes.c_void_p, _INT, ctypes.c_void_p, ctypes.c_void_p,
               _INT, _INT)
_gbtrs = {np.dtype(np.float64): _lapack_function("dgbtrs", *_GBTRS_ARGS),
          np.dtype(np.float32): _lapack_function("sgbtrs", *_GBTRS_ARGS)}


def _band_solve(ab: np.ndarray, kl: int, ku: int, piv: np.ndarray, b: np.ndarray) -> None:
    """LAPACK dgbtrs (sgbtrs for float32 ``ab`` and ``b``) in place on ``b`` with the factors of
    :func:`_band_factor` (GIL released)."""
    assert ab.dtype == b.dtype
    ldab, n = ab.shape
    c = ctypes.c_int
    info = c(0)
    _gbtrs[ab.dtype](b"N", ctypes.byref(c(n)), ctypes.byref(c(kl)), ctypes.byref(c(ku)), ctypes.byref(c(1)),
                     ab.ctypes.data, ctypes.byref(c(ldab)), piv.ctypes.data, b.ctypes.data, ctypes.byref(c(n)),
                     ctypes.byref(info))


@nb.njit(cache=True, nogil=True)
def _to_band(flat, dest, data):
    """flat[:] = 0, then flat[dest] = data: the matrix's values into LAPACK band storage."""
    flat[:] = 0.0
    for k in range(dest.shape[0]):
        flat[dest[k]] = data[k]


_blas_limited = False


@nb.njit(cache=True, nogil=True)
def rotate_triples(x, triples, R, transpose):
    """y = x with each index triple's entries turned by its R (by R^T if ``transpose``)."""
    y = x.copy()
    for k in range(triples.shape[0]):
        i0, i1, i2 = triples[k, 0], triples[k, 1], triples[k, 2]
        v0, v1, v2 = x[i0], x[i1], x[i2]
        Rk = R[k]
        if transpose:
            y[i0] = Rk[0, 0] * v0 + Rk[1, 0] * v1 + Rk[2, 0] * v2
            y[i1] = Rk[0, 1] * v0 + Rk[1, 1] * v1 + Rk[2, 1] * v2
            y[i2] = Rk[0, 2] * v0 + Rk[1, 2] * v1 + Rk[2, 2] * v2
        else:
            y[i0] = Rk[0, 0] * v0 + Rk[0, 1] * v1 + Rk[0, 2] * v2
            y[i1] = Rk[1, 0] * v0 + Rk[1, 1] * v1 + Rk[1, 2] * v2
            y[i2] = Rk[2, 0] * v0 + Rk[2, 1] * v1 + Rk[2, 2] * v2
    return y


def single_threaded_blas() -> None:
    """Limit the OpenBLAS libraries loaded in this process (SciPy's, whose LAPACK factors here, and
    NumPy's) to one thread each, once.

    The band factorization and solves gain nothing from a second BLAS thread at this size
    (docs/performance.md#why-these-linear-solvers), and the second thread spins on the core the app's
    GUI and server threads need. Linux only (the libraries are found in /proc/self/maps); elsewhere it
    does nothing.
    """
    global _blas_limited
    if _blas_limited:
        return
    _blas_limited = True
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line and "/" in line}
    except OSError:
        return
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                     "openblas_set_num_threads64_", "openblas_set_num_threads"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes, fn.restype = [ctypes.c_int], None
                fn(1)
                break


def bandwidths(pattern: sp.spmatrix, perm: np.ndarray) -> tuple[int, int]:
    """(kl, ku) of ``pattern[perm][:, perm]``.

    >>> bandwidths(sp.csr_matrix(np.array([[1, 1, 0], [0, 1, 0], [1, 0, 1]])), np.arange(3))
    (2, 1)
    """
    inv = np.empty(len(perm), dtype=np.int64)
    inv[perm] = np.arange(len(perm))
    c = sp.coo_matrix(pattern)
    d = inv[c.col] - inv[c.row]
    return (int(max(0, -d.min())), int(max(0, d.max()))) if len(d) else (0, 0)


def band_ordering(pattern: sp.spmatrix, sweeps: int = 4) -> np.ndarray:
    """A permutation p with a narrow band of ``pattern[p][:, p]`` (square, any values).

    >>> A = sp.csr_matrix(np.array([[1, 0, 1], [0, 1, 1], [1, 1, 1]]))
    >>> sorted(bandwidths(A, band_ordering(A)))
    [1, 1]
    """
    n = pattern.shape[0]
    A = sp.csr_matrix(pattern, dtype=float, copy=True)
    A.data[:] = 1.0
    A = (A + A.T).tocsr()
    A.data[:] = 1.0
    best = reverse_cuthill_mckee(A, symmetric_mode=True).astype(np.int64)
    best_bw = max(bandwidths(A, best))
    deg = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1.0)
    pos = np.empty(n)
    pos[best] = np.arange(n)
    for _ in range(sweeps):
        order = np.argsort(A @ pos / deg, kind="stable")
        pos[order] = np.arange(n)
        bw = max(bandwidths(A, order))
        if bw < best_bw:
            best, best_bw = order, bw
    return best


def checked_first_solve(x, b, J, solve, weights, tolerance, refactor_double):
    """The check of a single-precision factorization's first solve x of J x = b: one step of iterative
    refinement with the residual in float64. Returns ``(x + dx, e, True)`` if the relative correction
    e = |w dx| / |w x| (max norms weighted by ``weights``) is within ``tolerance``; otherwise J is
    factored again by ``refactor_double()`` and ``(solve(b), e, False)`` is returned.

    >>> J = sp.csc_matrix(np.diag([2.0, 4.0]))
    >>> checked_first_solve(np.array([0.5, 0.25]), np.ones(2), J, lambda r: r / [2.0, 4.0], None, 0.05, None)
    (array([0.5 , 0.25]), 0.0, True)
    """
    dx = solve(b - J @ x)
    w = 1.0 if weights is None else weights
    scale, err = np.abs(w * x).max(), np.abs(w * dx).max()
    e = float(err / scale) if scale > 0 else (0.0 if err == 0 else np.inf)
    if e <= tolerance:                       # (False for NaN)
        return x + dx, e, True
    refactor_double()
    return solve(b), e, False


class PatternLU:
    """What both LUs of the iteration matrix share: the matrices come with one sparsity pattern (the
    ordering and storage map are rebuilt by ``_prepare`` only when it changes), and after a float32
    factorization the first solve is checked by :func:`checked_first_solve` in the caller's
    ``weights``."""

    def __init__(self, weights: np.ndarray | None = None, single_tolerance: float = 0.05):
        single_threaded_blas()         # a second BLAS thread would spin on the app's GUI core
        self.weights = weights
        self.single_tolerance = single_tolerance
        self._indptr = self._indices = None
        self._seen = None              # the index array of the last matrix (assemblers reuse theirs)
        self._J = None
        self._check = False            # the next solve checks the float32 factors
        self._single = False           # the solves of the current factorization use float32 factors
        self._single_error = np.nan    # their refinement check's relative correction (NaN: none)

    @property
    def solving_in_single(self) -> bool:
        """The solves of the current factorization use float32 factors."""
        return self._single

    @property
    def single_error(self) -> float:
        """The refinement check's relative correction of the current float32 factors (NaN: none yet)."""
        return self._single_error

    def _prepare(self, J: sp.csc_matrix) -> None:
        raise NotImplementedError

    def _same_pattern(self, J: sp.csc_matrix) -> bool:
        if self._indptr is None:
            return False
        if J.indices is self._seen:
            return True
        return (len(J.indptr) == len(self._indptr) and J.nnz == len(self._indices)
                and np.array_equal(J.indptr, self._indptr) and np.array_equal(J.indices, self._indices))

    def _take(self, J: sp.spmatrix) -> sp.csc_matrix:
        """J as CSC with sorted indices, its pattern prepared, the float32 state reset."""
        if not (sp.issparse(J) and J.format == "csc"):
            J = sp.csc_matrix(J)
        if J.indices is not self._seen:
            J.sort_indices()
        if not self._same_pattern(J):
            self._prepare(J)
        self._seen = J.indices
        self._J = J
        self._single, self._single_error, self._check = False, np.nan, False
        return J

    def _checked(self, x: np.ndarray, b: np.ndarray, solve, refactor_double) -> np.ndarray:
        """x, or after a float32 factorization's first solve its checked refinement (which may factor
        J again in double precision by ``refactor_double()``)."""
        if self._check:
            self._check = False
            x, self._single_error, self._single = checked_first_solve(
                x, b, self._J, solve, self.weights, self.single_tolerance, refactor_double)
        return x


class BandLU(PatternLU):
    """LU of sparse matrices that share one pattern: ``factor(J)`` then ``solve(b)``.

    The ordering, the band widths and the map from ``J.data`` (CSC, sorted indices) into LAPACK band
    storage are rebuilt only when the pattern changes. A singular matrix raises RuntimeError. The
    first BandLU limits the process's OpenBLAS to one thread (:func:`single_threaded_blas`).

    >>> A = sp.csc_matrix(np.array([[4.0, 1, 0], [1, 3, 0], [0, 0, 2]]))
    >>> lu = BandLU(); lu.factor(A); np.allclose(A @ lu.solve(np.ones(3)), 1)
    True
    >>> lu.factor(A, single=True); x = lu.solve(np.ones(3)); x = lu.solve(np.ones(3)); lu.solving_in_single
    True
    >>> bool(np.abs(A @ x - 1).max() < 1e-6)
    True
    """

    max_band_fill = 8.0      # band storage at most this many times the nonzeros, else SuperLU

    def __init__(self, weights: np.ndarray | None = None, single_tolerance: float = 0.05):
        super().__init__(weights, single_tolerance)
        self._flat32 = None

    def _prepare(self, J: sp.csc_matrix) -> None:
        n = J.shape[0]
        perm = band_ordering(J)
        kl, ku = bandwidths(J, perm)
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        cols = np.repeat(np.arange(n), np.diff(J.indptr))
        i, j = inv[J.indices], inv[cols]              # permuted row and column of every stored value
        ldab = 2 * kl + ku + 1
        self.banded = ldab * n <= self.max_band_fill * max(J.nnz, 1)
        if self.banded:
            self._dest = (kl + ku + i - j) + j * ldab    # Fortran-order offset in the (ldab, n) array
        else:
            tagged = sp.csc_matrix((np.arange(1, J.nnz + 1, dtype=float), (i, j)), shape=J.shape)
            tagged.sort_indices()
            self._gather = tagged.data.astype(np.int64) - 1
            self._p_indices, self._p_indptr = tagged.indices, tagged.indptr
        self.perm, self.kl, self.ku, self._ldab, self._n = perm, kl, ku, ldab, n
        self._flat = np.zeros(ldab * n) if self.banded else None
        self._flat32 = None
        self._indptr, self._indices = J.indptr.copy(), J.indices.copy()

    def factor(self, J: sp.spmatrix, single: bool = False) -> None:
        """Factor J (see the class docstring); ``single``: in float32 where its check passes (module
        docstring)."""
        J = self._take(J)
        if not self.banded:
            Jp = sp.csc_matrix((J.data[self._gather], self._p_indices, self._p_indptr), shape=J.shape)
            self._lu = spla.splu(Jp, permc_spec="NATURAL", diag_pivot_thresh=0.1)
            return
        if single:
            if self._flat32 is None:
                self._flat32 = np.zeros(self._ldab * self._n, dtype=np.float32)
            if self._band_factor_from(self._flat32, J, raise_singular=False):
                self._single = self._check = True
                return
        self._band_factor_from(self._flat, J)

    def _band_factor_from(self, flat: np.ndarray, J: sp.csc_matrix, raise_singular: bool = True) -> bool:
        """J's values into the band array ``flat`` (its dtype: float64 or float32), factored in place."""
        _to_band(flat, self._dest, np.ascontiguousarray(J.data, dtype=np.float64))
        ab = flat.reshape(self._n, self._ldab).T    # (ldab, n), Fortran-contiguous, factored in place
        piv, info = _band_factor(ab, self.kl, self.ku)
        if info > 0:
            if raise_singular:
                raise RuntimeError(f"Factor is exactly singular (pivot {info})")
            return False
        self._lu = (ab, piv)
        return True

    def _band_solve_perm(self, b: np.ndarray) -> np.ndarray:
        ab, piv = self._lu
        y = b[self.perm].astype(ab.dtype)
        _band_solve(ab, self.kl, self.ku, piv, y)
        x = np.empty_like(b)
        x[self.perm] = y
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        if not self.banded:
            x = np.empty_like(b)
            x[self.perm] = self._lu.solve(b[self.perm])
            return x
        return self._checked(self._band_solve_perm(b), b, self._band_solve_perm,
                             lambda: self._band_factor_from(self._flat, self._J))
