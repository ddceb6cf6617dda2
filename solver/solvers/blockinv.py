"""Block-tridiagonal LU without interchanges between block rows, its pivot blocks inverted (block
Thomas): the factors a kept Newton matrix's many solves read fastest.

In a level ordering (:func:`~wilberviz.solver.solvers.blocktri.level_order`) with blocks of whole
levels, a matrix is block tridiagonal: D_k on the diagonal, L_k = A_{k,k-1} below, U_k = A_{k,k+1}
above. Its block LU without interchanges between block rows is

    S_0 = D_0,   G_k = S_k^-1 U_k,   S_k = D_k - L_k G_{k-1},

and a solve is, forward, z_k = S_k^-1 (b_k - L_k z_{k-1}) and, backward, x_k = z_k - G_k x_{k+1}:
three dense matrix-vector products a block, whose rows are independent dot products (the pivoted
chain's solve, :mod:`~wilberviz.solver.solvers.blocktri`, runs through each block's two triangles row
by row, and reads 1.7 times the bytes). Each S_k is inverted by Gauss-Jordan elimination with
partial pivoting inside the block; the products are BLAS's. The factors are computed in a work
precision (float32 for the Newton matrix's kept factors, whose first solve is checked as the chain's
float32 factors are) and stored, in the order the solve reads them, in float32 or float64. Without
interchanges between block rows a Schur complement may be singular where the matrix is not (a block
of multipliers alone, say): :meth:`Thomas.factor` then reports it, and
:class:`~wilberviz.solver.solvers.blocktri.BlockTriLU` uses its pivoted chain instead.

>>> import scipy.sparse as sp
>>> A = np.array([[4.0, 1, 0, 0], [1, 4, 1, 0], [0, 1, 4, 1], [0, 0, 1, 4]])
>>> i, j = np.nonzero(A); t = Thomas(i, j, np.array([2, 2]))
>>> t.factor(np.float32, A[i, j])
0
>>> bool(np.allclose(A @ t.solve(np.ones(4), np.arange(4)), 1, atol=1e-6))
True
>>> t.factor(np.float64, np.zeros(len(i)))          # singular: the first zero pivot's position + 1
1
"""

from __future__ import annotations

import numba as nb
import numpy as np

_FAST = {"nsz", "arcp", "contract", "reassoc"}   # (as in blocktri: NaN and inf kept)
_GJ = 32          # rows of a block being inverted padded to a multiple of this (8 float32 lanes x 4, the
                  # unrolled width): 54 -> 64 inverts in 0.8 of the time, measured
_PAD = 16         # stored rows padded with zeros to a multiple of this: the dot products' loops then have
                  # no scalar remainder (54 -> 64: 11 % faster solves than rows of 56, measured)


@nb.njit(cache=True, nogil=True, inline="always")
def _padded(n):
    """n rounded up to whole vectors."""
    return (n + _PAD - 1) // _PAD * _PAD


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _invert(S, s, n, ipiv):
    """S (n x n, row stride s, zero from column n to s) inverted in place by Gauss-Jordan elimination
    with partial pivoting: 0, or 1 + the column whose pivot is exactly zero (or not finite). The row
    operations run over whole padded rows (the zeros stay zero): with s a multiple of the loops'
    unrolled width (:data:`_GJ`) they have no scalar remainder."""
    for j in range(n):
        p, big = j, abs(S[j * s + j])
        for i in range(j + 1, n):
            v = abs(S[i * s + j])
            if v > big:
                p, big = i, v
        if not (big > 0.0 and big < np.inf):
            return j + 1
        ipiv[j] = p
        if p != j:
            rj, rp = S[j * s:j * s + s], S[p * s:p * s + s]
            for c in range(s):
                rj[c], rp[c] = rp[c], rj[c]
        rj = S[j * s:j * s + s]
        d = 1.0 / rj[j]
        rj[j] = 1.0
        for c in range(s):
            rj[c] *= d
        for i in range(n):
            if i == j:
                continue
            ri = S[i * s:i * s + s]
            f = ri[j]
            if f == 0.0:
                continue
            ri[j] = 0.0
            for c in range(s):
                ri[c] -= f * rj[c]
    for j in range(n - 1, -1, -1):          # the row interchanges, undone on the columns
        p = ipiv[j]
        if p != j:
            for i in range(n):
                S[i * s + j], S[i * s + p] = S[i * s + p], S[i * s + j]
    return 0


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _padded_copy(src, rows, cols, dst, pos):
    """dst[pos:] = the rows x cols matrix ``src`` (flat, row-major), its rows padded to whole vectors;
    returns the position after it."""
    w = _padded(cols)
    for r in range(rows):
        d, s_ = dst[pos + r * w:pos + r * w + cols], src[r * cols:r * cols + cols]
        for c in range(cols):
            d[c] = s_[c]
    return pos + rows * w


