"""The 3D scene of ``wilberviz serve``: the clamp, a floor grid, the spring as a tube, the bob.

Everything moving is drawn from one finished :class:`~wilberviz.solver.studies.simulation.Frame`: the
tube from the spring's control points (centreline and directors, so it turns with the wire's
cross-section), the bob from its centre of mass and Cardan angles (z-x'-y''). The tube is added once
per spring detail and animated by assigning its vertices (the faces are not re-sent).

The bob is drawn the same way: one mesh per colour (cylinder, screws, nuts, stripe), its vertices
placed in the world frame here, not a mesh moved by a scene-node pose. viser 1.1.1's client applies a
node's pose (position, wxyz) in the animation frame that receives it but a mesh's vertices only when
React re-renders, one frame later, so a posed bob led the spring by a frame: its end hung above the
bob or poked through it (by centimetres on a slow client). Vertices of the spring and of the bob are
the same kind of update, sent in one atomic message and applied together. The bob's meshes are rebuilt
only when its nuts move or the twist marker is switched.
"""

from __future__ import annotations

import threading

import numpy as np
import viser

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.parts.rigid_body import cardan_matrix
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import Frame

from .meshes import COLORS, SpringSampler, Tube, bob_parts

DETAIL = {"fine": (8, 12), "normal": (4, 8), "light (Wi-Fi)": (2, 6)}    # samples per element, tube sides
FLOOR_Z = -0.7              # [m] the floor grid, below the paper's deepest fall
SPRING_COLOR, CLAMP_COLOR, ROD_COLOR = (70, 110, 200), (90, 90, 100), (70, 70, 80)
BOB_SECTIONS, SMALL_SECTIONS = 48, 16     # sides of the drawn cylinder, and of its screws and nuts (~430 vertices)


class Scene:
    """The scene of one server. ``thickness`` scales the drawn wire radius (projector), ``stripe``
    paints the twist marker on the bob, ``detail`` is a key of :data:`DETAIL`. The player calls
    :meth:`show`; the View controls call :meth:`set_detail`, :meth:`set_thickness`, :meth:`set_stripe`."""

    def __init__(self, server: viser.ViserServer, params: Parameters, detail: str = "normal",
                 thickness: float = 1.0, stripe: bool = True):
        self.server, self.params = server, params
        self.detail, self.thickness, self.stripe = detail, thickness, stripe
        self.last_frame: Frame | None = None
        self._lock = threading.Lock()      # the player must not push vertices of an old tube into a new one
        self._bob_e: float | None = None
        self._bob_params = params
        self.bob_parts: list[tuple[str, np.ndarray, object]] = []    # (kind, body-frame vertices, handle)
        self.spring_handle = None
        sc = server.scene
        top = np.array([0.0, 0.0, params.spring.height])
        sc.add_box("/clamp", color=CLAMP_COLOR, dimensions=(0.05, 0.05, 0.012), position=top + (0, 0, 0.006))
        sc.add_box("/clamp/rod", color=ROD_COLOR, dimensions=(0.008, 0.008, 0.08), position=(0, 0, 0.046))
        sc.add_grid("/floor", width=0.8, height=0.8, cell_size=0.05, section_size=0.2, position=(0, 0, FLOOR_Z))
        sc.add_frame("/bob", show_axes=False)     # the parent of the bob's meshes, at the origin
        self.set_detail(detail)
        cam = server.initial_camera
        cam.position = (0.34, -0.44, -0.06)      # the whole pendulum, clamp to bob, at start
        cam.look_at = (0.0, 0.0, -0.17)
        cam.up = (0.0, 0.0, 1.0)

    # -- the spring ------------------------------------------------------------------------------
    def set_detail(self, detail: str) -> None:
        """A new tube with ``DETAIL[detail]`` samples per element and sides, showing the last frame."""
        per_element, sides = DETAIL[detail]
        d = self.params.discretization
        with self._lock:
            self.detail = detail
            self.sampler = SpringSampler(Mesh(d.elements, d.degree), per_element)
            self.tube = Tube(len(self.sampler.xi), sides)
            verts = (self._tube_vertices(self.last_frame) if self.last_frame is not None
                     else np.zeros((self.tube.samples * sides, 3), np.float32))
            if self.spring_handle is not None:
                self.spring_handle.remove()
            self.spring_handle = self.server.scene.add_mesh_simple("/spring", verts, self.tube.faces,
                                                                   color=SPRING_COLOR, flat_shading=False)

    def set_thickness(self, factor: float) -> None:
        """Draw the wire ``factor`` times its true radius (also while playback is paused)."""
        with self._lock:
            self.thickness = float(factor)
            if self.last_frame is not None:
                self.spring_handle.vertices = self._tube_vertices(self.last_frame)

    def _tube_vertices(self, frame: Frame) -> np.ndarray:
        r, d = self.sampler(frame.spring)
        return self.tube.vertices(r, d, self.params.spring.wire_diameter / 2 * self.thickness)

    # -- the bob ---------------------------------------------------------------------------------
    def set_stripe(self, on: bool) -> None:
        """Show or hide the twist marker (the bob's meshes are rebuilt)."""
        with self._lock:
            self.stripe = bool(on)
            self._bob_e = None
            self._set_bob_mesh(self._bob_params, self.last_frame)

    def _set_bob_mesh(self, params: Parameters, frame: Frame | None) -> bool:
        """The bob's meshes for ``params`` (one per colour), placed at ``frame`` (at the origin if None);
        False if they are those of ``params`` already."""
        self._bob_params = params
        e = params.bob.eccentricity
        if e == self._bob_e:
            return False
        self._bob_e = e
        for _kind, _v, handle in self.bob_parts:
            handle.remove()
        by_kind: dict[str, list] = {}
        for kind, m in bob_parts(params.bob, BOB_SECTIONS, stripe=self.stripe, small_sections=SMALL_SECTIONS):
            by_kind.setdefault(kind, []).append(m)
        R, p = self._bob_pose(frame)
        self.bob_parts = []
        for kind, meshes in by_kind.items():
            verts = np.concatenate([m.vertices for m in meshes])
            offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
            faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]).astype(np.uint32)
            h = self.server.scene.add_mesh_simple(f"/bob/{kind}", self._place(verts, R, p), faces,
                                                  color=COLORS[kind], flat_shading=True)
            self.bob_parts.append((kind, verts, h))
        return True

    def _bob_pose(self, frame: Frame | None) -> tuple[np.ndarray, np.ndarray]:
        """The bob's rotation A_IK and centre of mass at ``frame`` (identity at the origin if None)."""
        if frame is None:
            return np.eye(3), np.zeros(3)
        x, y, z, a, b, g = frame.bob
        return cardan_matrix(np.array([a, b, g])), np.array([x, y, z])

    @staticmethod
    def _place(body_vertices: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        return (body_vertices @ R.T + p).astype(np.float32)

    # -- a frame ---------------------------------------------------------------------------------
    def show(self, frame: Frame, params: Parameters) -> None:
        """Push ``frame`` (of a run with ``params``: the nuts drawn where they are) to every client: the
        spring's and the bob's vertices in one atomic message."""
        R, p = self._bob_pose(frame)
        with self._lock:
            self.last_frame = frame
            verts = self._tube_vertices(frame)
            with self.server.atomic():
                rebuilt = self._set_bob_mesh(params, frame)     # new nuts: new meshes, placed at this frame
                self.spring_handle.vertices = verts
                if not rebuilt:
                    for _kind, v, h in self.bob_parts:
                        h.vertices = self._place(v, R, p)
        self.server.flush()
