"""Model parts and the system that assembles them (cardillo-style interface).

Every part exposes the same few functions of (t, q, u), each on its own slice ``q[part.qDOF]``:

- ``M(t, q)``: mass matrix triplets; ``Mu_q(t, q, a)``: d(M(q) a)/dq triplets
- ``h(t, q, u)``: internal and gyroscopic generalized forces; ``h_q``, ``h_u``: their Jacobians
- ``f_load(t, q)``: external loads (gravity, applied forces), scaled by the load factor in statics;
  ``f_load_q``: its Jacobian
- ``g(t, q)``: bilateral constraints (``nla`` of them); ``g_q``: their Jacobian (nla x len(qDOF));
  ``W_la(t, q, la)`` = g_q^T la and ``W_la_q(t, q, la)`` = d(g_q^T la)/dq
- ``energies(t, q, u)``: a dict of named energies [J]
- ``residual(t, q, u, a, la, load)``: this part's share of ``(M a - h - load f_load - W la, g)``; the
  default composes it from the functions above, and a part may override it with one pass
- ``iteration_terms(t, q, u, a, la, cM, cK, cD, load)``: this part's share of the Newton matrix
  (:meth:`System.iteration_matrix`), as coefficient-weighted triplets of
  ``cM M + cK (Mu_q - h_q - load f_load_q - W_la_q) - cD h_u`` and g_q; the default lists the
  functions above term by term, and a part may override it with one pass that returns a single
  combined term (the matrix analogue of ``residual``)

Parts that own coordinates have ``nq > 0`` and initial values ``q0``, ``u0``; interactions (joints,
loads) have ``nq = 0`` and set ``qDOF`` from the parts they connect in ``assembler_callback``.
The equations of motion are ``M(q) u' = h(q, u) + f_load(q) + W(q) la``, ``g(q) = 0``.
"""

from __future__ import annotations

from collections import defaultdict

import numba as nb
import numpy as np
import scipy.sparse as sp

from .assembly import Assembler

_EMPTY = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))


class Part:
    """Base class: every function is zero unless a part overrides it."""

    name = "part"
    nq = 0
    nla = 0
    q0 = np.zeros(0)
    u0 = np.zeros(0)
    qDOF = np.zeros(0, dtype=np.int64)      # global coordinates this part reads
    laDOF = np.zeros(0, dtype=np.int64)     # global multipliers this part owns
    my_qDOF = np.zeros(0, dtype=np.int64)   # global coordinates this part owns
    length_coordinates: np.ndarray | None = None  # which own coordinates are lengths (else dimensionless)

    def assembler_callback(self) -> None:
        if self.nq:
            self.qDOF = self.my_qDOF

    def M(self, t, q):
        return _EMPTY

    def Mu_q(self, t, q, a):
        return _EMPTY

    def Mu(self, t, q, a):
        """M(q) a; parts with a constant mass matrix override this with a cached product."""
        r, c, v = self.M(t, q)
        if not len(r):
            return None
        out = np.zeros(len(self.qDOF))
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
        out = np.zeros(len(self.qDOF))
        np.add.at(out, c, v * la[r])
        return out

    def W_la_q(self, t, q, la):
        return _EMPTY

    def energies(self, t, q, u) -> dict[str, float]:
        return {}

    def residual(self, t, q, u, a, la, load: float = 1.0):
        """(M a - h - load f_load - W la on qDOF, or None; g, or None without multipliers)."""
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

    def iteration_terms(self, t, q, u, a, la, cM: float, cK: float, cD: float, load: float = 1.0):
        """This part's share of the Newton matrix: ``(terms, G)``, ``terms`` a list of ``(r, c, v, coef)``
        (local triplets on qDOF x qDOF, each scaled by coef) summing to
        ``cM M + cK (Mu_q - h_q - load f_load_q - W_la_q) - cD h_u``, and ``G`` the g_q triplets (None
        without multipliers). The triplet index arrays must be the same objects from call to call (the
        assembler then reuses its scatter maps); values may live in a buffer the next call overwrites.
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
        of coordinates (of ``qDOF``) and of own multipliers that transform as vectors, with a
        rotation (k, 3, 3) each, such that the system's Jacobian at q is close to the rotated
        Jacobian at q_ref (exact for a rigid rotation of everything).
        """
        return None


