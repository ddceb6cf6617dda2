"""The director beam against closed-form beam theory: Timoshenko cantilever, roll-up to a circle."""

import numpy as np

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.parts.beam import CrossSection, DirectorBeam
from wilberviz.solver.parts.joints import BeamNodeFrame, FixedFrame, RigidConnection
from wilberviz.solver.parts.loads import NodeLoad
from wilberviz.solver.parts.reference import fit_reference, straight_line
from wilberviz.solver.solvers.statics import StaticSolver
from wilberviz.solver.system import System

E, G, RHO = 206e9, 81.5e9, 7850.0


def cantilever(length, d, elements, force=(0, 0, 0), moment=(0, 0, 0)):
    mesh = Mesh(elements, 3)
    Q0, _ = fit_reference(mesh, straight_line(length))
    beam = DirectorBeam(mesh, CrossSection.circular(d, E, G, RHO), Q0)
    clamp = RigidConnection(BeamNodeFrame(beam, 0), FixedFrame(np.zeros(3), np.eye(3)), Q0[0], np.zeros(0))
    tip = NodeLoad(beam, -1, force=force, moment=moment)
    return beam, System([beam, clamp, tip])


def test_cantilever_tip_force_matches_timoshenko_with_shear():
    L, d, F = 0.03, 0.01, 1.0                      # stubby (L/d = 3): shear is 5 % of the deflection
    beam, system = cantilever(L, d, 8, force=(0, F, 0))
    solver = StaticSolver(system, force_scale=F, length_scale=L)
    state = solver.newton(system.q0, np.zeros(system.nla))
    w = state.q[system.coordinates(beam)][-12 + 1]
    EI, GA = E * np.pi * d**4 / 64, G * np.pi * d**2 / 4
    bending, shear = F * L**3 / (3 * EI), F * L / GA
    assert abs(w - (bending + shear)) < 0.01 * (bending + shear)
    assert abs(w - bending) > 0.03 * bending       # the shear term is resolved, not lost
    assert state.constraint_residual < 1e-10


def test_tip_moment_rolls_the_beam_into_a_full_circle():
    L, d = 1.0, 0.01
    EI = E * np.pi * d**4 / 64
    beam, system = cantilever(L, d, 32, moment=(0, 0, 2 * np.pi * EI / L))
    solver = StaticSolver(system, force_scale=2 * np.pi * EI / L**2, length_scale=L)

    state = solver.continuation(system.q0, np.zeros(system.nla), lambda s: (system, s), first_step=0.05)
    tip = state.q[system.coordinates(beam)][-12:-9]
    assert np.linalg.norm(tip) < 1e-3 * L
    # every point on the circle of radius L / (2 pi) through the origin, centre (0, L/(2 pi), 0)
    r = beam.centreline(state.q[system.coordinates(beam)], np.linspace(0, 1, 41))
    rad = np.linalg.norm(r - [0, L / (2 * np.pi), 0], axis=1)
    assert np.abs(rad - L / (2 * np.pi)).max() < 1e-3 * L
    assert state.constraint_residual < 1e-10
