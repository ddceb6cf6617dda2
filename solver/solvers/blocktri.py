"""Block-tridiagonal LU with partial pivoting, compiled with numba: a drop-in for
:class:`wilberviz.solver.solvers.linalg.BandLU`.

The breadth-first level sets of a sparsity pattern (of its symmetrized graph, from a pseudo-peripheral
node as in reverse Cuthill-McKee) couple each level only to its two neighbours, so ordered level by
level, with consecutive levels merged into blocks (:func:`block_partition`), the matrix is block
tridiagonal; within a block the unknowns with fewer neighbours in the next block come first. The
pendulum's blocks are 54 unknowns (three B-spline control points with their orthonormality
multipliers). :class:`BlockTriLU` eliminates block column by block column with partial pivoting over
the rows of block rows k and k+1, as band LU does (the interchanges give U a second super-diagonal
block): panels of 8 pivots, then rank-8 updates whose inner loops run along contiguous rows and are
vectorized by LLVM. Rows with zero multipliers are skipped and each row's last nonzero is tracked,
which halves the pendulum's multiply-adds (a block couples to the next one through its last unknowns
only). Each step's factors are copied into two contiguous streams in the order the solve reads
them, which a solve - bound by reading them - reads faster than the scattered rows. No BLAS is
called: the speed is the compiled code's, the same on every host, where OpenBLAS's band kernels vary
between hosts of one machine kind. Its speed against BandLU's on the pendulum's matrix is measured by
``python benchmarks/linalg.py`` (docs/performance.md, "The linear algebra"). Single precision and its
refinement check are BandLU's (see :mod:`wilberviz.solver.solvers.linalg`). A pattern whose blocks do
not pay (a block over ``max_block`` unknowns, or more than ``max_flop_ratio`` times
the band LU's multiply-adds, e.g. a thin band) is handed to a BandLU.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .linalg import BandLU, PatternLU, band_ordering, bandwidths, rotate_triples

# LLVM may reorder sums and contract to FMA, but must keep NaN and inf (no 'nnan'/'ninf'): an exactly
# zero pivot is tested exactly, and a NaN in J reaches the solution.
_FAST = {"nsz", "arcp", "contract", "reassoc"}
_NB = 8          # panel width: pivots per rank update
_PAD = 8         # stored rows are padded with zeros to a multiple of this (whole vectors, no remainder loops)


# ---------------------------------------------------------------------------------------------------
# ordering and partition


def _symmetric_graph(pattern: sp.spmatrix) -> sp.csr_matrix:
    """The pattern of A + A^T without its diagonal, as a CSR matrix of ones."""
    P = sp.csr_matrix(pattern)
    A = sp.csr_matrix((np.ones(P.nnz, np.int8), P.indices, P.indptr), shape=P.shape)   # (values not cast)
    A = (A + A.T).tocoo()
    off = A.row != A.col
    return sp.csr_matrix((np.ones(int(off.sum()), np.int8), (A.row[off], A.col[off])), shape=A.shape)


@nb.njit(cache=True, nogil=True)
def _bfs_levels(indptr, indices, start, level, order):
    """Breadth-first search of the graph (CSR) from ``start``: fills ``order`` (visit order) and
    ``level`` (distance from start; -1 must mark the unvisited) and returns the number visited."""
    level[start] = 0
    order[0] = start
    head, tail = 0, 1
    while head < tail:
        v = order[head]
        head += 1
        for q in range(indptr[v], indptr[v + 1]):
            w = indices[q]
            if level[w] < 0:
                level[w] = level[v] + 1
                order[tail] = w
                tail += 1
    return tail


def _component_levels(indptr, indices, deg, start, level, order):
    """The level structure of start's component from a pseudo-peripheral node (George & Liu: restart
    from a least-degree node of the last level while the eccentricity grows): (visit order, level
    sizes). ``level`` (-1 for the component's nodes, and left so) and ``order`` are work arrays of the
    graph's size."""
    best = None
    while True:
        count = _bfs_levels(indptr, indices, start, level, order)
        visited = order[:count].copy()
        sizes = np.bincount(level[visited])
        level[visited] = -1
        if best is not None and len(sizes) <= len(best[1]):
            return best
        best = (visited, sizes)
        last = visited[count - sizes[-1]:]
        start = int(last[np.argmin(deg[last])])


def level_order(pattern: sp.spmatrix) -> tuple[np.ndarray, np.ndarray]:
    """(perm, level sizes): the unknowns of a square pattern level by level (breadth first from a
    pseudo-peripheral node, each connected component in turn, components by their least unknown);
    every nonzero couples a level to itself or to a neighbouring level.

    >>> A = sp.csr_matrix(np.array([[1, 0, 1, 0], [0, 1, 0, 0], [1, 0, 1, 1], [0, 0, 1, 1]]))
    >>> perm, sizes = level_order(A); [int(i) for i in perm], [int(s) for s in sizes]
    ([0, 2, 3, 1], [1, 1, 1, 1])
    """
    n = pattern.shape[0]
    A = _symmetric_graph(pattern)
    indptr, indices = A.indptr.astype(np.int64), A.indices.astype(np.int64)
    deg = np.diff(indptr)
    ncomp, labels = connected_components(A, directed=False)
    by_label = np.argsort(labels, kind="stable")              # each component's unknowns, ascending
    bounds = np.r_[0, np.cumsum(np.bincount(labels, minlength=ncomp))]
    level, order = np.full(n, -1, dtype=np.int64), np.empty(n, dtype=np.int64)
    orders, sizes = [], []
    for c in np.argsort(by_label[bounds[:-1]]):                # components by their least unknown
        nodes = by_label[bounds[c]:bounds[c + 1]]
        if len(nodes) == 1:
            orders.append(nodes)
            sizes.append(np.ones(1, np.int64))
            continue
        start = int(nodes[np.argmin(deg[nodes])])
        visited, s = _component_levels(indptr, indices, deg, start, level, order)
        orders.append(visited)
        sizes.append(s)
    return np.concatenate(orders).astype(np.int64), np.concatenate(sizes).astype(np.int64)


def step_flops(b: np.ndarray) -> np.ndarray:
    """Multiply-adds of each elimination step for dense blocks of sizes ``b`` (step k: b_k pivots over
    b_k + b_{k+1} rows and b_k + b_{k+1} + b_{k+2} columns).

    >>> [int(f) for f in step_flops(np.array([2, 2]))]     # 4 x 4 dense: 3*3 + 2*2 + 1*1, then 1*1
    [13, 1]
    """
    b = np.asarray(b, dtype=float)
    b1, b2 = np.r_[b[1:], 0], np.r_[b[2:], 0, 0][:len(b)]
    n, a, c = b, b + b1 - 1, b + b1 + b2 - 1
    return n * a * c - (a + c) * n * (n - 1) / 2 + (n - 1) * n * (2 * n - 1) / 6


def merge_levels(sizes: np.ndarray, target: int) -> np.ndarray:
    """Block sizes from consecutive levels merged until each block has ``target`` unknowns (a last
    block smaller than half the target joins the one before).

    >>> [int(b) for b in merge_levels(np.array([1, 12, 65, 54, 54, 18, 12]), 50)]
    [78, 54, 54, 30]
    """
    blocks, cur = [], 0
    for s in sizes:
        cur += int(s)
        if cur >= target:
            blocks.append(cur)
            cur = 0
    if cur:
        if blocks and 2 * cur < target:
            blocks[-1] += cur
        else:
            blocks.append(cur)
    return np.array(blocks, dtype=np.int64)


def block_partition(sizes: np.ndarray, step_overhead: float = 4000.0) -> np.ndarray:
    """Block sizes (consecutive levels merged, :func:`merge_levels`) of least modelled cost over a range
    of target sizes: the steps' dense multiply-adds (:func:`step_flops`) plus ``step_overhead`` per
    block (small blocks do not run at the kernels' speed).

    >>> [int(b) for b in block_partition(np.array([1, 12, 65] + [54] * 40 + [18, 12]))][:4]
    [1, 12, 65, 54]
    >>> [int(b) for b in block_partition(np.ones(1000, int))][:3]       # a path: levels of one
    [8, 8, 8]
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    targets = {1, int(sizes.max())} | {t for t in (2, 4, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256)
                                       if t < sizes.sum()}
    best, best_cost = None, np.inf
    for t in sorted(targets):
        b = merge_levels(sizes, t)
        cost = step_flops(b).sum() + step_overhead * len(b)
        if cost < best_cost:
            best, best_cost = b, cost
    return best


def order_within_blocks(A: sp.csr_matrix, perm: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``perm`` with each block's unknowns sorted (stably) by their number of neighbours in the next
    block (graph A, CSR): the rows of block k+1 that reach into block k only through its last unknowns
    then have leading zeros in block column k, and the columns of block k+1 that only the last rows of
    block k touch come after the others - zeros the factorization skips.

    >>> A = _symmetric_graph(sp.csr_matrix(np.array([[1, 0, 1, 1], [0, 1, 0, 1], [1, 0, 1, 0], [1, 1, 0, 1]])))
    >>> [int(i) for i in order_within_blocks(A, np.arange(4), np.array([2, 2]))]
    [1, 0, 2, 3]
    """
    N = len(b)
    block = np.empty(len(perm), dtype=np.int64)
    block[perm] = np.repeat(np.arange(N), b)
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    to_next = np.bincount(rows[block[A.indices] == block[rows] + 1], minlength=A.shape[0])
    key = block[perm] * (A.shape[0] + 1) + to_next[perm]
    return perm[np.argsort(key, kind="stable")]


# ---------------------------------------------------------------------------------------------------
# compiled kernels. Storage: one flat array ``work``; row i of an elimination step starts at
# work[tptr[i]], where its column 0 is the step's first column. Every inner loop runs over a view with
# its own counter: numba's handling of negative indices keeps LLVM from vectorizing computed indices.


@nb.njit(cache=True, nogil=True)
def _scatter(work, nwork, data, dest):
    """work[:nwork] = 0, then work[dest[q]] += data[q]: J's values into the block rows, in J's order
    (read once, front to back; duplicates add up)."""
    region = work[:nwork]
    region[:] = 0
    for q in range(dest.shape[0]):
        work[dest[q]] += data[q]


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _rank8(T, tptr, p, i0, i1, c0, c1):
    """T[i, c0:c1] -= sum_{q < 8} T[i, p + q] T[p + q, c0:c1] for the rows i0 <= i < i1 with a nonzero
    multiplier: a chain of 8 multiply-adds per column, the loop over the columns vectorized."""
    z = T.dtype.type(0)
    w = c1 - c0
    u0, u1 = T[tptr[p] + c0:tptr[p] + c1], T[tptr[p + 1] + c0:tptr[p + 1] + c1]
    u2, u3 = T[tptr[p + 2] + c0:tptr[p + 2] + c1], T[tptr[p + 3] + c0:tptr[p + 3] + c1]
    u4, u5 = T[tptr[p + 4] + c0:tptr[p + 4] + c1], T[tptr[p + 5] + c0:tptr[p + 5] + c1]
    u6, u7 = T[tptr[p + 6] + c0:tptr[p + 6] + c1], T[tptr[p + 7] + c0:tptr[p + 7] + c1]
    for i in range(i0, i1):
        li = T[tptr[i] + p:tptr[i] + p + 8]
        l0, l1, l2, l3, l4, l5, l6, l7 = li[0], li[1], li[2], li[3], li[4], li[5], li[6], li[7]
        if l0 == z and l1 == z and l2 == z and l3 == z and l4 == z and l5 == z and l6 == z and l7 == z:
            continue
        ti = T[tptr[i] + c0:tptr[i] + c1]
        for c in range(w):
            ti[c] = (((((((ti[c] - l0 * u0[c]) - l1 * u1[c]) - l2 * u2[c]) - l3 * u3[c]) - l4 * u4[c])
                      - l5 * u5[c]) - l6 * u6[c]) - l7 * u7[c]


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _rank4(T, tptr, p, i0, i1, c0, c1):
    """:func:`_rank8` with 4 terms."""
    z = T.dtype.type(0)
    w = c1 - c0
    u0, u1 = T[tptr[p] + c0:tptr[p] + c1], T[tptr[p + 1] + c0:tptr[p + 1] + c1]
    u2, u3 = T[tptr[p + 2] + c0:tptr[p + 2] + c1], T[tptr[p + 3] + c0:tptr[p + 3] + c1]
    for i in range(i0, i1):
        li = T[tptr[i] + p:tptr[i] + p + 4]
        l0, l1, l2, l3 = li[0], li[1], li[2], li[3]
        if l0 == z and l1 == z and l2 == z and l3 == z:
            continue
        ti = T[tptr[i] + c0:tptr[i] + c1]
        for c in range(w):
            ti[c] = (((ti[c] - l0 * u0[c]) - l1 * u1[c]) - l2 * u2[c]) - l3 * u3[c]


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _rank8_buffered(T, tptr, p, i0, i1, c0, c1, U):
    """:func:`_rank8` with the 8 rows of U first copied into the contiguous buffer U (8 x c1 - c0): one
    array to check against the updated row instead of eight (faster in float64, slower in float32)."""
    z = T.dtype.type(0)
    w = c1 - c0
    for q in range(8):
        uq = T[tptr[p + q] + c0:tptr[p + q] + c1]
        for c in range(w):
            U[q, c] = uq[c]
    for i in range(i0, i1):
        li = T[tptr[i] + p:tptr[i] + p + 8]
        l0, l1, l2, l3, l4, l5, l6, l7 = li[0], li[1], li[2], li[3], li[4], li[5], li[6], li[7]
        if l0 == z and l1 == z and l2 == z and l3 == z and l4 == z and l5 == z and l6 == z and l7 == z:
            continue
        ti = T[tptr[i] + c0:tptr[i] + c1]
        for c in range(w):
            ti[c] = (((((((ti[c] - l0 * U[0, c]) - l1 * U[1, c]) - l2 * U[2, c]) - l3 * U[3, c]) - l4 * U[4, c])
                      - l5 * U[5, c]) - l6 * U[6, c]) - l7 * U[7, c]


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _rank1(T, tptr, p, i0, i1, c0, c1):
    """:func:`_rank8` with 1 term."""
    z = T.dtype.type(0)
    w = c1 - c0
    u0 = T[tptr[p] + c0:tptr[p] + c1]
    for i in range(i0, i1):
        l0 = T[tptr[i] + p]
        if l0 != z:
            ti = T[tptr[i] + c0:tptr[i] + c1]
            for c in range(w):
                ti[c] -= l0 * u0[c]


@nb.njit(cache=True, nogil=True)
def _rank_update(T, tptr, ext, p0, p1, i0, i1, c0, cmax, U):
    """T[i, c] -= sum_{p0 <= p < p1} T[i, p] T[p, c] for the rows i0 <= i < i1 and the columns from c0 up
    to the last nonzero of the pivot rows p0..p1 (``ext``: one past each row's last possible nonzero,
    rounded up to whole vectors, at most ``cmax``); the updated rows' ``ext`` grows to theirs."""
    e = 0
    for p in range(p0, p1):
        e = max(e, ext[p])
    c1 = min(cmax, (e + _PAD - 1) // _PAD * _PAD)
    if c1 <= c0 or i1 <= i0:
        return
    p = p0
    while p + 8 <= p1:
        if T.itemsize == 8:
            _rank8_buffered(T, tptr, p, i0, i1, c0, c1, U)
        else:
            _rank8(T, tptr, p, i0, i1, c0, c1)
        p += 8
    if p + 4 <= p1:
        _rank4(T, tptr, p, i0, i1, c0, c1)
        p += 4
    while p < p1:
        _rank1(T, tptr, p, i0, i1, c0, c1)
        p += 1
    for i in range(i0, i1):
        if ext[i] < e:
            li = T[tptr[i] + p0:tptr[i] + p1]
            for q in range(p1 - p0):
                if li[q] != 0:
                    ext[i] = e
                    break


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _argmax_abs(bits):
    """The first index of the largest absolute value of a float array viewed as integers (``bits``; a
    NaN counts as largest): with the sign bit cleared, the bit patterns order like the values, so the
    search is an integer max-reduction, which LLVM vectorizes, and a scan for its first occurrence."""
    mask = (bits.dtype.type(1) << (8 * bits.itemsize - 1)) - 1
    big = bits.dtype.type(0)
    for i in range(bits.shape[0]):
        big = max(big, bits[i] & mask)
    for i in range(bits.shape[0]):
        if bits[i] & mask == big:
            return i
    return 0


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _panel(T, tptr, span, p, w, rows, P, Pbits, idx, ipiv, ip0):
    """LU with partial pivoting of the panel T[p:rows, p:p + w] (w <= 8 columns). Its rows p..p+w and the
    rows below whose first nonzero (``span[0]``) lies in or before it are copied into the column-major
    buffer P (P[q, k] = T[idx[k], p + q]: the pivot search and the updates run down contiguous columns;
    ``Pbits``: P viewed as integers) and written back at the end. Interchanges swap the row pointers
    tptr (whole rows move, with their ``span``) and are recorded in ipiv[ip0 + q] (as the step's row
    number). Returns 0, or 1 + the panel column of an exactly zero pivot."""
    z = T.dtype.type(0)
    R = 0
    for i in range(p, rows):
        if i < p + w or span[0, i] < p + w:
            ti = T[tptr[i] + p:tptr[i] + p + _NB]
            for q in range(_NB):
                P[q, R] = ti[q]
            idx[R] = i
            R += 1
    for q in range(w):
        col = P[q, 0:R]
        ip = q + _argmax_abs(Pbits[q, q:R])
        ipiv[ip0 + q] = idx[ip]
        if col[ip] == z:
            return q + 1
        if ip != q:
            a, b = p + q, idx[ip]
            for c in range(w):
                P[c, q], P[c, ip] = P[c, ip], P[c, q]
            tptr[a], tptr[b] = tptr[b], tptr[a]
            for h in range(2):
                span[h, a], span[h, b] = span[h, b], span[h, a]
        inv = 1 / col[q]
        lq = P[q, q + 1:R]
        for k in range(R - q - 1):
            lq[k] *= inv
        for c in range(q + 1, w):
            u = P[c, q]
            if u != z:
                pc = P[c, q + 1:R]
                for k in range(R - q - 1):
                    pc[k] -= u * lq[k]
    for k in range(R):
        ti = T[tptr[idx[k]] + p:tptr[idx[k]] + p + _NB]
        for q in range(w):
            ti[q] = P[q, k]
    return 0


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _panel_rows(T, tptr, ext, p, w, c0, cmax, P):
    """Rows p..p+w of U right of their panel: T[p + r, c0:] solved with the panel's unit lower triangle
    (L[r, q] = P[q, r] for r > q), up to the rows' last nonzero (``ext``, which becomes their common
    maximum). Row by row, each a vectorized pass over the columns with the rows above it."""
    e = 0
    for r in range(w):
        e = max(e, ext[p + r])
    for r in range(w):
        ext[p + r] = e
    c1 = min(cmax, (e + _PAD - 1) // _PAD * _PAD)
    n = c1 - c0
    if n <= 0:
        return
    if w == 8:
        t0, t1 = T[tptr[p] + c0:tptr[p] + c1], T[tptr[p + 1] + c0:tptr[p + 1] + c1]
        t2, t3 = T[tptr[p + 2] + c0:tptr[p + 2] + c1], T[tptr[p + 3] + c0:tptr[p + 3] + c1]
        t4, t5 = T[tptr[p + 4] + c0:tptr[p + 4] + c1], T[tptr[p + 5] + c0:tptr[p + 5] + c1]
        t6, t7 = T[tptr[p + 6] + c0:tptr[p + 6] + c1], T[tptr[p + 7] + c0:tptr[p + 7] + c1]
        l10 = P[0, 1]
        for c in range(n):
            t1[c] = t1[c] - l10 * t0[c]
        l20, l21 = P[0, 2], P[1, 2]
        for c in range(n):
            t2[c] = (t2[c] - l20 * t0[c]) - l21 * t1[c]
        l30, l31, l32 = P[0, 3], P[1, 3], P[2, 3]
        for c in range(n):
            t3[c] = ((t3[c] - l30 * t0[c]) - l31 * t1[c]) - l32 * t2[c]
        l40, l41, l42, l43 = P[0, 4], P[1, 4], P[2, 4], P[3, 4]
        for c in range(n):
            t4[c] = (((t4[c] - l40 * t0[c]) - l41 * t1[c]) - l42 * t2[c]) - l43 * t3[c]
        l50, l51, l52, l53, l54 = P[0, 5], P[1, 5], P[2, 5], P[3, 5], P[4, 5]
        for c in range(n):
            t5[c] = ((((t5[c] - l50 * t0[c]) - l51 * t1[c]) - l52 * t2[c]) - l53 * t3[c]) - l54 * t4[c]
        l60, l61, l62, l63, l64, l65 = P[0, 6], P[1, 6], P[2, 6], P[3, 6], P[4, 6], P[5, 6]
        for c in range(n):
            t6[c] = (((((t6[c] - l60 * t0[c]) - l61 * t1[c]) - l62 * t2[c]) - l63 * t3[c]) - l64 * t4[c]) - l65 * t5[c]
        l70, l71, l72, l73, l74, l75, l76 = P[0, 7], P[1, 7], P[2, 7], P[3, 7], P[4, 7], P[5, 7], P[6, 7]
        for c in range(n):
            t7[c] = ((((((t7[c] - l70 * t0[c]) - l71 * t1[c]) - l72 * t2[c]) - l73 * t3[c]) - l74 * t4[c])
                     - l75 * t5[c]) - l76 * t6[c]
    else:
        for r in range(1, w):
            tr = T[tptr[p + r] + c0:tptr[p + r] + c1]
            for q in range(r):
                lv = P[q, r]
                if lv != 0:
                    tq = T[tptr[p + q] + c0:tptr[p + q] + c1]
                    for c in range(n):
                        tr[c] -= lv * tq[c]


@nb.njit(cache=True, nogil=True)
def _factor(work, data, dest, span0, meta, nblocks, rows, rspan, dinv, ipiv, P, Pbits, F, B):
    """Scatter J's values (``data`` into ``work[dest]``) into the block rows and factor them in place.
    Step k eliminates block column k with partial pivoting over the rows of block rows k and k+1:
    panels of 8 columns (:func:`_panel`), each followed by its rows of U (:func:`_panel_rows`) and the
    update of the rows below (:func:`_rank_update`). The step's rows in their final order start at
    work[rows[roff[k] + i]], its pivots ``ipiv`` count from its first row; ``dinv``: the reciprocal
    pivots. ``span0``: the first nonzero and one past the last nonzero of each row of J (in the
    numbering of the first step that holds it), ``rspan`` the same of the factored rows (zero outside,
    known from the pattern and tracked through the updates). What a step leaves of block row k+1 is
    copied into the next step's buffer (its rows reach a block further). ``P``: the panel buffer (8 x
    the largest step's rows), ``Pbits`` the same memory as integers of its size; ``F``, ``B``: the
    solve's streams (:func:`_pack_step`). Returns 0, or 1 + the index of an exactly zero pivot (LAPACK's
    info)."""
    N = nblocks
    offs = meta[0:N + 1]
    reg, regw = meta[N + 1:2 * N + 1], meta[2 * N + 1:3 * N + 1]
    wbuf, roff, wide = meta[3 * N + 1:4 * N + 1], meta[4 * N + 1:5 * N + 1], meta[5 * N + 1:6 * N + 1]
    maxm = meta[6 * N + 1]
    fbase, bbase = meta[6 * N + 2:7 * N + 2], meta[7 * N + 2:8 * N + 2]
    z = work.dtype.type(0)
    span = np.empty((2, maxm), dtype=np.int64)     # first nonzero, one past the last, of each row
    ext = span[1]
    wext = np.zeros(maxm, dtype=np.int64)
    idx = np.empty(maxm, dtype=np.int64)
    U = np.empty((_NB, wide.max()), dtype=work.dtype)
    _scatter(work, wbuf[0], data, dest)                       # the block rows end where the buffers begin
    for k in range(N):
        o = offs[k]
        n = offs[k + 1] - o
        m = offs[min(k + 2, N)] - o
        nc = offs[min(k + 3, N)] - o
        ncp = wide[k]                     # nc rounded up to whole vectors (the rows are zero beyond nc)
        tptr = rows[roff[k]:roff[k] + m]
        for i in range(n):
            if k == 0:
                tptr[i] = reg[0] + i * regw[0]
                span[0, i], span[1, i] = span0[0, i], span0[1, i]
            else:
                tptr[i] = wbuf[k] + i * ncp
                span[0, i], span[1, i] = 0, wext[i]
        for i in range(n, m):
            tptr[i] = reg[k + 1] + (i - n) * regw[k + 1]
            span[0, i], span[1, i] = span0[0, o + i], span0[1, o + i]
        for j0 in range(0, n, _NB):
            j1 = min(n, j0 + _NB)
            info = _panel(work, tptr, span, j0, j1 - j0, m, P, Pbits, idx, ipiv, o + j0)
            if info:
                return o + j0 + info
            _panel_rows(work, tptr, ext, j0, j1 - j0, j1, ncp, P)
            _rank_update(work, tptr, ext, j0, j1, j1, m, j1, ncp, U)
        for i in range(m):
            rspan[0, roff[k] + i] = span[0, i]
            rspan[1, roff[k] + i] = min(ext[i], nc)
        for i in range(n):
            dinv[o + i] = 1 / work[tptr[i] + i]
        _pack_step(work, tptr, rspan[0, roff[k]:roff[k] + m], rspan[1, roff[k]:roff[k] + m], n, m, ncp,
                   F, fbase[k], B, bbase[k])
        if m > n:
            # what is left of block row k+1: the next step's first rows, zero in block column k+3
            nw = wide[k + 1]
            for i in range(m - n):
                wi = work[wbuf[k + 1] + i * nw:wbuf[k + 1] + (i + 1) * nw]
                e = max(min(ext[n + i], nc) - n, 0)
                ti = work[tptr[n + i] + n:tptr[n + i] + n + e]
                for c in range(e):
                    wi[c] = ti[c]
                for c in range(e, nw):
                    wi[c] = z
                wext[i] = e
    return 0


@nb.njit(cache=True, nogil=True, inline="always")
def _forward_group(i, n, m, st):
    """Rows i..i+g of a step's forward substitution: (g, s, e, h): the rows' L over columns s..e (whole
    vectors, zero before each row's first nonzero ``st``), plus h columns of the group's own triangle."""
    e = min(i, n)
    g = 4 if i + 4 <= m and not (i < n < i + 4) else 1     # a group does not straddle L's triangle
    s = e
    for r in range(g):
        s = min(s, st[i + r])
    s = max(e - (e - s + _PAD - 1) // _PAD * _PAD, 0)
    h = 3 if g == 4 and i < n else 0
    return g, s, e, h


@nb.njit(cache=True, nogil=True, inline="always")
def _backward_group(i, ex, ncp):
    """Rows i-g+1..i of a step's back substitution: (g, e): the rows' U over columns i+1..e (whole vectors,
    zero beyond each row's last nonzero ``ex``, at most ``ncp``)."""
    g = 4 if i >= 3 else 1
    e = ex[i]
    for r in range(1, g):
        e = max(e, ex[i - r])
    e = min(i + 1 + (max(e, i + 1) - i - 1 + _PAD - 1) // _PAD * _PAD, ncp)
    return g, e


@nb.njit(cache=True, nogil=True)
def _pack_step(work, tptr, st, ex, n, m, ncp, F, fpos, B, bpos):
    """Copy a factored step's L and U into the solve's streams, in the order :func:`_solve` reads them:
    F from fpos (forward: each group's rows over their common columns), B from bpos (backward: each
    group's rows of U right of the group, then the 6 entries of U within it)."""
    i = 1
    while i < m:
        g, s, e, h = _forward_group(i, n, m, st)
        for r in range(g):
            src = work[tptr[i + r] + s:tptr[i + r] + e + h]
            dst = F[fpos:fpos + e + h - s]
            for q in range(e + h - s):
                dst[q] = src[q]
            fpos += e + h - s
        i += g
    i = n - 1
    while i >= 0:
        g, e = _backward_group(i, ex, ncp)
        for r in range(g - 1, -1, -1):
            src = work[tptr[i - r] + i + 1:tptr[i - r] + e]
            dst = B[bpos:bpos + e - i - 1]
            for q in range(e - i - 1):
                dst[q] = src[q]
            bpos += e - i - 1
        if g == 4:
            r0, r1, r2 = tptr[i - 3], tptr[i - 2], tptr[i - 1]
            B[bpos], B[bpos + 1], B[bpos + 2] = work[r2 + i], work[r1 + i - 1], work[r1 + i]
            B[bpos + 3], B[bpos + 4], B[bpos + 5] = work[r0 + i - 2], work[r0 + i - 1], work[r0 + i]
            bpos += 6
        i -= g
    return fpos, bpos


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _forward(y, F, rspan, ipiv, meta, nblocks):
    """Forward substitution on y (block order, padded by a vector), step by step, each step's
    interchanges first: its rows four at a time, one pass over y computing their four dot products
    (over the columns where any of them is nonzero), a small triangle finishing them."""
    N = nblocks
    offs = meta[0:N + 1]
    roff, fbase = meta[4 * N + 1:5 * N + 1], meta[6 * N + 2:7 * N + 2]
    z = F.dtype.type(0)
    for k in range(N):
        o = offs[k]
        n = offs[k + 1] - o
        m = offs[min(k + 2, N)] - o
        st = rspan[0, roff[k]:roff[k] + m]
        yk = y[o:o + m]
        for j in range(n):
            p = ipiv[o + j]
            if p != j:
                yk[j], yk[p] = yk[p], yk[j]
        pos = fbase[k]
        i = 1
        while i < m:
            g, s, e, h = _forward_group(i, n, m, st)
            w = e + h - s
            if g == 4:
                l0, l1 = F[pos:pos + w], F[pos + w:pos + 2 * w]
                l2, l3 = F[pos + 2 * w:pos + 3 * w], F[pos + 3 * w:pos + 4 * w]
                ys = yk[s:e]
                a0 = a1 = a2 = a3 = z
                for q in range(e - s):
                    v = ys[q]
                    a0 += l0[q] * v
                    a1 += l1[q] * v
                    a2 += l2[q] * v
                    a3 += l3[q] * v
                y0 = yk[i] - a0
                y1 = yk[i + 1] - a1
                y2 = yk[i + 2] - a2
                y3 = yk[i + 3] - a3
                if h:
                    q = e - s
                    y1 -= l1[q] * y0
                    y2 -= l2[q] * y0 + l2[q + 1] * y1
                    y3 -= l3[q] * y0 + l3[q + 1] * y1 + l3[q + 2] * y2
                yk[i], yk[i + 1], yk[i + 2], yk[i + 3] = y0, y1, y2, y3
            else:
                li = F[pos:pos + w]
                ys = yk[s:e]
                a0 = z
                for q in range(e - s):
                    a0 += li[q] * ys[q]
                yk[i] -= a0
            pos += g * w
            i += g


@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _backward(y, B, rspan, dinv, meta, nblocks, n_all):
    """Back substitution on y (block order, ``n_all`` unknowns, padded by a vector), from the last
    step to the first, four rows at a time (:func:`_forward`)."""
    N = nblocks
    offs = meta[0:N + 1]
    roff, bbase = meta[4 * N + 1:5 * N + 1], meta[7 * N + 2:8 * N + 2]
    z = B.dtype.type(0)
    for k in range(N - 1, -1, -1):
        o = offs[k]
        n = offs[k + 1] - o
        nc = offs[min(k + 3, N)] - o
        ncp = min((nc + _PAD - 1) // _PAD * _PAD, n_all + _PAD - o)
        ex = rspan[1, roff[k]:roff[k] + n]
        dk = dinv[o:o + n]
        yk = y[o:o + ncp]
        pos = bbase[k]
        i = n - 1
        while i >= 0:
            g, e = _backward_group(i, ex, ncp)
            w = e - i - 1
            xs = yk[i + 1:e]
            if g == 4:
                u0, u1 = B[pos:pos + w], B[pos + w:pos + 2 * w]
                u2, u3 = B[pos + 2 * w:pos + 3 * w], B[pos + 3 * w:pos + 4 * w]
                a0 = a1 = a2 = a3 = z
                for q in range(w):
                    v = xs[q]
                    a0 += u0[q] * v
                    a1 += u1[q] * v
                    a2 += u2[q] * v
                    a3 += u3[q] * v
                t = B[pos + 4 * w:pos + 4 * w + 6]
                x3 = (yk[i] - a3) * dk[i]
                x2 = (yk[i - 1] - a2 - t[0] * x3) * dk[i - 1]
                x1 = (yk[i - 2] - a1 - t[1] * x2 - t[2] * x3) * dk[i - 2]
                x0 = (yk[i - 3] - a0 - t[3] * x1 - t[4] * x2 - t[5] * x3) * dk[i - 3]
                yk[i - 3], yk[i - 2], yk[i - 1], yk[i] = x0, x1, x2, x3
                pos += 4 * w + 6
            else:
                ui = B[pos:pos + w]
                a0 = z
                for q in range(w):
                    a0 += ui[q] * xs[q]
                yk[i] = (yk[i] - a0) * dk[i]
                pos += w
            i -= g


@nb.njit(cache=True, nogil=True)
def _solve(b, perm, F, B, rspan, dinv, ipiv, meta, nblocks):
    """x with J x = b from the factors of :func:`_factor` (packed by :func:`_pack_step`), in one call:
    gather into the block order (in the factors' precision), :func:`_forward`, :func:`_backward`,
    scatter back into float64. The factors are read as two contiguous streams."""
    n_all = b.shape[0]
    y = np.zeros(n_all + _PAD, dtype=F.dtype)     # (padded: the last rows' dot products run on)
    for i in range(n_all):
        y[i] = b[perm[i]]
    _forward(y, F, rspan, ipiv, meta, nblocks)
    _backward(y, B, rspan, dinv, meta, nblocks, n_all)
    x = np.empty(n_all)
    for i in range(n_all):
        x[perm[i]] = y[i]
    return x


@nb.njit(cache=True, nogil=True)
def _solve_turned(b, triples, R, perm, F, B, rspan, dinv, ipiv, meta, nblocks):
    """P x with J x = P^T b (:func:`wilberviz.solver.solvers.linalg.rotate_triples` around
    :func:`_solve`), in one call."""
    x = _solve(rotate_triples(b, triples, R, True), perm, F, B, rspan, dinv, ipiv, meta, nblocks)
    return rotate_triples(x, triples, R, False)


# ---------------------------------------------------------------------------------------------------


class Chain:
    """One block-tridiagonal matrix in a fixed order (blocks of sizes ``b``): the storage layout of
    its block rows, the map of its values into them, the kernels' offsets, and its factors in one or
    two precisions. ``i``, ``j``: the row and column (in that order) of each value it will be given.
    :class:`BlockTriLU` factors one."""

    def __init__(self, i: np.ndarray, j: np.ndarray, b: np.ndarray):
        N = len(b)
        n = int(b.sum())
        offs = np.r_[0, np.cumsum(b)].astype(np.int64)
        block_of = np.repeat(np.arange(N), b)                      # block of each position in the order
        bi, bj = block_of[i], block_of[j]
        assert np.all(np.abs(bi - bj) <= 1), "the level partition is not block tridiagonal"
        # Block row r is stored row-major over the columns of the step that first holds it (step r-1,
        # for block row 0 step 0): block columns r-1..r+1, rows padded to whole vectors; then, for each
        # step k >= 1, a buffer for what step k-1 left of block row k, over block columns k..k+2.
        first = np.maximum(np.arange(N) - 1, 0)                    # that step
        nc = np.array([offs[min(k + 3, N)] - offs[k] for k in range(N)], dtype=np.int64)
        wide = (nc + _PAD - 1) // _PAD * _PAD
        regw = wide[first]
        reg = np.r_[0, np.cumsum(b * regw)].astype(np.int64)
        wsize = np.r_[0, (b * wide)[1:]]
        wbuf = reg[-1] + np.r_[0, np.cumsum(wsize)[:-1]].astype(np.int64)
        col = j - offs[first[bi]]                                  # column in that step's numbering
        dest = reg[bi] + (i - offs[bi]) * regw[bi] + col
        self.dest = dest.astype(np.int32 if dest.max(initial=0) < 2**31 else np.int64)
        self.span0 = np.zeros((2, n), dtype=np.int64)             # each row's first and last nonzero + 1
        first_nz = np.full(n, n, dtype=np.int64)
        np.minimum.at(first_nz, i, col)
        np.maximum.at(self.span0[1], i, col + 1)
        self.span0[0] = np.minimum(first_nz, self.span0[1])
        m = np.array([offs[min(k + 2, N)] - offs[k] for k in range(N)], dtype=np.int64)
        roff = np.r_[0, np.cumsum(m)[:-1]].astype(np.int64)
        # the solve's streams, per step at most: forward m rows over n + 3 + a vector's columns, backward
        # n rows over the step's columns plus each group's 6 entries
        fsize, bsize = m * (b + 3 + _PAD), b * (wide + 2)
        fbase, bbase = np.r_[0, np.cumsum(fsize)[:-1]], np.r_[0, np.cumsum(bsize)[:-1]]
        # per step and block row, for the kernels: offsets of the blocks, of the block rows' storage and its
        # row length, of the steps' buffers, of their rows in ``rows``, the steps' row lengths, the most
        # rows of a step, the offsets of the steps in the solve's streams
        self.meta = np.r_[offs, reg[:-1], regw, wbuf, roff, wide, m.max(), fbase, bbase].astype(np.int64)
        self._sizes = (int(reg[-1] + wsize.sum()), int(m.sum()), int(fsize.sum()), int(bsize.sum()))
        self.N, self.n, self.offs = N, n, offs
        self._arrays = {}
        self.lu = None

    def storage(self, dtype) -> tuple:
        """(work, rows, spans, reciprocal pivots, pivots, panel buffer, forward and backward streams) for
        factors in ``dtype``, allocated once (:meth:`drop` frees them)."""
        dtype = np.dtype(dtype)
        if dtype not in self._arrays:
            nw, nr, nf, nb = self._sizes
            self._arrays[dtype] = (np.zeros(nw, dtype), np.zeros(nr, np.int64), np.zeros((2, nr), np.int64),
                                   np.zeros(self.n, dtype), np.zeros(self.n, np.int64),
                                   np.zeros((_NB, int(self.meta[6 * self.N + 1])), dtype),
                                   np.zeros(nf, dtype), np.zeros(nb, dtype))
        return self._arrays[dtype]

    def drop(self, dtype) -> None:
        """Free the storage in ``dtype`` (the float64 one after a float32 factorization: a kept matrix
        rarely needs it; 12 MB for the pendulum, made again if needed)."""
        self._arrays.pop(np.dtype(dtype), None)

    def factor(self, dtype, data: np.ndarray) -> int:
        """Factor ``data`` (float64, in the order of ``i``, ``j``) in ``dtype`` with :func:`_factor`: 0,
        or 1 + the position of an exactly zero pivot (then no factors are kept)."""
        work, rows, rspan, dinv, ipiv, P, F, B = self.storage(dtype)
        info = _factor(work, data, self.dest, self.span0, self.meta, self.N, rows, rspan, dinv, ipiv, P,
                       P.view(np.int64 if P.itemsize == 8 else np.int32), F, B)
        self.lu = None if info else (F, B, rspan, dinv, ipiv)
        return info


class BlockTriLU(PatternLU):
    """LU of sparse matrices that share one pattern, block tridiagonal in a level ordering: ``factor(J)``
    then ``solve(b)``, the interface of :class:`wilberviz.solver.solvers.linalg.BandLU`.

    The ordering, the blocks and the map from ``J.data`` (CSC, sorted indices) into the block rows are
    rebuilt only when the pattern changes. A singular matrix raises RuntimeError. ``banded`` is False
    when the pattern went to a BandLU (``fallback``), whose factors and solves it then uses.

    >>> A = sp.csc_matrix(np.array([[0.0, 1, 0], [1, 3, 1], [0, 1, 2]]))     # a zero pivot first
    >>> lu = BlockTriLU(); lu.factor(A); bool(np.allclose(A @ lu.solve(np.ones(3)), 1))
    True
    >>> lu.factor(A, single=True); x = lu.solve(np.ones(3)); x = lu.solve(np.ones(3)); lu.solving_in_single
    True
    >>> bool(np.abs(A @ x - 1).max() < 1e-6)
    True
    """

    max_block = 300          # a larger block: the pattern goes to BandLU
    max_flop_ratio = 2.0     # more dense multiply-adds than this times the band LU's: the pattern goes to BandLU

    def __init__(self, weights: np.ndarray | None = None, single_tolerance: float = 0.05):
        super().__init__(weights, single_tolerance)
        self._chain = None
        self.fallback = None
        self.banded = True
        self._perm = None
        self.blocks = None

    @property
    def perm(self) -> np.ndarray | None:
        """The ordering: position i of the factored matrix is unknown perm[i] (None before a factor)."""
        return self.fallback.perm if self.fallback is not None else self._perm

    @property
    def solving_in_single(self) -> bool:
        """The solves of the current factorization use float32 factors."""
        return self.fallback.solving_in_single if self.fallback is not None else self._single

    @property
    def single_error(self) -> float:
        """The refinement check's relative correction of the current float32 factors (NaN: none yet)."""
        return self.fallback.single_error if self.fallback is not None else self._single_error

    # -- pattern -----------------------------------------------------------------------------------

    def _prepare(self, J: sp.csc_matrix) -> None:
        """Ordering, blocks, storage layout and scatter map of J's pattern, or a BandLU for it if its
        blocks do not pay."""
        n = J.shape[0]
        self._indptr, self._indices = J.indptr.copy(), J.indices.copy()
        self._chain = None
        perm, levels = level_order(J)
        b = block_partition(levels)
        flops = float(step_flops(b).sum())
        kl, ku = bandwidths(J, band_ordering(J))
        band_flops = float(n) * max(kl, 1) * max(kl + ku, 1)
        self.blocks, self.flops, self.band_flops = b, flops, band_flops
        if b.max() > self.max_block or flops > self.max_flop_ratio * band_flops:
            self.banded = False
            self.fallback = BandLU(weights=self.weights, single_tolerance=self.single_tolerance)
            return
        self.banded, self.fallback = True, None
        perm = order_within_blocks(_symmetric_graph(J), perm, b)
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        cols = np.repeat(np.arange(n), np.diff(J.indptr))
        self._chain = Chain(inv[J.indices], inv[cols], b)
        self._perm = perm

    # -- factor and solve --------------------------------------------------------------------------

    def factor(self, J: sp.spmatrix, single: bool = False) -> None:
        """Factor J (see the class docstring); ``single``: in float32 where its check passes (module
        docstring of :mod:`wilberviz.solver.solvers.linalg`)."""
        J = self._take(J)
        if not self.banded:
            self.fallback.factor(J, single=single)
            return
        if single and self._factor_in(np.float32, J, raise_singular=False):
            self._single = self._check = True
            self._chain.drop(np.float64)
            return
        self._factor_in(np.float64, J)

    def _factor_in(self, dtype, J: sp.csc_matrix, raise_singular: bool = True) -> bool:
        """J's values into the block rows in ``dtype``, factored; False (or RuntimeError) if singular."""
        info = self._chain.factor(dtype, np.ascontiguousarray(J.data, dtype=np.float64))
        if info:
            if raise_singular:
                raise RuntimeError(f"Factor is exactly singular (pivot {info})")
            return False
        return True

    def _solve_factored(self, b: np.ndarray) -> np.ndarray:
        c = self._chain
        F, B, rspan, dinv, ipiv = c.lu
        return _solve(b, self._perm, F, B, rspan, dinv, ipiv, c.meta, c.N)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with J x = b (float64) for the last factored J."""
        if not self.banded:
            return self.fallback.solve(b)
        b = np.ascontiguousarray(b, dtype=np.float64)
        return self._checked(self._solve_factored(b), b, self._solve_factored,
                             lambda: self._factor_in(np.float64, self._J))

    def solve_turned(self, b: np.ndarray, triples: np.ndarray, R: np.ndarray) -> np.ndarray | None:
        """``P x`` with ``J x = P^T b``, P the rotations ``R`` (k, 3, 3) of the index ``triples`` (k, 3)
        (:func:`wilberviz.solver.solvers.linalg.rotate_triples`), in one compiled call; None where that
        does not apply (the float32 factors' first solve, which is checked, or a BandLU fallback)."""
        if not self.banded or self._check:
            return None
        c = self._chain
        F, B, rspan, dinv, ipiv = c.lu
        return _solve_turned(np.ascontiguousarray(b, dtype=np.float64), triples, R, self._perm, F, B, rspan,
                             dinv, ipiv, c.meta, c.N)
