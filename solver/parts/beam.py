"""The constrained spatial nonlinear Timoshenko director beam (paper eqs. (2)-(4), its ref. [2]).

Unknowns per B-spline control point: centreline r and directors d1, d2, d3 (12 coordinates).
Orthonormality ``d_i . d_j = delta_ij`` holds weakly (eq. (4)) with multiplier fields discretized by
the same cubic B-spline basis as the directors: six multipliers per control point, as the paper's
authors do. Justification: the constraint has no derivatives, so its Jacobian is the director basis'
Gram matrix weighted by the directors themselves, which has full row rank whenever the multiplier
space lies in the director space; and 9 - 6 = 3 coordinates per control point remain, the count of a
discrete rotation field (a lower multiplier degree would leave spurious director modes;
docs/model.md#weak-orthonormality).

Locking. With the full (p+1)-point Gauss rule the axial and shear terms of a coil this coarse
(6.4 elements per turn, 56 degrees of arc each) lock: at 128 elements the spring's torsional
stiffness comes out 2.08 times the open-coil value (the full rule needs about 512 elements). The
axial and shear energy (the Gamma_i terms) is therefore integrated with
:meth:`wilberviz.solver.discretization.bspline.Mesh.reduced_rule` - one point per element and p - 1 more in the end
elements, as many points as r' has coefficients: near the Kirchhoff limit the Gamma conditions then
number about three per control point, the count that leaves the bending modes free, and none of
r's modes escapes them (with one point per element alone, two hourglass modes free the bob and the
axial stiffness vanishes). Bending, torsion, inertia and the constraints keep the full rule. At 128
elements this gives the torsional stiffness within 0.02 % and the axial one within 0.5 % of theory
(docs/model.md#locking-and-the-reduced-rule).

Stabilization. The reduced rule sees Gamma only at its points; between them the discrete r' may drift
from d1 at no cost. Under the violent motion of the paper's release that drift grows: with the
reduced rule alone, or with a 0.1 % share of the full rule, the shear at the full rule's points rises
to 4 % (a hundred times its value at the reduced points) near t = 12.2 s, the spring's kinetic energy
jumps tenfold and Newton fails even at dt / 8. ``stabilization`` = eps therefore moves a share eps of
the axial and shear energy onto the full rule, ``W_Gamma = (1 - eps) W_reduced + eps W_full``: the
drift then costs eps EA, which puts it far above 1/dt, where rho_inf damps it, at the price of a
stiffening of about eps times the full rule's locking (eps = 0.01, the default of
:class:`wilberviz.solver.pendulum.params.Discretization`: torsional stiffness +1.4 % against the open-coil
value; docs/model.md#stabilization).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..discretization.assembly import element_pattern
from ..discretization.bspline import Mesh, Quadrature
from . import _beam_kernels as kern
from .base import NO_ROTATIONS, NO_TRIPLES, Part

_NO_LA = np.zeros(0)       # residual_points without constraint terms


@dataclass(frozen=True)
class CrossSection:
    """Material and section constants of the quadratic law (docs/model.md#material-law) and of the
    section's inertia (docs/model.md#inertia-of-the-wire)."""

    EA: float
    GA2: float
    GA3: float
    GIp: float
    EI2: float
    EI3: float
    rhoA: float       # A_rho0 of eq. (3)
    rhoI2: float      # C^{22}_rho0
    rhoI3: float      # C^{33}_rho0

    @classmethod
    def circular(cls, d: float, E: float, G: float, rho: float) -> CrossSection:
        A = np.pi * d**2 / 4
        I2 = np.pi * d**4 / 64
        Ip = np.pi * d**4 / 32
        return cls(E * A, G * A, G * A, G * Ip, E * I2, E * I2, rho * A, rho * I2, rho * I2)

    @property
    def kGamma(self) -> np.ndarray:
        return np.array([self.EA, self.GA2, self.GA3])

    @property
    def kKappa(self) -> np.ndarray:
        return np.array([self.GIp, self.EI2, self.EI3])


class DirectorBeam(Part):
    """Director beam on a B-spline mesh; its reference (stress-free) state is ``Q0``.

    ``Q0`` is (nbasis, 12): control points [r, d1, d2, d3], which must satisfy the weak
    orthonormality constraints (see :func:`wilberviz.solver.parts.reference.project_directors`).
    ``gravity`` is the acceleration vector acting on the wire [m/s^2].
    """

    name = "beam"

    def __init__(self, mesh: Mesh, section: CrossSection, Q0: np.ndarray, gravity=(0.0, 0.0, 0.0),
                 axial_shear_rule: str = "reduced", stabilization: float = 0.0):
        self.mesh = mesh
        self.section = section
        self.nnodes = mesh.nbasis
        self.nq = 12 * self.nnodes
        self.nla = 6 * self.nnodes
        self.q0 = np.ascontiguousarray(Q0, dtype=float).reshape(-1)
        self.u0 = np.zeros(self.nq)
        self.length_coordinates = np.tile(np.r_[np.ones(3, bool), np.zeros(9, bool)], self.nnodes)
        nn = mesh.degree + 1
        self.eldof = (12 * mesh.elnodes[:, :, None] + np.arange(12)[None, None, :]).reshape(mesh.elements, 12 * nn)
        self.ella = (6 * mesh.elnodes[:, :, None] + np.arange(6)[None, None, :]).reshape(mesh.elements, 6 * nn)
        self._N, self._dN, self._w = mesh.N, mesh.dN, mesh.w
        self.J = self._metric(mesh.quadrature)
        self._iter_buffers = None
        self._triples = np.arange(self.nq).reshape(-1, 3)     # r, d1, d2, d3 of every control point
        # strain-energy quadratures: bending and torsion (K_i) with the full Gauss rule; axial and
        # shear strains (Gamma_i) with the reduced rule unless told otherwise (module docstring)
        kG, kK, zero = section.kGamma, section.kKappa, np.zeros(3)
        if not 0.0 <= stabilization < 1.0:
            raise ValueError(f"stabilization = {stabilization!r} is out of range: must lie in [0, 1)")
        if axial_shear_rule == "reduced":
            eps = stabilization
            rules = [(mesh.quadrature, eps * kG, kK), (mesh.reduced_rule(), (1.0 - eps) * kG, zero)]
        elif axial_shear_rule == "full":
            rules = [(mesh.quadrature, kG, kK)]
        else:
            raise ValueError(f"axial_shear_rule = {axial_shear_rule!r}: must be 'reduced' or 'full'")
        self._energy_rule = self._combined_rule(rules)
        self._n_ortho = mesh.quadrature.w.shape[1]     # the energy table starts with the full rule
        if not np.array_equal(mesh.elnodes, np.arange(mesh.elements)[:, None] + np.arange(nn)[None, :]):
            raise ValueError("the mesh's element e must read control points e..e+p (a B-spline mesh)")
        self._point_rule = kern.point_major(self._energy_rule)    # the same table for residual_points
        self.Gamma0, self.K0 = self.strains(self.q0)
        self._pat_qq = element_pattern(self.eldof)
        self._pat_g = element_pattern(self.ella, self.eldof)
        self._build_mass(np.asarray(gravity, dtype=float))

    def _metric(self, rule: Quadrature) -> np.ndarray:
        """J = |r0'| at the rule's points."""
        r0p = np.einsum("ega,eak->egk", rule.dN, self.q0.reshape(-1, 12)[self.mesh.elnodes][:, :, 0:3])
        return np.linalg.norm(r0p, axis=-1)

    def _combined_rule(self, rules) -> tuple:
        """One table (N, dN, w, J, Gamma0, K0, kG, kK) of the strain energy from several rules, side by
        side along the point axis, each point carrying the stiffnesses it integrates."""
        N = np.concatenate([r.N for r, _, _ in rules], axis=1)
        dN = np.concatenate([r.dN for r, _, _ in rules], axis=1)
        w = np.concatenate([r.w for r, _, _ in rules], axis=1)
        shape = w.shape + (3,)
        kG = np.concatenate([np.broadcast_to(g, r.w.shape + (3,)) for r, g, _ in rules], axis=1)
        kK = np.concatenate([np.broadcast_to(k, r.w.shape + (3,)) for r, _, k in rules], axis=1)
        r0p = np.einsum("ega,eak->egk", dN, self.q0.reshape(-1, 12)[self.mesh.elnodes][:, :, 0:3])
        J = np.linalg.norm(r0p, axis=-1)
        G0, K0 = kern.strains(self.q0, self.eldof, N, dN, J)
        assert kG.shape == shape
        return tuple(np.ascontiguousarray(a) for a in (N, dN, w, J, G0, K0, kG, kK))

    # -- constant parts ------------------------------------------------------------------------
    def _build_mass(self, gvec: np.ndarray) -> None:
        mesh, s = self.mesh, self.section
        wJ = self._w * self.J                                       # (ne, ng)
        NN = np.einsum("eg,ega,egb->eab", wJ, self._N, self._N)     # (ne, nn, nn)
        nn = mesh.degree + 1
        Me = np.zeros((mesh.elements, 12 * nn, 12 * nn))
        for field, rho in ((0, s.rhoA), (2, s.rhoI2), (3, s.rhoI3)):   # no d1 block (docs/model.md#inertia-of-the-wire)
            for x in range(3):
                idx = 12 * np.arange(nn) + 3 * field + x
                Me[:, idx[:, None], idx[None, :]] += rho * NN
        self._M_vals = Me.ravel()
        self._M_csr = sp.csr_matrix((self._M_vals, self._pat_qq), shape=(self.nq, self.nq))
        self._M_csr.sum_duplicates()
        self._M_csr.eliminate_zeros()
        self.mass_matrix_elements = Me
        # M couples equal components of control points at most p apart: as bands (nodes, 2p+1, 12)
        p, C = mesh.degree, self._M_csr.tocoo()
        self._M_band = np.zeros((self.nnodes, 2 * p + 1, 12))
        self._M_band[C.row // 12, C.col // 12 - C.row // 12 + p, C.row % 12] = C.data
        assert np.all(C.row % 12 == C.col % 12)
        fe = np.einsum("eg,ega->ea", wJ, self._N) * s.rhoA          # (ne, nn)
        self._f_grav = np.zeros(self.nq)
        for x in range(3):
            np.add.at(self._f_grav, self.eldof[:, 12 * np.arange(nn) + x], fe * gvec[x])
        self.mass = s.rhoA * wJ.sum()

    # -- kinematics and strains -------------------------------------------------------------------
    def strains(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gamma_i and K_i (paper, after eq. (2)) at the Gauss points, shape (ne, ng, 3) each."""
        return kern.strains(np.ascontiguousarray(q), self.eldof, self._N, self._dN, self.J)

    def nodes(self, q: np.ndarray) -> np.ndarray:
        """Control points as (nbasis, 12)."""
        return q.reshape(self.nnodes, 12)

    def centreline(self, q: np.ndarray, xi: np.ndarray) -> np.ndarray:
        return self.mesh.evaluate(self.nodes(q)[:, 0:3], xi)

    def frames(self, q: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centreline r(xi) (n, 3) and directors (n, 3, 3) with d_i = D[:, :, i]."""
        vals = self.mesh.evaluate(self.nodes(q), xi)
        return vals[:, 0:3], vals[:, 3:12].reshape(-1, 3, 3).transpose(0, 2, 1)

    # -- the part interface --------------------------------------------------------------------
    def M(self, t, q):
        return self._pat_qq[0], self._pat_qq[1], self._M_vals

    def Mu(self, t, q, a):
        return self._M_csr @ a

    def h(self, t, q, u):
        return kern.internal_forces(np.ascontiguousarray(q), self.eldof, *self._energy_rule, self.nq)[0]

    def h_q(self, t, q, u):
        Ke = kern.stiffness(np.ascontiguousarray(q), self.eldof, *self._energy_rule)
        return self._pat_qq[0], self._pat_qq[1], np.negative(Ke, out=Ke).ravel()

    def f_load(self, t, q):
        return self._f_grav

    def g(self, t, q):
        NT, dNT, wT = self._point_rule[:3]
        return kern.constraints_points(np.ascontiguousarray(q), NT, dNT, wT, self._n_ortho)

    def g_q(self, t, q):
        Ge = kern.ortho_jacobian(np.ascontiguousarray(q), self.eldof, self._N, self._w)
        return self._pat_g[0], self._pat_g[1], Ge.ravel()

    def W_la(self, t, q, la):
        """g_q^T la (the same compiled pass also gives g, which :meth:`residual` uses)."""
        return kern.ortho_forces(np.ascontiguousarray(q), np.ascontiguousarray(la), self.eldof, self._N,
                                 self._w, self.nq, self.nla)[0]

    def residual(self, t, q, u, a, la, load: float = 1.0):
        """M a - f_int - load f_grav - W la and g in one compiled call
        (:func:`wilberviz.solver.parts._beam_kernels.newton_residual`; the Part default calls five functions)."""
        return kern.newton_residual(np.ascontiguousarray(q), np.ascontiguousarray(la),
                                    np.ascontiguousarray(a, dtype=np.float64), self._M_band, self._f_grav,
                                    float(load), *self._point_rule, self._n_ortho)

    def W_la_q(self, t, q, la):
        Ke = kern.ortho_forces_jacobian(np.ascontiguousarray(la), self.eldof, self._N, self._w)
        return self._pat_qq[0], self._pat_qq[1], Ke.ravel()

    def iteration_terms(self, t, q, u, a, la, cM, cK, cD, load=1.0, stress_q=None):
        """The Newton matrix's beam share in one compiled pass
        (:func:`wilberviz.solver.parts._beam_kernels.iteration_blocks`):
        the single term ``cM M + cK (K - d(W la)/dq)`` as control-point blocks and g_q's nonzeros
        (without the structural zeros of g_q's element blocks: g never reads r), in buffers the next
        call overwrites (the beam's h_u and f_load_q vanish, its Mu_q too: M is constant). With
        ``stress_q`` the second-order terms of K take the stress resultants of that configuration's
        strains (eq. (2)), the rest q's."""
        if self._iter_buffers is None:
            ne, nd = self.eldof.shape
            p = self.mesh.degree
            self._iter_buffers = (np.empty((self.nnodes, 2 * p + 1, 12, 12)),
                                  np.empty((ne, p + 1, p + 1, kern.GE_WIDTH)))
            # control-point blocks (A, B), |A - B| <= p; outside the beam's ends the blocks stay zero and
            # are pointed at (A, A), an entry that exists, so the pattern is the element blocks' own
            A = np.arange(self.nnodes)[:, None, None, None]
            B = A + np.arange(-p, p + 1)[None, :, None, None]
            B = np.where((B < 0) | (B >= self.nnodes), A, B)
            x = np.arange(12)
            rows = np.broadcast_to(12 * A + x[None, None, :, None], self._iter_buffers[0].shape)
            cols = np.broadcast_to(12 * B + x[None, None, None, :], self._iter_buffers[0].shape)
            self._pat_band = (np.ascontiguousarray(rows).ravel(), np.ascontiguousarray(cols).ravel())
            r, c = kern.compact_ortho_pattern(ne, p + 1)
            e = np.arange(ne)[:, None, None, None]
            self._pat_g_compact = (np.ascontiguousarray(self.ella[e, r]).ravel(),
                                   np.ascontiguousarray(self.eldof[e, c]).ravel())
        band, Ge = self._iter_buffers
        q = np.ascontiguousarray(q)
        qs = q if stress_q is None else np.ascontiguousarray(stress_q, dtype=np.float64)
        kern.iteration_blocks(q, qs, np.ascontiguousarray(la), self.eldof, *self._energy_rule,
                              self._n_ortho, self.mass_matrix_elements, float(cM), float(cK), band, Ge)
        return [(*self._pat_band, band.reshape(-1), 1.0)], (*self._pat_g_compact, Ge.reshape(-1))

    def strain_energy(self, q) -> float:
        return kern.residual_points(np.ascontiguousarray(q), _NO_LA, *self._point_rule, self._n_ortho, False)[2]

    def energies(self, t, q, u):
        E_kin = kern.kinetic_energy(self._M_band, np.ascontiguousarray(u, dtype=np.float64))
        return {"E_kin_spring": E_kin, "E_strain": self.strain_energy(q), "E_grav": -self._f_grav @ q}

    def node_rotations(self, q_ref, q, copies: int = 1) -> np.ndarray:
        """Per control point the rotation R (nbasis, 3, 3) nearest to d_i(q) = R d_i(q_ref) (Procrustes,
        compiled polar decomposition; an SVD where that does not apply), each repeated ``copies``
        times in a row."""
        R, all_ok = kern.control_point_rotations(np.ascontiguousarray(q, dtype=np.float64),
                                                 np.ascontiguousarray(q_ref, dtype=np.float64), copies)
        if all_ok:
            return R
        d = np.ascontiguousarray(q.reshape(-1, 12)[:, 3:12]).reshape(-1, 3, 3)
        o = np.ascontiguousarray(q_ref.reshape(-1, 12)[:, 3:12]).reshape(-1, 3, 3)
        R, ok = kern.nearest_rotations(d, o)
        bad = ~ok
        U, _, Vt = np.linalg.svd(np.einsum("aik,aij->akj", d[bad], o[bad]))
        flip = np.linalg.det(U @ Vt) < 0
        U[flip, :, -1] *= -1
        R[bad] = U @ Vt
        return np.repeat(R, copies, axis=0) if copies > 1 else R

    def corotation(self, q_ref, q):
        return self._triples, self.node_rotations(q_ref, q, 4), NO_TRIPLES, NO_ROTATIONS

    # -- node frames for joints ----------------------------------------------------------------
    def node_dofs(self, node: int) -> np.ndarray:
        """Local coordinates of control point ``node`` (negative counts from the end)."""
        node = node % self.nnodes
        return 12 * node + np.arange(12)