@nb.njit(cache=True, nogil=True)
def _factor(A, data, dest, offs, base, S, T, G, Gnext, W, ipiv, F, B, fbase, bbase):
    """Scatter ``data`` into the blocks ``A`` (the work precision, :class:`Thomas`'s layout), then eliminate:
    S_k = D_k - L_k G_{k-1}, S_k inverted (in W, :func:`_invert`), G_k = S_k^-1 U_k (the products by
    BLAS). F gets [L_k, S_k^-1]
    per block, B gets G_k, in the solve's order and precision. 0, or 1 + the position (in the block
    order) of a zero pivot."""
    A[:] = 0.0
    for q in range(dest.shape[0]):
        A[dest[q]] += data[q]
    N = offs.shape[0] - 1
    for k in range(N):
        n = offs[k + 1] - offs[k]
        d0 = base[3 * k + 1]
        Sk = S[:n * n].reshape((n, n))
        Sk[:, :] = A[d0:d0 + n * n].reshape((n, n))
        if k > 0:
            m = offs[k] - offs[k - 1]
            Lk = A[base[3 * k]:base[3 * k] + n * m].reshape((n, m))
            Tk = T[:n * n].reshape((n, n))
            np.dot(Lk, G[:m * n].reshape((m, n)), Tk)
            Sk -= Tk
        w = (n + _GJ - 1) // _GJ * _GJ                      # inverted with padded rows (in W)
        for r in range(n):
            Wr, Sr = W[r * w:r * w + w], S[r * n:r * n + n]
            for c in range(n):
                Wr[c] = Sr[c]
            for c in range(n, w):
                Wr[c] = 0.0
        info = _invert(W, w, n, ipiv)
        if info:
            return offs[k] + info
        for r in range(n):
            Wr, Sr = W[r * w:r * w + n], S[r * n:r * n + n]
            for c in range(n):
                Sr[c] = Wr[c]
        fp = fbase[k]
        if k > 0:
            m = offs[k] - offs[k - 1]
            fp = _padded_copy(A[base[3 * k]:], n, m, F, fp)
        _padded_copy(S, n, n, F, fp)
        if k + 1 < N:
            m = offs[k + 2] - offs[k + 1]
            Uk = A[base[3 * k + 2]:base[3 * k + 2] + n * m].reshape((n, m))
            np.dot(Sk, Uk, Gnext[:n * m].reshape((n, m)))
            _padded_copy(Gnext, n, m, B, bbase[k])
            G, Gnext = Gnext, G
    return 0


@nb.njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _rows_times(M, pos, rows, width, x, out, sub):
    """out[r] (+ or - if ``sub``) = M[pos + r * width : ... + width] . x[:width] for r < rows: four rows
    at a time, each dot product's loop vectorized."""
    z = M.dtype.type(0)
    r = 0
    while r + 4 <= rows:
        p = pos + r * width
        m0, m1 = M[p:p + width], M[p + width:p + 2 * width]
        m2, m3 = M[p + 2 * width:p + 3 * width], M[p + 3 * width:p + 4 * width]
        a0 = a1 = a2 = a3 = z
        for c in range(width):
            v = x[c]
            a0 += m0[c] * v
            a1 += m1[c] * v
            a2 += m2[c] * v
            a3 += m3[c] * v
        if sub:
            out[r] -= a0
            out[r + 1] -= a1
            out[r + 2] -= a2
            out[r + 3] -= a3
        else:
            out[r], out[r + 1], out[r + 2], out[r + 3] = a0, a1, a2, a3
        r += 4
    while r < rows:
        mr = M[pos + r * width:pos + r * width + width]
        a0 = z
        for c in range(width):
            a0 += mr[c] * x[c]
        if sub:
            out[r] -= a0
        else:
            out[r] = a0
        r += 1


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _solve(b, perm, F, B, offs, fbase, bbase):
    """x with J x = b from :func:`_factor`'s streams: gathered into the block order (in the factors'
    precision), forward z_k = S_k^-1 (b_k - L_k z_{k-1}), backward x_k = z_k - G_k x_{k+1}, scattered
    back in float64."""
    n_all = b.shape[0]
    y = np.zeros(n_all + _PAD, dtype=F.dtype)     # (padded: a block's last dot products run on)
    z = np.zeros(n_all + _PAD, dtype=F.dtype)
    for i in range(n_all):
        y[i] = b[perm[i]]
    N = offs.shape[0] - 1
    for k in range(N):
        o, n = offs[k], offs[k + 1] - offs[k]
        fp = fbase[k]
        if k > 0:
            m = offs[k] - offs[k - 1]
            _rows_times(F, fp, n, _padded(m), z[offs[k - 1]:], y[o:], True)
            fp += n * _padded(m)
        _rows_times(F, fp, n, _padded(n), y[o:], z[o:], False)
    for k in range(N - 2, -1, -1):
        o, n = offs[k], offs[k + 1] - offs[k]
        m = offs[k + 2] - offs[k + 1]
        _rows_times(B, bbase[k], n, _padded(m), z[offs[k + 1]:], z[o:], True)
    x = np.empty(n_all)
    for i in range(n_all):
        x[perm[i]] = z[i]
    return x


