"""The spring against theory: open-coil linear stiffnesses, Love's uniform helix under the weight."""

import numpy as np
import pytest

from wilberviz.solver.parts.loads import BodyLoad
from wilberviz.solver.pendulum.cache import Cache
from wilberviz.solver.pendulum.model import ALPHA, Pendulum, Z
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.theory import LoveHelix, open_coiled
from wilberviz.solver.system import System


@pytest.fixture(scope="module")
def weightless():
    return Pendulum(Parameters().with_values(environment={"gravity": 0.0}))


def _static_response(model, force=(0, 0, 0), moment=(0, 0, 0)):
    load = BodyLoad(model.bob, force=force, moment=moment)
    system = System(model.parts + [load])
    state = model.solver(system).newton(system.q0, np.zeros(system.nla))
    assert state.constraint_residual < 1e-10
    return model.bob_coordinates(state.q) - model.bob_coordinates(system.q0)


def test_axial_stiffness_under_one_percent_of_the_weight(weightless):
    F = 0.01 * weightless.mass_properties.mass * 9.81
    dq = _static_response(weightless, force=(0, 0, -F))
    k_fe = F / -dq[Z]
    k_theory, _, _ = open_coiled(weightless.params.spring)
    assert abs(k_fe / k_theory - 1) < 0.03          # measured: -0.5 %


def test_torsional_stiffness_under_a_small_axial_couple(weightless):
    M = 1e-5                                         # N m: turns the bob by ~2 mrad
    dq = _static_response(weightless, moment=(0, 0, M))
    delta_fe = M / dq[ALPHA]
    _, delta_theory, _ = open_coiled(weightless.params.spring)
    assert abs(delta_fe / delta_theory - 1) < 0.03   # measured: +1.4 % (-0.01 % without the 1 % stabilization)


def test_loaded_equilibrium_and_tangent_stiffness_match_love(paper_card):
    card, model, eq = paper_card
    s = model.params.spring
    P = (card.bob_mass_kg + s.mass / 2) * 9.81       # mean tension along the wire
    love = LoveHelix(s).equilibrium(P)
    assert abs(card.static_stretch_m / love.stretch - 1) < 0.05
    assert abs(card.static_twist_rad / love.twist - 1) < 0.05
    assert abs(card.axial_stiffness_N_per_m / love.stiffness[0, 0] - 1) < 0.05
    assert abs(card.torsional_stiffness_Nm_per_rad / love.stiffness[1, 1] - 1) < 0.05
    assert abs(card.coupling_N / love.stiffness[0, 1] - 1) < 0.05
    # the pre-stressed coupling is some 40 times the unloaded one: the test is not the linear theory
    assert abs(card.coupling_N) > 10 * abs(open_coiled(s)[2])
    # a potential's Hessian: the two mixed differences agree
    assert card.coupling_asymmetry < 1e-4


def test_converged_states_satisfy_the_constraints(paper_card):
    card, model, eq = paper_card
    # max-norm of g: weak orthonormality integrals (dimensionless) and joint gaps (m, dimensionless)
    assert eq.constraint_residual < 1e-10
    g = model.system.g(0, eq.q)
    assert np.abs(g).max() < 1e-10
    # the loaded state is an equilibrium: force residual in newtons, relative to the weight
    assert eq.force_residual < 1e-8 * card.bob_mass_kg * 9.81


def test_love_theory_reduces_to_the_open_coil_formulas():
    s = Parameters().spring
    k, delta, K = open_coiled(s)
    H = LoveHelix(s).equilibrium(0.0).stiffness
    assert np.allclose([H[0, 0], H[1, 1], H[0, 1]], [k, delta, K], rtol=1e-9)


def test_no_spurious_zero_energy_modes(paper_card):
    """The reduced axial/shear rule must not leave a mechanism: the stiffness projected onto the
    constraint manifold is positive definite at the loaded equilibrium (the softest physical mode,
    the bob's swing, sits at 3.4e-5 in these mixed units; a mechanism would give ~1e-12 or less)."""
    import scipy.linalg as sl

    card, model, eq = paper_card
    s = model.system
    u = np.zeros(s.nq)
    K = -(s.h_q(0, eq.q, u) + s.W_la_q(0, eq.q, eq.la)).toarray()
    Z = sl.null_space(s.g_q(0, eq.q).toarray())
    w = np.linalg.eigvalsh(0.5 * (Z.T @ K @ Z + (Z.T @ K @ Z).T))
    assert Z.shape[1] == s.nq - s.nla                       # the constraints are independent
    assert w[0] > 1e-6


@pytest.mark.parametrize("environment", [{}, {"gravity": 20.0}])
def test_the_equilibrium_from_the_loaded_helix_is_the_load_stepping_s(environment):
    # two ways to one state: a damped Newton at full gravity from the Love estimate, and continuation
    # in the load from the unloaded helix (at g = 20 the bob turns by more than pi: alpha continued)
    model = Pendulum(Parameters().with_values(environment=environment))
    s = model.system
    eq = model.static_equilibrium(cache=Cache(None))
    stepped = model.solver().continuation(s.q0, np.zeros(s.nla), lambda load: (s, load))
    assert eq.load_steps == 1 and stepped.load_steps > 1
    assert eq.iterations < stepped.iterations / 3          # the point of the estimate (23 against 116)
    # both stop below 1e-9 of the weight, which through the soft modes leaves the positions up to
    # about 1e-7 m apart (measured here: 3e-15 and 3e-12 m; 7e-7 m for a spring of half the moduli)
    assert np.abs(eq.q - stepped.q).max() < 1e-7
    assert abs(model.bob_coordinates(eq.q)[ALPHA]) > np.pi or not environment


def test_a_start_that_does_not_converge_falls_back_to_load_stepping(monkeypatch):
    model = Pendulum()
    monkeypatch.setattr(model, "loaded_helix", lambda: np.full(model.system.nq, np.nan))
    eq = model.static_equilibrium(cache=Cache(None))
    assert eq.load_steps == 10 and eq.force_residual < 1e-9 * model.force_scale
