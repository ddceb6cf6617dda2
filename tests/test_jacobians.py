"""Every analytic Jacobian against central finite differences, on a perturbed state.

Central differences with step 1e-6 have truncation error ~1e-12 |f'''| and rounding ~1e-10 |f|;
the tolerance 1e-6 relative to the largest Jacobian entry leaves room for both.
"""

from functools import partial

import numpy as np
import pytest

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.parts.beam import CrossSection, DirectorBeam
from wilberviz.solver.parts.joints import BeamNodeFrame, BodyFrame, FixedFrame, RigidConnection
from wilberviz.solver.parts.loads import BodyLoad, NodeLoad
from wilberviz.solver.parts.reference import fit_reference, helix
from wilberviz.solver.parts.rigid_body import RigidBodyCardan, cardan_matrix
from wilberviz.solver.system import System

RNG = np.random.default_rng(42)


def dense(triplets, shape):
    r, c, v = triplets
    out = np.zeros(shape)
    np.add.at(out, (r, c), v)
    return out


def fd(f, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = eps
        cols.append((f(x + dx) - f(x - dx)) / (2 * eps))
    return np.column_stack(cols)


def assert_jacobian(analytic, numeric, rtol=1e-6):
    scale = max(np.abs(numeric).max(), 1e-12)
    assert np.abs(analytic - numeric).max() <= rtol * scale


@pytest.fixture(scope="module")
def small_model():
    """A 2-coil helix of 16 elements welded to a bob and clamped: every part, small enough for full FD."""
    mesh = Mesh(16, 3)
    Q0, _ = fit_reference(mesh, helix(0.016, 2.0, 0.002))
    g = np.array([0, 0, -9.81])
    beam = DirectorBeam(mesh, CrossSection.circular(1e-3, 206e9, 81.5e9, 7850.0), Q0, gravity=g)
    Theta = np.diag([1.4e-4, 1.5e-4, 1.2e-4])
    bob = RigidBodyCardan(0.47, Theta, [0, 0, -0.0255, 0, 0, 0], gravity=g)
    clamp = RigidConnection(BeamNodeFrame(beam, -1), FixedFrame(Q0[-1, :3], Q0[-1, 3:].reshape(3, 3).T), Q0[-1],
                            np.zeros(0))
    joint = RigidConnection(BeamNodeFrame(beam, 0), BodyFrame(bob, Q0[0, :3] - bob.q0[:3]), Q0[0], bob.q0)
    load = BodyLoad(bob, force=[0.1, 0.2, -0.3], moment=[1e-3, -2e-3, 3e-3])
    tip = NodeLoad(beam, 3, force=[0.1, 0, 0], moment=[0.01, 0.02, -0.03])
    sys_ = System([beam, bob, clamp, joint, load, tip])
    q = sys_.q0 + 1e-3 * RNG.standard_normal(sys_.nq)
    q[sys_.coordinates(bob)[3:]] += [0.7, 0.3, -0.2]            # large angles for the bob
    u = RNG.standard_normal(sys_.nq)
    la = RNG.standard_normal(sys_.nla)
    return dict(sys=sys_, beam=beam, bob=bob, clamp=clamp, joint=joint, load=load, tip=tip, q=q, u=u, la=la)


def test_beam_internal_force_jacobian(small_model):
    m = small_model
    beam, q = m["beam"], m["q"][m["sys"].coordinates(m["beam"])]
    K = dense(beam.h_q(0, q, None), (beam.nq, beam.nq))
    assert_jacobian(K, fd(lambda x: beam.h(0, x, None), q))
    assert np.abs(K - K.T).max() < 1e-9 * np.abs(K).max()   # a Hessian of the strain energy: symmetric


def test_beam_internal_forces_are_the_energy_gradient(small_model):
    m = small_model
    beam, q = m["beam"], m["q"][m["sys"].coordinates(m["beam"])]
    grad = fd(lambda x: np.array([beam.strain_energy(x)]), q)[0]
    assert_jacobian(-beam.h(0, q, None), grad)


def test_orthonormality_constraint_jacobians(small_model):
    m = small_model
    beam = m["beam"]
    q, la = m["q"][m["sys"].coordinates(beam)], m["la"][m["sys"].multipliers(beam)]
    G = dense(beam.g_q(0, q), (beam.nla, beam.nq))
    assert_jacobian(G, fd(lambda x: beam.g(0, x), q))
    assert np.abs(beam.W_la(0, q, la) - G.T @ la).max() < 1e-13
    Wq = dense(beam.W_la_q(0, q, la), (beam.nq, beam.nq))
    assert_jacobian(Wq, fd(lambda x: beam.W_la(0, x, la), q))


@pytest.mark.parametrize("name", ["clamp", "joint"])
def test_rigid_connection_jacobians(small_model, name):
    m = small_model
    part = m[name]
    q, la = m["q"][m["sys"].coordinates(part)], m["la"][m["sys"].multipliers(part)]
    n = len(q)
    G = dense(part.g_q(0, q), (6, n))
    assert_jacobian(G, fd(lambda x: part.g(0, x), q))
    Wq = dense(part.W_la_q(0, q, la), (n, n))
    assert_jacobian(Wq, fd(lambda x: dense(part.g_q(0, x), (6, n)).T @ la, q))


def test_rigid_body_jacobians(small_model):
    m = small_model
    bob = m["bob"]
    q, u = m["q"][m["sys"].coordinates(bob)], m["u"][m["sys"].coordinates(bob)]
    a = RNG.standard_normal(6)
    assert_jacobian(dense(bob.h_q(0, q, u), (6, 6)), fd(lambda x: bob.h(0, x, u), q))
    assert_jacobian(dense(bob.h_u(0, q, u), (6, 6)), fd(lambda v: bob.h(0, q, v), u))
    assert_jacobian(dense(bob.Mu_q(0, q, a), (6, 6)), fd(lambda x: dense(bob.M(0, x), (6, 6)) @ a, q))
    # the unassembled product agrees with the assembled mass matrix to rounding
    assert np.allclose(bob.Mu(0, q, a), dense(bob.M(0, q), (6, 6)) @ a, rtol=1e-13, atol=0)


def test_load_jacobians(small_model):
    m = small_model
    for name in ("load", "tip"):
        part = m[name]
        q = m["q"][m["sys"].coordinates(part)]
        n = len(q)
        assert_jacobian(dense(part.f_load_q(0, q), (n, n)), fd(partial(part.f_load, 0), q))


def test_system_jacobians_assemble_the_parts(small_model):
    m = small_model
    s, q, u, la = m["sys"], m["q"], m["u"], m["la"]
    cols = RNG.choice(s.nq, 25, replace=False)
    for f, J in ((lambda x: s.h(0, x, u), s.h_q(0, q, u)), (lambda x: s.g(0, x), s.g_q(0, q)),
                 (lambda x: s.W_la(0, x, la), s.W_la_q(0, q, la))):
        J = J.toarray()
        num = np.column_stack([(f(q + 1e-6 * e) - f(q - 1e-6 * e)) / 2e-6 for e in np.eye(s.nq)[cols]])
        assert_jacobian(J[:, cols], num)


def test_cardan_angular_velocity_matches_the_rotation_matrix():
    """omega_body = H(theta) theta' against vee(A^T dA/dt) from differences of the matrix itself."""
    bob = RigidBodyCardan(1.0, np.eye(3), np.zeros(6))
    th, thd = np.array([0.9, -0.4, 0.3]), np.array([0.5, -1.2, 0.7])
    h = 1e-6
    Adot = (cardan_matrix(th + h * thd) - cardan_matrix(th - h * thd)) / (2 * h)
    W = cardan_matrix(th).T @ Adot
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    q, u = np.r_[0, 0, 0, th], np.r_[0, 0, 0, thd]
    assert np.abs(bob.angular_velocity(q, u) - omega).max() < 1e-8


def test_one_pass_residual_is_the_composed_one(small_model):
    # the parts' one-pass residuals (beam, joints) against M a - h - load f_load - W la and g built
    # from the separate interface functions; the same sums in another order, so to rounding
    m = small_model
    sys_, q, u, la = m["sys"], m["q"], m["u"], m["la"]
    a = RNG.standard_normal(sys_.nq)
    for load in (1.0, 0.3):
        R, g = sys_.residual(0.0, q, u, a, la, load)
        R_ref = sys_.Mu(0.0, q, a) - sys_.h(0.0, q, u, load) - sys_.W_la(0.0, q, la)
        assert np.abs(R - R_ref).max() <= 1e-12 * np.abs(R_ref).max()
        assert np.abs(g - sys_.g(0.0, q)).max() <= 1e-12


@pytest.mark.parametrize("degree,rule,stabilization", [(3, "reduced", 0.0), (3, "reduced", 0.1), (2, "full", 0.0)])
def test_residual_by_points_is_the_element_loop(degree, rule, stabilization):
    # the residual point by point across the elements (the integrator's) against the element loop
    # (h's): the same sums in another order, so equal to rounding of the largest force (measured 2e-15)
    from wilberviz.solver.parts import _beam_kernels as kern

    mesh = Mesh(16, degree)
    Q0, _ = fit_reference(mesh, helix(0.016, 2.0, 0.002))
    beam = DirectorBeam(mesh, CrossSection.circular(1e-3, 206e9, 81.5e9, 7850.0), Q0, axial_shear_rule=rule,
                        stabilization=stabilization)
    q = beam.q0 + 1e-3 * RNG.standard_normal(beam.nq)
    la = RNG.standard_normal(beam.nla)
    f0, g0, E0 = kern.residual_forces(q, la, beam.eldof, *beam._energy_rule, beam._n_ortho, beam.nq, beam.nla)
    f1, g1, E1 = kern.residual_points(q, la, *beam._point_rule, beam._n_ortho, True)
    assert np.abs(f1 - f0).max() <= 1e-13 * np.abs(f0).max()
    assert np.abs(g1 - g0).max() <= 1e-13 * max(np.abs(g0).max(), 1e-3)
    assert E1 == pytest.approx(E0, rel=1e-13)
    energy_only = kern.residual_points(q, np.zeros(0), *beam._point_rule, beam._n_ortho, False)[2]
    assert energy_only == pytest.approx(E0, rel=1e-13)
