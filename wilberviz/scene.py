"""The 3D scene of ``wilberviz serve``: the clamp, a floor grid, the spring as a tube, the bob.

Everything moving is drawn from one finished :class:`~wilberviz.solver.studies.simulation.Frame`: the
tube from the spring's control points (centreline and directors, so it turns with the wire's
cross-section), the bob's pose from its centre of mass and Cardan angles (z-x'-y''). The tube is added
once per spring detail and animated by assigning its vertices (the faces are not re-sent); the bob's
mesh is rebuilt only when its nuts move or the twist marker is switched.
"""

from __future__ import annotations

import threading

import numpy as np
import viser

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import Frame

from .meshes import SpringSampler, Tube, bob_mesh, quaternion_xyzw

DETAIL = {"fine": (8, 12), "normal": (4, 8), "light (Wi-Fi)": (2, 6)}    # samples per element, tube sides
FLOOR_Z = -0.7              # [m] the floor grid, below the paper's deepest fall
SPRING_COLOR, CLAMP_COLOR, ROD_COLOR = (70, 110, 200), (90, 90, 100), (70, 70, 80)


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
        self.spring_handle = None
        sc = server.scene
        top = np.array([0.0, 0.0, params.spring.height])
        sc.add_box("/clamp", color=CLAMP_COLOR, dimensions=(0.05, 0.05, 0.012), position=top + (0, 0, 0.006))
        sc.add_box("/clamp/rod", color=ROD_COLOR, dimensions=(0.008, 0.008, 0.08), position=(0, 0, 0.046))
        sc.add_grid("/floor", width=0.8, height=0.8, cell_size=0.05, section_size=0.2, position=(0, 0, FLOOR_Z))
        self.bob_frame = sc.add_frame("/bob", show_axes=False)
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
        """Show or hide the twist marker (the bob's mesh is rebuilt)."""
        with self._lock:
            self.stripe = bool(on)
            self._bob_e = None
            self._set_bob_mesh(self._bob_params)

    def _set_bob_mesh(self, params: Parameters) -> None:
        self._bob_params = params
        e = params.bob.eccentricity
        if e == self._bob_e:
            return
        self._bob_e = e
        self.server.scene.add_mesh_trimesh("/bob/mesh", bob_mesh(params.bob, stripe=self.stripe))

    # -- a frame ---------------------------------------------------------------------------------
    def show(self, frame: Frame, params: Parameters) -> None:
        """Push ``frame`` (of a run with ``params``: the nuts drawn where they are) to every client."""
        x, y, z, a, b, g = frame.bob
        qx, qy, qz, qw = quaternion_xyzw(a, b, g)
        with self._lock:
            self._set_bob_mesh(params)
            self.last_frame = frame
            verts = self._tube_vertices(frame)
            with self.server.atomic():
                self.spring_handle.vertices = verts
                self.bob_frame.position = (x, y, z)
                self.bob_frame.wxyz = (qw, qx, qy, qz)
        self.server.flush()