@nb.njit(cache=True, nogil=True)
def _rotate_triples(x, triples, R, transpose):
    y = x.copy()
    for k in range(triples.shape[0]):
        i0, i1, i2 = triples[k, 0], triples[k, 1], triples[k, 2]
        v0, v1, v2 = x[i0], x[i1], x[i2]
        for a, i in ((0, i0), (1, i1), (2, i2)):
            if transpose:
                y[i] = R[k, 0, a] * v0 + R[k, 1, a] * v1 + R[k, 2, a] * v2
            else:
                y[i] = R[k, a, 0] * v0 + R[k, a, 1] * v1 + R[k, a, 2] * v2
    return y


class Corotation:
    """x -> P x and P^T x for P = blockdiag of rotations on index triples (identity elsewhere)."""

    def __init__(self, triples: np.ndarray, R: np.ndarray):
        self.triples = np.ascontiguousarray(triples, dtype=np.int64)
        self.R = np.ascontiguousarray(R, dtype=np.float64)

    def apply(self, x: np.ndarray, transpose: bool = False) -> np.ndarray:
        if not len(self.triples):
            return x
        return _rotate_triples(np.ascontiguousarray(x, dtype=np.float64), self.triples, self.R, transpose)


def _as_slice(idx: np.ndarray):
    """``slice(a, b)`` if ``idx`` is the range a..b-1 (indexing then gives a view), else ``idx``."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class System:
    """Assembles parts into one constrained mechanical system (sparse).

    ``load`` scales every ``f_load`` (1 in dynamics; the statics' load parameter).
    """

    def __init__(self, parts: list[Part]):
        self.parts = list(parts)
        nq = 0
        for p in self.parts:
            if p.nq:
                p.my_qDOF = np.arange(nq, nq + p.nq)
                nq += p.nq
        nla = 0
        for p in self.parts:
            p.laDOF = np.arange(nla, nla + p.nla)
            nla += p.nla
        for p in self.parts:
            p.assembler_callback()
        self.nq, self.nla = nq, nla
        self.q0 = np.zeros(nq)
        self.u0 = np.zeros(nq)
        lengths = np.ones(nq, dtype=bool)
        for p in self.parts:
            if p.nq:
                self.q0[p.my_qDOF] = p.q0
                self.u0[p.my_qDOF] = p.u0
                if p.length_coordinates is not None:
                    lengths[p.my_qDOF] = p.length_coordinates
        self.length_coordinates = lengths

        self.load = 1.0
        self._asm = defaultdict(lambda: None)
        self._kkt_rows: dict = {}
        # per part its coordinates and multipliers as slices where contiguous (views, no gathers)
        self._index = [(p, _as_slice(p.qDOF), _as_slice(p.laDOF)) for p in self.parts
                       if len(p.qDOF) or p.nla]

    # -- helpers -------------------------------------------------------------------------------
    def _matrix(self, kind: str, shape, blocks, fmt: str = "csr") -> sp.csr_matrix:
        asm = self._asm[kind]
        if asm is None:
            asm = self._asm[kind] = Assembler(shape, fmt)
        return asm(blocks)

    def _qq(self, kind: str, fn, args) -> sp.csr_matrix:
        blocks = []
        for p in self.parts:
            r, c, v = fn(p)(*args(p))
            if len(r):
                blocks.append((r, c, v, p.qDOF, p.qDOF))
        return self._matrix(kind, (self.nq, self.nq), blocks)

    def _vector(self, fn, q, extra=None) -> np.ndarray:
        out = np.zeros(self.nq)
        for p in self.parts:
            v = fn(p, q[p.qDOF]) if extra is None else fn(p, q[p.qDOF], extra[p.qDOF])
            if v is not None:
                out[p.qDOF] += v
        return out

    # -- the interface the solvers see ----------------------------------------------------------
    def M(self, t, q) -> sp.csr_matrix:
        return self._qq("M", lambda p: p.M, lambda p: (t, q[p.qDOF]))

    def Mu(self, t, q, a) -> np.ndarray:
        """M(q) a without assembling M."""
        return self._vector(lambda p, qp, ap: p.Mu(t, qp, ap), q, a)

    def Mu_q(self, t, q, a) -> sp.csr_matrix:
        return self._qq("Mu_q", lambda p: p.Mu_q, lambda p: (t, q[p.qDOF], a[p.qDOF]))

    def h(self, t, q, u) -> np.ndarray:
        """All generalized forces: internal, gyroscopic and ``load`` times the external loads."""
        out = self._vector(lambda p, qp, up: p.h(t, qp, up), q, u)
        if self.load != 0.0:
            out += self.load * self._vector(lambda p, qp: p.f_load(t, qp), q)
        return out

    def h_q(self, t, q, u) -> sp.csr_matrix:
        blocks = []
        for p in self.parts:
            qp, up = q[p.qDOF], u[p.qDOF]
            r, c, v = p.h_q(t, qp, up)
            if len(r):
                blocks.append((r, c, v, p.qDOF, p.qDOF))
            r, c, v = p.f_load_q(t, qp)
            if len(r) and self.load != 0.0:
                blocks.append((r, c, self.load * v, p.qDOF, p.qDOF))
        return self._matrix("h_q", (self.nq, self.nq), blocks)

    def h_u(self, t, q, u) -> sp.csr_matrix:
        return self._qq("h_u", lambda p: p.h_u, lambda p: (t, q[p.qDOF], u[p.qDOF]))

    def g(self, t, q) -> np.ndarray:
        out = np.zeros(self.nla)
        for p in self.parts:
            if p.nla:
                out[p.laDOF] = p.g(t, q[p.qDOF])
        return out

    def g_q(self, t, q) -> sp.csr_matrix:
        blocks = []
        for p in self.parts:
            if p.nla:
                r, c, v = p.g_q(t, q[p.qDOF])
                blocks.append((r, c, v, p.laDOF, p.qDOF))
        return self._matrix("g_q", (self.nla, self.nq), blocks)

    def W_la(self, t, q, la) -> np.ndarray:
        out = np.zeros(self.nq)
        for p in self.parts:
            if p.nla:
                out[p.qDOF] += p.W_la(t, q[p.qDOF], la[p.laDOF])
        return out

    def W_la_q(self, t, q, la) -> sp.csr_matrix:
        blocks = []
        for p in self.parts:
            if p.nla:
                r, c, v = p.W_la_q(t, q[p.qDOF], la[p.laDOF])
                if len(r):
                    blocks.append((r, c, v, p.qDOF, p.qDOF))
        return self._matrix("W_la_q", (self.nq, self.nq), blocks)

    def residual(self, t, q, u, a, la) -> tuple[np.ndarray, np.ndarray]:
        """``(M(q) a - h(q, u) - W(q) la, g(q))`` in one pass over the parts (what implicit integrators
        evaluate every Newton iteration)."""
        R = np.zeros(self.nq)
        g = np.zeros(self.nla)
        for p, idx, lidx in self._index:
            Rp, gp = p.residual(t, q[idx], u[idx], a[idx], la[lidx], self.load)
            if Rp is not None:
                R[idx] += Rp
            if gp is not None:
                g[lidx] = gp
        return R, g

    def iteration_matrix(self, t, q, u, a, la, cM: float, cK: float, cD: float) -> sp.csc_matrix:
        """The Newton matrix of implicit integrators, assembled in one pass (CSC):

        ``[[cM M + cK (d(Ma)/dq - dh/dq - d(W la)/dq) - cD dh/du, -W], [W^T, 0]]``

        Each part gives its terms (:meth:`Part.iteration_terms`: one combined array for parts with a
        one-pass override); every term is scattered with its coefficient by the assembler.
        """
        n = self.nq
        blocks = []
        for p, idx, lidx in self._index:
            terms, G = p.iteration_terms(t, q[idx], u[idx], a[idx], la[lidx], cM, cK, cD, self.load)
            for r, c, v, coef in terms:
                if len(r) and coef != 0.0:
                    blocks.append((r, c, v, p.qDOF, p.qDOF, coef))
            if G is not None:
                r, c, v = G
                rows = self._kkt_rows.setdefault(id(p), n + p.laDOF)
                blocks.append((r, c, v, rows, p.qDOF))          # W^T below
                blocks.append((c, r, v, p.qDOF, rows, -1.0))    # -W to the right
        return self._matrix("kkt", (n + self.nla, n + self.nla), blocks, fmt="csc")

    def corotation(self, q_ref, q) -> "Corotation":
        """The orthogonal map P with J(q) ~ P J(q_ref) P^T on [q; la] vectors (see Part.corotation)."""
        idx, rots = [], []
        n = self.nq
        for p in self.parts:
            out = p.corotation(q_ref[p.qDOF], q[p.qDOF])
            if out is None:
                continue
            qt, Rq, lt, Rl = out
            if len(qt):
                idx.append(p.qDOF[qt])
                rots.append(Rq)
            if len(lt):
                idx.append(n + p.laDOF[lt])
                rots.append(Rl)
        if not idx:
            return Corotation(np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3, 3)))
        return Corotation(np.concatenate(idx), np.concatenate(rots))

    def energies(self, t, q, u) -> dict[str, float]:
        out: dict[str, float] = {}
        for p in self.parts:
            for k, v in p.energies(t, q[p.qDOF], u[p.qDOF]).items():
                out[k] = out.get(k, 0.0) + v
        return out


