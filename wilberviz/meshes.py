"""Geometry for viewers: the bob's mesh (trimesh), the clamp block, and the spring's centreline.

The bob's parts come from :func:`wilberviz.solver.pendulum.bob.solids` (the same geometry its mass properties use), in
its body frame (origin at the centre of mass, axis 3 the cylinder axis).
"""

from __future__ import annotations

import numpy as np
import trimesh

from wilberviz.solver.pendulum.bob import solids
from wilberviz.solver.pendulum.params import Bob

_AXIS_ROT = {0: trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]),
             1: trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]),
             2: np.eye(4)}

COLORS = {"cylinder": (176, 180, 188), "screw": (120, 120, 128), "nut": (212, 160, 40), "stripe": (220, 40, 40)}


def bob_parts(bob: Bob, sections: int = 48, stripe: bool = True,
              small_sections: int | None = None) -> list[tuple[str, trimesh.Trimesh]]:
    """(kind, mesh) for the cylinder, screws and nuts (and a painted stripe that shows the twist), the
    cylinder with ``sections`` sides, the screws and nuts with ``small_sections`` (default the same)."""
    out = []
    for s in solids(bob):
        n = sections if s.kind == "cylinder" or small_sections is None else small_sections
        if s.r_in > 0:
            m = trimesh.creation.annulus(r_min=s.r_in, r_max=s.r_out, height=s.length, sections=n)
        else:
            m = trimesh.creation.cylinder(radius=s.r_out, height=s.length, sections=n)
        m.apply_transform(_AXIS_ROT[s.axis])
        m.apply_translation(s.centre)
        out.append((s.kind, m))
    if stripe:
        # a thin vertical band on the mantle at +x: it turns with the bob, visible from the back of a hall
        w = 0.35 * bob.cylinder_radius
        band = trimesh.creation.box(extents=(0.002, w, bob.cylinder_height * 1.001))
        band.apply_translation((bob.cylinder_radius, 0.0, 0.0))
        out.append(("stripe", band))
    return out


def bob_mesh(bob: Bob, sections: int = 48, stripe: bool = True, small_sections: int | None = None) -> trimesh.Trimesh:
    """All parts in one mesh with per-vertex colours."""
    meshes = []
    for kind, m in bob_parts(bob, sections, stripe, small_sections):
        m.visual.vertex_colors = np.r_[COLORS[kind], 255]
        meshes.append(m)
    return trimesh.util.concatenate(meshes)


def bob_glb(bob: Bob, sections: int = 48, stripe: bool = True, small_sections: int | None = None) -> bytes:
    """:func:`bob_mesh` as a binary glTF, its vertices unshared (flat-shaded faces), body frame."""
    m = bob_mesh(bob, sections, stripe, small_sections)
    m.unmerge_vertices()
    return m.export(file_type="glb")


class SpringSampler:
    """Centreline and directors at fixed xi, from control points by one matrix product (basis built once):
    ``per_element`` samples per element, or ``samples`` in all (xi = 0, the bob's end, first)."""

    def __init__(self, mesh, per_element: int = 8, samples: int | None = None):
        from wilberviz.solver.discretization.bspline import basis

        self.xi = np.linspace(0.0, 1.0, samples if samples is not None else mesh.elements * per_element + 1)
        self.B = basis(mesh.knots, mesh.degree, self.xi)

    def __call__(self, spring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vals = self.B @ spring
        return vals[:, 0:3], vals[:, 3:12].reshape(-1, 3, 3)   # r (n, 3) and d[:, i, :] = d_i

    def centreline(self, spring: np.ndarray) -> np.ndarray:
        """The centreline only, (n, 3) float32 (what a line primitive draws)."""
        return (self.B @ spring[:, 0:3]).astype(np.float32)


def quaternion_xyzw(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """The bob's orientation A_IK = R_z(alpha) R_x(beta) R_y(gamma) as a unit quaternion (x, y, z, w)."""
    def q(axis, ang):
        v = np.zeros(4)
        v[axis] = np.sin(ang / 2)
        v[3] = np.cos(ang / 2)
        return v

    def mul(a, b):
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return np.array([aw * bx + ax * bw + ay * bz - az * by,
                         aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw,
                         aw * bw - ax * bx - ay * by - az * bz])

    return mul(mul(q(2, alpha), q(0, beta)), q(1, gamma))


class Tube:
    """A tube around the spring's centreline: faces built once, vertices per frame from r, d2, d3.

    The ring of ``sides`` vertices at each sample is ``r + radius (cos t d2 + sin t d3)``, so the tube
    turns with the wire's cross-section. Faces index ``ring * sides + side``.

    >>> t = Tube(samples=3, sides=4)
    >>> t.faces.shape, bool(t.faces.max() < 3 * 4)
    ((16, 3), True)
    """

    def __init__(self, samples: int, sides: int):
        self.samples, self.sides = samples, sides
        th = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
        self._cos, self._sin = np.cos(th)[None, :, None], np.sin(th)[None, :, None]
        i = np.arange(samples - 1)[:, None]
        j = np.arange(sides)[None, :]
        a = i * sides + j
        b = i * sides + (j + 1) % sides
        c, d = a + sides, b + sides
        self.faces = np.stack([np.stack([a, b, d], -1), np.stack([a, d, c], -1)], 2).reshape(-1, 3).astype(np.uint32)

    def vertices(self, r: np.ndarray, d: np.ndarray, radius: float) -> np.ndarray:
        """(samples * sides, 3) float32 from centreline r (samples, 3) and directors d (samples, 3, 3)."""
        ring = self._cos * d[:, None, 1, :] + self._sin * d[:, None, 2, :]
        return (r[:, None, :] + radius * ring).reshape(-1, 3).astype(np.float32)
