"""B-spline bases: partition of unity, derivatives, polynomial reproduction, quadrature tables."""

import numpy as np
import pytest

from wilberviz.solver.discretization.bspline import Mesh, basis, open_uniform_knots


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_partition_of_unity(degree):
    knots = open_uniform_knots(7, degree)
    x = np.random.default_rng(0).uniform(0, 1, 200)
    B = basis(knots, degree, np.r_[0.0, x, 1.0])
    assert np.abs(B.sum(axis=1) - 1).max() < 1e-14          # exact up to rounding
    mesh = Mesh(7, degree)
    assert np.abs(mesh.N.sum(axis=-1) - 1).max() < 1e-14
    assert np.abs(mesh.dN.sum(axis=-1)).max() < 1e-11        # derivative of the constant 1


@pytest.mark.parametrize("degree", [2, 3])
def test_derivatives_against_central_differences(degree):
    knots = open_uniform_knots(5, degree)
    x = np.random.default_rng(1).uniform(0.01, 0.99, 50)
    x = x[np.min(np.abs(x[:, None] - np.linspace(0, 1, 6)[None]), axis=1) > 1e-3]  # away from knots
    h = 1e-6
    fd = (basis(knots, degree, x + h) - basis(knots, degree, x - h)) / (2 * h)
    # central differences: error ~ h^2 N''' ~ 1e-12 * 5^3 * degree!; 1e-6 leaves room for rounding (1e-16/1e-6)
    assert np.abs(fd - basis(knots, degree, x, 1)).max() < 1e-6


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_exact_reproduction_of_polynomials(degree):
    mesh = Mesh(6, degree)
    x = np.linspace(0, 1, 97)
    for k in range(degree + 1):
        coeffs = mesh.fit(x, x**k)
        xf = np.random.default_rng(k).uniform(0, 1, 300)
        assert np.abs(mesh.evaluate(coeffs, xf) - xf**k).max() < 1e-12
        if k:
            assert np.abs(mesh.evaluate(coeffs, xf, 1) - k * xf ** (k - 1)).max() < 1e-10
    # one degree more is not reproduced
    coeffs = mesh.fit(x, x ** (degree + 1))
    assert np.abs(mesh.evaluate(coeffs, x) - x ** (degree + 1)).max() > 1e-8


def test_gauss_tables_integrate_exactly():
    mesh = Mesh(10, 3)
    assert abs(mesh.w.sum() - 1.0) < 1e-14
    # int_0^1 x^7 = 1/8 exactly with 4 Gauss points per element
    assert abs((mesh.w * mesh.xi**7).sum() - 1 / 8) < 1e-14
    # int N_a = (t_{a+p+1} - t_a)/(p+1), a standard B-spline identity
    integ = np.zeros(mesh.nbasis)
    np.add.at(integ, mesh.elnodes[:, None, :].repeat(4, 1), mesh.w[:, :, None] * mesh.N)
    t = mesh.knots
    assert np.allclose(integ, (t[4:] - t[:-4]) / 4, atol=1e-15)


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_reduced_rule_has_one_point_per_derivative_coefficient(degree):
    mesh = Mesh(12, degree)
    rule = mesh.reduced_rule()
    assert (rule.w > 0).sum() == mesh.nbasis - 1
    assert abs(rule.w.sum() - 1.0) < 1e-14
    # the derivative spline's collocation matrix at those points is square and regular: no hourglass
    pts = rule.xi[rule.w > 0]
    Bd = basis(mesh.knots[1:-1], degree - 1, pts)
    assert np.linalg.matrix_rank(Bd) == mesh.nbasis - 1


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_basis_matches_scipy(degree):
    # scipy's design matrix is an independent implementation of the same definition (de Boor)
    from scipy.interpolate import BSpline

    for elements in (1, 5, 128):
        knots = open_uniform_knots(elements, degree)
        x = np.r_[0.0, np.random.default_rng(degree).uniform(0, 1, 300), np.linspace(0, 1, elements + 1), 1.0]
        ref = BSpline.design_matrix(x, knots, degree, extrapolate=False).toarray()
        assert np.abs(basis(knots, degree, x) - ref).max() < 1e-14     # both sum products of <= p+1 ratios
