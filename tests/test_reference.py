"""The fitted helix: fit error, exact weak orthonormality, stress-free, strains against the helix."""

import numpy as np

from wilberviz.solver.pendulum.params import Parameters


def test_helix_fit_error_well_below_wire_radius(paper_card):
    card, model, _ = paper_card
    wire_radius = Parameters().spring.wire_diameter / 2
    # "well below": a tenth of the wire radius; measured 27 um against 500 um
    assert card.fit.centreline_error < 0.1 * wire_radius
    assert card.fit.director_error < 5e-3
    assert card.fit.constraint_residual < 1e-12


def test_reference_strains_are_those_of_the_helix(paper_card):
    _, model, _ = paper_card
    s = model.params.spring
    a = s.helix_angle
    kappa, tau = np.cos(a) ** 2 / s.coil_radius, np.sin(a) * np.cos(a) / s.coil_radius
    G0, K0 = model.beam.strains(model.beam.q0)
    # Frenet directors: Gamma0 = (1, 0, 0), K0 = (tau, 0, kappa). The centreline and the directors are
    # fitted separately; the fitted tangent r0'/J deviates from the helix's by ~ p * fit error / element
    # length = 3 * 27 um / 15.7 mm = 5e-3 rad, which is the size of the reference shear Gamma0_2.
    # Gamma0_1 = |r0'|/J d1.t: the weakly orthonormal d1 is unit only up to the director error (1.8e-3)
    assert np.abs(G0[..., 0] - 1).max() < 3e-3
    assert np.abs(G0[..., 1:]).max() < 1e-2
    assert np.abs(K0[..., 2] - kappa).max() < 3e-3 * kappa
    assert np.abs(K0[..., 0] - tau).max() < 0.2 * tau + 3e-3 * kappa
    assert np.abs(K0[..., 1]).max() < 3e-3 * kappa


def test_fitted_reference_is_stress_free(paper_card):
    card, model, _ = paper_card
    beam = model.beam
    f_int = beam.h(0, beam.q0, beam.u0)
    weight = card.bob_mass_kg * 9.81
    # internal forces of the reference vanish to rounding (EA * 1e-16 ~ 1e-11 N) next to the load
    assert np.abs(f_int).max() < 1e-9 * weight
