"""Normal modes of the pendulum linearized at its static equilibrium.

At the equilibrium (q0, la0) the linearized equations of motion are ``M dq'' + K dq = W dla`` with
``G dq = 0``, K = d(-h - f - W la)/dq at (q0, la0, u = 0) (geometric stiffness of the multipliers
included). With a basis Z of the null space of G, dq = Z y gives ``Z^T M Z y'' + Z^T K Z y = 0``: the
stiffness and mass projected onto the constraint manifold. The directors d1 carry no inertia
(docs/model.md#inertia-of-the-wire), so Z^T M Z is singular; Z^T K Z is positive definite at a
stable equilibrium, and the modes follow from ``Z^T M Z y = mu Z^T K Z y`` with omega^2 = 1 / mu
(the massless directions get mu = 0; docs/model.md#normal-modes).

Each mode is classified by where its kinetic energy is: the bob's vertical motion and its turn about
the axis ("bounce-twist"), the bob's sideways motion ("swing", the pendulum's sway near 0.87 Hz), the
bob's tilt ("rocking", about its own centre near 5.8 Hz), or the wire itself ("spring").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..pendulum.model import ALPHA, Pendulum, Z, tuning
from ..solvers.statics import StaticState
from .lumped import identify
from .parallel import RunMap, serial


@dataclass(frozen=True)
class Mode:
    frequency_hz: float
    kind: str                 # "bounce-twist", "swing", "rocking" or "spring"
    bounce_share: float       # fraction of the mode's kinetic energy in the bob's vertical motion
    twist_share: float        # ... in the bob's turn about the spring axis
    swing_share: float        # ... in the bob's sideways motion (x, y)
    rocking_share: float      # ... in the bob's tilt (the Cardan angles beta, gamma)
    shape: np.ndarray         # dq (nq,), with M-norm 1

    def to_json(self) -> dict:
        return {"frequency_hz": self.frequency_hz, "kind": self.kind, "bounce_share": self.bounce_share,
                "twist_share": self.twist_share, "swing_share": self.swing_share,
                "rocking_share": self.rocking_share}


class Linearization:
    """K, M and the constraint Jacobian G of ``model`` at the static state ``eq``, and the null-space basis."""

    def __init__(self, model: Pendulum, eq: StaticState):
        system = model.system
        self.model, self.eq = model, eq
        nq = system.nq
        zero = np.zeros(nq)
        J = system.iteration_matrix(0.0, eq.q, zero, zero, eq.la, 0.0, 1.0, 0.0).toarray()
        K = J[:nq, :nq]
        self.K = 0.5 * (K + K.T)
        self.asymmetry = float(np.abs(K - K.T).max() / np.abs(K).max())
        self.M = system.M(0.0, eq.q).toarray()
        self.G = system.g_q(0.0, eq.q).toarray()
        self.Zb = sla.null_space(self.G)           # (nq, nq - rank G), orthonormal columns
        self.Kr = self.Zb.T @ self.K @ self.Zb      # projected stiffness: the same for every bob inertia

    @classmethod
    def reduced(cls, model: Pendulum, eq: StaticState, Kr: np.ndarray, Zb: np.ndarray) -> Linearization:
        """The modes' part of the linearization of ``model`` on the projection (Kr, Zb) of another model
        at the same equilibrium: another bob on the same spring (the nuts change the inertia only, so
        K, G and Z stay), with its own mass matrix."""
        lin = cls.__new__(cls)
        lin.model, lin.eq, lin.Kr, lin.Zb = model, eq, Kr, Zb
        lin.M = model.system.M(0.0, eq.q).toarray()
        return lin

    def modes(self, count: int = 8) -> list[Mode]:
        """The ``count`` lowest modes, lowest first."""
        Zb = self.Zb
        Kr = self.Kr
        Mr = Zb.T @ self.M @ Zb
        n = Kr.shape[0]
        count = min(count, n)
        mu, Y = sla.eigh(0.5 * (Mr + Mr.T), 0.5 * (Kr + Kr.T), subset_by_index=[n - count, n - 1])
        out = []
        for j in np.argsort(-mu):
            phi = Zb @ Y[:, j]
            phi /= math.sqrt(phi @ self.M @ phi)
            out.append(self._classify(float(1.0 / math.sqrt(mu[j]) / (2 * math.pi)), phi))
        return out

    def _classify(self, f: float, phi: np.ndarray) -> Mode:
        """Kinetic-energy shares of the bob's coordinates in a mode with phi^T M phi = 1."""
        model = self.model
        b = model.system.coordinates(model.bob)
        Mb = self.M[np.ix_(b, b)]
        pb = phi[b]
        total = float(phi @ self.M @ phi)

        def share(idx):
            v = np.zeros(6)
            v[idx] = pb[idx]
            return float(v @ Mb @ v) / total

        bounce, twist, swing, rocking = share([Z]), share([ALPHA]), share([0, 1]), share([4, 5])
        if bounce + twist >= 0.5:
            kind = "bounce-twist"
        elif swing + rocking >= 0.5:
            kind = "swing" if swing >= rocking else "rocking"
        else:
            kind = "spring"
        return Mode(f, kind, bounce, twist, swing, rocking, phi)


