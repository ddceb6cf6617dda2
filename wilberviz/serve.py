"""``wilberviz serve``: the pendulum in a viser web viewer, for lectures.

The app is put together from small parts, one role each:

- :mod:`wilberviz.live`: the physics thread (one run computed ahead of playback) and the playback clock;
- :mod:`wilberviz.scene`: the 3D scene (spring tube, bob pose), drawn from finished frames;
- :mod:`wilberviz.controls`: the GUI handles and their callbacks;
- :mod:`wilberviz.readouts`: what the panel's text and plots show, the physics taken from ``solver/``;
- :mod:`wilberviz.player`: the thread that plays finished frames into the scene, the plots and a recording.

:class:`App` owns the server and these parts and does what the controls ask (restart, tune the nuts,
launch a normal mode, record, draw a measured series over the plots: :mod:`wilberviz.lab`). Every tab
sees the same pendulum and the same controls (``server.gui`` is shared).

**Many viewers.** A hall of phones opens a second URL, the viewers' server (the next port), which
streams what a browser can draw from little (:class:`~wilberviz.scene.ViewerScene`: the spring's
centreline and the bob's pose, ~60 kB/s at 30 frames a second) and a panel that only watches
(:class:`Mirror`: the lecturer's readout twice a second, the live plots once a second, thinned). The
lecturer's tab on the first URL is unchanged, and no viewer can move the lecture's pendulum.

**The view.** "Fit view" points every tab's camera (both servers) at the pendulum, clamp to the bob's
lowest point; "Projector layout" gives the tab that clicks it large fonts, the panel docked at a third
of its width and the readout in a window of its own that never scrolls away (:class:`Projector`).

**Cold start.** The scene draws the pendulum at rest at once (estimated), then the equilibrium as soon
as the worker has it (:meth:`App._show_equilibrium`); the tuning (four static solves) waits for the
run's first frame, so that it takes neither the worker's statics lock nor its CPU before the first motion.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import viser

from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import ParameterError, Parameters
from wilberviz.solver.studies.lumped import LumpedModel
from wilberviz.solver.studies.simulation import Frame
from wilberviz.solver.studies.tune import mode_start

from .allocator import limit_malloc_arenas, trim_malloc
from .controls import Controls
from .live import DISPLACEMENT_RANGE, TWIST_RANGE, LiveError, LiveSession, LiveSettings, Statics
from .player import Player
from .presets import Scenes
from .readouts import Readouts
from .scene import Scene, ViewerScene, fit_camera, view_span

VIEWER_PLOT_POINTS = 120      # a viewer's plots are thinned to this many points...
VIEWER_PLOT_PERIOD = 1.0      # [s] ... and written this often
MIRROR_PERIOD = 0.5           # [s] the viewers' and the projector's readout is copied this often
FIRST_FRAME_WAIT = 120.0      # [s] the tuning waits at most this long for the run's first frame
PROJECTOR_WIDTH = 0.36        # of the tab's width: the docked panel in the projector layout (plots > 1/3)
PROJECTOR_CSS = """<style>
:root { --mantine-scale: 1.35; }
.u-title { font-size: 22px !important; }
.u-legend { font-size: 17px !important; }
</style>"""
VIEW_BUTTONS = ("Fit view", "Projector layout")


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


TRIM_PERIOD = 60.0           # [s] freed heap memory is handed back to the system this often


def shown_host(host: str) -> str:
    """The address to print for ``host``: this machine's address on the network for 0.0.0.0 or ::
    (what the students' phones open), loopback if it has none."""
    if host not in ("0.0.0.0", "::"):
        return host
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))          # (UDP: no packet is sent) the interface of the default route
            return s.getsockname()[0]
    except OSError:
        return "127.0.0.1"


