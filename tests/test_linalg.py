"""The integrator's sparse LU: band ordering and LAPACK band factorization against dense solves."""

import numpy as np
import pytest
import scipy.sparse as sp
from matrices import chain_kkt

from wilberviz.solver.solvers.blocktri import BlockTriLU
from wilberviz.solver.solvers.linalg import BandLU, band_ordering, bandwidths


def test_ordering_recovers_the_band_of_a_shuffled_chain():
    rng = np.random.default_rng(1)
    K = chain_kkt(60, rng)
    assert max(bandwidths(K, np.arange(K.shape[0]))) > 200        # shuffled: no band
    # node-wise order: 6 unknowns per node, couplings reach 2 nodes -> half band 6 * 2 + 5 = 17
    assert max(bandwidths(K, band_ordering(K))) <= 17


def test_band_lu_matches_a_dense_solve_and_keeps_its_ordering():
    rng = np.random.default_rng(2)
    K = chain_kkt(40, rng)
    lu = BandLU()
    lu.factor(K)
    assert lu.banded
    perm = lu.perm
    b = rng.standard_normal(K.shape[0])
    x_ref = np.linalg.solve(K.toarray(), b)
    # a well-conditioned test matrix: LU with partial pivoting is backward stable, 1e-10 is ample
    assert np.abs(lu.solve(b) - x_ref).max() <= 1e-10 * np.abs(x_ref).max()
    K2 = K.copy()
    K2.data = K2.data * (1 + 0.1 * rng.standard_normal(K2.nnz))   # same pattern, new values
    lu.factor(K2)
    assert lu.perm is perm
    x2 = np.linalg.solve(K2.toarray(), b)
    assert np.abs(lu.solve(b) - x2).max() <= 1e-10 * np.abs(x2).max()


def test_arrow_matrix_falls_back_to_superlu():
    n = 200
    A = sp.lil_matrix(sp.identity(n) * 4.0)
    A[0, :] = 1.0
    A[:, 0] = 1.0
    A[0, 0] = n
    A = A.tocsc()
    lu = BandLU()
    lu.factor(A)
    assert not lu.banded             # a full row and column: band storage would be n^2
    b = np.arange(n, dtype=float)
    assert np.abs(A @ lu.solve(b) - b).max() <= 1e-10 * np.abs(b).max()


def test_singular_matrix_is_an_error():
    A = sp.csc_matrix(np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]]))
    with pytest.raises(RuntimeError, match="singular"):
        BandLU().factor(A)


def test_single_precision_where_its_refinement_check_passes():
    rng = np.random.default_rng(3)
    K = chain_kkt(40, rng)
    Kd = K.toarray()
    lu = BandLU()
    lu.factor(K, single=True)
    b = rng.standard_normal(K.shape[0])
    x_ref = np.linalg.solve(Kd, b)
    # float32 (eps 6e-8) LU is backward stable: forward error within a few eps times the condition
    bound = 10 * 6e-8 * np.linalg.cond(Kd)
    # the first solve is checked by one refinement step and comes out refined: about bound squared
    assert np.abs(lu.solve(b) - x_ref).max() <= bound**2 * np.abs(x_ref).max()
    assert lu.solving_in_single and 0 < lu.single_error <= min(bound, lu.single_tolerance)
    b2 = rng.standard_normal(K.shape[0])
    x2_ref = np.linalg.solve(Kd, b2)
    err = np.abs(lu.solve(b2) - x2_ref).max() / np.abs(x2_ref).max()
    assert 1e-12 < err <= bound          # single precision, really
    # a double factorization right after a single one that was never solved: no check, exact solves
    lu.factor(K, single=True)
    lu.factor(K)
    assert np.abs(lu.solve(b) - x_ref).max() <= 1e-10 * np.abs(x_ref).max()
    assert not lu.solving_in_single and np.isnan(lu.single_error)


@pytest.mark.parametrize("LU", [BandLU, BlockTriLU])
def test_single_precision_is_judged_in_the_callers_weighted_norm(LU):
    # x = (1, 1e8): in float32 the small component is lost (b1 = 1e8 + 1 rounds to 1e8). Unweighted
    # that is a 1e-8 relative error, and single precision is kept; weighted by (1e8, 1) - the
    # small component matters as much as the large one - the matrix is factored again in double
    # precision, and the solves are exact.
    A = sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 1e-8]]))
    b = np.array([1e8 + 1, 1.0])
    lu = LU()
    lu.factor(A, single=True)
    lu.solve(b)
    assert lu.solving_in_single and lu.single_error < 1e-6
    lu = LU(weights=np.array([1e8, 1.0]))
    lu.factor(A, single=True)
    for _ in range(2):
        # double precision: exact to rounding (1e-16 relative to 1e8)
        assert np.abs(lu.solve(b) - [1.0, 1e8]).max() <= 1e-7
    assert not lu.solving_in_single and lu.single_error > lu.single_tolerance
