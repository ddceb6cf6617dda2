"""The Wilberforce pendulum: fitted helical director beam, clamp, Cardan bob, gravity.

Geometry (docs/model.md#gravity-and-geometry): the helix (1) rises along e3 from xi = 0 to xi = 1;
gravity is -g e3. Its upper end (xi = 1) is clamped; the bob hangs at the lower end (xi = 0), its
centre of mass on the spring axis half the cylinder height plus the wire radius below the wire's end,
its axis 3 vertical; both ends are rigid connections that keep the reference relative pose
(docs/model.md#clamp-and-joints).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..discretization.bspline import Mesh
from ..parts.beam import CrossSection, DirectorBeam
from ..parts.joints import BeamNodeFrame, BodyFrame, FixedFrame, PrescribedCoordinates, RigidConnection
from ..parts.reference import FitReport, fit_reference, helix
from ..parts.rigid_body import RigidBodyCardan, angles_from_matrix
from ..solvers.statics import ConvergenceError, StaticSolver, StaticState
from ..studies.theory import LoveHelix
from ..system import System
from .bob import eccentricity_for_inertia, mass_properties
from .cache import Cache
from .params import Parameters

Z, ALPHA = 2, 3   # bob coordinates: height of the centre of mass, first Cardan angle


class Pendulum:
    """All parts of the model and the assembled system, built from :class:`Parameters`."""

    def __init__(self, params: Parameters | None = None):
        self.params = p = params or Parameters()
        sp_, bob_p = p.spring, p.bob
        self.gvec = np.array([0.0, 0.0, -p.environment.gravity])
        self.mesh = Mesh(p.discretization.elements, p.discretization.degree)
        self.Q0, self.fit = self._reference(Cache.default())
        self.section = CrossSection.circular(sp_.wire_diameter, sp_.youngs_modulus, sp_.shear_modulus, sp_.density)
        self.beam = DirectorBeam(self.mesh, self.section, self.Q0, gravity=self.gvec,
                                 stabilization=p.discretization.stabilization)
        self.mass_properties = mp = mass_properties(bob_p)
        r_end = self.Q0[0, 0:3]
        z_com = r_end[2] - bob_p.cylinder_height / 2 - sp_.wire_diameter / 2
        q_bob = np.array([0.0, 0.0, z_com, 0.0, 0.0, 0.0])
        self.bob = RigidBodyCardan(mp.mass, mp.Theta, q_bob, gravity=self.gvec)
        top = BeamNodeFrame(self.beam, -1)
        self.clamp = RigidConnection(top, FixedFrame(self.Q0[-1, 0:3], self.Q0[-1, 3:12].reshape(3, 3).T),
                                     self.Q0[-1], np.zeros(0), name="clamp")
        bottom = BeamNodeFrame(self.beam, 0)
        self.joint = RigidConnection(bottom, BodyFrame(self.bob, r_end - q_bob[:3]), self.Q0[0], q_bob,
                                     name="bob joint")
        self.parts = [self.beam, self.bob, self.clamp, self.joint]
        self.system = System(self.parts)
        # the units of the solvers' convergence tests: the whole weight, the coil radius, the whole mass
        self.mass_scale = mp.mass + self.beam.mass
        self.force_scale = self.mass_scale * max(p.environment.gravity, 1.0)
        self.length_scale = sp_.coil_radius

    def _reference(self, cache: Cache) -> tuple[np.ndarray, FitReport]:
        """The least-squares fit of the reference helix (:func:`wilberviz.solver.parts.reference.fit_reference`),
        kept in ``cache`` under the spring's and the mesh's parameters."""
        sp_, key = self.params.spring, (self.params.spring, self.params.discretization)
        hit = cache.load("reference", key)
        if hit is not None and hit["Q0"].shape == (self.mesh.nbasis, 12):
            return hit["Q0"], FitReport(*(float(v) for v in hit["fit"][:3]), int(hit["fit"][3]))
        Q0, fit = fit_reference(self.mesh, helix(sp_.coil_radius, sp_.coils, sp_.height))
        cache.save("reference", key, Q0=Q0, fit=np.array([fit.centreline_error, fit.director_error,
                                                          fit.constraint_residual, fit.projection_iterations]))
        return Q0, fit

    # -- helpers ---------------------------------------------------------------------------------
    def solver(self, system: System | None = None, **kw) -> StaticSolver:
        return StaticSolver(system or self.system, self.force_scale, self.length_scale, **kw)

    def with_prescribed(self, z: float, alpha: float) -> tuple[System, PrescribedCoordinates]:
        """The system with the bob's height and first Cardan angle held at (z, alpha)."""
        pres = PrescribedCoordinates(self.bob, [Z, ALPHA], [z, alpha])
        return System(self.parts + [pres]), pres

    def bob_coordinates(self, q: np.ndarray) -> np.ndarray:
        """The bob's (x, y, z, alpha, beta, gamma) in the system's vector q (a copy)."""
        return q[self.system.coordinates(self.bob)]

    def beam_coordinates(self, q: np.ndarray) -> np.ndarray:
        """The beam's control points (nbasis, 12) [r, d1, d2, d3] in the system's vector q."""
        return q[self.system.coordinates(self.beam)].reshape(-1, 12)

    # -- static states -------------------------------------------------------------------------
    def loaded_helix(self, samples: int = 33, per_element: int = 4) -> np.ndarray:
        """q of an estimate of the static equilibrium: each piece of the wire as Love's uniform helix
        under its own tension - the bob's weight and the wire's below it, at ``samples`` points -
        stacked down from the clamp, its directors the Serret-Frenet frame as in the reference,
        fitted at ``per_element`` points per element; the bob turned as the wire's lower end turned
        and hung from it. It knows nothing of the clamped ends' bending: a start for a damped Newton
        (docs/model.md#static-equilibrium)."""
        p, mesh = self.params, self.mesh
        love, g = LoveHelix(p.spring), p.environment.gravity
        xs = np.linspace(0.0, 1.0, samples)          # the wire's parameter from the bob's end
        states = [love.equilibrium((self.mass_properties.mass + self.beam.mass * x) * g) for x in xs]
        xf = np.linspace(0.0, 1.0, 16 * mesh.elements + 1)
        sin_a = np.interp(xf, xs, [math.sin(st.angle) for st in states])
        R = np.interp(xf, xs, [st.radius for st in states])
        L = p.spring.wire_length

        def from_top(rate):                          # the integral from xi = 1 down to each point
            steps = 0.5 * (rate[1:] + rate[:-1]) * np.diff(xf)
            return -np.concatenate((np.cumsum(steps[::-1])[::-1], [0.0]))

        z = self.Q0[-1, 2] + from_top(L * sin_a)
        phi = 2 * np.pi * p.spring.coils + from_top(L * np.sqrt(1.0 - sin_a**2) / R)
        r = np.stack([R * np.cos(phi), R * np.sin(phi), z], axis=-1)
        T = np.gradient(r, xf, axis=0)
        T /= np.linalg.norm(T, axis=1, keepdims=True)
        N = np.stack([-np.cos(phi), -np.sin(phi), np.zeros_like(phi)], axis=-1)      # towards the axis
        N -= np.sum(N * T, axis=1, keepdims=True) * T
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        frames = np.concatenate((r, T, N, np.cross(T, N)), axis=1)
        xi = np.linspace(0.0, 1.0, per_element * mesh.elements + 1)
        Q = mesh.fit(xi, np.stack([np.interp(xi, xf, frames[:, k]) for k in range(12)], axis=-1))
        q = self.system.q0.copy()
        q[self.system.coordinates(self.beam)] = Q.ravel()
        A = Q[0, 3:12].reshape(3, 3).T @ self.Q0[0, 3:12].reshape(3, 3)     # the lower end's turn
        bob = self.system.coordinates(self.bob)
        q[bob[:3]] = Q[0, 0:3] - A @ (self.Q0[0, 0:3] - self.system.q0[bob[:3]])
        q[bob[3:6]] = angles_from_matrix(A, alpha_prev=phi[0])     # the end's azimuth: alpha beyond pi
        return q

    def static_equilibrium(self, cache: Cache | None = None) -> StaticState:
        """Newton at full gravity from :meth:`loaded_helix`, no increment longer than an eighth of
        the coil radius (23 iterations for the paper's spring), or where that fails load stepping
        from the unloaded helix (116); kept in ``cache`` (by default
        :meth:`wilberviz.solver.pendulum.cache.Cache.default`) under :func:`statics_key`."""
        cache = Cache.default() if cache is None else cache
        key = statics_key(self.params)
        hit = cache.load("equilibrium", key)
        if hit is not None and hit["q"].shape == (self.system.nq,) and hit["la"].shape == (self.system.nla,):
            return StaticState(hit["q"], hit["la"], int(hit["iterations"]), float(hit["force_residual"]),
                               float(hit["constraint_residual"]), int(hit["load_steps"]),
                               [tuple(h) for h in hit["history"]])
        s = self.system
        try:
            eq = self.solver().newton(self.loaded_helix(), np.zeros(s.nla), 1.0, where="from the loaded helix",
                                      max_increment=self.length_scale / 8, max_iter=60)
            eq.load_steps, eq.history = 1, [(1.0, eq.iterations)]
        except (ConvergenceError, RuntimeError, ValueError, np.linalg.LinAlgError):
            eq = self.solver().continuation(s.q0, np.zeros(s.nla), lambda load: (s, load))
        cache.save("equilibrium", key, q=eq.q, la=eq.la, iterations=eq.iterations, force_residual=eq.force_residual,
                   constraint_residual=eq.constraint_residual, load_steps=eq.load_steps,
                   history=np.array(eq.history, dtype=float).reshape(-1, 2))
        return eq

    def prescribed_state(self, eq: StaticState, dz: float, dalpha: float) -> tuple[StaticState, System]:
        """Equilibrium with the bob moved by dz (up positive) and turned by dalpha from ``eq``.

        The multipliers of the last two constraints are dV/dz and dV/dalpha.
        """
        z0, alpha0 = self.bob_coordinates(eq.q)[[Z, ALPHA]]
        systems = {}

        def at(s):                       # the system holding the bob at the fraction s of the move
            if s not in systems:
                systems[s] = self.with_prescribed(z0 + s * dz, alpha0 + s * dalpha)[0]
            return systems[s], 1.0

        solver = self.solver(at(1.0)[0])
        state = solver.continuation(eq.q, np.r_[eq.la, 0.0, 0.0], at, first_step=1.0,
                                    parameter="fraction of the prescribed move")
        return state, at(1.0)[0]