def thinned(data: tuple, n: int = VIEWER_PLOT_POINTS) -> tuple:
    """Every column of a plot's ``data`` at most ``n`` points, evenly picked, the first and last kept.

    >>> [c.tolist() for c in thinned((np.arange(10.0), np.arange(10.0) ** 2), 4)]
    [[0.0, 3.0, 6.0, 9.0], [0.0, 9.0, 36.0, 81.0]]
    """
    m = len(data[0])
    if m <= n:
        return data
    idx = np.unique(np.linspace(0, m - 1, n).round().astype(int))
    return tuple(np.asarray(c)[idx] for c in data)


class App:
    """The server with its scene, controls, readouts and player, around one :class:`LiveSession`, and
    the viewers' server (``viewers``: its port, default the next one; 0 a free one; None: none).

    The GUI handles belong to the controls; ``app.gui_e``, ``app.plot_crossing``, ``app.e_range`` and
    the like are looked up there.
    """

    def __init__(self, params: Parameters, host: str = "127.0.0.1", port: int = 8080, dt: float | None = None,
                 record_dir: Path = Path("."), log=print, statics: Statics | None = None, cache=None,
                 preset=None, viewers: int | None = -1, paused: bool = False):
        """``cache``: a :class:`~wilberviz.runcache.RunCache` (None: every run is computed); ``preset``: a
        :class:`~wilberviz.presets.Preset` to start with (once the tuning is known, if it needs it);
        ``paused``: playback starts paused at t = 0 (the solver computes ahead meanwhile)."""
        check_port(host, port)
        limit_malloc_arenas()                  # before the threads: the server's memory stays flat over restarts
        live = LiveSettings(eccentricity=params.bob.eccentricity, **({"dt": dt} if dt else {}))
        self.log = log
        self.record_dir = Path(record_dir)
        self.started = time.monotonic()
        self.scenes = Scenes(self)
        self.session = LiveSession(params, live, statics or Statics(), cache=cache)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self.viewer_server = self._viewer_server(host, self.port, viewers)
        viewer_scene = (ViewerScene(self.viewer_server, params, lecturer=self.server)
                        if self.viewer_server is not None else None)
        self.scene = Scene(self.server, params, viewers=viewer_scene)
        self.controls = Controls(self.server, params, live, self.session, self.scene, self)
        if paused:
            self.session.playing = False
            self.controls.gui_play.label = "Play"
        self.readouts = Readouts(self.controls, self.session)
        self.projector = Projector(self.controls)
        self.server.on_client_disconnect(lambda client: self.projector.forget(client.client_id))
        self._add_view_buttons()
        self.mirror = Mirror(self.viewer_server, self.controls, self.projector, self.fit_view)
        self.player = Player(self.session, self.scene, self.readouts, self.controls.pending, self.restart,
                             self.notify, lambda msg: self.log(msg))
        self._halt = threading.Event()
        self._equilibrium_thread = threading.Thread(target=self._show_equilibrium, name="wilberviz-equilibrium",
                                                    daemon=True)
        self._tuning_thread = threading.Thread(target=self._compute_tuning, name="wilberviz-tuning", daemon=True)
        self._equilibrium_thread.start()
        self._tuning_thread.start()
        self.player.start()
        self.mirror.start()
        if self.viewer_server is not None:
            self.log(f"viewers (a hall of phones: a light stream, watching only) at "
                     f"http://{shown_host(host)}:{self.viewer_port}")
        if preset is not None:
            self.apply_preset(preset)

    def _viewer_server(self, host: str, port: int, viewers: int | None) -> viser.ViserServer | None:
        """The viewers' server on port ``viewers`` (-1: the one after ``port``, or a free one if taken)."""
        if viewers is None:
            return None
        want = (port + 1 if port < 65535 else 0) if viewers == -1 else viewers
        try:
            check_port(host, want)
        except PortBusy:
            if viewers != -1:
                raise
            want = 0
        try:
            server = viser.ViserServer(host=host, port=want, verbose=False)
        except OSError as exc:                 # the lecture goes on without it
            self.log(f"no viewers' server: {exc}")
            return None
        server.gui.configure_theme(show_share_button=False)
        return server

    @property
    def viewer_port(self) -> int | None:
        return self.viewer_server.get_port() if self.viewer_server is not None else None

    def _add_view_buttons(self) -> None:
        """"Fit view" and "Projector layout", above the readout (one click away)."""
        order = self.controls.gui_readout.order - 0.5
        self.gui_view = self.server.gui.add_button_group("View", VIEW_BUTTONS, order=order)

        @self.gui_view.on_click
        def _(event) -> None:
            if self.gui_view.value == VIEW_BUTTONS[0]:
                self.fit_view()
            elif event.client is not None:
                self.projector.toggle(event.client)

    def __getattr__(self, name: str):
        controls = self.__dict__.get("controls")
        if controls is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(controls, name)

    @property
    def shown(self) -> list[tuple[int, float]]:
        """(generation, t) of the last frames shown."""
        return self.player.shown

    @property
    def pushed(self) -> int:
        """Frames pushed to the clients."""
        return self.player.pushed

    def notify(self, title: str, body: str, error: bool = False, client=None) -> None:
        """A notification in ``client``'s tab (every tab if None) and a line in the log."""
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
        self.player.new_run()
        self.readouts.show_modes()
        scene = self.scenes.restarted(bool(changes))
        self.log(f"restart {gen}: eccentricity {params.bob.eccentricity * 1e3:.2f} mm, start {live.start}, "
                 f"displacement {live.displacement * 1e3:g} mm, twist {math.degrees(live.twist):g} deg" + scene)
        if self.player.recording:
            self.stop_recording(quiet=True)
            self.start_recording()
        return gen

    def _lumped(self, params: Parameters | None = None) -> LumpedModel | None:
        """The lumped model of the current (or given) parameters, once the tuning is known."""
        return self.session.statics.lumped(params or self.session.params)

    def _show_equilibrium(self) -> None:
        """Draw the computed equilibrium once the worker has it (before the run's first frame)."""
        while not self._halt.is_set() and not self.scene.moving:
            w = self.session.worker
            if w.status == "failed":
                return
            if w.model is not None and w.E_eq:       # its equilibrium is in the statics: no solve here
                eq = self.session.statics.equilibrium(w.model)
                frame = Frame(-1, 0.0, w.model.bob_coordinates(eq.q), w.model.beam_coordinates(eq.q), {}, 0, 0.0,
                              w.z_eq)
                if self.scene.show_still(frame, w.params):
                    self.log(f"equilibrium shown {time.monotonic() - self.started:.1f} s after start")
                return
            self._halt.wait(0.05)

    def _compute_tuning(self) -> None:
        deadline = time.monotonic() + FIRST_FRAME_WAIT
        while (not self._halt.is_set() and not self.scene.moving and self.session.worker.status != "failed"
               and time.monotonic() < deadline):
            self._halt.wait(0.1)            # the run's first frame first: the tuning would hold the statics' lock
        if self._halt.is_set():
            return
        try:
            tune = self.session.statics.tuning(Pendulum(self.session.params))
        except Exception as exc:          # the app keeps working without the button
            self.log(f"tuning failed: {exc}")
            return
        c = self.controls
        if tune.eccentricity is not None:
            c.gui_tune.disabled = False
            c.gui_tune.hint = (f"Set e = {tune.eccentricity * 1e3:.2f} mm (I_zz = {tune.inertia_zz:.4e} kg m^2) "
                               "and restart")
        c.gui_mode_lo.disabled = c.gui_mode_hi.disabled = False
        self.readouts.show_modes()
        self.scenes.tuning_known()

    # -- scenes (wilberviz.presets.Scenes) -----------------------------------------------------------
    def apply_preset(self, preset) -> int | None:
        return self.scenes.apply(preset)

    def save_preset(self, client=None) -> Path | None:
        return self.scenes.save(client)

    def load_preset(self, name: str, content: bytes, client=None) -> int | None:
        return self.scenes.load(name, content, client)

    # -- the view --------------------------------------------------------------------------------
    def pendulum_span(self) -> tuple[float, float]:
        """(top, bottom) [m] of what "Fit view" frames: the clamp's top to the lowest point the bob reaches
        in the run being shown (its equilibrium estimated until the worker has it)."""
        w, live = self.session.worker, self.session.live
        return view_span(w.params, w.z_eq or None, live.start, live.displacement)

    def fit_view(self, clients=None) -> None:
        """Point the camera of every tab (of both servers), or of ``clients``, at the pendulum."""
        top, bottom = self.pendulum_span()
        if clients is None:
            servers = [s for s in (self.server, self.viewer_server) if s is not None]
            clients = [c for s in servers for c in s.get_clients().values()]
        for c in clients:
            try:
                with c.atomic():
                    fit_camera(c.camera, top, bottom)
            except Exception as exc:          # a tab that has just gone
                self.log(f"fit view: {type(exc).__name__}: {exc}")

    def tune_nuts(self) -> int | None:
        """Move the nuts to the tuning eccentricity (equal uncoupled frequencies) and restart."""
        tune = self.session.statics.cached_tuning(self.session.params)
        if tune is None or tune.eccentricity is None:
            self.notify("Tuning", "no nut position gives the tuning inertia", error=True)
            return None
        self.controls.pending.cancel()
        self.controls.e_field.show(tune.eccentricity * 1e3)
        return self.restart(eccentricity=tune.eccentricity)

    def launch_mode(self, which: int, amplitude: float = 0.02, max_twist: float = 0.6) -> int | None:
        """Restart released along normal mode ``which`` (0 lower, 1 upper) of the lumped model, pulled
        down by ``amplitude`` [m] (less if the twist would exceed ``max_twist`` [rad]: a small-amplitude
        mode): the pendulum then bounces and twists without exchanging energy."""
        lumped = self._lumped()
        if lumped is None:
            self.notify("Normal modes", "the stiffnesses are still being computed; try again in a moment")
            return None
        disp, twist = mode_start(lumped, which, amplitude=amplitude, max_twist=max_twist)
        self.controls.show_start("equilibrium", disp, twist)
        return self.restart(start="equilibrium", displacement=disp, twist=twist)

    # -- a measurement -------------------------------------------------------------------------
    def load_measurement(self, name: str, content: bytes, client=None) -> int | None:
        """Draw an uploaded measured series (:func:`wilberviz.lab.overlay_from_upload`) over the live
        plots and restart the run at rest from its release, on the same time axis. Bad data is a
        notification (the run goes on); a release beyond the app's start ranges is clamped and said."""
        from wilberviz.solver.studies.identification import IdentificationError

        from .lab import DataError, overlay_from_upload

        try:
            m = overlay_from_upload(name, content)
        except (DataError, IdentificationError) as exc:
            self.notify("Measurement not loaded", str(exc), error=True, client=client)
            return None
        disp = min(max(m.displacement, DISPLACEMENT_RANGE[0]), DISPLACEMENT_RANGE[1])
        twist = min(max(m.twist, TWIST_RANGE[0]), TWIST_RANGE[1])
        if (disp, twist) != (m.displacement, m.twist):
            self.notify("Measurement", f"its release ({m.displacement * 1e3:.1f} mm, {math.degrees(m.twist):.1f} deg) "
                        f"lies beyond the app's start: the run starts at {disp * 1e3:.1f} mm, "
                        f"{math.degrees(twist):.1f} deg", client=client)
        self.readouts.measurement = m
        c = self.controls
        c.gui_measure_info.content = m.summary()
        c.gui_measure_clear.disabled = False
        c.show_start("equilibrium", disp, twist)
        self.log(f"measurement {name}: release at t = {m.release_time:.2f} s, {m.displacement * 1e3:.1f} mm, "
                 f"{math.degrees(m.twist):.1f} deg")
        return self.restart(start="equilibrium", displacement=disp, twist=twist)

    def clear_measurement(self) -> None:
        self.readouts.measurement = None
        self.controls.gui_measure_clear.disabled = True
        self.controls.gui_measure_info.content = "No measurement loaded."

    # -- recording -------------------------------------------------------------------------------
    def start_recording(self) -> Path | None:
        """Record the run being shown to ``record_dir/wilberviz-<date>-run<N>.rrd`` as it plays."""
        from .record import RrdLogger, check_output  # rerun takes about a second to import: only when asked

        path = self.record_dir / f"wilberviz-{datetime.now():%Y%m%d-%H%M%S}-run{self.session.generation}.rrd"
        problem = check_output(path)
        w = self.session.worker
        if problem is None and w.model is None:
            problem = "the run is still being prepared; try again in a moment"
        if problem is not None:
            self.notify("Not recording", problem, error=True)
            self.controls.gui_record.value = False
            return None
        from_start = self.controls.gui_record_start.value and w.timeline.has_start     # (issue 17: the whole run)
        shown = self.player.frame if self.player.frame_generation == w.generation else None
        after = -math.inf if from_start or shown is None else shown.t - 1e-9
        # a model of its own: the worker steps w.model meanwhile, and the logger may solve statics on its model
        logger = RrdLogger(path, Pendulum(w.params), w.live.run_settings(), w.z_eq, w.alpha_eq,
                           stiffness=self.session.statics.cached_tuning(w.params))
        self.player.record(logger, w, after)
        self.controls.gui_record_info.content = (f"Recording to `{path.resolve()}`"
                                                 + (" from the start of the run" if from_start else ""))
        self.notify("Recording", f"writing {path.resolve()}")
        return path

    def stop_recording(self, quiet: bool = False) -> Path | None:
        rec = self.player.stop_recording()
        if rec is None:
            return None
        rec.close()
        msg = f"{rec.frames} frames in {rec.path.resolve()} (replay: `wilberviz replay {rec.path}`)"
        self.controls.gui_record_info.content = "Saved " + msg
        if not quiet:
            self.notify("Recording saved", msg)
        return rec.path

    # -- lifetime --------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        """Stop the player, the worker, any recording and the servers (their ports are free afterwards)."""
        self._halt.set()
        self.player.stop(5.0)
        self.mirror.stop(5.0)
        if self.scene.viewers is not None:
            self.scene.viewers.stop(5.0)
        self.controls.stop()
        self._equilibrium_thread.join(30.0)
        self._tuning_thread.join(30.0)
        self.session.stop()
        self.stop_recording(quiet=True)
        self.server.stop()
        if self.viewer_server is not None:
            self.viewer_server.stop()


