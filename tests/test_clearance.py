"""The coil clearance (wilberviz.solver.studies.clearance) against the closed form of the uniform helix."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.studies.clearance import helix_clearance, polyline_clearance, spring_clearance


def helix(radius, pitch, coils, per_coil):
    phi = np.linspace(0.0, 2 * math.pi * coils, int(per_coil * coils) + 1)
    return np.c_[radius * np.cos(phi), radius * np.sin(phi), pitch * phi / (2 * math.pi)]


@pytest.mark.parametrize("radius, pitch", [(0.016, 0.001), (0.016, 0.0158), (0.010, 0.004)])
def test_closed_form_is_the_least_distance_half_a_coil_or_more_apart(radius, pitch):
    # d(D)^2 = 2 R^2 (1 - cos D) + b^2 D^2 for points D apart in angle, minimized over D >= pi numerically
    b = pitch / (2 * math.pi)
    d2 = lambda x: 2 * radius**2 * (1 - math.cos(x)) + b**2 * x**2  # noqa: E731
    best = min(minimize_scalar(d2, bounds=(lo, lo + math.pi), method="bounded", options={"xatol": 1e-12}).fun
               for lo in (math.pi, 2 * math.pi - 0.5))
    eps = 2 * math.pi * b**2 / (radius**2 + b**2)      # the minimum lies eps short of one coil
    assert helix_clearance(radius, pitch) == pytest.approx(math.sqrt(best), rel=eps**4)     # the order neglected
    # = the pitch square to the wire, c cos(alpha)
    assert helix_clearance(radius, pitch) == pytest.approx(pitch * math.cos(math.atan2(pitch, 2 * math.pi * radius)),
                                                           rel=1e-12)


@pytest.mark.parametrize("per_coil", [37.3, 48, 64.5])
def test_polyline_of_the_helix(per_coil):
    R, c, n = 0.016, 0.001, 20
    P = helix(R, c, n, per_coil)
    d, pair = polyline_clearance(P, np.linspace(0.0, 1.0, len(P)), 0.5 / n)
    assert d[0] == pytest.approx(helix_clearance(R, c), rel=1e-4)
    i, j = pair[0]
    assert (j - i) / per_coil == pytest.approx(1.0, abs=2 / per_coil)     # the nearest pair: one coil apart


def test_half_a_coil_is_the_least_separation():
    # a straight wire: nothing lies nearer than the separation itself (resolved to one segment)
    s = np.linspace(0.0, 1.0, 201)
    d, _ = polyline_clearance(np.c_[2 * s, 0 * s, 0 * s], s, 0.1)
    assert d[0] == pytest.approx(0.2, abs=2 * 2 / 200)
    assert d[0] >= 0.2 - 1e-12
    # many frames at once: a helix opening up frame by frame
    frames = np.stack([helix(0.016, c, 10, 48) for c in (0.001, 0.005, 0.015)])
    d, _ = polyline_clearance(frames, np.linspace(0.0, 1.0, frames.shape[1]), 0.05)
    assert d == pytest.approx([helix_clearance(0.016, c) for c in (0.001, 0.005, 0.015)], rel=1e-4)


@pytest.mark.parametrize("pitch", [0.001, 0.0158])
def test_spring_clearance_of_a_fitted_helix(pitch):
    # the centreline as the model holds it: cubic B-spline control points fitted to the helix
    mesh, n = Mesh(128, 3), 20
    xi = np.linspace(0.0, 1.0, 4000)
    pts = helix(0.016, pitch, n, (len(xi) - 1) / n)
    cp = mesh.fit(xi, pts)
    cl = spring_clearance(mesh.knots, mesh.degree, np.stack([cp, cp]), n)
    f, d, xa, xb = cl.smallest()
    assert d == pytest.approx(helix_clearance(0.016, pitch), rel=2e-3)
    assert xb - xa == pytest.approx(1 / n, abs=2 / (48 * n))
