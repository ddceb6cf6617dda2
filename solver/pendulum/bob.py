"""Mass properties of the bob (docs/model.md#bob-geometry-and-nuts) as functions of the nut eccentricity.

Body frame: origin at the cylinder's centre (which is the centre of mass, by symmetry), axis 3 the
cylinder axis; the four screws point along +-axis 1 and +-axis 2 in the mid-plane.

>>> from wilberviz.solver.pendulum.params import Bob
>>> mp = mass_properties(Bob())
>>> round(mp.mass, 3)
0.469
>>> [round(v * 1e4, 3) for v in mp.principal_moments]
[1.468, 1.468, 1.247]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import Bob


@dataclass(frozen=True)
class Solid:
    """A cylinder or annulus: ``axis`` (0, 1, 2) in the body frame, centre, outer/inner radius, length."""

    kind: str
    axis: int
    centre: tuple[float, float, float]
    r_out: float
    r_in: float
    length: float


@dataclass(frozen=True)
class MassProperties:
    mass: float
    Theta: np.ndarray            # about the centre of mass, body frame [kg m^2]

    @property
    def principal_moments(self) -> list[float]:
        return [float(self.Theta[0, 0]), float(self.Theta[1, 1]), float(self.Theta[2, 2])]


def solids(bob: Bob) -> list[Solid]:
    """The cylinder, four screws and four nuts, in the body frame."""
    out = [Solid("cylinder", 2, (0.0, 0.0, 0.0), bob.cylinder_radius, 0.0, bob.cylinder_height)]
    rs = bob.cylinder_radius + bob.screw_length / 2
    rn = bob.cylinder_radius + bob.eccentricity
    for axis, sign in ((0, 1), (1, 1), (0, -1), (1, -1)):
        c = np.zeros(3)
        c[axis] = sign * rs
        out.append(Solid("screw", axis, tuple(c), bob.screw_diameter / 2, 0.0, bob.screw_length))
    for axis, sign in ((0, 1), (1, 1), (0, -1), (1, -1)):
        c = np.zeros(3)
        c[axis] = sign * rn
        out.append(Solid("nut", axis, tuple(c), bob.nut_outer_diameter / 2, bob.nut_bore / 2, bob.nut_thickness))
    return out


def _solid_inertia(s: Solid, rho: float) -> tuple[float, np.ndarray]:
    m = rho * np.pi * (s.r_out**2 - s.r_in**2) * s.length
    I_ax = 0.5 * m * (s.r_out**2 + s.r_in**2)
    I_tr = m * ((s.r_out**2 + s.r_in**2) / 4 + s.length**2 / 12)
    I = np.full(3, I_tr)
    I[s.axis] = I_ax
    c = np.asarray(s.centre)
    return m, np.diag(I) + m * (c @ c * np.eye(3) - np.outer(c, c))   # parallel-axis theorem


def mass_properties(bob: Bob) -> MassProperties:
    """Mass and inertia tensor about the centre of mass of cylinder + screws + nuts."""
    m, Theta, mc = 0.0, np.zeros((3, 3)), np.zeros(3)
    for s in solids(bob):
        mi, Ii = _solid_inertia(s, bob.density)
        m += mi
        Theta += Ii
        mc += mi * np.asarray(s.centre)
    assert np.allclose(mc, 0.0, atol=1e-15)
    return MassProperties(m, Theta)


def eccentricity_for_inertia(bob: Bob, I_zz: float) -> float | None:
    """The nut eccentricity e whose I_zz equals ``I_zz`` (I_zz grows with e), or None if off the screw."""
    lo, hi = bob.eccentricity_range

    def f(e):
        return mass_properties(_with_e(bob, e)).Theta[2, 2] - I_zz

    flo, fhi = f(lo), f(hi)
    if flo > 0 or fhi < 0:
        return None
    from scipy.optimize import brentq  # here: scipy.optimize takes half a second to import

    return brentq(f, lo, hi, xtol=1e-12)


def _with_e(bob: Bob, e: float) -> Bob:
    from dataclasses import replace

    return replace(bob, eccentricity=e)
