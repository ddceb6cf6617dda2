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
"""

from __future__ import annotations

import inspect
import math
import socket
import threading
from datetime import datetime
from pathlib import Path

import viser

from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import ParameterError, Parameters
from wilberviz.solver.studies.lumped import LumpedModel
from wilberviz.solver.studies.tune import mode_start

from .controls import Controls
from .live import DISPLACEMENT_RANGE, TWIST_RANGE, LiveError, LiveSession, LiveSettings, Statics
from .player import Player
from .presets import Scenes
from .readouts import Readouts
from .scene import Scene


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


class App:
    """The server with its scene, controls, readouts and player, around one :class:`LiveSession`.

    The GUI handles belong to the controls; ``app.gui_e``, ``app.plot_crossing``, ``app.e_range`` and
    the like are looked up there.
    """

    def __init__(self, params: Parameters, host: str = "127.0.0.1", port: int = 8080, dt: float | None = None,
                 record_dir: Path = Path("."), log=print, statics: Statics | None = None, cache=None,
                 preset=None):
        """``cache``: a :class:`~wilberviz.runcache.RunCache` (None: every run is computed); ``preset``: a
        :class:`~wilberviz.presets.Preset` to start with (once the tuning is known, if it needs it)."""
        check_port(host, port)
        live = LiveSettings(eccentricity=params.bob.eccentricity, **({"dt": dt} if dt else {}))
        self.log = log
        self.record_dir = Path(record_dir)
        self.scenes = Scenes(self)
        self.session = LiveSession(params, live, statics or Statics(), cache=cache)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self.scene = Scene(self.server, params)
        self.controls = Controls(self.server, params, live, self.session, self.scene, self)
        self.readouts = Readouts(self.controls, self.session)
        self.player = Player(self.session, self.scene, self.readouts, self.controls.pending, self.restart,
                             self.notify, lambda msg: self.log(msg))
        self._tuning_thread = threading.Thread(target=self._compute_tuning, name="wilberviz-tuning", daemon=True)
        self._tuning_thread.start()
        self.player.start()
        if preset is not None:
            self.apply_preset(preset)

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

    def _compute_tuning(self) -> None:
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
        shown = self.player.frame
        after = -math.inf if from_start or shown is None else shown.t - 1e-9
        # a model of its own: the worker steps w.model meanwhile, and the logger may solve statics on its model
        extra = {"stiffness": self.session.statics.cached_tuning(w.params)} if "stiffness" in inspect.signature(
            RrdLogger).parameters and self.session.statics.cached_tuning(w.params) is not None else {}
        logger = RrdLogger(path, Pendulum(w.params), w.live.run_settings(), w.z_eq, w.alpha_eq, **extra)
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
        """Stop the player, the worker, any recording and the server (its port is free afterwards)."""
        self.player.stop(5.0)
        self.controls.stop()
        self._tuning_thread.join(30.0)
        self.session.stop()
        self.stop_recording(quiet=True)
        self.server.stop()
