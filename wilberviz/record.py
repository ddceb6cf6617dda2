"""Log a run to a Rerun ``.rrd`` file as it is computed, and replay files.

Layout on the timeline ``sim_time`` (seconds); the plots in the app's units (mm, deg, mJ):

- ``/world/spring``: the centreline as a line strip with the wire's radius (renders as a tube) [m]
- ``/world/bob``: the bob's pose (Transform3D per frame); ``/world/bob/mesh``: its mesh (static)
- ``/world/clamp``: the clamp block (static)
- ``/plots/motion/displacement`` [mm] and ``/plots/motion/twist`` [deg], from the static equilibrium
- ``/plots/exchange/bouncing`` and ``/plots/exchange/twisting`` [mJ]: the energies that trade places,
  those of the lumped model's uncoupled oscillators
  (:func:`wilberviz.solver.studies.analysis.uncoupled_energies` of the bob's translational and
  rotational kinetic energy with the loaded spring's stiffnesses k, delta, as the app plots them)
- ``/plots/energy/<name>`` [mJ] for each energy; ``/plots/solver/newton_iterations``
- ``/parameters``: the model's parameters, the run's settings and k, delta (static Markdown)

The blueprint: the 3D view, its eye framing the whole pendulum from the clamp to the lowest point the
bob can reach in the run (:func:`reach`), beside the views "displacement [mm] and twist [deg]",
"bouncing and twisting energy [mJ]" and "energies [mJ]".

:func:`replay` checks the file (Rerun's header) and the ports before it starts the viewer; the web
viewer's URL it prints opens the recording (Rerun's ``?url=`` parameter naming its gRPC proxy).
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

if TYPE_CHECKING:
    from wilberviz.solver.pendulum.model import Tuning
    from wilberviz.solver.studies.simulation import Frame, RunSettings

# the solver and the meshes are imported where a recording is written: replay and its checks start
# without them (importing the solver takes seconds)

MOTION = ("displacement", "twist")
EXCHANGE = ("bouncing", "twisting")
# the app's colours (wilberviz/controls.py)
COLORS = {"displacement": (31, 119, 180), "twist": (214, 39, 40), "bouncing": (11, 61, 145),
          "twisting": (179, 0, 0)}
VIEWS = ("displacement [mm] and twist [deg]", "bouncing and twisting energy [mJ]", "energies [mJ]")
FOV_Y = math.radians(55.0)      # the vertical field of view of Rerun's 3D eye (re_view_spatial's default)
CLAMP_HALF = (0.012, 0.012, 0.006)      # [m] half sizes of the clamp block, on top of the spring
RRD_MAGIC = b"RRF2"             # the first bytes of an .rrd file (Rerun's encoding, as rerun-sdk 0.46 writes it)


@dataclass(frozen=True)
class Reach:
    """Where the pendulum can be in a run [m]: the clamp's top, the lowest point of the bob, and the
    radius around the vertical axis."""

    top: float
    bottom: float
    radius: float

    def eye(self, azimuth: float = math.radians(-60.0), elevation: float = math.radians(12.0),
            margin: float = 1.15) -> rrb.EyeControls3D:
        """An orbital eye on the middle of the span that sees all of it (``margin`` times its height)
        with Rerun's vertical field of view."""
        centre = np.array([0.0, 0.0, 0.5 * (self.top + self.bottom)])
        half = 0.5 * (self.top - self.bottom) * margin
        distance = half / math.tan(FOV_Y / 2) + self.radius
        direction = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                              math.sin(elevation)])
        return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=centre + distance * direction,
                                 look_target=centre, eye_up=[0.0, 0.0, 1.0])


