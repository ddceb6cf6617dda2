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


def test_control_point_rotations_match_the_per_node_kernel_and_fall_back_to_an_svd():
    """The beam's node rotations read straight from q (``control_point_rotations``, each repeated per
    index triple) are the per-node kernel's bit for bit; a node whose director sum has det <= 0
    (a turn the polar iteration cannot follow) takes the SVD's nearest rotation (Procrustes)."""
    from wilberviz.solver.parts import _beam_kernels as kern
    mesh = Mesh(6, 3)
    Q0, _ = fit_reference(mesh, helix(0.016, 1.0, 0.002))
    beam = DirectorBeam(mesh, CrossSection.circular(1e-3, 206e9, 81.5e9, 7850.0), Q0)
    rng = np.random.default_rng(5)
    q_ref = beam.q0 + 1e-3 * rng.standard_normal(beam.nq)
    Rs = [cardan_matrix(rng.standard_normal(3)) for _ in range(beam.nnodes)]
    q = (q_ref.reshape(-1, 4, 3) @ np.transpose(Rs, (0, 2, 1))).ravel()    # node a's vectors turned by Rs[a]
    d = np.ascontiguousarray(q.reshape(-1, 12)[:, 3:12]).reshape(-1, 3, 3)
    o = np.ascontiguousarray(q_ref.reshape(-1, 12)[:, 3:12]).reshape(-1, 3, 3)
    R_node, ok = kern.nearest_rotations(d, o)
    R_flat, all_ok = kern.control_point_rotations(q, q_ref, 4)
    assert ok.all() and all_ok
    assert np.array_equal(R_flat, np.repeat(R_node, 4, axis=0))
    assert np.abs(beam.node_rotations(q_ref, q) - np.array(Rs)).max() < 1e-5     # q_ref's directors: 1e-3 off
    # node 2 mirrored: det(sum d_i o_i^T) < 0, the polar iteration gives up; the SVD's answer is
    # the rotation nearest to the mirror, det +1
    q_bad = q.copy().reshape(-1, 12)
    q_bad[2, 3:12] *= -1
    q_bad = q_bad.ravel()
    assert not kern.control_point_rotations(q_bad, q_ref, 1)[1]
    R = beam.node_rotations(q_ref, q_bad, copies=2)
    assert R.shape == (2 * beam.nnodes, 3, 3)
    assert np.array_equal(R[::2], R[1::2])
    assert np.allclose(np.linalg.det(R), 1.0) and np.allclose(R[4] @ R[4].T, np.eye(3))
    assert np.array_equal(np.delete(R[::2], 2, axis=0), np.delete(R_node, 2, axis=0))
    U, _, Vt = np.linalg.svd(np.einsum("ik,ij->kj", -d[2], o[2]))       # sum_i d_i o_i^T, d mirrored
    U[:, -1] *= np.sign(np.linalg.det(U @ Vt))
    assert np.allclose(R[4], U @ Vt, atol=1e-12)