class Thomas:
    """The block-Thomas factors of block-tridiagonal matrices of one pattern in a fixed order (blocks of
    sizes ``b``; ``i``, ``j``: the row and column, in that order, of each value :meth:`factor` is
    given). The storage is allocated once: the blocks in the ``work`` precision (L_k, D_k, U_k of each
    block row, row-major) and the solve's two streams (rows padded to whole vectors) in each precision
    asked for."""

    def __init__(self, i: np.ndarray, j: np.ndarray, b: np.ndarray, work=np.float64):
        b = np.asarray(b, dtype=np.int64)
        N = len(b)
        offs = np.r_[0, np.cumsum(b)].astype(np.int64)
        block = np.repeat(np.arange(N), b)
        bi, bj = block[i], block[j]
        if np.any(np.abs(bi - bj) > 1):
            raise ValueError("the partition is not block tridiagonal")
        bl, bu = np.r_[0, b[:-1]], np.r_[b[1:], 0]           # the widths of L_k and U_k
        sizes = np.stack([b * bl, b * b, b * bu], axis=1).ravel()
        base = np.r_[0, np.cumsum(sizes)].astype(np.int64)
        kind = bj - bi + 1                                  # 0: L, 1: D, 2: U
        width = np.where(kind == 0, bl[bi], np.where(kind == 1, b[bi], bu[bi]))
        self.dest = (base[3 * bi + kind] + (i - offs[bi]) * width + (j - offs[bj])).astype(np.int64)
        w = np.array([_padded(int(x)) for x in b], dtype=np.int64)
        wl, wu = np.r_[0, w[:-1]], np.r_[w[1:], 0]
        self.offs, self.base, self.N = offs, base, N
        fsize, bsize = b * (wl + w), b * wu
        self.fbase = np.r_[0, np.cumsum(fsize)[:-1]].astype(np.int64)
        self.bbase = np.r_[0, np.cumsum(bsize)[:-1]].astype(np.int64)
        bmax = int(b.max())
        self._work = (np.zeros(base[-1], work),) + tuple(np.zeros(bmax * bmax, work) for _ in range(4)) + (
            np.zeros(bmax * ((bmax + _GJ - 1) // _GJ * _GJ), work), np.zeros(bmax, dtype=np.int64))
        self._sizes = (int(fsize.sum()), int(bsize.sum()))
        self._streams = {}
        self.streams = None

    def factor(self, dtype, data: np.ndarray) -> int:
        """Factor ``data`` (float64, in the order of ``i``, ``j``) into streams of ``dtype``: 0, or 1 + the
        position of the first zero pivot (then no factors are kept)."""
        dtype = np.dtype(dtype)
        if dtype not in self._streams:
            self._streams[dtype] = tuple(np.zeros(size, dtype) for size in self._sizes)
        F, B = self._streams[dtype]
        A, S, T, G, Gnext, W, ipiv = self._work
        info = _factor(A, data, self.dest, self.offs, self.base, S, T, G, Gnext, W, ipiv, F, B, self.fbase,
                       self.bbase)
        self.streams = None if info else (F, B)
        return int(info)

    def solve(self, b: np.ndarray, perm: np.ndarray) -> np.ndarray:
        """x with J x = b (float64; position p of the block order is unknown perm[p])."""
        F, B = self.streams
        return _solve(b, perm, F, B, self.offs, self.fbase, self.bbase)

    def drop(self, dtype) -> None:
        """Free the streams in ``dtype``."""
        self._streams.pop(np.dtype(dtype), None)