def reach(model, settings: RunSettings, z_eq: float, alpha_eq: float, k: float, delta: float, bob: float) -> Reach:
    """The span of the pendulum in the run of ``settings``: from the clamp's top down to the bob's
    equilibrium less the largest bounce its start's energy allows, ``A = sqrt(dz^2 + delta/k da^2)``
    for a start ``dz``, ``da`` from the equilibrium (all of the uncoupled energies in bouncing), less
    the bob's own size ``bob`` (its mesh's largest distance from its centre)."""
    from wilberviz.solver.pendulum.model import ALPHA, Z

    if settings.start == "unloaded":
        b0 = model.bob_coordinates(model.system.q0)
        dz, da = b0[Z] - z_eq, b0[ALPHA] - alpha_eq
    else:
        dz, da = -settings.displacement, settings.twist
    amplitude = math.sqrt(dz**2 + delta / k * da**2)
    top = float(model.Q0[-1, 2]) + 2 * CLAMP_HALF[2]
    radius = max(bob, model.params.spring.coil_radius + CLAMP_HALF[0])
    return Reach(top=max(top, z_eq + amplitude + bob), bottom=z_eq - amplitude - bob, radius=radius)


def blueprint(eye: rrb.EyeControls3D | None = None) -> rrb.Blueprint:
    """The 3D view (with ``eye``) beside the plots of displacement/twist, of the bouncing and twisting
    energy and of the energies."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="Wilberforce pendulum", eye_controls=eye),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/plots/motion", name=VIEWS[0]),
                rrb.TimeSeriesView(origin="/plots/exchange", name=VIEWS[1]),
                rrb.TimeSeriesView(origin="/plots/energy", name=VIEWS[2]),
                row_shares=[1, 1, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RrdLogger:
    """Writes frames of a run to ``path``; usable as ``on_frame`` of
    :func:`wilberviz.solver.studies.simulation.collect`.

    ``stiffness``: the loaded spring's :class:`~wilberviz.solver.pendulum.model.Tuning` (its k and
    delta give the bouncing and twisting energies); computed here if not given (the static equilibrium
    and four static solves, taken from the statics cache when they are there)."""

    def __init__(self, path: Path, model, settings: RunSettings, z_equilibrium: float, alpha_equilibrium: float = 0.0,
                 stiffness: Tuning | None = None):
        from wilberviz.solver.pendulum.model import tuning

        from .meshes import SpringSampler, bob_mesh

        self.path = Path(path)
        self.tuning = stiffness if stiffness is not None else tuning(model, model.static_equilibrium())
        self.k, self.delta = self.tuning.k, self.tuning.delta
        self.z_eq, self.alpha_eq = z_equilibrium, alpha_equilibrium
        self.mesh = bob_mesh(model.params.bob)
        bob = float(np.max(np.linalg.norm(self.mesh.vertices, axis=1)))
        self.reach = reach(model, settings, self.z_eq, self.alpha_eq, self.k, self.delta, bob)
        self.rec = rr.RecordingStream("wilberviz", recording_id=str(uuid.uuid4()))
        self.rec.save(self.path, default_blueprint=blueprint(self.reach.eye()))
        self.sampler = SpringSampler(model.mesh)
        self.radius = model.params.spring.wire_diameter / 2
        self.frames = 0
        self._static(model, settings)

    def _static(self, model, settings: RunSettings) -> None:
        from wilberviz.solver.studies.simulation import ENERGY_KEYS

        rec = self.rec
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        mesh = self.mesh
        rec.log("/world/bob/mesh", rr.Mesh3D(vertex_positions=mesh.vertices.astype(np.float32),
                                             triangle_indices=mesh.faces.astype(np.uint32),
                                             vertex_normals=mesh.vertex_normals.astype(np.float32),
                                             vertex_colors=mesh.visual.vertex_colors[:, :3]), static=True)
        top = model.Q0[-1, 0:3]
        rec.log("/world/clamp", rr.Boxes3D(centers=[[top[0], top[1], top[2] + CLAMP_HALF[2]]], half_sizes=[CLAMP_HALF],
                                           colors=[(90, 90, 100)], fill_mode="solid"), static=True)
        for name, unit in zip(MOTION, ("mm", "deg")):
            rec.log(f"/plots/motion/{name}", rr.SeriesLines(colors=[COLORS[name]], names=[f"{name} [{unit}]"],
                                                            widths=[2.0]), static=True)
        for name in EXCHANGE:
            rec.log(f"/plots/exchange/{name}", rr.SeriesLines(colors=[COLORS[name]], names=[f"{name} [mJ]"],
                                                              widths=[3.0]), static=True)
        for name in ENERGY_KEYS:
            rec.log(f"/plots/energy/{name}", rr.SeriesLines(names=[f"{name} [mJ]"]), static=True)
        rec.log("/plots/solver/newton_iterations", rr.SeriesLines(names=["Newton iterations"]), static=True)
        doc = {"parameters (SI)": model.params.to_dict(), "run": settings.__dict__,
               "loaded spring's stiffnesses": {"k [N/m]": self.k, "delta [N m/rad]": self.delta}}
        rec.log("/parameters", rr.TextDocument("```json\n" + json.dumps(doc, indent=2) + "\n```",
                                               media_type=rr.MediaType.MARKDOWN), static=True)

    def __call__(self, frame: Frame) -> None:
        from wilberviz.solver.studies.analysis import uncoupled_energies
        from wilberviz.solver.studies.simulation import ENERGY_KEYS

        from .meshes import quaternion_xyzw

        rec = self.rec
        rec.set_time("sim_time", duration=frame.t)
        r, _ = self.sampler(frame.spring)
        rec.log("/world/spring", rr.LineStrips3D([r.astype(np.float32)], radii=[self.radius], colors=[(70, 110, 200)]))
        x, y, z, a, b, g = frame.bob
        pose = rr.Transform3D(translation=[x, y, z], quaternion=rr.Quaternion(xyzw=quaternion_xyzw(a, b, g)))
        rec.log("/world/bob", pose)
        dz, da = z - self.z_eq, a - self.alpha_eq
        E = frame.energies
        rec.log("/plots/motion/displacement", rr.Scalars(dz * 1e3))
        rec.log("/plots/motion/twist", rr.Scalars(np.degrees(da)))
        for name, value in zip(EXCHANGE, uncoupled_energies(dz, da, self.k, self.delta, E["E_kin_trans"],
                                                             E["E_kin_rot"])):
            rec.log(f"/plots/exchange/{name}", rr.Scalars(value * 1e3))
        for name in ENERGY_KEYS:
            rec.log(f"/plots/energy/{name}", rr.Scalars(E[name] * 1e3))
        rec.log("/plots/solver/newton_iterations", rr.Scalars(float(frame.newton_iterations)))
        self.frames += 1

    def close(self) -> None:
        """Flush and close the file: it is complete and readable after this, also after Ctrl-C."""
        self.rec.flush()
        self.rec.disconnect()


def check_output(path: Path) -> str | None:
    """Why ``path`` cannot be written (one line), or None."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.suffix != ".rrd":
        return f"--out {path}: the file name must end in .rrd"
    if not parent.is_dir():
        return f"--out {path}: directory {str(parent)!r} does not exist"
    existed = path.exists()
    try:                                   # the only reliable test (root passes os.access everywhere)
        with open(path, "ab"):
            pass
    except OSError as exc:
        return f"--out {path}: cannot write there ({exc.strerror})"
    if not existed:
        path.unlink()
    return None


