"""The lumped two-degree-of-freedom Wilberforce model (Berg & Marshall, Am. J. Phys. 59, 32 (1991);
docs/model.md#lumped-model)::

    m z'' + k z + K theta = 0,     I theta'' + delta theta + K z = 0

with k, delta and K = K_z_theta the tangent stiffnesses of the loaded spring at the bob (identified
from the FE model, :func:`wilberviz.solver.pendulum.model.tuning`), and m, I the bob's mass and axial inertia plus a
third of the spring's own mass and axial inertia (the classical effective additions of a spring whose
displacement grows linearly along it).

>>> L = LumpedModel(m=1.0, I=1.0, k=4.0, delta=4.0, coupling=0.4)
>>> [round(f * 2 * math.pi, 6) for f in L.frequencies]      # sqrt(4 - 0.4), sqrt(4 + 0.4)
[1.897367, 2.097618]
>>> L.exchange_fraction
1.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..pendulum.bob import mass_properties
from ..pendulum.params import Bob


@dataclass(frozen=True)
class LumpedModel:
    m: float            # [kg] effective mass
    I: float            # [kg m^2] effective axial inertia
    k: float            # [N/m]
    delta: float        # [N m/rad]
    coupling: float     # K_z_theta [N/rad]

    @property
    def M(self) -> np.ndarray:
        return np.diag([self.m, self.I])

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.k, self.coupling], [self.coupling, self.delta]])

    @property
    def uncoupled_frequencies(self) -> tuple[float, float]:
        """(f_z, f_theta) [Hz] = sqrt(k/m), sqrt(delta/I) over 2 pi."""
        return math.sqrt(self.k / self.m) / (2 * math.pi), math.sqrt(self.delta / self.I) / (2 * math.pi)

    @property
    def omegas(self) -> tuple[float, float]:
        """(w-, w+) [rad/s] from the closed form of docs/model.md#lumped-model."""
        wz2, wt2 = self.k / self.m, self.delta / self.I
        c = self.coupling**2 / (self.m * self.I)
        mid, r = 0.5 * (wz2 + wt2), math.sqrt(0.25 * (wz2 - wt2) ** 2 + c)
        return math.sqrt(mid - r), math.sqrt(mid + r)

    @property
    def frequencies(self) -> tuple[float, float]:
        return tuple(w / (2 * math.pi) for w in self.omegas)

    @property
    def mode_shapes(self) -> np.ndarray:
        """Columns (z, theta) of the two normal modes (w-, w+), mass-normalized: phi^T M phi = 1."""
        out = []
        for w in self.omegas:
            A = self.K - w * w * self.M
            # null vector of the singular 2x2 matrix (take the better-conditioned row)
            row = A[0] if abs(A[0]).sum() >= abs(A[1]).sum() else A[1]
            v = np.array([-row[1], row[0]])
            out.append(v / math.sqrt(v @ self.M @ v))
        return np.column_stack(out)

    @property
    def beat_period(self) -> float:
        """2 pi / (w+ - w-) [s]: from one maximum of the bouncing envelope to the next."""
        wm, wp = self.omegas
        return 2 * math.pi / (wp - wm)

    @property
    def exchange_fraction(self) -> float:
        """The largest fraction of the energy that moves from bouncing into twisting
        (docs/model.md#lumped-model)."""
        wz2, wt2 = self.k / self.m, self.delta / self.I
        c4 = 4 * self.coupling**2 / (self.m * self.I)
        return c4 / ((wz2 - wt2) ** 2 + c4)

    @property
    def tuning_inertia(self) -> float:
        """The effective inertia with equal uncoupled frequencies: delta m / k."""
        return self.delta * self.m / self.k

    def with_bob_inertia(self, old: float, new: float) -> LumpedModel:
        """The same spring and bob mass with the bob's axial inertia ``old`` replaced by ``new``
        [kg m^2]: moving the nuts changes I only, ``I - old + new`` (the wire's third stays).

        >>> LumpedModel(m=1.0, I=3.0, k=4.0, delta=4.0, coupling=0.4).with_bob_inertia(2.0, 1.0).I
        2.0
        """
        return replace(self, I=self.I - old + new)

    def simulate(self, t: np.ndarray, z0: float = 0.0, theta0: float = 0.0, zdot0: float = 0.0,
                 thetadot0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(z(t), theta(t)) exactly, by modal superposition (instant for any t)."""
        Phi = self.mode_shapes
        w = np.array(self.omegas)
        x0 = Phi.T @ self.M @ np.array([z0, theta0])          # modal coordinates (mass-normalized)
        v0 = Phi.T @ self.M @ np.array([zdot0, thetadot0])
        t = np.asarray(t, dtype=float)
        eta = x0[:, None] * np.cos(w[:, None] * t) + (v0 / w)[:, None] * np.sin(w[:, None] * t)
        z, th = Phi @ eta
        return z, th


def spring_share(spring_mass: float, coil_radius: float) -> tuple[float, float]:
    """(m, I) the spring adds to the bob's mass and axial inertia: a third of its mass ``spring_mass``
    [kg] and of its axial inertia m R^2 (coil radius R [m]), the classical effective additions of a
    spring whose displacement grows linearly along it (module docstring).

    >>> spring_share(0.03, 0.01)
    (0.01, 1e-06)
    """
    return spring_mass / 3, spring_mass * coil_radius**2 / 3


def identify(model, tune) -> LumpedModel:
    """The lumped model of an FE ``model`` (a :class:`wilberviz.solver.pendulum.model.Pendulum`) from its tangent
    stiffnesses ``tune`` (:func:`wilberviz.solver.pendulum.model.tuning`) and a third of the wire's mass and inertia."""
    mp = model.mass_properties
    m_s, I_s = spring_share(model.beam.mass, model.params.spring.coil_radius)
    return LumpedModel(m=mp.mass + m_s, I=mp.Theta[2, 2] + I_s, k=tune.k, delta=tune.delta, coupling=tune.coupling)


@dataclass(frozen=True)
class AvoidedCrossing:
    """The lumped model's frequencies [Hz] against the nut eccentricity [m]: the normal frequencies
    f- < f+ and the uncoupled f_z = sqrt(k/m)/2 pi, f_theta = sqrt(delta/I)/2 pi, which cross where the
    pendulum is tuned while f- and f+ do not (their closest approach is there; docs/model.md,
    "Lumped model" and "Tuning and the phase shift")."""

    eccentricity: np.ndarray      # [m]
    lower: np.ndarray             # f- [Hz]
    upper: np.ndarray             # f+ [Hz]
    bounce: np.ndarray            # f_z [Hz], the same for every e (the nuts do not change the mass)
    twist: np.ndarray             # f_theta [Hz]

    @property
    def closest_approach(self) -> float:
        """The e [m] of the grid where f+ - f- is least."""
        return float(self.eccentricity[np.argmin(self.upper - self.lower)])


def avoided_crossing(lumped: LumpedModel, bob: Bob, eccentricities) -> AvoidedCrossing:
    """:class:`AvoidedCrossing` of ``lumped`` (identified with the nuts of ``bob``) over
    ``eccentricities`` [m]: only the bob's axial inertia moves with e (:meth:`LumpedModel.with_bob_inertia`)."""
    es = np.asarray(eccentricities, dtype=float)
    I_bob = mass_properties(bob).Theta[2, 2]
    rows = []
    for e in es:
        L = lumped.with_bob_inertia(I_bob, mass_properties(replace(bob, eccentricity=float(e))).Theta[2, 2])
        rows.append(L.frequencies + L.uncoupled_frequencies)
    f = np.array(rows, dtype=float).reshape(-1, 4)
    return AvoidedCrossing(es, f[:, 0], f[:, 1], f[:, 2], f[:, 3])
