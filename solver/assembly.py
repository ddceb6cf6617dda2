"""Sparse assembly with index maps computed once (scikit-fem style).

A block is ``(rows, cols, vals, rowmap, colmap)``: local triplets and the maps from local to global
indices. While the ``rows``/``cols`` arrays are the same objects as in the previous call, the
global pattern and the scatter map are reused and only ``np.bincount`` runs.

>>> a = Assembler((2, 2))
>>> r = np.array([0, 1, 1]); c = np.array([0, 1, 1]); m = np.arange(2)
>>> a([(r, c, np.array([1.0, 2.0, 3.0]), m, m)]).toarray()
array([[1., 0.],
       [0., 5.]])
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class Assembler:
    """Sums triplet blocks into a CSR (or, with ``fmt="csc"``, CSC) matrix of fixed ``shape``."""

    def __init__(self, shape: tuple[int, int], fmt: str = "csr"):
        self.shape = shape
        self.fmt = fmt
        self._key: list | None = None

    def _same(self, blocks) -> bool:
        if self._key is None or len(self._key) != len(blocks):
            return False
        return all(b[0] is k[0] and b[1] is k[1] and b[3] is k[2] and b[4] is k[3]
                   for b, k in zip(blocks, self._key))

    def __call__(self, blocks) -> sp.csr_matrix:
        blocks = [b for b in blocks if b is not None and len(b[0])]
        if not self._same(blocks):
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
            self._inv = inv
            self._nnz = len(uniq)
            self._key = [(b[0], b[1], b[3], b[4]) for b in blocks]
        vals = np.concatenate([np.ravel(b[2]) for b in blocks]) if blocks else np.zeros(0)
        data = np.bincount(self._inv, weights=vals, minlength=self._nnz)
        cls = sp.csr_matrix if self.fmt == "csr" else sp.csc_matrix
        return cls((data, self._indices.copy(), self._indptr.copy()), shape=self.shape)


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
