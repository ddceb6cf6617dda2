"""The system: assembles model parts (:mod:`wilberviz.solver.parts.base`) into one constrained
mechanical system ``M(q) u' = h(q, u) + load f_load(q) + W(q) la``, ``g(q) = 0`` with sparse matrices
(docs/model.md#equations-of-motion).

The system owns the index maps: which global coordinates and multipliers each part reads and owns.
Parts see only their slices and never store global indices, so several systems may share parts.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import scipy.sparse as sp

from .discretization.assembly import Assembler
from .parts.base import Part
from .solvers.linalg import rotate_triples


class Corotation:
    """x -> P x and P^T x for P = blockdiag of rotations on index triples (identity elsewhere), and
    the solve ``P J^-1 P^T b`` with an LU of J."""

    def __init__(self, triples: np.ndarray, R: np.ndarray):
        self.triples = np.ascontiguousarray(triples, dtype=np.int64)
        self.R = np.ascontiguousarray(R, dtype=np.float64)

    def apply(self, x: np.ndarray, transpose: bool = False) -> np.ndarray:
        if not len(self.triples):
            return x
        return rotate_triples(np.ascontiguousarray(x, dtype=np.float64), self.triples, self.R, transpose)

    def solve(self, lu, b: np.ndarray) -> np.ndarray:
        """``P J^-1 P^T b`` for the J that ``lu`` factored: in one compiled call where the LU can
        (:meth:`wilberviz.solver.solvers.blocktri.BlockTriLU.solve_turned`), else turn, solve, turn back."""
        if not len(self.triples):
            return lu.solve(b)
        turned = getattr(lu, "solve_turned", None)
        x = None if turned is None else turned(b, self.triples, self.R)
        if x is None:
            x = self.apply(lu.solve(self.apply(b, transpose=True)))
        return x


def _as_slice(idx: np.ndarray):
    """``slice(a, b)`` if ``idx`` is the range a..b-1 (indexing then gives a view), else ``idx``."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class System:
    """Assembles parts into one constrained mechanical system (sparse).

    The system's functions are those of a part (:mod:`wilberviz.solver.parts.base`) on the global
    vectors, ``load`` scaling every ``f_load`` (1 in dynamics; the statics' load parameter). The index
    maps are the system's own: :meth:`coordinates` and :meth:`multipliers` give a part's global indices.
    """

    def __init__(self, parts: list[Part]):
        self.parts = list(parts)
        own, nq = {}, 0
        for p in self.parts:
            if p.nq:
                own[id(p)] = np.arange(nq, nq + p.nq)
                nq += p.nq
        self._own = own
        self._q_index, self._la_index, nla = {}, {}, 0
        for p in self.parts:
            read = []
            for other, local in p.connections():
                if id(other) not in own:
                    raise ValueError(f"{p.name}: connects to a part ({other.name}) that is not in the system")
                read.append(own[id(other)] if local is None else own[id(other)][local])
            self._q_index[id(p)] = np.concatenate(read) if read else np.zeros(0, dtype=np.int64)
            self._la_index[id(p)] = np.arange(nla, nla + p.nla)
            nla += p.nla
        self.nq, self.nla = nq, nla
        self.q0 = np.zeros(nq)
        self.u0 = np.zeros(nq)
        lengths = np.ones(nq, dtype=bool)
        for p in self.parts:
            if p.nq:
                idx = own[id(p)]
                self.q0[idx] = p.q0
                self.u0[idx] = p.u0
                if p.length_coordinates is not None:
                    lengths[idx] = p.length_coordinates
        self.length_coordinates = lengths
        self._asm = defaultdict(lambda: None)
        self._corotation_key = None               # the parts' corotation triples, as last seen
        # per part: the global coordinates it reads and its multipliers, as index arrays (for scatters)
        # and as slices where contiguous (views, no gathers)
        self._index = [(p, self._q_index[id(p)], self._la_index[id(p)], _as_slice(self._q_index[id(p)]),
                        _as_slice(self._la_index[id(p)]), nq + self._la_index[id(p)])
                       for p in self.parts if len(self._q_index[id(p)]) or p.nla]

    def coordinates(self, part: Part) -> np.ndarray:
        """Global indices of the coordinates ``part`` reads, in the order of its local q (an owner's own)."""
        return self._q_index[id(part)]

    def multipliers(self, part: Part) -> np.ndarray:
        """Global indices of ``part``'s multipliers (in the system's lambda)."""
        return self._la_index[id(part)]

    # -- helpers -------------------------------------------------------------------------------
    def _matrix(self, kind: str, shape, blocks, fmt: str = "csr") -> sp.csr_matrix:
        asm = self._asm[kind]
        if asm is None:
            asm = self._asm[kind] = Assembler(shape, fmt)
        return asm(blocks)

    def _qq(self, kind: str, fn, *vectors) -> sp.csr_matrix:
        """Assemble the triplets ``fn(part)(t, q_p, ...)`` of every part into an nq x nq matrix."""
        blocks = []
        for p, qi, _, qs, _, _ in self._index:
            r, c, v = fn(p)(*(x[qs] for x in vectors))
            if len(r):
                blocks.append((r, c, v, qi, qi))
        return self._matrix(kind, (self.nq, self.nq), blocks)

    def _vector(self, fn, *vectors) -> np.ndarray:
        out = np.zeros(self.nq)
        for p, _, _, qs, _, _ in self._index:
            v = fn(p, *(x[qs] for x in vectors))
            if v is not None:
                out[qs] += v
        return out

    # -- the interface the solvers see ----------------------------------------------------------
    def M(self, t, q) -> sp.csr_matrix:
        return self._qq("M", lambda p: lambda qp: p.M(t, qp), q)

    def Mu(self, t, q, a) -> np.ndarray:
        """M(q) a without assembling M."""
        return self._vector(lambda p, qp, ap: p.Mu(t, qp, ap), q, a)

    def Mu_q(self, t, q, a) -> sp.csr_matrix:
        return self._qq("Mu_q", lambda p: lambda qp, ap: p.Mu_q(t, qp, ap), q, a)

    def h(self, t, q, u, load: float = 1.0) -> np.ndarray:
        """All generalized forces: internal, gyroscopic and ``load`` times the external loads."""
        out = self._vector(lambda p, qp, up: p.h(t, qp, up), q, u)
        if load != 0.0:
            out += load * self._vector(lambda p, qp: p.f_load(t, qp), q)
        return out

    def h_q(self, t, q, u, load: float = 1.0) -> sp.csr_matrix:
        blocks = []
        for p, qi, _, qs, _, _ in self._index:
            qp, up = q[qs], u[qs]
            r, c, v = p.h_q(t, qp, up)
            if len(r):
                blocks.append((r, c, v, qi, qi))
            r, c, v = p.f_load_q(t, qp)
            if len(r) and load != 0.0:
                blocks.append((r, c, load * v, qi, qi))
        return self._matrix("h_q", (self.nq, self.nq), blocks)

    def h_u(self, t, q, u) -> sp.csr_matrix:
        return self._qq("h_u", lambda p: lambda qp, up: p.h_u(t, qp, up), q, u)

    def g(self, t, q) -> np.ndarray:
        out = np.zeros(self.nla)
        for p, _, _, qs, ls, _ in self._index:
            if p.nla:
                out[ls] = p.g(t, q[qs])
        return out

    def g_q(self, t, q) -> sp.csr_matrix:
        blocks = []
        for p, qi, li, qs, _, _ in self._index:
            if p.nla:
                r, c, v = p.g_q(t, q[qs])
                blocks.append((r, c, v, li, qi))
        return self._matrix("g_q", (self.nla, self.nq), blocks)

    def W_la(self, t, q, la) -> np.ndarray:
        out = np.zeros(self.nq)
        for p, _, _, qs, ls, _ in self._index:
            if p.nla:
                out[qs] += p.W_la(t, q[qs], la[ls])
        return out

    def W_la_q(self, t, q, la) -> sp.csr_matrix:
        blocks = []
        for p, qi, _, qs, ls, _ in self._index:
            if p.nla:
                r, c, v = p.W_la_q(t, q[qs], la[ls])
                if len(r):
                    blocks.append((r, c, v, qi, qi))
        return self._matrix("W_la_q", (self.nq, self.nq), blocks)

    def residual(self, t, q, u, a, la, load: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """``(M(q) a - h(q, u) - load f_load(q) - W(q) la, g(q))`` in one pass over the parts (what
        implicit integrators evaluate every Newton iteration)."""
        R = np.zeros(self.nq)
        g = np.zeros(self.nla)
        for p, _, _, qs, ls, _ in self._index:
            Rp, gp = p.residual(t, q[qs], u[qs], a[qs], la[ls], load)
            if Rp is not None:
                R[qs] += Rp
            if gp is not None:
                g[ls] = gp
        return R, g

    def iteration_matrix(self, t, q, u, a, la, cM: float, cK: float, cD: float,
                         load: float = 1.0, stress_q=None) -> sp.csc_matrix:
        """The Newton matrix of implicit integrators, assembled in one pass (CSC):

        ``[[cM M + cK (d(Ma)/dq - dh/dq - load df_load/dq - d(W la)/dq) - cD dh/du, -W], [W^T, 0]]``

        Each part gives its terms (:meth:`Part.iteration_terms`: one combined array for parts with a
        one-pass override); every term is scattered with its coefficient by the assembler.
        ``stress_q``: the configuration whose stresses the parts' geometric stiffness takes
        (:meth:`Part.iteration_terms`; None: q's own).
        """
        n = self.nq
        blocks = []
        for p, qi, _, qs, ls, kkt_rows in self._index:
            terms, G = p.iteration_terms(t, q[qs], u[qs], a[qs], la[ls], cM, cK, cD, load,
                                         None if stress_q is None else stress_q[qs])
            for r, c, v, coef in terms:
                if len(r) and coef != 0.0:
                    blocks.append((r, c, v, qi, qi, coef))
            if G is not None:
                r, c, v = G
                blocks.append((r, c, v, kkt_rows, qi))          # W^T below
                blocks.append((c, r, v, qi, kkt_rows, -1.0))    # -W to the right
        return self._matrix("kkt", (n + self.nla, n + self.nla), blocks, fmt="csc")

    def corotation(self, q_ref, q) -> Corotation:
        """The orthogonal map P with J(q) ~ P J(q_ref) P^T on [q; la] vectors (see Part.corotation)."""
        keys, rots, parts = [], [], []
        for p, qi, li, qs, _, _ in self._index:
            out = p.corotation(q_ref[qs], q[qs])
            if out is None:
                continue
            qt, Rq, lt, Rl = out
            keys += [qt, lt]
            parts.append((qi, li, qt, lt))
            rots += [Rq, Rl]
        if not parts:
            return Corotation(np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3, 3)))
        old = self._corotation_key               # (the parts' triples: the same arrays from call to call)
        if old is None or len(old) != len(keys) or any(a is not b for a, b in zip(old, keys)):
            n = self.nq
            self._corotation_triples = np.ascontiguousarray(
                np.concatenate([x for qi, li, qt, lt in parts for x in (qi[qt], n + li[lt])]), dtype=np.int64)
            self._corotation_key = keys
        return Corotation(self._corotation_triples, np.concatenate(rots))

    def energies(self, t, q, u) -> dict[str, float]:
        out: dict[str, float] = {}
        for p, _, _, qs, _, _ in self._index:
            for k, v in p.energies(t, q[qs], u[qs]).items():
                out[k] = out.get(k, 0.0) + v
        return out
