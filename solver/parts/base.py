"""The interface every model part exposes (cardillo-style): functions of (t, q, u) on the part's own
slice of the system's vectors.

- ``M(t, q)``: mass matrix triplets; ``Mu_q(t, q, a)``: d(M(q) a)/dq triplets
- ``h(t, q, u)``: internal and gyroscopic generalized forces; ``h_q``, ``h_u``: their Jacobians
- ``f_load(t, q)``: external loads (gravity, applied forces), scaled by the load factor in statics;
  ``f_load_q``: its Jacobian
- ``g(t, q)``: bilateral constraints (``nla`` of them); ``g_q``: their Jacobian (nla x len(q));
  ``W_la(t, q, la)`` = g_q^T la and ``W_la_q(t, q, la)`` = d(g_q^T la)/dq
- ``energies(t, q, u)``: a dict of named energies [J]
- ``residual(t, q, u, a, la, load)``: this part's share of ``(M a - h - load f_load - W la, g)``; the
  default composes it from the functions above, and a part may override it with one pass
- ``iteration_terms(t, q, u, a, la, cM, cK, cD, load)``: this part's share of the Newton matrix
  (:meth:`wilberviz.solver.system.System.iteration_matrix`), as coefficient-weighted triplets of
  ``cM M + cK (Mu_q - h_q - load f_load_q - W_la_q) - cD h_u`` and g_q; the default lists the
  functions above term by term, and a part may override it with one pass that returns a single
  combined term (the matrix analogue of ``residual``)
- ``corotation(q_ref, q)``: how the part's vectors turn (for reusing an old Newton matrix)

Parts that own coordinates have ``nq > 0`` and initial values ``q0``, ``u0``; interactions (joints,
loads) have ``nq = 0`` and name the coordinates they read in :meth:`Part.connections`. A part never
holds global indices: the system keeps its own index maps and hands each part its slice.
The equations of motion are ``M(q) u' = h(q, u) + f_load(q) + W(q) la``, ``g(q) = 0``.
"""

from __future__ import annotations

import numpy as np

_EMPTY = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
# what Part.corotation returns for "nothing turns here" and "the first three turn" (constant arrays: the
# system keeps the index map it builds from them while the parts return the same ones)
NO_TRIPLES, NO_ROTATIONS = np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3, 3))
FIRST_TRIPLE = np.array([[0, 1, 2]])


class Part:
    """Base class: every function is zero unless a part overrides it."""

    name = "part"
    nq = 0
    nla = 0
    q0 = np.zeros(0)
    u0 = np.zeros(0)
    length_coordinates: np.ndarray | None = None  # which own coordinates are lengths (else dimensionless)

    def connections(self) -> list[tuple[Part, np.ndarray | None]]:
        """The coordinates this part reads, in the order of its local ``q``: (part, local indices of that
        part's coordinates, or None for all of them) per connected part. An owner reads its own."""
        return [(self, None)] if self.nq else []

    def M(self, t, q):
        return _EMPTY

    def Mu_q(self, t, q, a):
        return _EMPTY

    def Mu(self, t, q, a):
        """M(q) a; parts with a constant mass matrix override this with a cached product."""
        r, c, v = self.M(t, q)
        if not len(r):
            return None
        out = np.zeros(len(q))
        np.add.at(out, r, v * a[c])
        return out

    def h(self, t, q, u):
        return None

    def h_q(self, t, q, u):
        return _EMPTY

    def h_u(self, t, q, u):
        return _EMPTY

    def f_load(self, t, q):
        return None

    def f_load_q(self, t, q):
        return _EMPTY

    def g(self, t, q):
        return np.zeros(self.nla)

    def g_q(self, t, q):
        return _EMPTY

    def W_la(self, t, q, la):
        r, c, v = self.g_q(t, q)
        out = np.zeros(len(q))
        np.add.at(out, c, v * la[r])
        return out

    def W_la_q(self, t, q, la):
        return _EMPTY

    def energies(self, t, q, u) -> dict[str, float]:
        return {}

    def residual(self, t, q, u, a, la, load: float = 1.0):
        """(M a - h - load f_load - W la on the part's q, or None; g, or None without multipliers)."""
        R = self.Mu(t, q, a)                  # (never changed in place below: it may be a cached array)
        hp = self.h(t, q, u)
        if hp is not None:
            R = -hp if R is None else R - hp
        fp = self.f_load(t, q) if load != 0.0 else None
        if fp is not None:
            R = -load * fp if R is None else R - load * fp
        if not self.nla:
            return R, None
        Wla = self.W_la(t, q, la)
        return (-Wla if R is None else R - Wla), self.g(t, q)

    def iteration_terms(self, t, q, u, a, la, cM: float, cK: float, cD: float, load: float = 1.0,
                        stress_q=None):
        """This part's share of the Newton matrix: ``(terms, G)``, ``terms`` a list of ``(r, c, v, coef)``
        (local triplets on the part's q x q, each scaled by coef) summing to
        ``cM M + cK (Mu_q - h_q - load f_load_q - W_la_q) - cD h_u``, and ``G`` the g_q triplets (None
        without multipliers). The triplet index arrays must be the same objects from call to call (the
        assembler then reuses its scatter maps); values may live in a buffer the next call overwrites.
        ``stress_q``: a configuration whose stresses the stress-dependent (geometric) stiffness takes
        instead of q's own, for a matrix at a predicted q (a part without such terms ignores it).
        """
        terms = [(*self.M(t, q), cM), (*self.Mu_q(t, q, a), cK), (*self.h_q(t, q, u), -cK),
                 (*self.f_load_q(t, q), -cK * load), (*self.h_u(t, q, u), -cD)]
        if not self.nla:
            return terms, None
        terms.append((*self.W_la_q(t, q, la), -cK))
        return terms, self.g_q(t, q)

    def corotation(self, q_ref, q):
        """How this part's vectors turn between two configurations, for reusing an iteration matrix.

        Returns None (nothing turns) or ``(q_triples, R_q, la_triples, R_la)``: local indices (k, 3)
        of coordinates (of the part's q) and of own multipliers that transform as vectors, with a
        rotation (k, 3, 3) each, such that the system's Jacobian at q is close to the rotated
        Jacobian at q_ref (exact for a rigid rotation of everything).
        """
        return None
