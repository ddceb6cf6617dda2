"""Log a run to a Rerun ``.rrd`` file as it is computed, and replay files.

Layout on the timeline ``sim_time`` (seconds):

- ``/world/spring``: the centreline as a line strip with the wire's radius (renders as a tube)
- ``/world/bob``: the bob's pose (Transform3D per frame); ``/world/bob/mesh``: its mesh (static)
- ``/world/clamp``: the clamp block (static)
- ``/plots/motion/displacement`` [m] and ``/plots/motion/twist`` [rad]
- ``/plots/energy/<name>`` [J] for each energy; ``/plots/solver/newton_iterations``
- ``/parameters``: the model's parameters and the run's settings (static Markdown)
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from wilberviz.solver.studies.simulation import ENERGY_KEYS, Frame, RunSettings

from .meshes import SpringSampler, bob_mesh, quaternion_xyzw

MOTION = ("displacement", "twist")


def blueprint() -> rrb.Blueprint:
    """The 3D view beside the plots of displacement/twist and of the energies."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="Wilberforce pendulum"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/plots/motion", name="displacement [m] and twist [rad]"),
                rrb.TimeSeriesView(origin="/plots/energy", name="energies [J]"),
                row_shares=[1, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RrdLogger:
    """Writes frames of a run to ``path``; usable as ``on_frame`` of
    :func:`wilberviz.solver.studies.simulation.collect`."""

    def __init__(self, path: Path, model, settings: RunSettings, z_equilibrium: float, alpha_equilibrium: float = 0.0):
        self.path = Path(path)
        self.rec = rr.RecordingStream("wilberviz", recording_id=str(uuid.uuid4()))
        self.rec.save(self.path, default_blueprint=blueprint())
        self.sampler = SpringSampler(model.mesh)
        self.radius = model.params.spring.wire_diameter / 2
        self.z_eq, self.alpha_eq = z_equilibrium, alpha_equilibrium
        self.frames = 0
        self._static(model, settings)

    def _static(self, model, settings: RunSettings) -> None:
        rec = self.rec
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        mesh = bob_mesh(model.params.bob)
        rec.log("/world/bob/mesh", rr.Mesh3D(vertex_positions=mesh.vertices.astype(np.float32),
                                             triangle_indices=mesh.faces.astype(np.uint32),
                                             vertex_normals=mesh.vertex_normals.astype(np.float32),
                                             vertex_colors=mesh.visual.vertex_colors[:, :3]), static=True)
        top = model.Q0[-1, 0:3]
        rec.log("/world/clamp", rr.Boxes3D(centers=[[top[0], top[1], top[2] + 0.006]],
                                           half_sizes=[[0.012, 0.012, 0.006]],
                                           colors=[(90, 90, 100)], fill_mode="solid"), static=True)
        colors = {"displacement": (31, 119, 180), "twist": (214, 39, 40)}
        for name in MOTION:
            rec.log(f"/plots/motion/{name}", rr.SeriesLines(colors=[colors[name]], names=[name]), static=True)
        for name in ENERGY_KEYS:
            rec.log(f"/plots/energy/{name}", rr.SeriesLines(names=[name]), static=True)
        rec.log("/plots/solver/newton_iterations", rr.SeriesLines(names=["Newton iterations"]), static=True)
        doc = {"parameters (SI)": model.params.to_dict(), "run": settings.__dict__}
        rec.log("/parameters", rr.TextDocument("```json\n" + json.dumps(doc, indent=2) + "\n```",
                                               media_type=rr.MediaType.MARKDOWN), static=True)

    def __call__(self, frame: Frame) -> None:
        rec = self.rec
        rec.set_time("sim_time", duration=frame.t)
        r, _ = self.sampler(frame.spring)
        rec.log("/world/spring", rr.LineStrips3D([r.astype(np.float32)], radii=[self.radius], colors=[(70, 110, 200)]))
        x, y, z, a, b, g = frame.bob
        pose = rr.Transform3D(translation=[x, y, z], quaternion=rr.Quaternion(xyzw=quaternion_xyzw(a, b, g)))
        rec.log("/world/bob", pose)
        rec.log("/plots/motion/displacement", rr.Scalars(z - self.z_eq))
        rec.log("/plots/motion/twist", rr.Scalars(a - self.alpha_eq))
        for name in ENERGY_KEYS:
            rec.log(f"/plots/energy/{name}", rr.Scalars(frame.energies[name]))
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


def replay(path: Path, web: bool, port: int = 9090, grpc_port: int = 9877) -> int:
    """Open ``path`` in Rerun's viewer (native, or the web viewer on loopback); returns the exit code.

    The viewer runs in its own process group, which Ctrl-C (or SIGTERM) stops as a whole.
    """
    exe = rerun_executable()
    if exe is None:
        print("error: the rerun executable is missing (it comes with rerun-sdk)", file=sys.stderr)
        return 2
    if web:
        cmd = [exe, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port", str(grpc_port),
               str(path)]
        print(f"Rerun web viewer: http://127.0.0.1:{port}  (Ctrl-C stops it)", flush=True)
    else:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
            print("error: no display for the native viewer; use --web to open it in a browser", file=sys.stderr)
            return 2
        cmd = [exe, str(path)]
    proc = subprocess.Popen(cmd, start_new_session=True)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
