"""Objectivity of the beam and the co-rotation used to reuse Newton matrices: under a rigid rotation
Q of every vector, forces turn with Q and the stiffness becomes P K P^T, where P is the map that
System.corotation builds from the directors."""

import numpy as np

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.parts.beam import CrossSection, DirectorBeam
from wilberviz.solver.parts.reference import fit_reference, helix
from wilberviz.solver.parts.rigid_body import cardan_matrix
from wilberviz.solver.system import System


def test_rigid_rotation_turns_forces_and_stiffness():
    mesh = Mesh(12, 3)
    Q0, _ = fit_reference(mesh, helix(0.016, 2.0, 0.002))
    beam = DirectorBeam(mesh, CrossSection.circular(1e-3, 206e9, 81.5e9, 7850.0), Q0)
    system = System([beam])
    rng = np.random.default_rng(3)
    q = system.q0 + 1e-3 * rng.standard_normal(system.nq)       # a deformed, stressed state
    R = cardan_matrix(np.array([0.9, -0.4, 0.3]))
    q_rot = (q.reshape(-1, 3) @ R.T).ravel()                     # every r, d_i turned by R
    u = np.zeros(system.nq)
    P = system.corotation(q, q_rot)
    assert np.allclose(beam.node_rotations(q, q_rot), R, atol=1e-12)
    f, f_rot = system.h(0, q, u), system.h(0, q_rot, u)
    assert np.abs(f_rot - P.apply(f)).max() < 1e-9 * np.abs(f).max()
    K, K_rot = system.h_q(0, q, u).toarray(), system.h_q(0, q_rot, u).toarray()
    Pm = np.column_stack([P.apply(e) for e in np.eye(system.nq)])
    assert np.abs(K_rot - Pm @ K @ Pm.T).max() < 1e-9 * np.abs(K).max()
    # the orthonormality constraints are invariant, their Jacobian turns: G(Qq) = G(q) P^T
    G, G_rot = system.g_q(0, q).toarray(), system.g_q(0, q_rot).toarray()
    assert np.abs(system.g(0, q_rot) - system.g(0, q)).max() < 1e-14
    assert np.abs(G_rot - G @ Pm.T).max() < 1e-12
    # P is orthogonal and P^T undoes it
    x = rng.standard_normal(system.nq + system.nla)
    assert np.allclose(P.apply(P.apply(x), transpose=True), x, atol=1e-14)
