"""The bob's mass properties from its geometry, and its Cardan kinematics."""

import numpy as np
import pytest

from wilberviz.solver.parts.rigid_body import angles_from_matrix, cardan_matrix
from wilberviz.solver.pendulum.bob import eccentricity_for_inertia, mass_properties
from wilberviz.solver.pendulum.params import Bob

PAPER = np.array([1.468e-4, 1.468e-4, 1.247e-4])


def test_default_bob_has_the_papers_mass_and_inertia():
    mp = mass_properties(Bob())
    assert abs(mp.mass / 0.469 - 1) < 2e-3
    assert np.all(np.abs(np.array(mp.principal_moments) / PAPER - 1) < 2e-3)
    assert np.abs(mp.Theta - np.diag(np.diag(mp.Theta))).max() < 1e-18   # principal axes = body axes


def test_inertia_grows_monotonically_with_the_eccentricity_at_constant_mass():
    lo, hi = Bob().eccentricity_range
    es = np.linspace(lo, hi, 60)
    props = [mass_properties(Bob(eccentricity=e)) for e in es]
    I_zz = np.array([p.Theta[2, 2] for p in props])
    assert np.all(np.diff(I_zz) > 0)
    assert np.ptp([p.mass for p in props]) < 1e-15
    # parallel axes: I_zz(e) - I_zz(0) = 4 m_nut ((r0 + e)^2 - r0^2), a parabola in e
    coef = np.polyfit(es, I_zz, 2)
    assert np.abs(np.polyval(coef, es) - I_zz).max() < 1e-15


def test_eccentricity_for_inertia_inverts_the_map():
    e = eccentricity_for_inertia(Bob(), 1.4e-4)
    assert abs(mass_properties(Bob(eccentricity=e)).Theta[2, 2] - 1.4e-4) < 1e-15
    assert eccentricity_for_inertia(Bob(), 1.0) is None


@pytest.mark.parametrize("angles", [(0.3, -0.2, 0.5), (7.5, 0.1, -0.3), (-4.0, 1.2, 2.9)])
def test_cardan_angles_round_trip_with_a_continuous_first_angle(angles):
    A = cardan_matrix(np.array(angles))
    assert np.allclose(A @ A.T, np.eye(3), atol=1e-15) and abs(np.linalg.det(A) - 1) < 1e-14
    back = angles_from_matrix(A, alpha_prev=angles[0] + 0.1)
    assert np.allclose(back, angles, atol=1e-12)
