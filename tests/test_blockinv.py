"""Block Thomas (wilberviz.solver.solvers.blockinv) against dense solves: random block-tridiagonal
matrices in both work precisions, the pendulum's Newton matrix, and the pivoted chain taking over
where a pivot block is singular."""

import doctest

import numpy as np
from test_blocktri import backward_error, block_banded, blocks_of, pendulum_matrix, rel_err  # noqa: F401

import wilberviz.solver.solvers.blockinv as blockinv
from wilberviz.solver.solvers.blockinv import Thomas
from wilberviz.solver.solvers.blocktri import BlockTriLU

EPS32 = np.finfo(np.float32).eps


def test_docstring_examples():
    assert doctest.testmod(blockinv).failed == 0


def test_random_block_tridiagonal_matrices_in_both_work_precisions():
    rng = np.random.default_rng(11)
    for sizes in ([5] * 12, [3, 7, 2, 9, 4, 6, 8, 1, 5], [54] * 6 + [30]):
        n, offs = int(np.sum(sizes)), np.r_[0, np.cumsum(sizes)]
        p = rng.permutation(n)                              # block k: unknowns p[offs[k]:offs[k + 1]]
        A = np.zeros((n, n))
        for k in range(len(sizes)):
            for m in range(max(0, k - 1), min(len(sizes), k + 2)):
                rows, cols = p[offs[k]:offs[k + 1]], p[offs[m]:offs[m + 1]]
                A[np.ix_(rows, cols)] = rng.standard_normal((len(rows), len(cols)))
        A[np.arange(n), np.arange(n)] += 4.0 * np.sqrt(np.max(sizes))
        inv = np.empty(n, dtype=np.int64)
        inv[p] = np.arange(n)
        i, j = np.nonzero(A)
        b = rng.standard_normal(n)
        x_ref = np.linalg.solve(A, b)
        cond = np.linalg.cond(A)
        for work in (np.float64, np.float32):
            t = Thomas(inv[i], inv[j], np.array(sizes), work=work)
            for stream in (np.float64, np.float32):
                assert t.factor(stream, A[i, j]) == 0
                # diagonally dominant (cond < 30): an LU without interchanges between block rows is
                # backward stable, so the error is the lower precision's rounding times the condition
                double = work == np.float64 and stream == np.float64
                bound = 100 * (np.finfo(float).eps if double else EPS32) * cond
                assert rel_err(t.solve(b, p), x_ref) <= bound, (sizes, work, stream)


def test_pendulum_matrix_by_block_thomas_matches_a_dense_solve(pendulum_matrix):
    J, weights = pendulum_matrix
    n = J.shape[0]
    b = np.random.default_rng(0).standard_normal(n)
    Jd = J.toarray()
    x_ref = np.linalg.solve(Jd, b)
    cond = np.linalg.cond(Jd)                               # about 1e9: units, not near-singularity
    lu = BlockTriLU(weights=weights)
    lu.factor(J, single=True)
    assert lu.block_thomas and lu.solving_in_single
    # the chain's blocks [1, 12, 65, 54, ...] merged so that no pivot block is a lone multiplier
    assert lu._thomas.offs[1] == 78
    x1, x2 = lu.solve(b), lu.solve(b)
    assert 0 < lu.single_error <= lu.single_tolerance and lu.block_thomas
    err32 = rel_err(x2, x_ref)
    # float32 factors: the error is float32's rounding times the condition number
    assert 1e-9 < err32 <= 100 * EPS32 * cond
    assert rel_err(x1, x_ref) < err32 / 10                 # the refined first solve
    # the same factors in float64: no pivoting between block rows, still about eps times cond
    t = Thomas(*(np.argsort(lu.perm)[ix] for ix in (J.tocoo().row, J.tocoo().col)),
               np.diff(lu._thomas.offs))
    Jc = J.tocoo()
    assert t.factor(np.float64, Jc.data) == 0
    x = t.solve(b, lu.perm)
    assert rel_err(x, x_ref) <= 100 * np.finfo(float).eps * cond
    assert backward_error(J, x, b) <= 1e-12
    # a double factorization is the pivoted chain's
    lu.factor(J)
    assert not lu.block_thomas and rel_err(lu.solve(b), x_ref) <= 100 * np.finfo(float).eps * cond


def test_a_singular_pivot_block_goes_to_the_pivoted_chain():
    rng = np.random.default_rng(4)
    A = block_banded([6] * 10, 1, rng)
    lu = BlockTriLU()
    lu.factor(A, single=True)
    assert lu.block_thomas
    first = lu.perm[:lu.blocks[0]]
    # same pattern, a row of the leading diagonal block zero: S_0 is singular, the matrix is not (the
    # row reaches into the next block)
    Bd = A.toarray()
    Bd[first[-1], first] = 0.0
    B = A.copy()
    B.data = Bd[B.indices, np.repeat(np.arange(B.shape[1]), np.diff(B.indptr))]   # (explicit zeros kept)
    assert not blocks_of(lu, B)[0][-1].any() and Bd[first[-1]].any()
    lu.factor(B, single=True)
    assert not lu.block_thomas and lu.solving_in_single
    b = rng.standard_normal(B.shape[0])
    x_ref = np.linalg.solve(Bd, b)
    lu.solve(b)
    # the chain's float32 factors with partial pivoting across block rows (cond ~ 1e2-1e3 here)
    assert rel_err(lu.solve(b), x_ref) <= 100 * EPS32 * np.linalg.cond(Bd)
    lu.factor(A, single=True)                               # regular again: Thomas again
    assert lu.block_thomas
    assert rel_err(lu.solve(b), np.linalg.solve(A.toarray(), b)) <= 1e-6


def test_without_thomas_the_chain_factors_in_single_precision(pendulum_matrix):
    J, weights = pendulum_matrix
    lu = BlockTriLU(weights=weights, thomas=False)
    lu.factor(J, single=True)
    assert not lu.block_thomas and lu.solving_in_single
    b = np.random.default_rng(1).standard_normal(J.shape[0])
    Jd = J.toarray()
    lu.solve(b)
    assert lu.single_error <= lu.single_tolerance
    assert rel_err(lu.solve(b), np.linalg.solve(Jd, b)) <= 100 * EPS32 * np.linalg.cond(Jd)