def rerun_executable() -> str | None:
    exe = shutil.which("rerun")
    if exe:
        return exe
    cand = Path(sys.executable).with_name("rerun")
    return str(cand) if cand.exists() else None


def check_recording(path: Path) -> str | None:
    """Why ``path`` is not a Rerun recording that the viewer can open (one line), or None: the file
    must begin with Rerun's header (``rerun rrd verify`` accepts any file without it)."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(RRD_MAGIC))
    except OSError as exc:
        return f"{path}: cannot read it ({exc.strerror})"
    if head != RRD_MAGIC:
        return (f"{path} is not a Rerun recording: an .rrd file begins with {RRD_MAGIC.decode()} "
                "(wilberviz record writes one)")
    return None


PORT_RANGE = (1, 65535)


def check_port(option: str, port: int) -> str | None:
    """Why ``port`` cannot be listened on at 127.0.0.1 (one line naming ``option``), or None."""
    lo, hi = PORT_RANGE
    if not lo <= port <= hi:
        return f"{option} {port} is out of range: must lie in [{lo}, {hi}]"
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)      # as Rust's listeners (Rerun's) do
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return f"{option} {port}: 127.0.0.1:{port} is busy; choose another"
            return f"{option} {port}: cannot listen on 127.0.0.1:{port} ({exc.strerror}); choose another"
    return None


def free_port(avoid: int | None = None) -> int:
    """A port that is free on 127.0.0.1 now (the system's choice), other than ``avoid``."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port != avoid:
            return port


def viewer_url(port: int, grpc_port: int) -> str:
    """The web viewer's page that opens the recording served by the gRPC proxy on ``grpc_port``."""
    return f"http://127.0.0.1:{port}/?url=" + quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def replay(path: Path, web: bool, port: int = 9090, grpc_port: int | None = None, ready_timeout: float = 60.0) -> int:
    """Open ``path`` in Rerun's viewer (native, or the web viewer on loopback); returns the exit code.

    The file and, with ``web``, the ports are checked first: a file that is not an .rrd, a port out
    of range or busy is one line on stderr and exit code 2, before any viewer starts. The web viewer
    serves its page on ``port`` and the recording from its gRPC proxy on ``grpc_port`` (a free one if
    None); the URL that opens the recording is printed once both listen. The viewer runs in its own
    process group, which Ctrl-C (or SIGTERM) stops as a whole.
    """
    def fail(message: str, code: int = 2) -> int:
        print(f"error: {message}", file=sys.stderr, flush=True)
        return code

    problem = check_recording(path)
    if problem:
        return fail(problem)
    exe = rerun_executable()
    if exe is None:
        return fail("the rerun executable is missing (it comes with rerun-sdk)")
    if web:
        problem = check_port("--port", port)
        if problem is None and grpc_port is not None:
            problem = (f"--grpc-port {grpc_port}: the same as --port; choose another" if grpc_port == port
                       else check_port("--grpc-port", grpc_port))
        if problem:
            return fail(problem)
        grpc = grpc_port if grpc_port is not None else free_port(avoid=port)
        # the recording goes in on stdin ("-"), and stdin stays open while the viewer serves: once the
        # source of a served file ends, Rerun 0.46's gRPC server spins a core polling it (busy loop in
        # re_grpc_server's receiver set); with an open source it sleeps
        cmd = [exe, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port", str(grpc), "-"]
    else:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
            return fail("no display for the native viewer; use --web to open it in a browser")
        cmd = [exe, str(path)]

    def on_term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    proc = subprocess.Popen(cmd, start_new_session=True, stdin=subprocess.PIPE if web else None)
    try:
        if web:
            threading.Thread(target=_feed, args=(path, proc.stdin), daemon=True).start()
            deadline = time.monotonic() + ready_timeout
            while not (_listening(grpc) and _listening(port)):
                if proc.poll() is not None:
                    return fail(f"Rerun's web viewer stopped before serving {path} (exit code {proc.returncode})",
                                proc.returncode or 1)
                if time.monotonic() > deadline:
                    _stop(proc)
                    return fail(f"Rerun's web viewer did not listen on ports {port} and {grpc} within "
                                f"{ready_timeout:.0f} s", 1)
                time.sleep(0.1)
            print(f"Rerun web viewer: {viewer_url(port, grpc)}  (Ctrl-C stops it)", flush=True)
        return proc.wait()
    except KeyboardInterrupt:
        _stop(proc)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        if proc.stdin is not None:
            try:
                proc.stdin.close()
            except OSError:
                pass


def _feed(path: Path, pipe) -> None:
    """Write the file into the viewer's stdin and leave the pipe open (see :func:`replay`)."""
    try:
        with open(path, "rb") as f:
            while chunk := f.read(1 << 20):
                pipe.write(chunk)
        pipe.flush()
    except (BrokenPipeError, ValueError, OSError):       # the viewer stopped
        pass


def _stop(proc: subprocess.Popen) -> None:
    """Stop the viewer's process group: SIGINT, then SIGKILL after 5 s."""
    try:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        proc.wait()