class Projector:
    """The projector layout, per tab (``toggle``): fonts 1.35 times larger, the panel docked on the
    right at ``PROJECTOR_WIDTH`` of the tab's width (its plots a third of the screen), and the readout
    copied (by :class:`Mirror`) into a window of its own at the view's bottom left, which the panel's
    scrolling cannot take away."""

    def __init__(self, controls: Controls):
        self.controls = controls
        self._lock = threading.Lock()
        self.tabs: dict[int, tuple] = {}         # client id -> (client, style, panel, readout)

    def toggle(self, client) -> bool:
        """Switch ``client``'s tab to the projector layout or back; True if it is on now."""
        with self._lock:
            entry = self.tabs.pop(client.client_id, None)
        if entry is not None:
            _, style, panel, _ = entry
            with client.atomic():
                style.remove()
                panel.remove()
                client.gui.main_panel.float()
                client.gui.main_panel.set_width(320)
            return False
        width = client.camera.image_width or 1920
        with client.atomic():
            style = client.gui.add_html(PROJECTOR_CSS)
            main = client.gui.main_panel
            main.dock_right()
            main.set_width(max(480, round(PROJECTOR_WIDTH * width)))
            panel = client.gui.add_panel()
            with panel.add_tab("Now"):
                readout = client.gui.add_markdown(self.controls.gui_readout.content)
            panel.float(x=12, y=-12, width=max(420, round(0.3 * width)))      # the view's bottom left
        with self._lock:
            self.tabs[client.client_id] = (client, style, panel, readout)
        return True

    def readouts(self) -> list:
        """The readout copies of the tabs in the projector layout (those still connected)."""
        with self._lock:
            return [r for _c, _s, _p, r in self.tabs.values()]

    def forget(self, client_id: int) -> None:
        with self._lock:
            self.tabs.pop(client_id, None)


