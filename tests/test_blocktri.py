"""The block-tridiagonal LU (wilberviz.solver.solvers.blocktri) against dense solves: the pendulum's Newton matrix,
shuffled block-banded and saddle-point matrices, pivoting across block rows, single precision and its
fallback, singular matrices, refactoring, and patterns that are not block banded."""

import doctest

import numpy as np
import pytest
import scipy.linalg as sl
import scipy.sparse as sp
from matrices import chain_kkt

import wilberviz.solver.solvers.blocktri as blocktri
from wilberviz.solver.solvers.blocktri import BlockTriLU
from wilberviz.solver.solvers.linalg import BandLU
from wilberviz.solver.system import Corotation

EPS = np.finfo(float).eps


def rel_err(x, x_ref):
    return np.abs(x - x_ref).max() / np.abs(x_ref).max()


def backward_error(A, x, b):
    """Normwise backward error |b - A x| / (|A| |x| + |b|) (max norms)."""
    return np.abs(b - A @ x).max() / (abs(A).sum(axis=1).max() * np.abs(x).max() + np.abs(b).max())


def block_banded(sizes, reach, rng, diag=4.0):
    """A random matrix with blocks of the given sizes, block (i, j) dense where |i - j| <= reach, the
    diagonal shifted by ``diag``; its unknowns in a random order."""
    offs = np.r_[0, np.cumsum(sizes)]
    n = offs[-1]
    A = np.zeros((n, n))
    for i in range(len(sizes)):
        for j in range(max(0, i - reach), min(len(sizes), i + reach + 1)):
            A[offs[i]:offs[i + 1], offs[j]:offs[j + 1]] = rng.standard_normal((sizes[i], sizes[j]))
    A += diag * np.eye(n)
    p = rng.permutation(n)
    return sp.csc_matrix(A[p][:, p])


def blocks_of(lu, J):
    """The diagonal blocks of J in the factorization's order."""
    Jp = J.toarray()[lu.perm][:, lu.perm]
    offs = np.r_[0, np.cumsum(lu.blocks)]
    return [Jp[offs[k]:offs[k + 1], offs[k]:offs[k + 1]] for k in range(len(lu.blocks))]


@pytest.fixture(scope="module")
def pendulum_matrix():
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.pendulum.params import Parameters
    from wilberviz.solver.solvers.generalized_alpha import GeneralizedAlpha, Scales
    m = Pendulum(Parameters())
    s = m.system
    it = GeneralizedAlpha(s, 5e-4, 0.5, scales=Scales(m.force_scale, m.length_scale, m.mass_scale))
    st = it.initial_state(0.0, s.q0, np.zeros(s.nq))
    return it.iteration_matrix(st.t + it.dt, st.q, st.u, st.udot, st.la), it.weights()


def test_docstring_examples():
    assert doctest.testmod(blocktri).failed == 0


def test_pendulum_matrix_matches_a_dense_solve(pendulum_matrix):
    J, weights = pendulum_matrix
    n = J.shape[0]
    lu = BlockTriLU(weights=weights)
    lu.factor(J)
    assert lu.banded and lu.blocks.max() <= 80 and lu.blocks.sum() == n
    b = np.random.default_rng(0).standard_normal(n)
    Jd = J.toarray()
    lu_d = sl.lu_factor(Jd)
    x_ref = sl.lu_solve(lu_d, b)
    cond = 1 / sl.lapack.dgecon(lu_d[0], np.abs(Jd).sum(axis=0).max(), norm="1")[0]
    x = lu.solve(b)
    # LU with partial pivoting is backward stable (growth ~1 here): backward error a small multiple of
    # eps, forward error within that times the condition number (about 1e9)
    assert backward_error(J, x, b) <= 100 * EPS
    assert rel_err(x, x_ref) <= 100 * EPS * cond
    # single precision: the first solve is checked and refined, the next ones are float32 solutions
    lu.factor(J, single=True)
    x1 = lu.solve(b)
    assert lu.solving_in_single and 0 < lu.single_error <= lu.single_tolerance
    x2 = lu.solve(b)
    err32 = rel_err(x2, x_ref)
    assert 1e-9 < err32 <= 100 * np.finfo(np.float32).eps * cond
    assert rel_err(x1, x_ref) < err32 / 10      # the refined first solve


@pytest.mark.parametrize("sizes,reach,blocks", [([5] * 12, 1, True), ([3, 7, 2, 9, 4, 6, 8, 1, 5], 1, True),
                                                ([10] * 30, 2, True), ([40] * 8, 1, True),
                                                ([1] * 50, 3, False)])
def test_shuffled_block_banded_matrices(sizes, reach, blocks):
    rng = np.random.default_rng(len(sizes) * 10 + reach)
    A = block_banded(sizes, reach, rng)
    lu = BlockTriLU()
    lu.factor(A)
    # the level partition finds the band behind the shuffle; a band of scalars (half band 3) is
    # cheaper as a band than as dense blocks and goes to BandLU
    assert lu.banded == blocks
    assert lu.blocks.max() < A.shape[0] / 2
    b = rng.standard_normal(A.shape[0])
    x_ref = np.linalg.solve(A.toarray(), b)
    # well-conditioned random matrices (cond < 1e4): 1e-11 is ample for a backward-stable LU
    assert rel_err(lu.solve(b), x_ref) <= 1e-11
    assert backward_error(A, lu.solve(b), b) <= 100 * EPS


