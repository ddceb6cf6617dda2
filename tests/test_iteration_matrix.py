"""The Newton matrix from the parts' one-pass ``iteration_terms`` against the composed formula.

``System.iteration_matrix`` sums each part's one-pass term (beam, bob, joints); the reference is
``[[cM M + cK (Mu_q - h_q - W_la_q) - cD h_u, -W], [W^T, 0]]`` assembled with scipy.sparse from the
separate interface functions. The same sums in another order: equal to rounding.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.parts.beam import CrossSection, DirectorBeam
from wilberviz.solver.parts.joints import BeamNodeFrame, BodyFrame, FixedFrame, RigidConnection
from wilberviz.solver.parts.loads import BodyLoad, NodeLoad
from wilberviz.solver.parts.reference import fit_reference, helix
from wilberviz.solver.parts.rigid_body import RigidBodyCardan
from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.system import Part, System

RNG = np.random.default_rng(7)


def small_system():
    mesh = Mesh(16, 3)
    Q0, _ = fit_reference(mesh, helix(0.016, 2.0, 0.002))
    g = np.array([0, 0, -9.81])
    beam = DirectorBeam(mesh, CrossSection.circular(1e-3, 206e9, 81.5e9, 7850.0), Q0, gravity=g,
                        stabilization=0.01)
    bob = RigidBodyCardan(0.47, np.diag([1.4e-4, 1.5e-4, 1.2e-4]), [0, 0, -0.0255, 0, 0, 0], gravity=g)
    clamp = RigidConnection(BeamNodeFrame(beam, -1), FixedFrame(Q0[-1, :3], Q0[-1, 3:].reshape(3, 3).T), Q0[-1],
                            np.zeros(0))
    joint = RigidConnection(BeamNodeFrame(beam, 0), BodyFrame(bob, Q0[0, :3] - bob.q0[:3]), Q0[0], bob.q0)
    load = BodyLoad(bob, force=[0.1, 0.2, -0.3], moment=[1e-3, -2e-3, 3e-3])
    tip = NodeLoad(beam, 3, force=[0.1, 0, 0], moment=[0.01, 0.02, -0.03])
    return System([beam, bob, clamp, joint, load, tip]), bob


def reference_matrix(s, t, q, u, a, la, cM, cK, cD, load):
    K = cM * s.M(t, q) + cK * (s.Mu_q(t, q, a) - s.h_q(t, q, u, load) - s.W_la_q(t, q, la)) - cD * s.h_u(t, q, u)
    G = s.g_q(t, q)
    return sp.bmat([[K, -G.T], [G, None]], format="csc")


def random_state(s, bob):
    q = s.q0 + 1e-3 * RNG.standard_normal(s.nq)
    q[s.coordinates(bob)[3:]] += [0.7, 0.3, -0.2]            # large angles for the bob
    return q, RNG.standard_normal(s.nq), RNG.standard_normal(s.nq), RNG.standard_normal(s.nla)


def assert_close(J, R):
    scale = abs(R).max()
    assert abs(J - R).max() <= 1e-12 * scale


@pytest.mark.parametrize("model", ["small", "paper"])
def test_iteration_matrix_is_the_composed_formula(model):
    if model == "small":
        s, bob = small_system()
    else:
        m = Pendulum(Parameters())
        s, bob = m.system, m.bob
    q, u, a, la = random_state(s, bob)
    for cM, cK, cD, load in ((1.0, 0.37, 0.61, 1.0), (0.0, 1.0, 0.0, 0.4), (2.5, 1.3e-7, 4.1e-4, 1.0)):
        for _ in range(2):                 # the second call reuses the assembler's maps and the buffers
            J = s.iteration_matrix(0.3, q, u, a, la, cM, cK, cD, load)
            assert J.shape == (s.nq + s.nla,) * 2
            assert_close(J, reference_matrix(s, 0.3, q, u, a, la, cM, cK, cD, load))


def test_one_pass_terms_are_the_default_terms():
    # every part's iteration_terms against Part's default (term by term from M, Mu_q, h_q, ...)
    s, bob = small_system()
    q, u, a, la = random_state(s, bob)
    cM, cK, cD, load = 1.3, 0.7, 0.2, 0.8

    def dense(terms, n):
        out = np.zeros((n, n))
        for r, c, v, coef in terms:
            np.add.at(out, (r, c), coef * np.asarray(v).ravel())
        return out

    for p in s.parts:
        qi, li = s.coordinates(p), s.multipliers(p)
        if not len(qi):
            continue
        qp, up, ap, lp = q[qi], u[qi], a[qi], la[li]
        terms, G = p.iteration_terms(0.0, qp, up, ap, lp, cM, cK, cD, load)
        ref, G_ref = Part.iteration_terms(p, 0.0, qp, up, ap, lp, cM, cK, cD, load)
        n = len(qi)
        A, A_ref = dense(terms, n), dense(ref, n)
        assert np.abs(A - A_ref).max() <= 1e-12 * max(np.abs(A_ref).max(), 1e-300), p.name
        if G_ref is None:
            assert G is None
        else:
            assert_close(sp.coo_matrix((G[2], (G[0], G[1])), shape=(p.nla, n)).tocsr(),
                         sp.coo_matrix((G_ref[2], (G_ref[0], G_ref[1])), shape=(p.nla, n)).tocsr())


def test_stress_q_takes_the_stresses_of_that_configuration():
    # The strains under eq. (2) (Gamma_i = r'.d_i / J, K_i = (d_k.d_j' - d_j.d_k') / 2J) are bilinear
    # in q, so the stiffness is a material term of q alone plus a geometric term linear in the
    # stresses n_i, m_i. With the stresses of the stress-free reference q0 only the material term is
    # left: that of a beam whose reference is q itself, at q (q's centreline is q0's, so the beams
    # share the reference lengths J; the directors differ). And stress_q = q changes nothing.
    s, bob = small_system()
    beam = s.parts[0]
    q, u, a, la = random_state(s, bob)
    qi = s.coordinates(beam)
    ub, ab, lb = u[qi], a[qi], la[s.multipliers(beam)]
    qb = beam.q0 + np.where(beam.length_coordinates, 0.0, 1e-3 * RNG.standard_normal(beam.nq))
    at_q = DirectorBeam(beam.mesh, beam.section, qb.reshape(-1, 12), stabilization=0.01)
    args = (0.0, 1.3, 0.2, 1.0)                 # cM = 0: the stiffness and the multipliers' term

    def dense(part, stress=None):
        terms, _ = part.iteration_terms(0.0, qb, ub, ab, lb, *args, stress_q=stress)
        out = np.zeros((beam.nq, beam.nq))
        for r, c, v, coef in terms:
            np.add.at(out, (r, c), coef * np.asarray(v).ravel())
        return out

    plain = dense(beam)
    scale = np.abs(plain).max()
    assert np.abs(dense(beam, qb) - plain).max() <= 1e-12 * scale
    material = dense(beam, beam.q0)
    assert np.abs(material - plain).max() > 1e-6 * scale          # the stresses do move the matrix
    assert np.abs(material - dense(at_q)).max() <= 1e-11 * scale