class Mirror(threading.Thread):
    """Copies what the viewers' panel and the projector's readout show from the lecturer's handles
    (finished values only): the readout every ``MIRROR_PERIOD`` seconds, the live plots, thinned to
    ``VIEWER_PLOT_POINTS``, every ``VIEWER_PLOT_PERIOD``. The viewers' panel has a "Fit view" of its own
    (for the tab that clicks it) and nothing that changes the run. Every ``TRIM_PERIOD`` it also hands
    freed heap memory back to the system (:func:`trim_malloc`)."""

    def __init__(self, server: viser.ViserServer | None, controls: Controls, projector: Projector, fit_view):
        super().__init__(name="wilberviz-mirror", daemon=True)
        self.server, self.controls, self.projector = server, controls, projector
        self._halt = threading.Event()
        self.plots: list[tuple[object, object]] = []     # (the lecturer's plot, the viewers' copy)
        self.readout = None
        if server is None:
            return
        gui = server.gui
        gui.add_markdown("**Wilberforce pendulum**: the lecture's run as it plays (this page watches; the "
                         "lecturer's page has the controls). Drag to turn the view.")
        self.readout = gui.add_markdown(controls.gui_readout.content)
        fit = gui.add_button("Fit view")
        fit.on_click(lambda event: event.client is not None and fit_view([event.client]))
        for src in (controls.plot_motion, controls.plot_energy):
            copy = gui.add_uplot(data=thinned(src.data), series=src.series, title=src.title, scales=src.scales,
                                 aspect=src.aspect)
            self.plots.append((src, copy))

    def run(self) -> None:
        next_plot, next_trim = 0.0, time.monotonic() + TRIM_PERIOD
        while not self._halt.wait(MIRROR_PERIOD):
            try:
                self.tick(plots=time.monotonic() >= next_plot)
            except Exception as exc:            # a mirror must not stop: the next tick tries again
                print(f"mirror: {type(exc).__name__}: {exc}")
            if time.monotonic() >= next_plot:
                next_plot = time.monotonic() + VIEWER_PLOT_PERIOD
            if time.monotonic() >= next_trim:  # (the runs before a restart are freed by then)
                trim_malloc()
                next_trim = time.monotonic() + TRIM_PERIOD

    def tick(self, plots: bool = True) -> None:
        text = self.controls.gui_readout.content
        for r in self.projector.readouts():
            if r.content != text:
                try:
                    r.content = text
                except Exception:            # the tab has gone: forget it
                    pass
        if self.server is None:
            return
        with self.server.atomic():
            if self.readout.content != text:
                self.readout.content = text
            if plots:
                for src, copy in self.plots:
                    data, series = src.data, src.series
                    if len(series) != len(data):        # (between a series' and its data's assignment)
                        continue
                    if copy.series != series:
                        copy.series = series
                    if copy.scales != src.scales:          # (a displacement plot's symmetric y range)
                        copy.scales = src.scales
                    copy.data = thinned(data)
        self.server.flush()

    def stop(self, timeout: float = 5.0) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout)