def test_singular_leading_block_needs_pivoting_across_block_rows():
    rng = np.random.default_rng(4)
    A = block_banded([6] * 10, 1, rng)
    lu = BlockTriLU()
    lu.factor(A)
    first = lu.perm[:lu.blocks[0]]
    # same pattern, new values: the leading diagonal block becomes rank deficient (its rows summing to 0)
    Bd = A.toarray()
    Bd[first[-1], first] = -Bd[first[:-1]][:, first].sum(axis=0)
    B = A.copy()
    B.data = Bd[B.indices, np.repeat(np.arange(B.shape[1]), np.diff(B.indptr))]   # (explicit zeros kept)
    lead = blocks_of(lu, B)[0]
    assert np.linalg.matrix_rank(lead) < lead.shape[0]
    lu.factor(B)
    b = rng.standard_normal(B.shape[0])
    x_ref = np.linalg.solve(B.toarray(), b)
    assert rel_err(lu.solve(b), x_ref) <= 1e-10


def test_saddle_point_matrix_with_zero_multiplier_diagonal():
    rng = np.random.default_rng(5)
    K = chain_kkt(40, rng)
    assert (K.diagonal() == 0).sum() == 80                  # the multiplier rows
    lu = BlockTriLU()
    lu.factor(K)
    assert lu.banded
    assert any((np.diag(blk) == 0).any() for blk in blocks_of(lu, K))
    b = rng.standard_normal(K.shape[0])
    x_ref = np.linalg.solve(K.toarray(), b)
    # cond ~ 1e3: a backward-stable solve is within 1e-11
    assert rel_err(lu.solve(b), x_ref) <= 1e-11


def test_single_precision_refinement_check_and_its_fallback():
    rng = np.random.default_rng(6)
    A = block_banded([8] * 20, 1, rng)
    Ad = A.toarray()
    b = rng.standard_normal(A.shape[0])
    x_ref = np.linalg.solve(Ad, b)
    bound = 10 * np.finfo(np.float32).eps * np.linalg.cond(Ad)      # float32 LU, backward stable
    lu = BlockTriLU()
    lu.factor(A, single=True)
    x1 = lu.solve(b)
    assert lu.solving_in_single and 0 < lu.single_error <= min(bound, lu.single_tolerance)
    assert rel_err(x1, x_ref) <= bound ** 2          # refined once: about the square
    assert 1e-12 < rel_err(lu.solve(b), x_ref) <= bound             # the next solves: float32
    # two nearly equal rows of one pattern (cond ~ 1e9): float32 cannot hold the solution, the check
    # fails and the matrix is factored again in double precision for the rest of its solves
    R = A.tocsr()
    i = 0
    j = next(j for j in range(1, A.shape[0]) if np.array_equal(R[j].indices, R[i].indices))
    Cd = Ad.copy()
    Cd[i] = Cd[j] * (1 + 3e-7 * rng.standard_normal(A.shape[0]))     # a few float32 ulps apart
    C = A.copy()
    C.data = Cd[C.indices, np.repeat(np.arange(C.shape[1]), np.diff(C.indptr))]
    assert np.linalg.cond(C.toarray()) > 1e8
    lu = BlockTriLU()
    lu.factor(C, single=True)
    x_ref = np.linalg.solve(C.toarray(), b)
    for _ in range(2):
        assert rel_err(lu.solve(b), x_ref) <= 1e-6      # 10 eps cond: double precision
    assert not lu.solving_in_single and lu.single_error > lu.single_tolerance
    # a double factorization after a single one that was never solved: no check, exact solves
    lu.factor(A, single=True)
    lu.factor(A)
    assert not lu.solving_in_single and np.isnan(lu.single_error)
    assert rel_err(lu.solve(b), np.linalg.solve(Ad, b)) <= 1e-11


def test_exactly_singular_matrix_is_an_error():
    A = sp.csc_matrix(np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]]))
    for single in (False, True):
        with pytest.raises(RuntimeError, match="Factor is exactly singular"):
            BlockTriLU().factor(A, single=single)
    rng = np.random.default_rng(7)
    B = block_banded([5] * 8, 1, rng).toarray()
    B[:, 13] = 0.0                                            # a zero column
    with pytest.raises(RuntimeError, match="singular"):
        BlockTriLU().factor(sp.csc_matrix(B))


