"""Closed-form spring theory to check the finite-element model against (docs/model.md#checks-against-theory).

Notation: d wire diameter, R coil radius, n coils, a helix angle, L wire length,
EI = E pi d^4/64, GJ = G pi d^4/32.

- close-coiled: k = G d^4 / (8 D^3 n), delta = E d^4 / (64 D n) = EI / L
- open-coiled (linear): k = (GJ cos^2 a + EI sin^2 a)/(L R^2), delta = (EI cos^2 a + GJ sin^2 a)/L,
  K_z_theta = -(EI - GJ) sin a cos a / (L R)
- Love's uniform helix (Treatise, arts. 270-271): an inextensible, unshearable wire that stays a
  uniform helix. With height x = L sin a and swept azimuth Phi = L cos a / R, curvature
  kappa = cos a Phi / L and torsion tau = sin a Phi / L, so the strain energy is the closed form
  ``U(x, Phi) = L/2 [EI (kappa - kappa0)^2 + GJ (tau - tau0)^2]``; its stationarity under an axial
  force P and couple M is Love's ``GJ (tau - tau0) = P R cos a + M sin a``,
  ``EI (kappa - kappa0) = M cos a - P R sin a``, and its Hessian the tangent stiffnesses.

In the pendulum the bob hangs at the end where the azimuth starts, so its height is z = -x + const
and its first Cardan angle alpha = -(Phi - Phi0); d^2U/dz dalpha = d^2U/dx dPhi.

>>> from wilberviz.solver.pendulum.params import Spring
>>> round(close_coiled(Spring())[0], 2)
15.54
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..pendulum.params import Spring


def _EI_GJ(s: Spring) -> tuple[float, float]:
    return s.youngs_modulus * s.second_moment, s.shear_modulus * s.polar_moment


def close_coiled(s: Spring) -> tuple[float, float]:
    """(k [N/m], delta [N m/rad]) of the close-coiled linear spring."""
    D = 2 * s.coil_radius
    return (s.shear_modulus * s.wire_diameter**4 / (8 * D**3 * s.coils),
            s.youngs_modulus * s.wire_diameter**4 / (64 * D * s.coils))


def open_coiled(s: Spring) -> tuple[float, float, float]:
    """(k [N/m], delta [N m/rad], K_z_theta [N]) of the open-coiled linear spring (energy method)."""
    EI, GJ = _EI_GJ(s)
    a, L, R = s.helix_angle, s.wire_length, s.coil_radius
    ca, sa = math.cos(a), math.sin(a)
    return ((GJ * ca**2 + EI * sa**2) / (L * R**2), (EI * ca**2 + GJ * sa**2) / L,
            -(EI - GJ) * sa * ca / (L * R))


@dataclass
class LoveState:
    height: float          # x = L sin a [m]
    azimuth: float         # Phi [rad]
    radius: float          # R = L cos a / Phi [m]
    angle: float           # a [rad]
    stretch: float         # x - x0 [m]
    twist: float           # bob's first Cardan angle, -(Phi - Phi0) [rad]
    stiffness: np.ndarray  # [[k, K], [K, delta]] in (z, alpha)


class LoveHelix:
    """Love's uniform-helix theory for the spring ``s``."""

    def __init__(self, s: Spring):
        self.EI, self.GJ = _EI_GJ(s)
        self.L = s.wire_length
        self.x0 = s.height
        self.Phi0 = 2 * math.pi * s.coils
        self.kappa0, self.tau0 = self._curv(self.x0, self.Phi0)

    def _curv(self, x, Phi):
        sa = x / self.L
        ca = math.sqrt(1 - sa * sa)
        return ca * Phi / self.L, sa * Phi / self.L

    def energy(self, x: float, Phi: float) -> float:
        k, t = self._curv(x, Phi)
        return 0.5 * self.L * (self.EI * (k - self.kappa0) ** 2 + self.GJ * (t - self.tau0) ** 2)

    def gradient_hessian(self, x: float, Phi: float) -> tuple[np.ndarray, np.ndarray]:
        L = self.L
        sa = x / L
        ca = math.sqrt(1 - sa * sa)
        k, t = self._curv(x, Phi)
        ek, et = k - self.kappa0, t - self.tau0
        dk = np.array([-sa / ca * Phi / L**2, ca / L])
        dt = np.array([Phi / L**2, sa / L])
        ddk = np.array([[-Phi / (L**3 * ca**3), -sa / (ca * L**2)], [-sa / (ca * L**2), 0.0]])
        ddt = np.array([[0.0, 1 / L**2], [1 / L**2, 0.0]])
        grad = L * (self.EI * ek * dk + self.GJ * et * dt)
        hess = L * (self.EI * (np.outer(dk, dk) + ek * ddk) + self.GJ * (np.outer(dt, dt) + et * ddt))
        return grad, hess

    def equilibrium(self, P: float, M: float = 0.0, tol: float = 1e-13) -> LoveState:
        """The helix under axial tension P [N] and axial couple M [N m] (M turns the bob by +alpha)."""
        y = np.array([self.x0, self.Phi0])
        target = np.array([P, -M])          # dU/dx = P, dU/dPhi = -M (alpha = -(Phi - Phi0))
        for _ in range(100):
            grad, hess = self.gradient_hessian(*y)
            step = np.linalg.solve(hess, target - grad)
            lim = 0.5 * (self.L - y[0])      # keep sin a < 1
            if abs(step[0]) > lim:
                step *= lim / abs(step[0])
            y = y + step
            if np.abs(step).max() < tol * max(1.0, abs(y[1])):
                break
        else:
            raise RuntimeError("Love's helix equations did not converge")
        x, Phi = y
        _, hess = self.gradient_hessian(x, Phi)
        a = math.asin(x / self.L)
        return LoveState(x, Phi, self.L * math.cos(a) / Phi, a, x - self.x0, -(Phi - self.Phi0), hess)
