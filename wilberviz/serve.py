"""``wilberviz serve``: the pendulum in a viser web viewer, for lectures.

The GUI is a short list of handles and callbacks; the physics runs in :mod:`wilberviz.live`'s worker
thread; a player thread advances the playback clock ~30 times a second and pushes the newest finished
frame to every browser tab (the spring's tube vertices and the bob's pose), plots ~5 times a second.
Every tab sees the same pendulum and the same controls (``server.gui`` is shared).
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
from datetime import datetime
from pathlib import Path

import numpy as np
import viser
import viser.uplot as vu

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.pendulum.params import ParameterError, Parameters
from wilberviz.solver.studies.simulation import Frame

from .live import DISPLACEMENT_RANGE, LiveError, LiveSession, LiveSettings, Statics
from .meshes import SpringSampler, Tube, bob_mesh, quaternion_xyzw

START_LABELS = {"pull down from equilibrium": "equilibrium", "release from unloaded spring (paper)": "unloaded"}
DETAIL = {"fine": (8, 12), "normal": (4, 8), "light (Wi-Fi)": (2, 6)}    # samples per element, tube sides
SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")
PLOT_WINDOW = 20.0          # [s] of simulated time in the live plots
FRAME_HZ, PLOT_HZ = 30.0, 5.0
DEBOUNCE = 0.25             # [s] a slider restarts the run once it has rested this long


class PortBusy(RuntimeError):
    pass


def check_port(host: str, port: int) -> None:
    """Raise :class:`PortBusy` if ``port`` is taken (viser would silently move to the next one)."""
    if port == 0:
        return
    s = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)     # as the server does: TIME_WAIT is not busy
    try:
        s.bind((host, port))
    except OSError as exc:
        raise PortBusy(f"--port {port}: port {port} on {host} is busy ({exc.strerror}); choose another") from None
    finally:
        s.close()


class History:
    """Sliding window of the plotted series (fixed memory: at most ``PLOT_WINDOW`` of frames)."""

    KEYS = ("t", "z_mm", "twist_deg", "E_kin_trans", "E_kin_rot", "dV")

    def __init__(self, fps: float):
        self.rows: deque = deque(maxlen=int(PLOT_WINDOW * fps) + 2)

    def add(self, frame: Frame, z_eq: float, alpha_eq: float, E_eq: dict) -> None:
        E = frame.energies
        dV = E["E_strain"] + E["E_grav"] - E_eq.get("E_strain", 0.0) - E_eq.get("E_grav", 0.0)
        self.rows.append((frame.t, (frame.bob[2] - z_eq) * 1e3, math.degrees(frame.bob[3] - alpha_eq),
                          E["E_kin_trans"], E["E_kin_rot"], dV))

    def columns(self) -> tuple[np.ndarray, ...]:
        a = np.array(self.rows, dtype=float).reshape(-1, len(self.KEYS))
        return tuple(a[:, i].copy() for i in range(a.shape[1]))

    def clear(self) -> None:
        self.rows.clear()


class App:
    """The server, its scene and controls, and the player thread."""

    def __init__(self, params: Parameters, host: str = "127.0.0.1", port: int = 8080, dt: float | None = None,
                 record_dir: Path = Path("."), log=print, statics: Statics | None = None):
        check_port(host, port)
        live = LiveSettings(eccentricity=params.bob.eccentricity, **({"dt": dt} if dt else {}))
        self.log = log
        self.record_dir = Path(record_dir)
        self.session = LiveSession(params, live, statics or Statics())
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self.shown: list[tuple[int, float]] = []     # (generation, t) of the last frames shown (tests)
        self.pushed = 0                              # frames pushed to the clients
        self.history = History(live.fps)
        self._pending: tuple[float, dict] | None = None
        self._reported: set[int] = set()
        self._recorder = None
        self._record_gen = -1
        self._stop = threading.Event()
        self._last_frame: Frame | None = None
        self._scene_lock = threading.Lock()
        self._bob_e = None
        self._initial = None               # (z - z_eq, alpha - alpha_eq) at t = 0 of the run shown
        self._crossing = None
        self._lumped_key = self._lumped_model = None
        self._build_scene()
        self._build_gui()
        self._player = threading.Thread(target=self._play, name="wilberviz-player", daemon=True)
        self._player.start()

    # -- scene -----------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc, p = self.server.scene, self.session.params
        self.top = top = np.array([0.0, 0.0, p.spring.height])
        sc.add_box("/clamp", color=(90, 90, 100), dimensions=(0.05, 0.05, 0.012), position=top + (0, 0, 0.006))
        sc.add_box("/clamp/rod", color=(70, 70, 80), dimensions=(0.008, 0.008, 0.08), position=(0, 0, 0.046))
        self.floor_z = -0.7
        sc.add_grid("/floor", width=0.8, height=0.8, cell_size=0.05, section_size=0.2, position=(0, 0, self.floor_z))
        self.bob_frame = sc.add_frame("/bob", show_axes=False)
        self.spring_handle = None
        self._rebuild_tube("normal")
        cam = self.server.initial_camera
        cam.position = (0.34, -0.44, -0.06)      # the whole pendulum, clamp to bob, at start
        cam.look_at = (0.0, 0.0, -0.17)
        cam.up = (0.0, 0.0, 1.0)

    def _rebuild_tube(self, detail: str) -> None:
        with self._scene_lock:          # the player must not push vertices of the old tube into the new one
            self._new_tube(detail)

    def _new_tube(self, detail: str) -> None:
        per_element, sides = DETAIL[detail]
        d = self.session.params.discretization
        self.sampler = SpringSampler(Mesh(d.elements, d.degree), per_element)
        self.tube = Tube(len(self.sampler.xi), sides)
        verts = np.zeros((self.tube.samples * sides, 3), np.float32)
        if self._last_frame is not None:
            verts = self._tube_vertices(self._last_frame)
        if self.spring_handle is not None:
            self.spring_handle.remove()
        self.spring_handle = self.server.scene.add_mesh_simple("/spring", verts, self.tube.faces,
                                                               color=(70, 110, 200), flat_shading=False)

    def _tube_vertices(self, frame: Frame) -> np.ndarray:
        r, d = self.sampler(frame.spring)
        radius = self.session.params.spring.wire_diameter / 2 * self.gui_thickness.value
        return self.tube.vertices(r, d, radius)

    def _set_bob_mesh(self, params: Parameters) -> None:
        e = params.bob.eccentricity
        if e == self._bob_e:
            return
        self._bob_e = e
        self.server.scene.add_mesh_trimesh("/bob/mesh", bob_mesh(params.bob, stripe=self.gui_stripe.value))

    # -- GUI -------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, p, live = self.server.gui, self.session.params, self.session.live
        lo, hi = p.bob.eccentricity_range
        self.e_range = (math.ceil(lo * 1e4) / 10, math.floor(hi * 1e4) / 10)      # [mm], 0.1 mm grid
        self.gui_readout = gui.add_markdown("Preparing the static equilibrium...")
        self.plot_motion = gui.add_uplot(
            data=(np.zeros(0),) * 3, title="displacement [mm] and twist [deg]", aspect=2.0,
            series=(vu.Series(label="t [s]"), vu.Series(label="displacement [mm]", stroke="#1f77b4", width=2),
                    vu.Series(label="twist [deg]", stroke="#d62728", width=2)),
            scales={"x": vu.Scale(time=False, auto=True), "y": vu.Scale(auto=True)})
        self.plot_energy = gui.add_uplot(
            data=(np.zeros(0),) * 6, title="energy [mJ]: bouncing and twisting, the bob's kinetic, potential",
            aspect=2.0,
            series=(vu.Series(label="t [s]"),
                    vu.Series(label="bouncing", stroke="#0b3d91", width=3),
                    vu.Series(label="twisting", stroke="#b30000", width=3),
                    vu.Series(label="bounce kinetic", stroke="#8fb8e8", width=1),
                    vu.Series(label="twist kinetic", stroke="#f0a0a0", width=1),
                    vu.Series(label="potential (strain + gravity)", stroke="#9a9a9a", width=1)),
            scales={"x": vu.Scale(time=False, auto=True), "y": vu.Scale(auto=True)})
        with gui.add_folder("Pendulum"):
            self.gui_e = gui.add_slider("Nut eccentricity [mm]", min=self.e_range[0], max=self.e_range[1], step=0.05,
                                        initial_value=round(p.bob.eccentricity * 1e3, 2),
                                        hint="Distance of each nut's centre from the cylinder's mantle")
            self.gui_start = gui.add_dropdown("Start", tuple(START_LABELS), initial_value="pull down from equilibrium")
            self.gui_disp = gui.add_slider("Pull down [mm]", min=DISPLACEMENT_RANGE[0] * 1e3, max=DISPLACEMENT_RANGE[1] * 1e3,
                                           step=1.0, initial_value=live.displacement * 1e3)
            self.gui_twist = gui.add_slider("Initial twist [deg]", min=-180.0, max=180.0, step=1.0, initial_value=0.0)
            self.gui_tune = gui.add_button("Tune nuts", disabled=True, hint="Set e so that bouncing and twisting "
                                           "have equal frequencies (computing the tuning...)")
        with gui.add_folder("Playback"):
            self.gui_play = gui.add_button("Pause")
            self.gui_restart = gui.add_button("Restart")
            self.gui_speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
        with gui.add_folder("Normal modes", expand_by_default=False):
            self.gui_modes_info = gui.add_markdown("Lumped 2-DOF model (Berg & Marshall) with the FE model's "
                                                   "stiffnesses: computing...")
            self.gui_mode_lo = gui.add_button("Launch lower mode", disabled=True)
            self.gui_mode_hi = gui.add_button("Launch upper mode", disabled=True)
            self.plot_lumped = gui.add_uplot(
                data=(np.zeros(0),) * 5, title="FE model (solid) and lumped model (dashed)", aspect=2.0,
                series=(vu.Series(label="t [s]"),
                        vu.Series(label="FE displacement [mm]", stroke="#1f77b4", width=2),
                        vu.Series(label="lumped", stroke="#1f77b4", width=1.5, dash=(6, 4)),
                        vu.Series(label="FE twist [deg]", stroke="#d62728", width=2),
                        vu.Series(label="lumped", stroke="#d62728", width=1.5, dash=(6, 4))),
                scales={"x": vu.Scale(time=False, auto=True), "y": vu.Scale(auto=True)})
            self.plot_crossing = gui.add_uplot(
                data=(np.zeros(0),) * 5, title="normal frequencies [Hz] against e [mm]: the avoided crossing",
                aspect=1.6,
                series=(vu.Series(label="e [mm]"), vu.Series(label="lower", stroke="#1f77b4", width=2),
                        vu.Series(label="upper", stroke="#d62728", width=2),
                        vu.Series(label="bounce alone", stroke="#7f7f7f", width=1, dash=(4, 4)),
                        vu.Series(label="twist alone", stroke="#bcbd22", width=1, dash=(4, 4))),
                scales={"x": vu.Scale(time=False, auto=True), "y": vu.Scale(auto=True)})
            self.gui_crossing_now = gui.add_markdown("")
        with gui.add_folder("View", expand_by_default=False):
            self.gui_thickness = gui.add_slider("Wire thickness (projector)", min=1.0, max=6.0, step=0.5, initial_value=1.0)
            self.gui_detail = gui.add_dropdown("Spring detail", tuple(DETAIL), initial_value="normal")
            self.gui_stripe = gui.add_checkbox("Twist marker (stripe)", True)
        with gui.add_folder("Record", expand_by_default=False):
            self.gui_record = gui.add_checkbox("Record to .rrd", False)
            self.gui_record_info = gui.add_markdown("Writes the run being shown to a Rerun file.")
        def later(**changes):
            self._pending = (time.monotonic(), {**(self._pending[1] if self._pending else {}), **changes})

        @self.gui_e.on_update
        def _(event) -> None:
            v = self._clamped(self.gui_e, self.e_range, "nut eccentricity", "mm", event)
            later(eccentricity=v * 1e-3)

        @self.gui_disp.on_update
        def _(event) -> None:
            v = self._clamped(self.gui_disp, (DISPLACEMENT_RANGE[0] * 1e3, DISPLACEMENT_RANGE[1] * 1e3), "pull down", "mm", event)
            later(displacement=v * 1e-3)

        @self.gui_twist.on_update
        def _(event) -> None:
            v = self._clamped(self.gui_twist, (-180.0, 180.0), "initial twist", "deg", event)
            later(twist=math.radians(v))

        @self.gui_start.on_update
        def _(event) -> None:
            later(start=START_LABELS[self.gui_start.value])
            self.gui_disp.disabled = self.gui_twist.disabled = START_LABELS[self.gui_start.value] == "unloaded"

        @self.gui_tune.on_click
        def _(event) -> None:
            tune = self.session.statics.cached_tuning(self.session.params)
            if tune is None or tune.eccentricity is None:
                self.notify("Tuning", "no nut position gives the tuning inertia", error=True)
                return
            self.gui_e.value = round(tune.eccentricity * 1e3, 2)
            self._pending = None
            self.restart(eccentricity=tune.eccentricity)

        self.gui_mode_lo.on_click(lambda event: self.launch_mode(0))
        self.gui_mode_hi.on_click(lambda event: self.launch_mode(1))

        @self.gui_play.on_click
        def _(event) -> None:
            self.session.playing = not self.session.playing
            self.gui_play.label = "Pause" if self.session.playing else "Play"

        @self.gui_restart.on_click
        def _(event) -> None:
            self._pending = None
            self.restart()

        @self.gui_speed.on_update
        def _(event) -> None:
            self.session.set_rate(float(self.gui_speed.value.rstrip("x")))

        @self.gui_detail.on_update
        def _(event) -> None:
            self._rebuild_tube(self.gui_detail.value)

        @self.gui_stripe.on_update
        def _(event) -> None:
            with self._scene_lock:
                self._bob_e = None
                self._set_bob_mesh(self.session.params)

        @self.gui_record.on_update
        def _(event) -> None:
            if self.gui_record.value:
                self.start_recording()
            else:
                self.stop_recording()

        self._tuning_thread = threading.Thread(target=self._compute_tuning, name="wilberviz-tuning", daemon=True)
        self._tuning_thread.start()

    def _clamped(self, handle, rng, name, unit, event) -> float:
        """The handle's value, clamped to ``rng`` with a visible message if it was outside."""
        v = float(handle.value)
        lo, hi = rng
        if not (lo <= v <= hi) or not math.isfinite(v):
            c = min(max(v, lo), hi) if math.isfinite(v) else lo
            self.notify("Out of range", f"{name} = {v:g} {unit} must lie in [{lo:g}, {hi:g}] {unit}: set to {c:g} {unit}",
                        error=True, client=getattr(event, "client", None))
            handle.value = c
            return c
        return v

    def _compute_tuning(self) -> None:
        from wilberviz.solver.pendulum.model import Pendulum
        try:
            tune = self.session.statics.tuning(Pendulum(self.session.params))
        except Exception as exc:          # the app keeps working without the button
            self.log(f"tuning failed: {exc}")
            return
        if tune.eccentricity is not None:
            self.gui_tune.disabled = False
            self.gui_tune.hint = f"Set e = {tune.eccentricity * 1e3:.2f} mm (I_zz = {tune.inertia_zz:.4e} kg m^2) and restart"
        self.gui_mode_lo.disabled = self.gui_mode_hi.disabled = False
        self._update_crossing()

    def launch_mode(self, which: int, amplitude: float = 0.02, max_twist: float = 0.6) -> int | None:
        """Restart released along normal mode ``which`` (0 lower, 1 upper) of the lumped model, pulled
        down by ``amplitude`` (less if the twist would exceed ``max_twist`` [rad]: a small-amplitude
        mode): the pendulum then bounces and twists without exchanging energy."""
        from wilberviz.solver.studies.tune import mode_start

        lumped = self._lumped()
        if lumped is None:
            self.notify("Normal modes", "the stiffnesses are still being computed; try again in a moment")
            return None
        disp, twist = mode_start(lumped, which, amplitude=amplitude, max_twist=max_twist)
        self.gui_start.value = "pull down from equilibrium"
        self.gui_disp.value, self.gui_twist.value = round(disp * 1e3, 1), round(math.degrees(twist), 1)
        self._pending = None
        return self.restart(start="equilibrium", displacement=disp, twist=twist)

    def _lumped(self, params: Parameters | None = None):
        """The lumped model of the current (or given) parameters, once the tuning is known."""
        from wilberviz.solver.studies.lumped import identify
        from wilberviz.solver.pendulum.model import Pendulum

        params = params or self.session.params
        tune = self.session.statics.cached_tuning(params)
        if tune is None:
            return None
        key = (params.bob.eccentricity, id(tune))
        if self._lumped_key != key:
            self._lumped_key, self._lumped_model = key, identify(Pendulum(params), tune)
        return self._lumped_model

    def _update_crossing(self) -> None:
        """The lumped model's normal and uncoupled frequencies over the screw, the current e marked."""
        from dataclasses import replace as dc_replace

        from wilberviz.solver.pendulum.bob import mass_properties

        L = self._lumped()
        if L is None:
            return
        p = self.session.params
        if getattr(self, "_crossing", None) is None:
            lo, hi = self.e_range
            es = np.arange(lo, hi + 1e-9, 0.25)
            I_bob = mass_properties(p.bob).Theta[2, 2]
            rows = []
            for e in es:
                I_e = mass_properties(p.with_values(bob={"eccentricity": e * 1e-3}).bob).Theta[2, 2]
                Le = dc_replace(L, I=L.I - I_bob + I_e)
                rows.append(Le.frequencies + Le.uncoupled_frequencies)
            self._crossing = (es, np.array(rows))
        es, f = self._crossing
        # uPlot draws no NaN gaps here, so the current e is a line of text under the plot
        self.plot_crossing.data = (es, f[:, 0], f[:, 1], f[:, 2], f[:, 3])
        fl, fh = L.frequencies
        self.gui_crossing_now.content = (f"**Now:** e = {p.bob.eccentricity * 1e3:.2f} mm, {fl:.4f} and {fh:.4f} Hz "
                                         f"(closest approach of the branches at e = {es[np.argmin(f[:, 1] - f[:, 0])]:.2f} mm)")
        self.gui_modes_info.content = (
            f"Lumped model at e = {p.bob.eccentricity * 1e3:.2f} mm: modes {fl:.4f} and {fh:.4f} Hz, beat "
            f"{L.beat_period:.1f} s, at most {100 * L.exchange_fraction:.0f} % of the energy moves into twisting. "
            "A launched mode bounces and twists without exchanging energy.")

    def notify(self, title: str, body: str, error: bool = False, client=None) -> None:
        self.log(f"{title}: {body}")
        for c in ([client] if client is not None else self.server.get_clients().values()):
            try:
                c.add_notification(title, body, auto_close_seconds=8.0, color="red" if error else "blue")
            except Exception:
                pass

    # -- runs ------------------------------------------------------------------------------------
    def restart(self, **changes) -> int | None:
        """Restart from a fresh run with ``changes`` (eccentricity [m], start, displacement [m], twist [rad])."""
        try:
            params, live = self.session.with_changes(**changes)
            gen = self.session.restart(params, live)
        except (ParameterError, LiveError) as exc:
            self.notify("Not restarted", str(exc), error=True)
            return None
        self.history.clear()
        self._initial = None
        self._update_crossing()
        self.log(f"restart {gen}: eccentricity {params.bob.eccentricity * 1e3:.2f} mm, start {live.start}, "
                 f"displacement {live.displacement * 1e3:g} mm, twist {math.degrees(live.twist):g} deg")
        if self._recorder is not None:
            self.stop_recording(quiet=True)
            self.start_recording()
        return gen

    def start_recording(self) -> Path | None:
        from .record import RrdLogger, check_output
        path = self.record_dir / f"wilberviz-{datetime.now():%Y%m%d-%H%M%S}-run{self.session.generation}.rrd"
        problem = check_output(path)
        w = self.session.worker
        if problem is None and w.model is None:
            problem = "the run is still being prepared; try again in a moment"
        if problem is not None:
            self.notify("Not recording", problem, error=True)
            self.gui_record.value = False
            return None
        self._recorder = RrdLogger(path, w.model, w.live.run_settings(), w.z_eq, w.alpha_eq)
        self._record_gen = w.generation
        self.gui_record_info.content = f"Recording to `{path.resolve()}`"
        self.notify("Recording", f"writing {path.resolve()}")
        return path

    def stop_recording(self, quiet: bool = False) -> Path | None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return None
        rec.close()
        msg = f"{rec.frames} frames in {rec.path.resolve()} (replay: `wilberviz replay {rec.path}`)"
        self.gui_record_info.content = "Saved " + msg
        if not quiet:
            self.notify("Recording saved", msg)
        return rec.path

    # -- the player ------------------------------------------------------------------------------
    def _play(self) -> None:
        last = time.monotonic()
        next_plot = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._tick(now - last, now >= next_plot)
            except Exception as exc:       # a broken frame must not stop the player
                self.log(f"player: {type(exc).__name__}: {exc}")
            if now >= next_plot:
                next_plot = now + 1.0 / PLOT_HZ
            last = now
            self._stop.wait(max(0.0, 1.0 / FRAME_HZ - (time.monotonic() - now)))

    def _tick(self, wall_dt: float, plots: bool) -> None:
        if self._pending is not None and time.monotonic() - self._pending[0] >= DEBOUNCE:
            changes = self._pending[1]
            self._pending = None
            self.restart(**changes)
        s = self.session
        gen, frames = s.advance(wall_dt)
        w = s.worker
        if w.status == "failed" and w.generation not in self._reported:
            self._reported.add(w.generation)
            self.notify("Simulation stopped", f"{w.error}. Showing the last good state; change a control or press "
                        "Restart", error=True)
        if frames and w.generation == gen:
            for f in frames:
                self.history.add(f, w.z_eq, w.alpha_eq, w.E_eq)
                if f.step == 0:
                    self._initial = (f.bob[2] - w.z_eq, f.bob[3] - w.alpha_eq)
                if self._recorder is not None and self._record_gen == gen:
                    self._recorder(f)
            f = frames[-1]
            self._show(f, s.params)
            self.shown.append((gen, f.t))
            self.pushed += 1
            del self.shown[:-1000]
        if plots:
            self._update_readouts(w)

    def _show(self, frame: Frame, params: Parameters) -> None:
        x, y, z, a, b, g = frame.bob
        qx, qy, qz, qw = quaternion_xyzw(a, b, g)
        with self._scene_lock:
            self._set_bob_mesh(params)
            self._last_frame = frame
            verts = self._tube_vertices(frame)
            with self.server.atomic():
                self.spring_handle.vertices = verts
                self.bob_frame.position = (x, y, z)
                self.bob_frame.wxyz = (qw, qx, qy, qz)
        self.server.flush()

    def _update_readouts(self, w) -> None:
        s, f = self.session, self._last_frame
        mp_I = None
        if w.model is not None:
            mp_I = w.model.mass_properties.Theta[2, 2]
        tune = s.statics.cached_tuning(s.params)
        lines = []
        if w.status == "preparing":
            lines.append("**Preparing** the run (static equilibrium)...")
        elif w.status == "failed":
            lines.append(f"**Stopped:** {w.error}")
        elif s.waiting:
            lines.append(f"*computing ahead: {w.realtime_factor:.2f}x real time (pause to bank up to "
                         f"{s.ahead:.0f} s of full-speed playback)*")
        elif w.status == "running":
            lines.append(f"*{s.buffered():.1f} s computed ahead*")
        if f is not None and w.status != "preparing":
            lines.append(f"t = {f.t:6.2f} s &nbsp; displacement = {(f.bob[2] - w.z_eq) * 1e3:+7.1f} mm &nbsp; "
                         f"twist = {math.degrees(f.bob[3] - w.alpha_eq):+7.1f} deg")
        lines.append(f"e = {s.params.bob.eccentricity * 1e3:.2f} mm &nbsp; I_zz = "
                     + (f"{mp_I:.4e}" if mp_I is not None else "...") + " kg m^2 &nbsp; tuning I_zz = "
                     + (f"{tune.inertia_zz:.4e} kg m^2 (e = {tune.eccentricity * 1e3:.2f} mm)" if tune and tune.eccentricity
                        else "computing..."))
        self.gui_readout.content = "\n\n".join(lines)
        cols = self.history.columns()
        if len(cols[0]):
            t = cols[0]
            self.plot_motion.data = (t, cols[1], cols[2])
            tune = s.statics.cached_tuning(s.params)
            if tune is not None:
                # the uncoupled oscillators' energies: m z'^2/2 + k z^2/2 and I alpha'^2/2 + delta alpha^2/2
                Eb = cols[3] + 0.5 * tune.k * (cols[1] * 1e-3) ** 2
                Et = cols[4] + 0.5 * tune.delta * np.radians(cols[2]) ** 2
            else:                                    # until the stiffnesses are known: kinetic parts only
                Eb, Et = cols[3], cols[4]
            self.plot_energy.data = (t,) + tuple(c * 1e3 for c in (Eb, Et, cols[3], cols[4], cols[5]))
            L = self._lumped()
            if L is not None and self._initial is not None:
                z_l, th_l = L.simulate(t, z0=self._initial[0], theta0=self._initial[1])
                self.plot_lumped.data = (t, cols[1], z_l * 1e3, cols[2], np.degrees(th_l))

    # -- lifetime --------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        """Stop the player, the worker, any recording and the server (its port is free afterwards)."""
        self._stop.set()
        self._player.join(5.0)
        self._tuning_thread.join(30.0)
        self.session.stop()
        self.stop_recording(quiet=True)
        self.server.stop()