def test_refactoring_the_same_pattern_reuses_the_maps():
    rng = np.random.default_rng(8)
    K = chain_kkt(30, rng)
    lu = BlockTriLU()
    lu.factor(K)
    perm, dest, work = lu.perm, lu._chain.dest, lu._chain.storage(np.float64)[0]
    b = rng.standard_normal(K.shape[0])
    for scale in (0.1, 0.5):
        K2 = K.copy()
        K2.data = K2.data * (1 + scale * rng.standard_normal(K2.nnz))      # same pattern, new values
        lu.factor(K2)
        assert lu.perm is perm and lu._chain.dest is dest and lu._chain.storage(np.float64)[0] is work
        assert rel_err(lu.solve(b), np.linalg.solve(K2.toarray(), b)) <= 1e-10
    # a matrix of another pattern gets its own maps
    lu.factor(block_banded([4] * 10, 1, rng))
    assert lu.perm is not perm


def test_disconnected_pattern_and_duplicate_entries():
    rng = np.random.default_rng(9)
    parts = [block_banded([4] * 6, 1, rng), sp.identity(3) * 2.0, block_banded([3] * 5, 1, rng)]
    A = sp.block_diag(parts, format="csc")
    p = rng.permutation(A.shape[0])
    A = A[p][:, p].tocsc()
    lu = BlockTriLU()
    lu.factor(A)
    assert lu.banded
    b = rng.standard_normal(A.shape[0])
    assert rel_err(lu.solve(b), np.linalg.solve(A.toarray(), b)) <= 1e-11
    # duplicate entries of a CSC matrix add up (as in A @ x): every entry of A twice
    counts = np.diff(A.indptr)
    cols = np.repeat(np.arange(A.shape[1]), counts)
    order = np.argsort(np.r_[cols, cols], kind="stable")
    D = sp.csc_matrix((np.r_[A.data, A.data][order], np.r_[A.indices, A.indices][order], 2 * A.indptr),
                      shape=A.shape)
    assert D.nnz == 2 * A.nnz
    lu = BlockTriLU()
    lu.factor(D)
    assert rel_err(lu.solve(b), np.linalg.solve(2 * A.toarray(), b)) <= 1e-11


def test_patterns_that_are_not_block_banded():
    rng = np.random.default_rng(10)
    # an arrow: a full first row and column; the levels are {leaf}, {hub}, the rest - one dense block
    n = 150
    A = sp.lil_matrix(sp.identity(n) * 4.0)
    A[0, :] = rng.standard_normal(n)
    A[:, 0] = rng.standard_normal((n, 1))
    A[0, 0] = n
    A = A.tocsc()
    lu = BlockTriLU()
    lu.factor(A)
    b = rng.standard_normal(n)
    assert rel_err(lu.solve(b), np.linalg.solve(A.toarray(), b)) <= 1e-11
    # a random sparse pattern (an expander): the levels grow at once, a block would exceed max_block,
    # and the matrix goes to BandLU (which itself falls back to SuperLU)
    n = 800
    R = sp.random(n, n, density=4 / n, random_state=11, format="csc") + 5 * sp.identity(n, format="csc")
    lu = BlockTriLU()
    lu.factor(R.tocsc(), single=True)
    assert not lu.banded and lu.fallback is not None and lu.perm is not None
    b = rng.standard_normal(n)
    assert rel_err(lu.solve(b), np.linalg.solve(R.toarray(), b)) <= 1e-10


@pytest.mark.parametrize("single", [False, True])
@pytest.mark.parametrize("make", [BlockTriLU, BandLU], ids=["BlockTriLU", "BandLU"])
def test_turned_solve_is_the_rotated_dense_solve(make, single):
    """Corotation.solve(lu, b) = P J^-1 P^T b with P the rotations R on the index triples: the first
    (checked) float32 solve, a later one, and float64, against scipy.linalg.solve, to the same bounds
    as the plain solve (P is orthogonal, so it changes no error). BlockTriLU turns and solves in one
    kernel (solve_turned) except at the checked first solve; BandLU turns, solves and turns back."""
    rng = np.random.default_rng(11)
    A = block_banded([9] * 12, 1, rng)
    n = A.shape[0]
    triples = rng.permutation(n)[: 3 * (n // 4)].reshape(-1, 3)     # some entries stay unturned
    R = np.array([sl.expm(np.cross(np.eye(3), rng.standard_normal(3))) for _ in triples])
    P = np.eye(n)
    for (i, j, k), Rk in zip(triples, R):
        P[np.ix_([i, j, k], [i, j, k])] = Rk
    turn = Corotation(triples, R)
    b = rng.standard_normal(n)
    x_ref = P @ sl.solve(A.toarray(), P.T @ b)
    bound = 10 * np.finfo(np.float32).eps * np.linalg.cond(A.toarray()) if single else 1e-11
    lu = make()
    lu.factor(A, single=single)
    if make is BlockTriLU:
        assert (lu.solve_turned(b, turn.triples, turn.R) is None) == single     # the check comes first
    first = turn.solve(lu, b)
    assert rel_err(first, x_ref) <= (bound ** 2 if single else bound)
    if make is BlockTriLU:
        assert lu.solve_turned(b, turn.triples, turn.R) is not None
    again = turn.solve(lu, b)
    assert rel_err(again, x_ref) <= bound
    assert rel_err(again, P @ lu.solve(P.T @ b)) <= 1e-12         # the same factors, turned by hand
