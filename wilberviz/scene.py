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

**Many viewers.** :class:`ViewerScene` draws the same frames on the viewers' server (a hall of phones)
from little: the spring's centreline as a Catmull-Rom spline through ``VIEWER_POINTS_PER_COIL`` points
a coil (the browser interpolates it, 0.14 mm from the helix, and draws it as a line of the wire's
width: ~2 kB a frame against the tube's 40-300 kB), the bob as one binary glTF (its parts with their
colours) sent once and moved as a one-instance batched asset (a position and a quaternion a frame).
The spline's points and the instance's pose are both props of their nodes, applied in the same
re-render (not node poses, applied a frame earlier), in one atomic message: the spline's first point
(xi = 0) stays at the bob's attachment point.

**At once.** The scenes are lit by two lights, not an environment map (:func:`add_stand`: prefiltering
one froze a tab without a GPU for ~11 s after it connected). Before the first frame both scenes draw
the pendulum at rest (:func:`resting_frame`: a
helix from the clamp to the bob's equilibrium estimated from the linear spring rate), then the
computed equilibrium (:meth:`Scene.show_still`), then the run; a label says the run is being prepared.

**The view.** :func:`camera_pose` frames the pendulum from the clamp's top to the bob's lowest point
(``FILL`` of the view's height); the initial camera of both servers and the "Fit view" button use it.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import viser

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.parts.rigid_body import cardan_matrix
from wilberviz.solver.pendulum.bob import mass_properties
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import Frame

from .meshes import COLORS, SpringSampler, Tube, bob_glb, bob_parts, quaternion_xyzw

DETAIL = {"fine": (8, 12), "normal": (4, 8), "light (Wi-Fi)": (2, 6)}    # samples per element, tube sides
VIEWER_DETAIL = "viewers"   # the name of the viewers' stream in benchmarks and logs
VIEWER_POINTS_PER_COIL = 8  # points of the viewers' spline a coil
VIEWER_HZ = 20.0            # frames a second at most to the viewers (the server encodes a frame once per tab)
FLOOR_Z = -0.7              # [m] the floor grid, below the paper's deepest fall
SPRING_COLOR, CLAMP_COLOR, ROD_COLOR = (70, 110, 200), (90, 90, 100), (70, 70, 80)
BOB_SECTIONS, SMALL_SECTIONS = 48, 16     # sides of the drawn cylinder, and of its screws and nuts (~430 vertices)
CLAMP_SIZE, ROD_SIZE = (0.05, 0.05, 0.012), (0.008, 0.008, 0.08)      # [m]
CAMERA_FOV = math.radians(45.0)            # vertical field of view of the initial and the fitted camera
VIEW_FROM = np.array([0.34, -0.44, 0.11]) / np.linalg.norm([0.34, -0.44, 0.11])   # from the look-at point to the eye
FILL = 0.8                  # of the view's height the pendulum fills, clamp to the bob's lowest point
BOB_HALF_WIDTH = 0.055      # [m] the bob's reach sideways, nuts included (the swing is smaller)
GRAVITY = 9.81


# -- the pendulum at rest, and its extent ----------------------------------------------------------
def estimated_equilibrium(params: Parameters) -> float:
    """The bob's centre-of-mass height at rest [m], from the linear rate of a close-coiled helical
    spring, k = G d^4 / (8 D^3 n), before the static solve knows it (within a few mm for the paper's
    spring: -0.322 m both). The unloaded spring's lower end is at z = 0, the bob hangs half its height
    and half the wire's diameter below it."""
    s, b = params.spring, params.bob
    k = s.shear_modulus * s.wire_diameter ** 4 / (8 * (2 * s.coil_radius) ** 3 * s.coils)
    return -mass_properties(b).mass * GRAVITY / k - b.cylinder_height / 2 - s.wire_diameter / 2


def lowest_bob_height(params: Parameters, z_eq: float, start: str, displacement: float) -> float:
    """The lowest the bob's centre of mass goes [m]: pulled ``displacement`` from the equilibrium
    ``z_eq`` it swings as far on either side; released from the unloaded spring it falls as far below
    the equilibrium as it starts above it."""
    if start == "equilibrium":
        return z_eq - abs(displacement)
    z_unloaded = -params.bob.cylinder_height / 2 - params.spring.wire_diameter / 2
    return 2 * z_eq - z_unloaded


def pendulum_span(params: Parameters, z_low: float) -> tuple[float, float]:
    """(top, bottom) [m]: the clamp's top and the lowest point of the bob with its centre at ``z_low``."""
    return params.spring.height + CLAMP_SIZE[2], z_low - params.bob.cylinder_height / 2


def view_span(params: Parameters, z_eq: float | None, start: str, displacement: float) -> tuple[float, float]:
    """(top, bottom) [m] of the pendulum in a run from ``start`` (``displacement`` pulled down): the clamp's
    top and the lowest point the bob reaches, its equilibrium ``z_eq`` estimated if None."""
    z_eq = estimated_equilibrium(params) if z_eq is None else z_eq
    return pendulum_span(params, lowest_bob_height(params, z_eq, start, displacement))


def camera_pose(top: float, bottom: float, fov: float = CAMERA_FOV, aspect: float = 16 / 9,
                fill: float = FILL) -> tuple[np.ndarray, np.ndarray]:
    """(position, look_at) of a camera looking along ``-VIEW_FROM`` at the pendulum's axis, far enough
    that [bottom, top] fills ``fill`` of the view's height (``fov`` vertical, ``aspect`` width over
    height; the bob's width also fits a narrow, portrait view).

    >>> p, c = camera_pose(0.03, -0.37, fov=math.radians(45))
    >>> round(float(c[2]), 3), round(float(np.linalg.norm(p - c)), 3)
    (-0.17, 0.604)
    """
    half = (top - bottom) / 2
    t = math.tan(fov / 2)
    distance = max(half / (fill * t), BOB_HALF_WIDTH / (fill * t * max(aspect, 1e-3)))
    look_at = np.array([0.0, 0.0, (top + bottom) / 2])
    return look_at + distance * VIEW_FROM, look_at


def fit_camera(camera, top: float, bottom: float) -> None:
    """Point a viser camera (a client's, or a server's initial one) at the pendulum, [bottom, top]."""
    w, h = getattr(camera, "image_width", 0), getattr(camera, "image_height", 0)
    aspect = w / h if w and h else 16 / 9
    position, look_at = camera_pose(top, bottom, CAMERA_FOV, aspect)
    camera.fov = CAMERA_FOV
    camera.position = position           # (a client's camera keeps its orientation: moves its look-at point too)
    camera.look_at = look_at
    if hasattr(camera, "up_direction"):      # a client's camera (an initial camera's is ``up``)
        camera.up_direction = (0.0, 0.0, 1.0)
    else:
        camera.up = (0.0, 0.0, 1.0)


def resting_frame(params: Parameters, z_bob: float | None = None) -> Frame:
    """The pendulum at rest before anything is solved: the spring's control points a uniform helix from
    the clamp (xi = 1, at the spring's height) to the bob's attachment above ``z_bob`` (default
    :func:`estimated_equilibrium`), least-squares fitted, directors d1 along the wire, d2 outward."""
    d, s, b = params.discretization, params.spring, params.bob
    mesh = Mesh(d.elements, d.degree)
    sampler = SpringSampler(mesh, samples=max(4 * mesh.nbasis, 200))
    z_bob = estimated_equilibrium(params) if z_bob is None else z_bob
    z0, z1 = z_bob + b.cylinder_height / 2 + s.wire_diameter / 2, s.height
    xi = sampler.xi
    th = 2 * np.pi * s.coils * xi
    R = s.coil_radius
    r = np.c_[R * np.cos(th), R * np.sin(th), z0 + (z1 - z0) * xi]
    tangent = np.c_[-R * np.sin(th) * 2 * np.pi * s.coils, R * np.cos(th) * 2 * np.pi * s.coils,
                    np.full_like(th, z1 - z0)]
    d1 = tangent / np.linalg.norm(tangent, axis=1, keepdims=True)
    d2 = np.c_[np.cos(th), np.sin(th), np.zeros_like(th)]
    d3 = np.cross(d1, d2)
    values = np.hstack([r, d1, d2, d3])
    control, *_ = np.linalg.lstsq(sampler.B, values, rcond=None)
    bob = np.array([0.0, 0.0, z_bob, 0.0, 0.0, 0.0])
    return Frame(-1, 0.0, bob, control, {}, 0, 0.0, z_bob)


def add_stand(scene_api, params: Parameters) -> None:
    """The lights, the clamp, its rod and the floor grid (static).

    A sky light and a key light replace viser's default environment map: the browser prefilters an
    environment map (PMREM) right after a tab connects, and without a GPU (headless Chromium's
    SwiftShader) that froze the tab for ~11 s here, ~40 s on a slower host (issue 17, item 7)."""
    scene_api.configure_environment_map(hdri=None)
    scene_api.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(120, 110, 100),
                                   intensity=1.6)
    scene_api.add_light_directional("/lights/key", color=(255, 255, 255), intensity=2.2,
                                    wxyz=(0.85, 0.35, -0.35, 0.15), cast_shadow=False)
    top = np.array([0.0, 0.0, params.spring.height])
    scene_api.add_box("/clamp", color=CLAMP_COLOR, dimensions=CLAMP_SIZE, position=top + (0, 0, CLAMP_SIZE[2] / 2))
    scene_api.add_box("/clamp/rod", color=ROD_COLOR, dimensions=ROD_SIZE,
                      position=(0, 0, CLAMP_SIZE[2] / 2 + ROD_SIZE[2] / 2))
    scene_api.add_grid("/floor", width=0.8, height=0.8, cell_size=0.05, section_size=0.2, position=(0, 0, FLOOR_Z))


def bob_pose(frame: Frame | None) -> tuple[np.ndarray, np.ndarray]:
    """The bob's rotation A_IK and centre of mass at ``frame`` (identity at the origin if None)."""
    if frame is None:
        return np.eye(3), np.zeros(3)
    x, y, z, a, b, g = frame.bob
    return cardan_matrix(np.array([a, b, g])), np.array([x, y, z])


def bob_meshes(params: Parameters, stripe: bool) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(kind, body-frame vertices float32, faces uint32), one mesh per colour."""
    by_kind: dict[str, list] = {}
    for kind, m in bob_parts(params.bob, BOB_SECTIONS, stripe=stripe, small_sections=SMALL_SECTIONS):
        by_kind.setdefault(kind, []).append(m)
    out = []
    for kind, meshes in by_kind.items():
        verts = np.concatenate([m.vertices for m in meshes])
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]).astype(np.uint32)
        out.append((kind, verts, faces))
    return out


STATUS_LABEL, PREPARING = "/status", "preparing the run..."


def add_status(scene_api, params: Parameters):
    """A label above the clamp saying that the run is being prepared (hidden at its first frame)."""
    return scene_api.add_label(STATUS_LABEL, PREPARING, position=(0.0, 0.0, params.spring.height + 0.05),
                               anchor="bottom-center")


class Scene:
    """The scene of one server. ``thickness`` scales the drawn wire radius (projector), ``stripe``
    paints the twist marker on the bob, ``detail`` is a key of :data:`DETAIL`. The player calls
    :meth:`show`; the View controls call :meth:`set_detail`, :meth:`set_thickness`, :meth:`set_stripe`.
    ``viewers``, if given, draws every frame shown again for the viewers' server."""

    def __init__(self, server: viser.ViserServer, params: Parameters, detail: str = "normal",
                 thickness: float = 1.0, stripe: bool = True, viewers: ViewerScene | None = None):
        self.server, self.params = server, params
        self.detail, self.thickness, self.stripe = detail, thickness, stripe
        self.viewers = viewers
        self.last_frame: Frame | None = None
        self.moving = False                # a frame of a run shown (not only the pendulum at rest)
        self._lock = threading.Lock()      # the player must not push vertices of an old tube into a new one
        self._bob_e: float | None = None
        self._bob_params = params
        self.bob_parts: list[tuple[str, np.ndarray, object]] = []    # (kind, body-frame vertices, handle)
        self.spring_handle = None
        sc = server.scene
        add_stand(sc, params)
        sc.add_frame("/bob", show_axes=False)     # the parent of the bob's meshes, at the origin
        self.status = add_status(sc, params)
        self.last_frame = resting_frame(params)
        self.set_detail(detail)
        self._set_bob_mesh(params, self.last_frame)
        fit_camera(server.initial_camera, *view_span(params, None, "equilibrium", 0.03))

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
            if self.viewers is not None:
                self.viewers.set_thickness(self.thickness)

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
            if self.viewers is not None:
                self.viewers.set_stripe(self.stripe, self._bob_params, self.last_frame)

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
        R, p = bob_pose(frame)
        self.bob_parts = []
        for kind, verts, faces in bob_meshes(params, self.stripe):
            h = self.server.scene.add_mesh_simple(f"/bob/{kind}", self._place(verts, R, p), faces,
                                                  color=COLORS[kind], flat_shading=True)
            self.bob_parts.append((kind, verts, h))
        return True

    @staticmethod
    def _place(body_vertices: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        return (body_vertices @ R.T + p).astype(np.float32)

    # -- a frame ---------------------------------------------------------------------------------
    def show(self, frame: Frame, params: Parameters) -> None:
        """Push ``frame`` (of a run with ``params``: the nuts drawn where they are) to every client: the
        spring's and the bob's vertices in one atomic message (and to the viewers, in one of theirs)."""
        self._show(frame, params, moving=True)

    def show_still(self, frame: Frame, params: Parameters) -> bool:
        """Draw ``frame`` (the pendulum at rest: the computed equilibrium) unless a run's frame is shown
        already; True if drawn."""
        return self._show(frame, params, moving=False)

    def _show(self, frame: Frame, params: Parameters, moving: bool) -> bool:
        R, p = bob_pose(frame)
        with self._lock:
            if not moving and self.moving:
                return False
            self.last_frame = frame
            verts = self._tube_vertices(frame)
            with self.server.atomic():
                rebuilt = self._set_bob_mesh(params, frame)     # new nuts: new meshes, placed at this frame
                self.spring_handle.vertices = verts
                if not rebuilt:
                    for _kind, v, h in self.bob_parts:
                        h.vertices = self._place(v, R, p)
                if moving and not self.moving:
                    self.status.visible = False
            self.moving = self.moving or moving
            if self.viewers is not None:
                self.viewers.show(frame, params, moving)
        self.server.flush()
        return True


def taken(server: viser.ViserServer) -> bool:
    """True once every tab of ``server`` has taken the messages queued so far from its broadcast buffer
    (viser 1.1.1's window generators' cursors; True if they cannot be read): a newer update of the same
    node can no longer replace them there, and so no frame is lost to that tab."""
    try:
        buf = server._websock_server._broadcast_buffer
        last = buf.message_counter - 1
        return all(c >= last for c in tuple(buf.generator_cursors.values()))
    except AttributeError:
        return True


class ViewerScene(threading.Thread):
    """The light scene of the viewers' server (see the module's docstring): the stand, the spring as
    a spline of the wire's width (times ``thickness``), the bob a batched glTF moved per frame.

    :meth:`show` only hands the frame over; this thread pushes the newest one, at most ``VIEWER_HZ``
    times a second, once the lecturer's server (``lecturer``) has taken its own frame: thirty viewers'
    tabs cost the viewers' server a burst of encoding per frame, and pushed beside the lecturer's
    frame that burst delayed it until the next replaced it (4 of 1518 frames lost to the lecturer's
    tab in a minute here). ``stop`` ends the thread."""

    def __init__(self, server: viser.ViserServer, params: Parameters, thickness: float = 1.0,
                 stripe: bool = True, lecturer: viser.ViserServer | None = None):
        super().__init__(name="wilberviz-viewers", daemon=True)
        self.server, self.params, self.thickness, self.stripe = server, params, thickness, stripe
        self.lecturer = lecturer
        d, s = params.discretization, params.spring
        self.sampler = SpringSampler(Mesh(d.elements, d.degree),
                                     samples=int(math.ceil(s.coils * VIEWER_POINTS_PER_COIL)) + 1)
        self._bob_e: float | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._next: tuple[Frame, Parameters, bool] | None = None      # the newest frame handed over
        self.pushed = 0
        self.bob = None                     # the bob's batched glTF handle
        sc = server.scene
        sc.set_up_direction("+z")
        add_stand(sc, params)
        self.status = add_status(sc, params)
        still = resting_frame(params)
        self.spline = self._add_spline(self.sampler.centreline(still.spring))
        self._set_bob(params, still)
        fit_camera(server.initial_camera, *view_span(params, None, "equilibrium", 0.03))
        self.start()

    def _add_spline(self, points: np.ndarray):
        return self.server.scene.add_spline_catmull_rom(
            "/spring", points=points, curve_type="centripetal", thickness_units="world", color=SPRING_COLOR,
            thickness=self.params.spring.wire_diameter * self.thickness, segments=4 * (len(points) - 1))

    def set_thickness(self, factor: float) -> None:
        with self._lock:
            self.thickness = factor
            self.spline.thickness = self.params.spring.wire_diameter * factor

    def set_stripe(self, on: bool, params: Parameters, frame: Frame | None) -> None:
        with self._lock:
            self.stripe = on
            self._bob_e = None
            with self.server.atomic():
                self._set_bob(params, frame)

    @staticmethod
    def _pose(frame: Frame | None) -> tuple[np.ndarray, np.ndarray]:
        """(wxyz (1, 4), position (1, 3)) float32 of the bob at ``frame``."""
        if frame is None:
            return np.array([[1.0, 0.0, 0.0, 0.0]], np.float32), np.zeros((1, 3), np.float32)
        x, y, z, a, b, g = frame.bob
        q = quaternion_xyzw(a, b, g)
        return (np.array([[q[3], q[0], q[1], q[2]]], np.float32), np.array([[x, y, z]], np.float32))

    def _set_bob(self, params: Parameters, frame: Frame | None) -> bool:
        """The bob of ``params`` (a new glTF) at ``frame``; False if it is that one already."""
        e = params.bob.eccentricity
        if e == self._bob_e:
            return False
        self._bob_e = e
        if self.bob is not None:
            self.bob.remove()
        wxyz, pos = self._pose(frame)
        self.bob = self.server.scene.add_batched_glb(
            "/bob", bob_glb(params.bob, BOB_SECTIONS, self.stripe, SMALL_SECTIONS), batched_wxyzs=wxyz,
            batched_positions=pos, lod="off", cast_shadow=False, receive_shadow=False)
        return True

    def show(self, frame: Frame, params: Parameters, moving: bool = True) -> None:
        """Hand ``frame`` over (pushed by the thread; an older one not pushed yet is dropped)."""
        with self._lock:
            moving = moving or (self._next is not None and self._next[2])
            self._next = (frame, params, moving)
        self._wake.set()

    def run(self) -> None:
        last = -np.inf
        while not self._halt.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            if self._next is None:
                continue
            # at most VIEWER_HZ frames a second: the newest frame when one is due
            self._halt.wait(max(0.0, last + 0.98 / VIEWER_HZ - time.monotonic()))
            deadline = time.monotonic() + 0.03          # the lecturer's tabs first (at most 30 ms)
            while self.lecturer is not None and not taken(self.lecturer) and time.monotonic() < deadline:
                self._halt.wait(0.001)
            with self._lock:
                job, self._next = self._next, None
            if job is None or self._halt.is_set():
                continue
            last = time.monotonic()
            try:
                self._push(*job)
            except Exception as exc:            # a viewers' frame must not stop the stream
                print(f"viewers: {type(exc).__name__}: {exc}")

    def _push(self, frame: Frame, params: Parameters, moving: bool) -> None:
        points = self.sampler.centreline(frame.spring)
        wxyz, pos = self._pose(frame)
        with self._lock, self.server.atomic():
            if not self._set_bob(params, frame):
                self.bob.batched_wxyzs = wxyz
                self.bob.batched_positions = pos
            self.spline.points = points
            if moving and self.status.visible:
                self.status.visible = False
        self.server.flush()
        self.pushed += 1

    def stop(self, timeout: float = 5.0) -> None:
        self._halt.set()
        self._wake.set()
        if self.is_alive():
            self.join(timeout)
