"""Sparse assembly with index maps computed once (scikit-fem style).

A block is ``(rows, cols, vals, rowmap, colmap)``: local triplets and the maps from local to global
indices, and optionally a coefficient. While the ``rows``/``cols`` arrays are the same objects as in
the previous call, the global pattern and the scatter map are reused: only a compiled scatter runs,
and the matrices returned share one (read-only) index structure.

>>> a = Assembler((2, 2))
>>> r = np.array([0, 1, 1]); c = np.array([0, 1, 1]); m = np.arange(2)
>>> a([(r, c, np.array([1.0, 2.0, 3.0]), m, m)]).toarray()
array([[1., 0.],
       [0., 5.]])
"""

from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp


@nb.njit(cache=True, nogil=True)
def _scatter_add(data, dest, vals, coef):
    for k in range(dest.shape[0]):
        data[dest[k]] += coef * vals[k]


@nb.njit(cache=True, nogil=True)
def _scatter_add2(data, dest, v1, c1, v2, c2):
    for k in range(dest.shape[0]):
        data[dest[k]] += c1 * v1[k] + c2 * v2[k]


@nb.njit(cache=True, nogil=True)
def _scatter_add3(data, dest, v1, c1, v2, c2, v3, c3):
    for k in range(dest.shape[0]):
        data[dest[k]] += c1 * v1[k] + c2 * v2[k] + c3 * v3[k]


def _scatter_group(data, dest, terms) -> None:
    """data[dest] += sum of coef * vals over ``terms``, in one pass for up to three terms."""
    while terms:
        head, terms = terms[:3], terms[3:]
        args = [x for vc in head for x in vc]
        (_scatter_add, _scatter_add2, _scatter_add3)[len(head) - 1](data, dest, *args)


class Assembler:
    """Sums triplet blocks into a CSR (or, with ``fmt="csc"``, CSC) matrix of fixed ``shape``.

    A block may carry a sixth entry, a coefficient its values are scaled by. Blocks with the same
    triplet pattern (the same index arrays) share one destination map and are scattered into the
    matrix's data together, by a compiled loop.
    """

    def __init__(self, shape: tuple[int, int], fmt: str = "csr"):
        self.shape = shape
        self.fmt = fmt
        self._key: list | None = None

    def _same(self, blocks) -> bool:
        if self._key is None or len(self._key) != len(blocks):
            return False
        return all(b[0] is k[0] and b[1] is k[1] and b[3] is k[2] and b[4] is k[3]
                   for b, k in zip(blocks, self._key))

    def _prepare(self, blocks) -> None:
        if blocks:
            R = np.concatenate([b[3][b[0]] for b in blocks]).astype(np.int64)
            C = np.concatenate([b[4][b[1]] for b in blocks]).astype(np.int64)
        else:
            R = C = np.zeros(0, dtype=np.int64)
        major, minor, n_major, n_minor = (R, C, *self.shape) if self.fmt == "csr" else (C, R, *self.shape[::-1])
        lin = major * n_minor + minor
        uniq, inv = np.unique(lin, return_inverse=True)
        self._indices = (uniq % n_minor).astype(np.int32)
        self._indptr = np.searchsorted(uniq // n_minor, np.arange(n_major + 1)).astype(np.int32)
        ends = np.cumsum([len(b[0]) for b in blocks]).astype(np.int64)
        dest = np.split(inv.astype(np.int64), ends[:-1]) if blocks else []
        groups: dict = {}
        for i, b in enumerate(blocks):
            groups.setdefault((id(b[0]), id(b[1]), id(b[3]), id(b[4])), []).append(i)
        self._groups = [(dest[idx[0]], idx) for idx in groups.values()]
        self._indices.flags.writeable = self._indptr.flags.writeable = False
        self._nnz = len(uniq)
        self._key = [(b[0], b[1], b[3], b[4]) for b in blocks]

    def __call__(self, blocks) -> sp.csr_matrix:
        blocks = [b for b in blocks if b is not None and len(b[0])]
        if not self._same(blocks):
            self._prepare(blocks)
        data = np.zeros(self._nnz)
        for dest, idx in self._groups:
            _scatter_group(data, dest, [(np.ascontiguousarray(np.ravel(blocks[i][2]), dtype=np.float64),
                                         float(blocks[i][5]) if len(blocks[i]) > 5 else 1.0) for i in idx])
        cls = sp.csr_matrix if self.fmt == "csr" else sp.csc_matrix
        out = cls((data, self._indices, self._indptr), shape=self.shape, copy=False)
        out.has_sorted_indices = True
        return out


def dense_pattern(n_rows: int, n_cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of a dense n_rows x n_cols block, row-major."""
    r, c = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    return r.ravel(), c.ravel()


def element_pattern(eldof: np.ndarray, coldof: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triplet indices of element blocks ``Ke[e, m, n]`` at (eldof[e, m], coldof[e, n])."""
    coldof = eldof if coldof is None else coldof
    ne, nr = eldof.shape
    nc = coldof.shape[1]
    rows = np.broadcast_to(eldof[:, :, None], (ne, nr, nc)).ravel()
    cols = np.broadcast_to(coldof[:, None, :], (ne, nr, nc)).ravel()
    return np.ascontiguousarray(rows), np.ascontiguousarray(cols)