def tangent_stiffness(model: Pendulum, eq: StaticState, hz: float = 1e-4, ha: float = 1e-3,
                      cache: Cache | None = None) -> np.ndarray:
    """[[d2V/dz2, d2V/dz da], [., d2V/da2]] at ``eq`` by central differences of the holding forces
    (four static solves), kept in ``cache`` (by default :meth:`wilberviz.solver.pendulum.cache.Cache.default`)."""
    cache = Cache.default() if cache is None else cache
    key = (statics_key(model.params), eq.q.tobytes(), hz, ha)
    hit = cache.load("tangent", key)
    if hit is not None and hit["K"].shape == (2, 2):
        return hit["K"]
    cols = []
    for dz, da, h in ((hz, 0.0, hz), (0.0, ha, ha)):
        plus, _ = model.prescribed_state(eq, dz, da)
        minus, _ = model.prescribed_state(eq, -dz, -da)
        cols.append((plus.la[-2:] - minus.la[-2:]) / (2 * h))
    K = np.column_stack(cols)
    cache.save("tangent", key, K=K)
    return K


def statics_key(params: Parameters) -> tuple:
    """What the static equilibrium depends on. The nut eccentricity changes the bob's inertia only
    (its mass and centre of mass stay put), so every e shares one equilibrium: the app reuses it."""
    b = params.bob
    mp = mass_properties(b)
    return (params.spring, params.discretization, params.environment, round(mp.mass, 12),
            b.cylinder_radius, b.cylinder_height)


@dataclass(frozen=True)
class Tuning:
    """Tangent stiffnesses of the loaded spring at the bob (Berg & Marshall's k, delta, K_z_theta)
    and the inertia I = delta m / k that makes the uncoupled frequencies equal
    (docs/model.md#tuning-and-the-phase-shift)."""

    k: float
    delta: float
    coupling: float
    coupling_asymmetry: float
    inertia_zz: float
    eccentricity: float | None         # [m] the e giving that inertia, None if no nut position does


def tuning(model: Pendulum, eq: StaticState) -> Tuning:
    """:class:`Tuning` of ``model`` at its equilibrium ``eq`` (four pulled or turned static solves)."""
    Kt = tangent_stiffness(model, eq)
    k, delta = float(Kt[0, 0]), float(Kt[1, 1])
    coupling = 0.5 * float(Kt[0, 1] + Kt[1, 0])
    I_tune = delta * model.mass_properties.mass / k
    return Tuning(k, delta, coupling, float(abs(Kt[0, 1] - Kt[1, 0]) / max(abs(coupling), 1e-300)), I_tune,
                  eccentricity_for_inertia(model.params.bob, I_tune))