def normal_modes(model: Pendulum, eq: StaticState, count: int = 8) -> list[Mode]:
    return Linearization(model, eq).modes(count)


def bounce_twist_pair(modes: list[Mode]) -> tuple[Mode, Mode]:
    """The two modes with the largest bounce + twist shares, lower first (near a crossing with a swing
    mode the classification alone may give fewer than two)."""
    best = sorted(modes, key=lambda m: -(m.bounce_share + m.twist_share))[:2]
    lo, hi = sorted(best, key=lambda m: m.frequency_hz)
    return lo, hi


@dataclass(frozen=True)
class SweepBase:
    """What the bounce-twist frequencies of any nut position on one equilibrium need, and pickles
    (a run map may send it to other processes, :mod:`.parallel`): the parameters, the equilibrium, its
    tuning, the projected stiffness and the null-space basis of the constraints."""

    params: object
    eq: StaticState
    tune: object
    Kr: np.ndarray
    Zb: np.ndarray
    count: int = 6

    def rows(self, eccentricities: Sequence[float]) -> list[dict]:
        """One row of :func:`sweep` per eccentricity [m]."""
        out = []
        for e in eccentricities:
            m_e = Pendulum(self.params.with_values(bob={"eccentricity": float(e)}))
            lin = Linearization.reduced(m_e, self.eq, self.Kr, self.Zb)
            lo, hi = bounce_twist_pair(lin.modes(self.count))
            L = identify(m_e, self.tune)
            fz, ft = L.uncoupled_frequencies
            fl, fh = L.frequencies
            out.append({"eccentricity_mm": float(e) * 1e3,
                        "inertia_zz_kgm2": float(m_e.mass_properties.Theta[2, 2]),
                        "fe_lower_hz": lo.frequency_hz, "fe_upper_hz": hi.frequency_hz,
                        "lumped_lower_hz": fl, "lumped_upper_hz": fh,
                        "lumped_uncoupled_bounce_hz": fz, "lumped_uncoupled_twist_hz": ft,
                        "lumped_exchange_fraction": L.exchange_fraction})
        return out


def sweep(params, eccentricities, count: int = 6, progress=None, run_map: RunMap = serial) -> list[dict]:
    """Bounce-twist frequencies against e from the FE linearization and from the lumped model (one
    equilibrium, one stiffness: only the bob's inertia changes with e). The eccentricities go to
    ``run_map`` in chunks, about three per worker (one each on a single worker, for the progress);
    ``progress(done, total)`` after each chunk."""
    model = Pendulum(params)
    eq = model.static_equilibrium()
    lin = Linearization(model, eq)
    base = SweepBase(model.params, eq, tuning(model, eq), lin.Kr, lin.Zb, count)
    es = [float(e) for e in eccentricities]
    n_chunks = len(es) if run_map.workers == 1 else min(len(es), 3 * run_map.workers)
    chunks = [list(c) for c in np.array_split(np.array(es), n_chunks) if len(c)]
    rows: list[dict] = []
    for i in range(0, len(chunks), run_map.workers):       # a batch at a time: progress as they finish
        for part in run_map(base.rows, chunks[i:i + run_map.workers]):
            rows += part
        if progress:
            progress(len(rows), len(es))
    return rows
