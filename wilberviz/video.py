"""``wilberviz video RUN --out FILE.mp4``: a finished run rendered for slides, without a display or GPU.

The left panel draws the pendulum as the app does (:mod:`wilberviz.scene`): the clamp and its rod, the
spring as a tube in the app's blue, the bob's mesh (cylinder, screws, gold nuts and the red twist
stripe, :func:`wilberviz.meshes.bob_parts`) at its pose, seen from the app's initial camera direction
and framed to hold the whole run. The right panel is the app's energy plot, the bouncing and twisting
energies of the lumped model's uncoupled oscillators [mJ]
(:func:`wilberviz.solver.studies.analysis.uncoupled_energies`), over the displacement [mm] and twist
[deg] from the static equilibrium; the curves are drawn up to the frame's time, the rest faint.

A run is either

- the output of ``wilberviz simulate`` (``OUT.npz``; ``OUT.csv`` or ``OUT`` name the same run): the tube
  from the stored control points by the app's :class:`~wilberviz.meshes.SpringSampler` and
  :class:`~wilberviz.meshes.Tube` (centreline and directors), the bob from its centre of mass and
  Cardan angles. The file holds no parameters: the model (``--config``, ``--eccentricity``,
  ``--elements``) must be the run's; its static equilibrium gives the twist's zero and the loaded
  spring's k, delta; a different spring or mesh is caught (control points, equilibrium height), a
  different nut position is not;
- a ``.rrd`` of ``wilberviz record`` (:mod:`wilberviz.record`), which holds all it shows: the centreline
  (the tube around it in a frame that follows the wire, the directors are not logged; a round wire
  looks the same), the bob's mesh and poses, the motion and the bouncing and twisting energies as
  logged, and the parameters. A recording of an earlier ``record``, without the energies
  ``/plots/exchange`` (and its series in SI units), has them computed from its logged kinetic energies
  with the k, delta of its parameters.

Frames at times between the stored ones are interpolated linearly (control points or centreline, the
bob's position and its orientation's quaternion). The frames are drawn by a small z-buffer rasterizer
(numba, Gouraud-shaded, 2 x 2 supersampled), the plot once by matplotlib (Agg) and composited per
frame; the frames are drawn on threads (one per core, at most :data:`WORKERS`; the rasterizer releases
the GIL) a few frames ahead of the encoder: H.264 in an mp4 by PyAV (the ``video`` extra), or a GIF by
Pillow.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import typer

from wilberviz.solver.pendulum.params import ParameterError, Parameters

from .options import ConfigOpt, ElemOpt

INSTALL = 'pip install "wilberviz[video]"'
SUFFIXES = (".mp4", ".gif")
FPS_RANGE = (1.0, 120.0)             # video frames per second
SPEED_RANGE = (0.05, 20.0)           # simulated seconds per video second
THICKNESS_RANGE = (1.0, 6.0)         # the drawn wire's radius over the true one (the app's slider)
SIZE_MIN, SIZE_MAX = (320, 180), (3840, 2160)     # [px]; H.264 in yuv420p wants even sides
GIF_MAX_FRAMES = 450                 # a GIF is for short clips: 15 s at 30 frames per second
WORKERS = 2                          # threads drawing frames (the host has 2 cores)
SUPERSAMPLE = 2                      # the 3D panel is drawn at this many pixels per output pixel, each way
PANEL_3D = 0.36                      # the 3D panel's share of the width
PER_ELEMENT, SIDES = 8, 12           # the tube's samples per element and sides (the app's "fine" detail)

# the app's colours (wilberviz/scene.py, wilberviz/controls.py)
SPRING_COLOR, CLAMP_COLOR, ROD_COLOR = (70, 110, 200), (90, 90, 100), (70, 70, 80)
CLAMP_SIZE, ROD_SIZE = (0.05, 0.05, 0.012), (0.008, 0.008, 0.08)      # [m] as the app's scene
CAMERA_DIRECTION = (0.34, -0.44, 0.11)     # from the look-at point to the eye: the app's initial camera
FOV_Y = math.radians(30.0)
BACKGROUND = ((250, 250, 252), (226, 230, 236))   # top and bottom of the 3D panel's gradient
PLOT = {"bouncing": "#0b3d91", "twisting": "#b30000", "displacement": "#1f77b4", "twist": "#d62728"}
TEXT_COLOR = (40, 40, 48)


class VideoError(Exception):
    """Bad input for ``wilberviz video``: the message is one line, naming the option and its range."""


# -- the run ----------------------------------------------------------------------------------------


@dataclass
class Footage:
    """What the video shows of a run, SI units and radians.

    ``times`` [s] of the stored frames; ``spring`` per frame: control points (frames, nbasis, 12) with
    ``basis`` (samples, nbasis) the sampler's matrix, or the centreline (frames, samples, 3) with
    ``basis`` None; the bob's centre ``bob_position`` (frames, 3) and orientation ``bob_quaternion``
    (frames, 4, x y z w); its mesh in the body frame (``bob_vertices``, ``bob_faces``, ``bob_normals``,
    ``bob_colors`` 0-255). The series at ``series_t``: bouncing and twisting energies [J],
    displacement [m] and twist [rad] from the static equilibrium. ``top``: the spring's upper end's
    height [m] (the clamp's bottom); ``span``: (first, last) time the run covers [s]."""

    source: Path
    times: np.ndarray
    spring: np.ndarray
    basis: np.ndarray | None
    bob_position: np.ndarray
    bob_quaternion: np.ndarray
    bob_vertices: np.ndarray
    bob_faces: np.ndarray
    bob_normals: np.ndarray
    bob_colors: np.ndarray
    series_t: np.ndarray
    bouncing: np.ndarray
    twisting: np.ndarray
    displacement: np.ndarray
    twist: np.ndarray
    top: float
    wire_radius: float
    span: tuple[float, float]
    caption: str


def run_file(run: Path) -> Path:
    """The file that holds ``run``: an .rrd, or simulate's OUT.npz for OUT, OUT.csv or OUT.npz."""
    if run.suffix in (".rrd", ".npz"):
        if not run.is_file():
            raise VideoError(f"RUN {run}: no such file")
        return run
    npz = run.with_suffix(".npz")          # as simulate names its files for --out RUN
    if run.suffix == ".csv":
        if not run.is_file() and not npz.is_file():
            raise VideoError(f"RUN {run}: no such file")
        if not npz.is_file():
            raise VideoError(f"RUN {run}: the spring's frames are in {npz}, which does not exist (wilberviz "
                             "simulate writes both)")
        return npz
    if npz.is_file():
        return npz
    if run.exists():
        raise VideoError(f"RUN {run}: not a run: give an .rrd of wilberviz record or the output of "
                         "wilberviz simulate (OUT, OUT.csv or OUT.npz)")
    raise VideoError(f"RUN {run}: no such file, nor {npz}")


def load_run(run: Path, params: Parameters | None = None) -> Footage:
    """The :class:`Footage` of ``run`` (see :func:`run_file`); simulate's output is taken as a run of
    ``params`` (default: the paper's). Bad input raises :class:`VideoError`."""
    path = run_file(run)
    if path.suffix == ".rrd":
        return load_rrd(path)
    return load_npz(path, params if params is not None else Parameters())


def load_npz(path: Path, params: Parameters) -> Footage:
    """The :class:`Footage` of simulate's ``path`` (.npz), a run of ``params``."""
    import zipfile

    from wilberviz.solver.studies.simulation import STEP_COLUMNS

    keys = ("columns", "steps", "frame_steps", "spring_frames", "z_equilibrium")
    if not zipfile.is_zipfile(path):
        raise VideoError(f"RUN {path}: not a run of wilberviz simulate (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in keys if k in f.files}
    except (OSError, ValueError) as exc:
        raise VideoError(f"RUN {path}: not a run of wilberviz simulate (not an .npz file: {exc})") from None
    missing = [k for k in keys if k not in data]
    if missing or tuple(str(c) for c in data["columns"]) != STEP_COLUMNS:
        what = f"no {', '.join(missing)}" if missing else "other columns"
        raise VideoError(f"RUN {path}: not a run of wilberviz simulate ({what})")
    steps, fsteps, frames = data["steps"], data["frame_steps"].astype(int), data["spring_frames"]
    if len(fsteps) < 1 or frames.ndim != 3 or frames.shape[2] != 12 or len(fsteps) != len(frames):
        raise VideoError(f"RUN {path}: holds no spring frames")

    from wilberviz.solver.discretization.bspline import Mesh

    from .meshes import SpringSampler, bob_parts, quaternion_xyzw

    d = params.discretization
    sampler = SpringSampler(Mesh(d.elements, d.degree), PER_ELEMENT)
    if sampler.B.shape[1] != frames.shape[1]:
        raise VideoError(f"RUN {path}: its spring has {frames.shape[1]} control points, the model's "
                         f"{sampler.B.shape[1]}: pass the --config and --elements it was simulated with")
    eq = statics(params)
    z_eq = float(data["z_equilibrium"])
    if abs(eq.z - z_eq) > 1e-6:
        raise VideoError(f"RUN {path}: its static equilibrium lies at z = {z_eq * 1e3:.3f} mm, the model's at "
                         f"{eq.z * 1e3:.3f} mm: pass the --config it was simulated with")
    col = {name: steps[:, i] for i, name in enumerate(STEP_COLUMNS)}
    dz, da = col["z"] - z_eq, col["alpha"] - eq.alpha
    E_b, E_t = exchange_energies(params, dz, da, col["E_kin_trans"], col["E_kin_rot"])
    at = steps[fsteps]
    pose = at[:, 1:7]
    quats = np.array([quaternion_xyzw(a, b, g) for a, b, g in pose[:, 3:6]])
    verts, faces, normals, colors = _parts_mesh(bob_parts(params.bob))
    e = params.bob.eccentricity
    return Footage(source=path, times=at[:, 0].copy(), spring=frames, basis=sampler.B, bob_position=pose[:, 0:3].copy(),
                   bob_quaternion=quats, bob_vertices=verts, bob_faces=faces, bob_normals=normals, bob_colors=colors,
                   series_t=col["t"], bouncing=E_b, twisting=E_t, displacement=dz, twist=da,
                   top=float(params.spring.height), wire_radius=params.spring.wire_diameter / 2,
                   span=(float(col["t"][0]), float(col["t"][-1])), caption=f"e = {e * 1e3:.2f} mm")


def _parts_mesh(parts) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, normals, colours) of the bob's parts, each smooth-shaded within its faces
    that meet at less than 30 degrees (the cylinder's mantle round, its edges sharp)."""
    from .meshes import COLORS

    vs, fs, ns, cs, n = [], [], [], [], 0
    for kind, m in parts:
        s = m.smooth_shaded
        vs.append(s.vertices)
        fs.append(s.faces + n)
        ns.append(s.vertex_normals)
        cs.append(np.tile(COLORS[kind], (len(s.vertices), 1)))
        n += len(s.vertices)
    return np.vstack(vs), np.vstack(fs), np.vstack(ns), np.vstack(cs).astype(float)


def _crease_mesh(vertices, faces, colors) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_parts_mesh` for a logged mesh: split into its colours' parts, each smooth-shaded."""
    import trimesh

    out, n = ([], [], [], []), 0
    face_color = colors[faces[:, 0]]
    for c in np.unique(face_color, axis=0):
        sel = faces[np.all(face_color == c, axis=1)]
        s = trimesh.Trimesh(vertices, sel, process=False)
        s.remove_unreferenced_vertices()
        s = s.smooth_shaded
        out[0].append(s.vertices)
        out[1].append(s.faces + n)
        out[2].append(s.vertex_normals)
        out[3].append(np.tile(c, (len(s.vertices), 1)))
        n += len(s.vertices)
    return tuple(np.vstack(a) for a in out)[:3] + (np.vstack(out[3]).astype(float),)


def _rrd_columns(path: Path) -> dict[str, list]:
    """Per entity path, its chunks' record batches (pyarrow), of an .rrd file."""
    from rerun.chunk import RrdReader

    try:
        chunks = RrdReader(str(path)).store().stream().to_chunks()
    except (RuntimeError, ValueError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise VideoError(f"RUN {path}: not a Rerun recording ({first})") from None
    out: dict[str, list] = {}
    for c in chunks:
        out.setdefault(c.entity_path, []).append(c.to_record_batch())
    return out


def _timed(batches: list, column: str) -> tuple[np.ndarray, list]:
    """(sim_time [s], values) of ``column`` over an entity's batches, sorted by time."""
    ts, vals = [], []
    for b in batches:
        names = b.schema.names
        if "sim_time" not in names or column not in names:
            continue
        t = b.column("sim_time").cast("int64").to_numpy(zero_copy_only=False) * 1e-9
        v = b.column(column).to_pylist()
        for ti, vi in zip(t, v):
            if vi is not None:
                ts.append(ti)
                vals.append(vi)
    order = np.argsort(ts, kind="stable")
    return np.asarray(ts)[order], [vals[i] for i in order]


def _static(batches: list, column: str):
    for b in batches:
        if column in b.schema.names:
            v = b.column(column).to_pylist()
            if v and v[0] is not None:
                return v[0]
    return None


def load_rrd(path: Path) -> Footage:
    """The :class:`Footage` of a recording of ``wilberviz record``."""
    cols = _rrd_columns(path)
    need = {"/world/spring": "the spring", "/world/bob": "the bob's pose", "/world/bob/mesh": "the bob's mesh",
            "/plots/motion/displacement": "the displacement", "/plots/motion/twist": "the twist"}
    missing = [what for entity, what in need.items() if entity not in cols]
    if missing:
        raise VideoError(f"RUN {path}: not a recording of wilberviz record (no {', '.join(missing)})")
    t_s, strips = _timed(cols["/world/spring"], "LineStrips3D:strips")
    t_b, trans = _timed(cols["/world/bob"], "Transform3D:translation")
    t_q, quats = _timed(cols["/world/bob"], "Transform3D:quaternion")
    if not len(t_s) or not len(t_b) or len(t_q) != len(t_b):
        raise VideoError(f"RUN {path}: holds no frames of the spring and the bob")
    spring = np.array([s[0] for s in strips], dtype=float)          # (frames, samples, 3)
    pos, quat = np.array([p[0] for p in trans], float), np.array([q[0] for q in quats], float)
    if len(t_b) != len(t_s) or np.any(np.abs(t_b - t_s) > 1e-9):        # a frame cut short by Ctrl-C
        pos = np.column_stack([np.interp(t_s, t_b, pos[:, i]) for i in range(3)])
        quat = np.column_stack([np.interp(t_s, t_q, quat[:, i]) for i in range(4)])
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)

    params = None
    text = _static(cols.get("/parameters", []), "TextDocument:text")
    if text:
        try:
            doc = json.loads(text[0].strip().removeprefix("```json").removesuffix("```"))
            params = Parameters().with_values(**doc["parameters (SI)"])
        except (ValueError, KeyError, TypeError, ParameterError):
            pass
    exchange = "/plots/exchange/bouncing" in cols and "/plots/exchange/twisting" in cols
    names = {"displacement": "/plots/motion/displacement", "twist": "/plots/motion/twist"}
    names.update({"bouncing": "/plots/exchange/bouncing", "twisting": "/plots/exchange/twisting"} if exchange else
                 {"E_kin_trans": "/plots/energy/E_kin_trans", "E_kin_rot": "/plots/energy/E_kin_rot"})
    series = {}
    for name, entity in names.items():
        if entity not in cols:
            raise VideoError(f"RUN {path}: not a recording of wilberviz record (no {entity})")
        t, v = _timed(cols[entity], "Scalars:scalars")
        series[name] = (t, np.array([x[0] for x in v], float))
    t_e = series["displacement"][0]
    if not len(t_e):
        raise VideoError(f"RUN {path}: holds no series of the motion")

    def on(name, scale=1.0):
        t, v = series[name]
        return np.interp(t_e, t, v) * scale

    if exchange:            # the app's units: mm, deg, mJ
        dz, da = on("displacement", 1e-3), on("twist", math.pi / 180)
        E_b, E_t = on("bouncing", 1e-3), on("twisting", 1e-3)
    else:                   # recorded before the energies that trade places were logged: SI, and k, delta here
        if params is None:
            raise VideoError(f"RUN {path}: holds neither the bouncing and twisting energies nor the parameters "
                             "that give them: record the run again")
        dz, da = on("displacement"), on("twist")
        E_b, E_t = exchange_energies(params, dz, da, on("E_kin_trans"), on("E_kin_rot"))

    mesh = cols["/world/bob/mesh"]
    verts = np.array(_static(mesh, "Mesh3D:vertex_positions"), float)
    faces = np.array(_static(mesh, "Mesh3D:triangle_indices"), np.int64)
    packed = np.array(_static(mesh, "Mesh3D:vertex_colors"), np.uint32)       # 0xRRGGBBAA
    colors = np.stack([(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255], axis=1).astype(float)
    bv, bf, bn, bc = _crease_mesh(verts, faces, colors)

    radii = _static(cols["/world/spring"], "LineStrips3D:radii")
    radius = float(radii[0]) if radii else 5e-4
    top = float(np.max(spring[0][:, 2]))
    if "/world/clamp" in cols:
        c, h = _static(cols["/world/clamp"], "Boxes3D:centers"), _static(cols["/world/clamp"], "Boxes3D:half_sizes")
        if c and h:
            top = float(c[0][2] - h[0][2])
    caption = f"e = {params.bob.eccentricity * 1e3:.2f} mm" if params is not None else ""
    return Footage(source=path, times=t_s, spring=spring, basis=None, bob_position=pos, bob_quaternion=quat,
                   bob_vertices=bv, bob_faces=bf, bob_normals=bn, bob_colors=bc, series_t=t_e, bouncing=E_b,
                   twisting=E_t, displacement=dz, twist=da, top=top, wire_radius=radius,
                   span=(float(t_s[0]), float(t_s[-1])), caption=caption)


def exchange_energies(params: Parameters, dz, da, kinetic_z, kinetic_theta):
    """The bouncing and twisting energies [J] of a motion ``dz`` [m], ``da`` [rad] from the static
    equilibrium with the bob's translational and rotational kinetic energies [J], with the loaded
    spring's k and delta of ``params`` (its static equilibrium and tangent stiffnesses), as the app plots
    them (:func:`wilberviz.solver.studies.analysis.uncoupled_energies`)."""
    from wilberviz.solver.studies.analysis import uncoupled_energies

    s = statics(params)
    return uncoupled_energies(dz, da, s.k, s.delta, kinetic_z, kinetic_theta)


@dataclass(frozen=True)
class Statics:
    """The bob's height z [m] and twist alpha [rad] at the static equilibrium of a pendulum, and its
    loaded spring's tangent stiffnesses k [N/m] and delta [N m/rad]."""

    z: float
    alpha: float
    k: float
    delta: float


@functools.lru_cache(maxsize=4)
def statics(params: Parameters) -> Statics:
    """:class:`Statics` of ``params`` (the model, its static equilibrium and the tuning's four static
    solves: seconds, unless the disk cache of static solutions has them; kept for the process)."""
    from wilberviz.solver.pendulum.model import ALPHA, Pendulum, Z, tuning
    from wilberviz.solver.solvers.statics import ConvergenceError

    model = Pendulum(params)
    try:
        eq = model.static_equilibrium()
        tune = tuning(model, eq)
    except ConvergenceError as exc:
        raise VideoError(f"static equilibrium failed: {exc}") from None
    q = model.bob_coordinates(eq.q)
    return Statics(z=float(q[Z]), alpha=float(q[ALPHA]), k=tune.k, delta=tune.delta)


# -- geometry ---------------------------------------------------------------------------------------


def rotation(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of the unit quaternion ``q`` = (x, y, z, w)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def following_frame(r: np.ndarray) -> np.ndarray:
    """Directors (samples, 3, 3) along the centreline ``r``: d1 the tangent, d2 and d3 across it (d2 the
    vertical's part normal to the tangent, or x's where the wire runs near vertical)."""
    t = np.gradient(r, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    ref = np.where(np.abs(t[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    n = ref - np.sum(ref * t, axis=1, keepdims=True) * t
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.stack([t, n, np.cross(t, n)], axis=1)


def box(centre, size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, normals) of an axis-aligned box, flat-shaded (4 vertices per side)."""
    c, h = np.asarray(centre, float), 0.5 * np.asarray(size, float)
    vs, fs, ns = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            corners = [c + h * (n + a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            k = len(vs)
            vs += corners
            ns += [n] * 4
            fs += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
    return np.array(vs), np.array(fs), np.array(ns)


@dataclass
class Camera:
    """A pinhole camera: ``eye``, the rows of ``axes`` its right, up and backward directions (it looks
    along -backward), ``focal`` [px] and the image centre ``cx``, ``cy`` [px]."""

    eye: np.ndarray
    axes: np.ndarray
    focal: float
    cx: float
    cy: float

    @classmethod
    def framing(cls, points: np.ndarray, width: int, height: int, fov_y: float = FOV_Y,
                direction=CAMERA_DIRECTION, margin: float = 0.06) -> Camera:
        """Looking from ``direction`` at ``points`` (n, 3), all of them inside the image less ``margin``
        of its height at each side."""
        back = np.asarray(direction, float)
        back /= np.linalg.norm(back)
        right = np.cross([0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        axes = np.stack([right, up, back])
        focal = 0.5 * height / math.tan(0.5 * fov_y)
        ty = 0.5 * height * (1 - 2 * margin) / focal
        tx = (0.5 * width - margin * height) / focal
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        for _ in range(3):                      # recentre on the projected extent, then refit the distance
            local = (points - centre) @ axes.T
            dist = np.max(np.maximum(np.abs(local[:, 0]) / tx, np.abs(local[:, 1]) / ty) + local[:, 2])
            eye = centre + dist * back
            cam = (points - eye) @ axes.T
            depth = -cam[:, 2]
            sx, sy = cam[:, 0] / depth, cam[:, 1] / depth
            shift = 0.5 * (sx.min() + sx.max()), 0.5 * (sy.min() + sy.max())
            centre = centre + np.mean(depth) * (shift[0] * right + shift[1] * up)
        return cls(eye=eye, axes=axes, focal=focal, cx=0.5 * width, cy=0.5 * height)


# -- the rasterizer ---------------------------------------------------------------------------------

LIGHT = np.array([-0.45, 0.65, 0.62])     # the key light, in the camera's frame (right, up, back)
FILL = np.array([0.7, -0.1, 0.7])
AMBIENT, DIFFUSE, FILL_SHARE, SPECULAR, SHININESS = 0.32, 0.62, 0.18, 0.28, 40.0


def _rasterize(points, normals, colors, faces, eye, axes, focal, cx, cy, image, depth):
    """Draw the triangles ``faces`` of ``points`` (n, 3) with vertex ``normals`` and ``colors`` (0-255)
    into ``image`` (h, w, 3, uint8) over what is there, nearer than ``depth`` (h, w: inverse depths,
    0 far away): Gouraud-shaded (ambient, a key and a fill light, a highlight). A triangle whose vertex
    normals all point away from the eye is not drawn (the meshes are closed: it lies behind)."""
    n = points.shape[0]
    sx = np.empty(n)
    sy = np.empty(n)
    iz = np.empty(n)
    away = np.empty(n, np.bool_)
    shade = np.empty((n, 3))
    lk = LIGHT / np.sqrt(np.sum(LIGHT * LIGHT))
    lf = FILL / np.sqrt(np.sum(FILL * FILL))
    hx, hy, hz = lk[0], lk[1], lk[2] + 1.0
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    hx, hy, hz = hx / hn, hy / hn, hz / hn
    for v in range(n):
        d0, d1, d2 = points[v, 0] - eye[0], points[v, 1] - eye[1], points[v, 2] - eye[2]
        xc = axes[0, 0] * d0 + axes[0, 1] * d1 + axes[0, 2] * d2
        yc = axes[1, 0] * d0 + axes[1, 1] * d1 + axes[1, 2] * d2
        zc = axes[2, 0] * d0 + axes[2, 1] * d1 + axes[2, 2] * d2
        if -zc < 1e-6:
            iz[v] = -1.0
            continue
        iz[v] = -1.0 / zc
        sx[v] = cx + focal * xc * iz[v]
        sy[v] = cy - focal * yc * iz[v]
        m0, m1, m2 = normals[v, 0], normals[v, 1], normals[v, 2]
        nx = axes[0, 0] * m0 + axes[0, 1] * m1 + axes[0, 2] * m2
        ny = axes[1, 0] * m0 + axes[1, 1] * m1 + axes[1, 2] * m2
        nz = axes[2, 0] * m0 + axes[2, 1] * m1 + axes[2, 2] * m2
        away[v] = nx * xc + ny * yc + nz * zc > 0.0       # the normal points away from the eye
        diff = max(0.0, nx * lk[0] + ny * lk[1] + nz * lk[2])
        fill = max(0.0, nx * lf[0] + ny * lf[1] + nz * lf[2])
        spec = max(0.0, nx * hx + ny * hy + nz * hz) ** SHININESS
        light = AMBIENT + DIFFUSE * diff + FILL_SHARE * fill
        for c in range(3):
            shade[v, c] = min(255.0, colors[v, c] * light + 255.0 * SPECULAR * spec)
    h, w = depth.shape
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if iz[a] <= 0 or iz[b] <= 0 or iz[c] <= 0 or (away[a] and away[b] and away[c]):
            continue
        x0, y0, x1, y1, x2, y2 = sx[a], sy[a], sx[b], sy[b], sx[c], sy[c]
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if abs(area) < 1e-12:
            continue
        inv = 1.0 / area
        xmin = max(0, int(math.floor(min(x0, x1, x2))))
        xmax = min(w - 1, int(math.ceil(max(x0, x1, x2))))
        ymin = max(0, int(math.floor(min(y0, y1, y2))))
        ymax = min(h - 1, int(math.ceil(max(y0, y1, y2))))
        for py in range(ymin, ymax + 1):
            fy = py + 0.5
            for px in range(xmin, xmax + 1):
                fx = px + 0.5
                w0 = ((x2 - x1) * (fy - y1) - (y2 - y1) * (fx - x1)) * inv
                w1 = ((x0 - x2) * (fy - y2) - (y0 - y2) * (fx - x2)) * inv
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = w0 * iz[a] + w1 * iz[b] + w2 * iz[c]
                if z <= depth[py, px]:
                    continue
                depth[py, px] = z
                for k in range(3):
                    image[py, px, k] = np.uint8(w0 * shade[a, k] + w1 * shade[b, k] + w2 * shade[c, k] + 0.5)


def _downsample(image, factor, out):
    """``out`` (h, w, 3, uint8): the means of ``image``'s (h * factor, w * factor, 3, uint8) blocks."""
    h, w = out.shape[0], out.shape[1]
    s = 1.0 / (factor * factor)
    acc = np.empty((w, 3))
    for y in range(h):
        acc[:] = 0.0
        for i in range(factor):
            row = image[y * factor + i]
            for x in range(w):
                for j in range(factor):
                    for k in range(3):
                        acc[x, k] += row[x * factor + j, k]
        for x in range(w):
            for k in range(3):
                out[y, x, k] = np.uint8(acc[x, k] * s + 0.5)


@functools.cache
def kernels() -> tuple[Callable, Callable]:
    """(rasterize, downsample) compiled by numba (without the GIL; cached on disk): numba is imported
    here, not with the command line."""
    from numba import njit

    return (njit(cache=True, fastmath=True, nogil=True)(_rasterize), njit(cache=True, nogil=True)(_downsample))


# -- a frame ----------------------------------------------------------------------------------------


def _font(size: float):
    """DejaVu Sans (matplotlib's own font) at ``size`` pixels, for Pillow."""
    from matplotlib import font_manager
    from PIL import ImageFont

    return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), max(8, int(round(size))))


class PlotPanel:
    """The energy plot over the motion plot, drawn once by matplotlib (Agg) with the curves in full
    and faint; a frame takes the full curves left of its time, the faint ones right of it, and a
    cursor with a dot on each curve."""

    def __init__(self, footage: Footage, width: int, height: int, t0: float, t1: float):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.width, self.height, self.scale = width, height, height / 720
        dpi = 100.0 * self.scale
        fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
        FigureCanvasAgg(fig)
        f = footage
        i0 = max(0, int(np.searchsorted(f.series_t, t0, side="right")) - 1)      # one sample beyond each end
        sel = slice(i0, int(np.searchsorted(f.series_t, t1, side="left")) + 1)
        t = f.series_t[sel]
        self.t, self.values = f.series_t, {
            "bouncing": f.bouncing * 1e3, "twisting": f.twisting * 1e3,       # [mJ]
            "displacement": f.displacement * 1e3, "twist": np.degrees(f.twist)}   # [mm], [deg]
        ax_e = fig.add_axes((0.1, 0.41, 0.86, 0.43))
        ax_m = fig.add_axes((0.1, 0.08, 0.86, 0.21))
        self.axes = {"bouncing": ax_e, "twisting": ax_e, "displacement": ax_m, "twist": ax_m}
        lines = []
        for name, ax in self.axes.items():
            wide = name in ("bouncing", "twisting")
            label = name if wide else f"{name} [{'mm' if name == 'displacement' else 'deg'}]"
            lines += ax.plot(t, self.values[name][sel], color=PLOT[name], lw=3.0 if wide else 2.0, label=label)
        top = max(float(np.max(self.values["bouncing"][sel], initial=0)),
                  float(np.max(self.values["twisting"][sel], initial=0)))
        ax_e.set_ylim(0.0, 1.08 * top if top > 0 else 1.0)
        m = max(float(np.max(np.abs(self.values["displacement"][sel]), initial=0)),
                float(np.max(np.abs(self.values["twist"][sel]), initial=0)))
        ax_m.set_ylim(-1.1 * m if m > 0 else -1, 1.1 * m if m > 0 else 1)
        for ax, title in ((ax_e, "energy [mJ]: bouncing and twisting"), (ax_m, "displacement [mm] and twist [deg]")):
            ax.set_xlim(t0, t1)
            ax.grid(True, color="#dddddd", lw=0.8)
            ax.tick_params(labelsize=11)
            ax.set_title(title, loc="left", fontsize=14, pad=28 if ax is ax_e else 24)
            ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False, fontsize=12,
                      borderaxespad=0.1, handlelength=1.6)
        ax_m.set_xlabel("t [s]", fontsize=12)
        ax_m.axhline(0.0, color="#999999", lw=0.8)
        fig.canvas.draw()
        self.full = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
        for line in lines:
            line.set_alpha(0.16)
        fig.canvas.draw()
        self.faint = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
        # pixels: x = ax + b t (shared), row = c + d v per axes
        x0, x1 = ax_e.transData.transform([(t0, 0.0), (t1, 0.0)])[:, 0]
        self.x_of = (x0, (x1 - x0) / (t1 - t0), t0)
        self.rows = {}
        for name, ax in self.axes.items():
            (_, ya), (_, yb) = ax.transData.transform([(t0, 0.0), (t0, 1.0)])
            bb = ax.get_window_extent()
            self.rows[name] = (height - ya, -(yb - ya), int(round(height - bb.y1)), int(round(height - bb.y0)))
        self.cols = (int(round(ax_e.get_window_extent().x0)), int(round(ax_e.get_window_extent().x1)))
        self.header = int(round(52 * self.scale))       # the rows above the plot's title: the readouts
        r = max(3, int(round(5 * self.scale)))
        yy, xx = np.mgrid[-r - 2:r + 3, -r - 2:r + 3]
        self.dot = (xx**2 + yy**2 <= r * r, xx**2 + yy**2 <= (r + 1.6) ** 2, r + 2)

    def at(self, t: float) -> np.ndarray:
        """The panel (height, width, 3, uint8) at time ``t``."""
        img = self.faint.copy()
        x0, slope, t0 = self.x_of
        xc = int(round(x0 + slope * (t - t0)))
        c0, c1 = self.cols
        xc = min(max(xc, c0), c1)
        spans = {self.rows[n][2:] for n in self.rows}
        lw = max(1, int(round(1.5 * self.scale)))
        for r0, r1 in spans:
            img[r0:r1, c0:xc] = self.full[r0:r1, c0:xc]
            img[r0:r1, max(c0, xc - lw // 2):xc - lw // 2 + lw] = (110, 110, 118)
        inner, outer, h = self.dot
        for name in self.rows:
            row0, per, r0, r1 = self.rows[name]
            v = float(np.interp(t, self.t, self.values[name]))
            y = int(round(row0 + per * v))
            y = min(max(y, r0), r1 - 1)
            ys, xs = slice(y - h, y + h + 1), slice(xc - h, xc + h + 1)
            if y - h < 0 or xc - h < 0 or y + h + 1 > img.shape[0] or xc + h + 1 > img.shape[1]:
                continue
            patch = img[ys, xs]
            patch[outer] = (255, 255, 255)
            patch[inner] = tuple(int(PLOT[name][i:i + 2], 16) for i in (1, 3, 5))
        return img


class Renderer:
    """Draws the frames of ``footage`` at the simulated ``times`` into ``width`` x ``height`` images:
    the 3D panel (left, :data:`PANEL_3D` of the width) beside the :class:`PlotPanel`."""

    def __init__(self, footage: Footage, width: int, height: int, times: np.ndarray, thickness: float = 1.0,
                 speed: float = 1.0, fps: float = 30.0):
        from .meshes import Tube

        f = self.footage = footage
        self.times, self.width, self.height, self.speed = times, width, height, speed
        self.w3 = 2 * int(round(0.5 * width * PANEL_3D))
        samples = f.basis.shape[0] if f.basis is not None else f.spring.shape[1]
        if f.basis is not None:          # a B-spline's few nonzeros per sample: no BLAS (and no threads) per frame
            k = int(np.max(np.count_nonzero(f.basis, axis=1)))
            self.basis_index = np.argsort(f.basis == 0, axis=1, kind="stable")[:, :k]
            self.basis_weight = np.take_along_axis(f.basis, self.basis_index, axis=1)
        self.tube = Tube(samples, SIDES)
        self.radius = f.wire_radius * thickness
        cv, cf, cn = box((0.0, 0.0, f.top + 0.5 * CLAMP_SIZE[2]), CLAMP_SIZE)
        rv, rf, rn = box((0.0, 0.0, f.top + CLAMP_SIZE[2] + 0.5 * ROD_SIZE[2]), ROD_SIZE)
        self.static_points = np.vstack([cv, rv])
        self.static_normals = np.vstack([cn, rn])
        n_static, n_tube = len(self.static_points), samples * SIDES
        self.faces = np.vstack([cf, rf + len(cv), self.tube.faces.astype(np.int64) + n_static,
                                f.bob_faces + n_static + n_tube]).astype(np.int64)
        self.colors = np.vstack([np.tile(CLAMP_COLOR, (len(cv), 1)), np.tile(ROD_COLOR, (len(rv), 1)),
                                 np.tile(SPRING_COLOR, (n_tube, 1)), f.bob_colors]).astype(np.float64)
        ss_w, ss_h = self.w3 * SUPERSAMPLE, height * SUPERSAMPLE
        self.camera = Camera.framing(self._reach(), ss_w, ss_h)
        g = np.linspace(0.0, 1.0, ss_h)[:, None, None]
        top, bottom = (np.array(c, float) for c in BACKGROUND)
        background = np.broadcast_to((1 - g) * top + g * bottom, (ss_h, ss_w, 3)).round().astype(np.uint8)
        s = height / 720
        caption = ", ".join(x for x in (f.caption, f"{speed:g}x speed" if speed != 1 else "") if x)
        if caption:                      # drawn into the background once, supersampled like the scene
            from PIL import Image, ImageDraw

            im = Image.fromarray(background)
            ImageDraw.Draw(im).text((18 * s * SUPERSAMPLE, ss_h - 34 * s * SUPERSAMPLE), caption,
                                    font=_font(15 * s * SUPERSAMPLE), fill=TEXT_COLOR)
            background = np.asarray(im)
        self.background = np.ascontiguousarray(background)
        self.plot = PlotPanel(f, width - self.w3, height, float(times[0]), float(times[-1]) + speed / fps)
        x = self.plot.cols[0]      # the readouts side by side, each as wide as its widest value
        texts = ("t = 00.00 s", "displacement -000.0 mm", "twist -0000.0 deg")
        for shrink in (1.0, 0.85, 0.7, 0.55, 0.4):        # smaller in a narrow plot
            big, mid = _font(28 * s * shrink), _font(19 * s * shrink)
            widths = [big.getlength(texts[0]), mid.getlength(texts[1]), mid.getlength(texts[2])]
            gap = 30 * s * shrink
            if x + sum(widths) + 2 * gap <= self.plot.width - 8 * s:
                break
        self.fonts = big, mid
        self.readout_x = (x, x + widths[0] + gap, x + widths[0] + widths[1] + 2 * gap)
        self._text_lock = threading.Lock()      # one FreeType face: one thread at a time draws text

    def _reach(self) -> np.ndarray:
        """Points that the frame must hold: the clamp, and the spring and the bob over the clip."""
        f = self.footage
        pick = np.unique(np.linspace(0, len(self.times) - 1, min(len(self.times), 150)).round().astype(int))
        pts = [self.static_points[:8]]
        for t in self.times[pick]:
            r, _ = self.spring_at(t)
            p, R = self.bob_at(t)
            pts += [r[::4], f.bob_vertices @ R.T + p]
        return np.vstack(pts)

    def _between(self, t: float) -> tuple[int, float]:
        ts = self.footage.times
        if len(ts) == 1:
            return 0, 0.0
        j = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2))
        return j, float(np.clip((t - ts[j]) / (ts[j + 1] - ts[j]), 0.0, 1.0))

    def spring_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The centreline (samples, 3) and directors (samples, 3, 3) at ``t``."""
        f = self.footage
        j, w = self._between(t)
        s = f.spring[j] if w == 0.0 else (1 - w) * f.spring[j] + w * f.spring[j + 1]
        if f.basis is None:
            return s, following_frame(s)
        vals = np.einsum("sk,skc->sc", self.basis_weight, s[self.basis_index])
        return vals[:, 0:3], vals[:, 3:12].reshape(-1, 3, 3)

    def bob_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The bob's centre (3,) and rotation matrix at ``t``."""
        f = self.footage
        j, w = self._between(t)
        if w == 0.0:
            return f.bob_position[j], rotation(f.bob_quaternion[j])
        qa, qb = f.bob_quaternion[j], f.bob_quaternion[j + 1]
        q = (1 - w) * qa + w * (qb if np.dot(qa, qb) >= 0 else -qb)
        return (1 - w) * f.bob_position[j] + w * f.bob_position[j + 1], rotation(q / np.linalg.norm(q))

    def scene(self, t: float) -> np.ndarray:
        """The 3D panel (height, w3, 3, uint8) at ``t``."""
        f = self.footage
        r, d = self.spring_at(t)
        ring = self.tube.vertices(np.zeros_like(r), d, 1.0).astype(np.float64)
        ring /= np.maximum(np.linalg.norm(ring, axis=1, keepdims=True), 1e-300)
        tube = np.repeat(r, SIDES, axis=0) + self.radius * ring
        p, R = self.bob_at(t)
        points = np.vstack([self.static_points, tube, f.bob_vertices @ R.T + p])
        normals = np.vstack([self.static_normals, ring, f.bob_normals @ R.T])
        image = self.background.copy()
        depth = np.zeros(image.shape[:2], np.float32)
        c = self.camera
        rasterize, downsample = kernels()
        rasterize(points, normals, self.colors, self.faces, c.eye, c.axes, c.focal, c.cx, c.cy, image, depth)
        out = np.empty((self.height, self.w3, 3), np.uint8)
        downsample(image, SUPERSAMPLE, out)
        return out

    def palette_sample(self) -> np.ndarray:
        """The first frame with its plot's curves drawn in full: the colours of every frame."""
        img = self.frame(0)
        img[:, self.w3:][self.plot.header:] = self.plot.full[self.plot.header:]
        return img

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` (height, width, 3, uint8)."""
        from PIL import Image, ImageDraw

        t = float(self.times[i])
        f, s = self.footage, self.height / 720
        plot = self.plot.at(t)
        header = Image.fromarray(plot[:self.plot.header])
        draw = ImageDraw.Draw(header)
        big, mid = self.fonts
        dz = float(np.interp(t, f.series_t, f.displacement)) * 1e3
        da = math.degrees(float(np.interp(t, f.series_t, f.twist)))
        x0, x1, x2 = self.readout_x
        with self._text_lock:
            draw.text((x0, 14 * s), f"t = {t:5.2f} s", font=big, fill=TEXT_COLOR)
            draw.text((x1, 21 * s), f"displacement {dz:+6.1f} mm", font=mid, fill=PLOT_RGB["displacement"])
            draw.text((x2, 21 * s), f"twist {da:+6.1f} deg", font=mid, fill=PLOT_RGB["twist"])
        out = np.empty((self.height, self.width, 3), np.uint8)
        out[:, :self.w3] = self.scene(t)
        plot[:self.plot.header] = np.asarray(header)
        out[:, self.w3:] = plot
        return out


PLOT_RGB = {k: tuple(int(v[i:i + 2], 16) for i in (1, 3, 5)) for k, v in PLOT.items()}


# -- drawing all frames, on threads -----------------------------------------------------------------


def frames(renderer: Renderer, workers: int = WORKERS) -> Iterator[np.ndarray]:
    """The frames in order, drawn by ``workers`` threads (at most one per core; the rasterizer runs
    without the GIL) a few frames ahead of the caller, who encodes them meanwhile."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    n = len(renderer.times)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    workers = max(1, min(workers, cores, n))
    if workers == 1:
        for i in range(n):
            yield renderer.frame(i)
        return
    ahead = 2 * workers
    with ThreadPoolExecutor(workers, thread_name_prefix="wilberviz-video") as pool:
        pending = deque(pool.submit(renderer.frame, i) for i in range(min(ahead, n)))
        queued = len(pending)
        try:
            while pending:
                img = pending.popleft().result()
                if queued < n:
                    pending.append(pool.submit(renderer.frame, queued))
                    queued += 1
                yield img
        finally:
            for f in pending:
                f.cancel()


class Bar:
    """A one-line progress bar on stderr: frames drawn, frames per second, ETA."""

    def __init__(self, total: int, label: str = "rendering", stream=None, every: float = 0.25):
        self.total, self.label, self.stream, self.every = total, label, stream or sys.stderr, every
        self.t0 = self._last = time.perf_counter()
        self.done = 0

    def __call__(self, done: int) -> None:
        self.done = done
        now = time.perf_counter()
        if now - self._last < self.every and done < self.total:
            return
        self._last = now
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        k = int(30 * done / max(1, self.total))
        self.stream.write(f"\r{self.label} [{'#' * k}{'-' * (30 - k)}] {done}/{self.total} frames  "
                          f"{rate:5.1f} frames/s  ETA {eta:5.0f} s ")
        self.stream.flush()

    @property
    def rate(self) -> float:
        return self.done / max(time.perf_counter() - self.t0, 1e-9)

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def write_mp4(out: Path, images: Iterator[np.ndarray], fps: float, width: int, height: int,
              on_frame: Callable[[int], None] = lambda i: None) -> int:
    """Encode ``images`` as H.264 (yuv420p, CRF 18) in an mp4 at ``fps``; returns how many. Ctrl-C
    ends the file after the frames encoded so far (it stays playable) and raises KeyboardInterrupt."""
    import av

    n = 0
    container = av.open(str(out), mode="w")
    try:
        rate = Fraction(fps).limit_denominator(1001)
        stream = container.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        # the chroma's finer quantizer keeps the thin wire blue (yuv420p halves its colour's resolution)
        stream.options = {"crf": "18", "preset": "veryfast", "x264-params": "chroma-qp-offset=-4"}
        try:
            for img in images:
                frame = av.VideoFrame.from_ndarray(img, format="rgb24")
                frame.pts = n
                frame.time_base = 1 / rate
                container.mux(stream.encode(frame))
                n += 1
                on_frame(n)
        finally:
            container.mux(stream.encode(None))
    finally:
        container.close()
    return n


def gif_durations(n: int, fps: float) -> list[int]:
    """Per-frame durations [ms] on GIF's 10 ms grid whose running sum stays on the frames' times.

    >>> gif_durations(6, 30.0)
    [30, 40, 30, 30, 40, 30]
    """
    ends = np.round(np.arange(1, n + 1) * 100.0 / fps).astype(int) * 10
    return np.diff(np.r_[0, ends]).tolist()


def write_gif(out: Path, images: Iterator[np.ndarray], fps: float, sample: np.ndarray,
              on_frame: Callable[[int], None] = lambda i: None) -> int:
    """A looping GIF of ``images`` at ``fps`` (Pillow), all frames in one palette made from ``sample``
    (an image with the colours of all frames)."""
    from PIL import Image

    palette = Image.fromarray(sample).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    frames_p = []
    for img in images:
        frames_p.append(Image.fromarray(img).quantize(palette=palette, dither=Image.Dither.NONE))
        on_frame(len(frames_p))
    frames_p[0].save(out, save_all=True, append_images=frames_p[1:], duration=gif_durations(len(frames_p), fps),
                     loop=0, optimize=False, disposal=1)
    return len(frames_p)


# -- the command ------------------------------------------------------------------------------------


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` in pixels, both even and within :data:`SIZE_MIN` to :data:`SIZE_MAX`."""
    (w_lo, h_lo), (w_hi, h_hi) = SIZE_MIN, SIZE_MAX
    rule = (f"must be WIDTHxHEIGHT in pixels, e.g. 1280x720: even numbers, width {w_lo} to {w_hi}, "
            f"height {h_lo} to {h_hi}")
    parts = text.lower().split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise VideoError(f"--size {text}: {rule}") from None
    if not (w_lo <= w <= w_hi and h_lo <= h <= h_hi) or w % 2 or h % 2:
        raise VideoError(f"--size {text} is out of range: {rule}")
    return w, h


def check_output(out: Path) -> str:
    """The output's kind (``.mp4`` or ``.gif``); its directory must exist and be writable."""
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise VideoError(f"--out {out}: unknown suffix {out.suffix or '(none)'!r}: must be .mp4 (H.264) or .gif")
    if out.is_dir():
        raise VideoError(f"--out {out}: is a directory; give a file FILE{suffix}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise VideoError(f"--out {out}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise VideoError(f"--out {out}: not writable")
    return suffix


def check_range(option: str, value: float, bounds: tuple[float, float], unit: str = "") -> None:
    lo, hi = bounds
    if not (math.isfinite(value) and lo <= value <= hi):
        raise VideoError(f"{option} {value:g} is out of range: must lie in [{lo:g}, {hi:g}]{unit}")


def need_modules(suffix: str) -> None:
    """Fail in one line if matplotlib or (for an mp4) PyAV is missing: the ``video`` extra."""
    import importlib

    for module, what in (("matplotlib", "matplotlib (the energy plot)"), ("av", "PyAV (the mp4 encoder)")):
        if module == "av" and suffix != ".mp4":
            continue
        try:
            importlib.import_module(module)
        except ImportError:
            raise VideoError(f"wilberviz video needs {what}: {INSTALL}") from None


def clip_times(footage: Footage, t_start: float | None, t_end: float | None, fps: float, speed: float) -> np.ndarray:
    """The simulated times of the video's frames: from ``t_start`` (default the run's start) every
    ``speed / fps`` seconds, as many as ``(t_end - t_start) fps / speed`` rounds to."""
    lo, hi = footage.span
    a = lo if t_start is None else t_start
    b = hi if t_end is None else t_end
    if not (math.isfinite(a) and lo <= a < hi):
        raise VideoError(f"--t-start {a:g} is out of range: must lie in [{lo:g}, {hi:g}) s (the run's span)")
    if not (math.isfinite(b) and a < b <= hi + 1e-9):
        raise VideoError(f"--t-end {b:g} is out of range: must lie in ({a:g}, {hi:g}] s (after --t-start, "
                         "within the run)")
    n = int(round((b - a) * fps / speed))
    if n < 1:
        raise VideoError(f"--t-end {b:g}: the clip from {a:g} s is shorter than one frame at --fps {fps:g} "
                         f"and --speed {speed:g}")
    return a + np.arange(n) * (speed / fps)


EccOpt = typer.Option(None, "--eccentricity", help="For simulate's output: the run's nut eccentricity e [mm] "
                                                     "(default: the paper's, 7.75).")


def video(
    run: Path = typer.Argument(..., help="A .rrd of wilberviz record, or the output of wilberviz simulate "
                                         "(OUT, OUT.csv or OUT.npz)."),
    out: Path = typer.Option(..., "--out", help="The video: FILE.mp4 (H.264) or FILE.gif (short clips, at most "
                                                f"{GIF_MAX_FRAMES} frames)."),
    fps: float = typer.Option(30.0, "--fps", help=f"Video frames per second ({FPS_RANGE[0]:g} to {FPS_RANGE[1]:g})."),
    size: str = typer.Option("1280x720", "--size", help=f"WIDTHxHEIGHT in pixels, even numbers ({SIZE_MIN[0]}x"
                                                        f"{SIZE_MIN[1]} to {SIZE_MAX[0]}x{SIZE_MAX[1]})."),
    speed: float = typer.Option(1.0, "--speed", help="Simulated seconds per video second "
                                                     f"({SPEED_RANGE[0]:g} to {SPEED_RANGE[1]:g})."),
    t_start: float | None = typer.Option(None, "--t-start", show_default=False,
                                         help="First simulated time shown [s] (default: the run's start)."),
    t_end: float | None = typer.Option(None, "--t-end", show_default=False,
                                       help="Simulated time where the clip ends [s] (default: the run's end)."),
    thickness: float = typer.Option(1.0, "--thickness", help="The drawn wire's radius over the true one "
                                                             f"({THICKNESS_RANGE[0]:g} to {THICKNESS_RANGE[1]:g}), "
                                                             "as the app's wire thickness (projector)."),
    config: Path | None = ConfigOpt,
    eccentricity: float | None = EccOpt,
    elements: int | None = ElemOpt,
) -> None:
    """Render a run as the app draws it beside its energy plot, to an mp4 (or a GIF for short clips).

    RUN is a .rrd of `wilberviz record` or the output of `wilberviz simulate`; for the latter,
    --config, --eccentricity and --elements must be those it was simulated with.
    """
    from wilberviz.cli import build_parameters, fail

    try:
        suffix = check_output(out)
        width, height = parse_size(size)
        check_range("--fps", fps, FPS_RANGE)
        check_range("--speed", speed, SPEED_RANGE)
        check_range("--thickness", thickness, THICKNESS_RANGE)
        need_modules(suffix)
        path = run_file(run)
        if path.suffix == ".rrd":
            if config is not None or eccentricity is not None or elements is not None:
                raise VideoError(f"RUN {run}: a recording holds its parameters; --config, --eccentricity and "
                                 "--elements apply to the output of wilberviz simulate only")
            footage = load_rrd(path)
        else:
            footage = load_npz(path, build_parameters(config, eccentricity, elements))
        times = clip_times(footage, t_start, t_end, fps, speed)
        if suffix == ".gif" and len(times) > GIF_MAX_FRAMES:
            raise VideoError(f"--out {out}: a GIF is for short clips, at most {GIF_MAX_FRAMES} frames; this one has "
                             f"{len(times)}: shorten it (--t-start, --t-end), lower --fps or write an .mp4")
    except VideoError as exc:
        fail(str(exc))
    renderer = Renderer(footage, width, height, times, thickness=thickness, speed=speed, fps=fps)
    renderer.frame(0)                    # compiles (or loads) the rasterizer before the threads start
    bar = Bar(len(times))
    written = 0

    def count(i: int) -> None:
        nonlocal written
        written = i
        bar(i)

    try:
        if suffix == ".mp4":
            write_mp4(out, frames(renderer), fps, width, height, count)
        else:
            write_gif(out, frames(renderer), fps, renderer.palette_sample(), count)
    except KeyboardInterrupt:
        bar.close()
        held = f"{out} holds the first {written} frames" if suffix == ".mp4" and written else "nothing was written"
        typer.echo(f"interrupted: {held}", err=True)
        raise typer.Exit(130) from None
    bar.close()
    mb = out.stat().st_size / 1e6
    typer.echo(f"wrote {out} ({len(times)} frames, {width}x{height} at {fps:g} fps, t = {times[0]:g} to "
               f"{times[-1] + speed / fps:g} s at {speed:g}x; {mb:.1f} MB; {bar.rate:.1f} frames/s)", err=True)
