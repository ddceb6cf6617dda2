"""The clearance between the coils of a spring: the smallest distance between points of the wire's
centreline that lie half a coil or more apart along the wire, to be held against the wire diameter.

The model has no contact: where the clearance drops below the wire diameter d, the simulated wire
passes through itself and the run says nothing about a real spring there.

**Closed form: the unloaded helix.** With radius R, pitch c (rise per coil) and b = c / 2 pi, the
centreline is r(phi) = (R cos phi, R sin phi, b phi), and two of its points Delta apart in angle are

    d(Delta)^2 = 2 R^2 (1 - cos Delta) + b^2 Delta^2.

Half a coil or more apart means Delta >= pi. The first term vanishes at Delta = 2 pi and the second
grows, so the smallest distance lies just short of one coil, at Delta* = 2 pi - eps with
R^2 sin(eps) = b^2 (2 pi - eps), i.e. eps = 2 pi b^2 / (R^2 + b^2) to leading order. There

    d(Delta*)^2 = R^2 eps^2 + b^2 (2 pi - eps)^2 = 4 pi^2 R^2 b^2 / (R^2 + b^2)   (+ O(R^2 eps^4)),

    d_min = c R / sqrt(R^2 + b^2) = c cos(alpha),

with alpha the helix angle, tan(alpha) = b / R: the pitch measured square to the wire, a hair less
than the pitch itself. Only for a pitch of the order of the coil's diameter can the half-coil pair
across the axis be nearer, d(pi) = sqrt(4 R^2 + c^2 / 4); :func:`helix_clearance` takes the smaller.
For the paper's spring (c = d = 1 mm) the unloaded coils touch: c cos(alpha) = 0.99995 mm < d. Under
the bob's weight each coil opens by the static stretch over the coil count (about 15 mm).

**Discretely.** The centreline sampled densely is a polyline; the clearance of a frame is the
smallest distance between two of its segments whose parameter ranges lie at least the given
separation apart (segment to segment, so two locally parallel stretches of wire are measured square
to each other however their samples fall; the chords cut the coil's arc, which moves both stretches
alike) and approach each other *across*: the line between their closest points makes more than 60
degrees with both (square to both at a smooth closest approach). A wire that runs on - a straight
one, or the half coil across the axis of a helix pulled nearly straight - is not an approach: where
no pair approaches, the clearance is infinite. The compiled kernel sweeps the segments in the
order of their heights and skips a pair whose midpoints' distance, less the two half lengths, cannot
beat the best so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba as nb
import numpy as np

from ..discretization.bspline import basis


def helix_clearance(radius: float, pitch: float) -> float:
    """The closed-form clearance [m] of a uniform helix of ``radius`` and ``pitch`` (rise per coil), both
    [m] (module docstring): ``pitch cos(alpha)``, or ``d(pi)`` where that is smaller.

    >>> round(helix_clearance(0.016, 0.001) * 1e3, 5)     # the paper's unloaded spring [mm]
    0.99995
    """
    b = pitch / (2 * math.pi)
    return min(pitch * radius / math.hypot(radius, b), math.sqrt(4 * radius**2 + pitch**2 / 4))


@nb.njit(cache=True, inline="always")
def _segment_distance(P, i, Q, j):
    """(distance, across) of segments P[i]-P[i+1] and Q[j]-Q[j+1] (closest points of two segments,
    Ericson, Real-Time Collision Detection, 5.1.9); ``across``: the line between the closest points
    makes more than 60 degrees with both segments."""
    d1x, d1y, d1z = P[i + 1, 0] - P[i, 0], P[i + 1, 1] - P[i, 1], P[i + 1, 2] - P[i, 2]
    d2x, d2y, d2z = Q[j + 1, 0] - Q[j, 0], Q[j + 1, 1] - Q[j, 1], Q[j + 1, 2] - Q[j, 2]
    rx, ry, rz = P[i, 0] - Q[j, 0], P[i, 1] - Q[j, 1], P[i, 2] - Q[j, 2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    eps = 1e-300
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    elif e <= eps:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    else:
        denom = a * e - b * b
        s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-14 * a * e else 0.0
        t = (b * s + f) / e
        if t < 0.0:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        elif t > 1.0:
            t = 1.0
            s = min(max((b - c) / a, 0.0), 1.0)
    x = rx + d1x * s - d2x * t
    y = ry + d1y * s - d2y * t
    z = rz + d1z * s - d2z * t
    d2 = x * x + y * y + z * z
    # an approach of two stretches of wire: the line between the closest points crosses both at more
    # than 60 degrees (at a smooth curve pair's closest approach it is square to both)
    w1, w2 = x * d1x + y * d1y + z * d1z, x * d2x + y * d2y + z * d2z
    across = w1 * w1 <= 0.25 * d2 * a and w2 * w2 <= 0.25 * d2 * e
    return math.sqrt(d2), across


@nb.njit(cache=True, nogil=True)
def _polyline_clearance(points, first):
    """Per frame f of ``points`` (F, N, 3): the least distance between segments i < j with
    j >= first[i] (segment k joins points k and k + 1) that approach each other across (the line
    between their closest points steeper than 60 degrees to both: not the wire running on), and the
    pair (i, j) where it is.

    Sweep and prune along z: with the segments in the order of their midpoints' heights, the scan
    from segment i stops at the first segment whose midpoint lies higher than the best distance so
    far plus both half lengths (no later one can be nearer)."""
    F, N = points.shape[0], points.shape[1]
    dist = np.full(F, np.inf)
    pair = np.full((F, 2), -1, dtype=np.int64)
    mid = np.empty((N - 1, 3))
    half = np.empty(N - 1)
    for f in range(F):
        P = points[f]
        for k in range(N - 1):
            for c in range(3):
                mid[k, c] = 0.5 * (P[k, c] + P[k + 1, c])
            dx, dy, dz = P[k + 1, 0] - P[k, 0], P[k + 1, 1] - P[k, 1], P[k + 1, 2] - P[k, 2]
            half[k] = 0.5 * math.sqrt(dx * dx + dy * dy + dz * dz)
        hmax = half.max()
        order = np.argsort(mid[:, 2])
        best = np.inf
        bi, bj = -1, -1
        for a in range(N - 1):
            i = order[a]
            for b in range(a + 1, N - 1):
                j = order[b]
                if mid[j, 2] - mid[i, 2] >= best + half[i] + hmax:
                    break
                lo, hi = min(i, j), max(i, j)
                if hi < first[lo]:
                    continue
                reach = best + half[i] + half[j]
                dx, dy, dz = mid[j, 0] - mid[i, 0], mid[j, 1] - mid[i, 1], mid[j, 2] - mid[i, 2]
                if dx * dx + dy * dy + dz * dz >= reach * reach:
                    continue
                d, across = _segment_distance(P, lo, P, hi)
                if across and d < best:
                    best, bi, bj = d, lo, hi
        dist[f] = best
        pair[f, 0], pair[f, 1] = bi, bj
    return dist, pair


def polyline_clearance(points: np.ndarray, s: np.ndarray, separation: float) -> tuple[np.ndarray, np.ndarray]:
    """The clearance of polylines: ``points`` (N, 3) or (F, N, 3) sampled at the increasing parameters
    ``s`` (N,); pairs of segments count when their parameter ranges lie ``separation`` or more apart.

    Only pairs that approach each other across count (:func:`_polyline_clearance`), so that a
    stretch of wire does not meet its own continuation: a distance is inf where no pair does.

    >>> s = np.linspace(0.0, 1.0, 11)
    >>> d, _ = polyline_clearance(np.c_[s, 0 * s, 0 * s], s, 0.25)     # a straight wire: no approach
    >>> float(d[0])
    inf
    >>> hairpin = np.r_[np.c_[s, 0 * s, 0 * s], np.c_[s[::-1], 0 * s + 0.1, 0 * s]]   # back 0.1 beside
    >>> d, _ = polyline_clearance(hairpin, np.linspace(0.0, 2.0, 22), 0.25)
    >>> round(float(d[0]), 12)
    0.1
    """
    P = np.ascontiguousarray(points, dtype=float)
    P = P[None] if P.ndim == 2 else P
    s = np.asarray(s, dtype=float)
    if P.shape[1] != len(s) or len(s) < 2 or P.shape[2] != 3:
        raise ValueError(f"points {points.shape} do not match the parameters ({len(s)},): expected (F, N, 3), N >= 2")
    # segment j counts for segment i when s[j] >= s[i + 1] + separation (the whole of both at that distance)
    first = np.searchsorted(s, s[1:] + separation * (1 - 1e-12), side="left").astype(np.int64)
    return _polyline_clearance(P, first)


@dataclass(frozen=True)
class Clearance:
    """The clearance of a spring over frames: ``distance[f]`` [m] and where it is, ``xi[f] = (xi_a, xi_b)``
    (the wire's parameter, 0 at the bob, 1 at the clamp)."""

    distance: np.ndarray
    xi: np.ndarray

    def smallest(self) -> tuple[int, float, float, float]:
        """(frame, distance [m], xi_a, xi_b) of the smallest clearance over all frames."""
        f = int(np.argmin(self.distance))
        return f, float(self.distance[f]), float(self.xi[f, 0]), float(self.xi[f, 1])


def spring_clearance(knots: np.ndarray, degree: int, control_points: np.ndarray, coils: float,
                     per_coil: int = 48, chunk: int = 256) -> Clearance:
    """:class:`Clearance` of a B-spline spring (``knots``, ``degree``) in the frames ``control_points``
    (F, nbasis, 12 or 3; the centreline first): its centreline sampled at ``per_coil`` points per coil,
    pairs half a coil (``1 / (2 coils)`` of the wire's parameter) or more apart. ``per_coil`` 48 keeps
    the chords within 0.2 % of the coils' pitch."""
    cp = np.asarray(control_points, dtype=float)
    cp = cp[None] if cp.ndim == 2 else cp
    n = max(2, int(math.ceil(per_coil * coils)) + 1)
    xi, B = _samples(tuple(np.asarray(knots, dtype=float)), degree, n)     # (n,), (n, nbasis)
    dist, pair = [], []
    for a in range(0, len(cp), chunk):
        pts = np.matmul(B, cp[a:a + chunk, :, :3])                  # (frames, n, 3)
        d, p = polyline_clearance(pts, xi, 0.5 / coils)
        dist.append(d)
        pair.append(p)
    d, p = np.concatenate(dist), np.concatenate(pair)
    mid = 0.5 * (xi[:-1] + xi[1:])
    where = np.where(p >= 0, mid[np.clip(p, 0, None)], np.nan)
    return Clearance(d, where)


@lru_cache(maxsize=8)
def _samples(knots: tuple, degree: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n sample points of the wire's parameter and the basis there, once per spring (the app's
    clearance thread asks at each batch of frames: 0.8 ms each time)."""
    xi = np.linspace(0.0, 1.0, n)
    B = basis(np.array(knots), degree, xi)
    xi.flags.writeable = B.flags.writeable = False
    return xi, B


def coil_clearance(model, spring_frames: np.ndarray, per_coil: int = 48) -> Clearance:
    """:func:`spring_clearance` of the spring of ``model`` (a
    :class:`~wilberviz.solver.pendulum.model.Pendulum`) in the frames ``spring_frames`` (F, nbasis, 12).
    Its ``distance`` less the wire diameter is the clearance proper: negative where the wire passes
    through itself."""
    return spring_clearance(model.mesh.knots, model.mesh.degree, spring_frames, model.params.spring.coils,
                            per_coil=per_coil)
