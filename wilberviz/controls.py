"""The GUI of ``wilberviz serve``: every handle in the order the panel shows it, and the callbacks.

``server.gui`` is shared, so every browser tab sees the same controls. A slider change is collected
by :class:`Debounce` and restarts the run once the slider has rested for ``DEBOUNCE`` seconds (the
player applies it); a value typed beyond a slider's range is clamped with a message. The callbacks only
set values or call the app's :class:`Actions`: the readouts and plots are written by
:mod:`wilberviz.readouts` from finished frames.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

import numpy as np
import viser
import viser.uplot as vu

from wilberviz.solver.pendulum.params import Parameters

from .live import DISPLACEMENT_RANGE, TWIST_RANGE, LiveSession, LiveSettings
from .scene import DETAIL, Scene

START_LABELS = {"pull down from equilibrium": "equilibrium", "release from unloaded spring (paper)": "unloaded"}
SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")
DEBOUNCE = 0.25             # [s] a slider restarts the run once it has rested this long


class Actions(Protocol):
    """What the controls ask of the app (:class:`wilberviz.serve.App`)."""

    def restart(self, **changes) -> int | None: ...
    def tune_nuts(self) -> int | None: ...
    def launch_mode(self, which: int) -> int | None: ...
    def start_recording(self): ...
    def stop_recording(self): ...
    def load_measurement(self, name: str, content: bytes, client=None) -> int | None: ...
    def clear_measurement(self) -> None: ...
    def notify(self, title: str, body: str, error: bool = False, client=None) -> None: ...


class Debounce:
    """Control changes (keyword arguments of :meth:`Actions.restart`) collected until they rest."""

    def __init__(self, wait: float = DEBOUNCE):
        self.wait = wait
        self._lock = threading.Lock()
        self._since = 0.0
        self._changes: dict | None = None

    def add(self, **changes) -> None:
        with self._lock:
            self._since = time.monotonic()
            self._changes = {**(self._changes or {}), **changes}

    def cancel(self) -> None:
        with self._lock:
            self._changes = None

    def due(self) -> dict | None:
        """The collected changes once they have rested ``wait`` seconds (then forgotten), else None."""
        with self._lock:
            if self._changes is None or time.monotonic() - self._since < self.wait:
                return None
            changes, self._changes = self._changes, None
            return changes


def _plot(gui, title: str, x_label: str, series: tuple, aspect: float = 2.0):
    """A uPlot of ``series`` against x, both axes auto-scaled, empty at first."""
    return gui.add_uplot(data=(np.zeros(0),) * (len(series) + 1), title=title, aspect=aspect,
                         series=(vu.Series(label=x_label),) + series,
                         scales={"x": vu.Scale(time=False, auto=True), "y": vu.Scale(auto=True)})


class Controls:
    """The handles (``gui_*`` inputs and readouts, ``plot_*`` plots) and their callbacks."""

    def __init__(self, server: viser.ViserServer, params: Parameters, live: LiveSettings, session: LiveSession,
                 scene: Scene, actions: Actions):
        self.session, self.scene, self.actions = session, scene, actions
        self.server = server
        self.pending = Debounce()
        gui = server.gui
        lo, hi = params.bob.eccentricity_range
        self.e_range = (math.ceil(lo * 1e4) / 10, math.floor(hi * 1e4) / 10)      # [mm], 0.1 mm grid
        self.disp_range = (DISPLACEMENT_RANGE[0] * 1e3, DISPLACEMENT_RANGE[1] * 1e3)        # [mm]
        self.twist_range = (math.degrees(TWIST_RANGE[0]), math.degrees(TWIST_RANGE[1]))    # [deg]

        self.gui_readout = gui.add_markdown("Preparing the static equilibrium...")
        self.plot_motion = _plot(gui, "displacement [mm] and twist [deg]", "t [s]", (
            vu.Series(label="displacement [mm]", stroke="#1f77b4", width=2),
            vu.Series(label="twist [deg]", stroke="#d62728", width=2)))
        self.plot_energy = _plot(gui, "energy [mJ]: bouncing and twisting, the bob's kinetic, potential", "t [s]", (
            vu.Series(label="bouncing", stroke="#0b3d91", width=3),
            vu.Series(label="twisting", stroke="#b30000", width=3),
            vu.Series(label="bounce kinetic", stroke="#8fb8e8", width=1),
            vu.Series(label="twist kinetic", stroke="#f0a0a0", width=1),
            vu.Series(label="potential (strain + gravity)", stroke="#9a9a9a", width=1)))
        with gui.add_folder("Pendulum"):
            self.gui_e = gui.add_slider("Nut eccentricity [mm]", min=self.e_range[0], max=self.e_range[1], step=0.05,
                                        initial_value=round(params.bob.eccentricity * 1e3, 2),
                                        hint="Distance of each nut's centre from the cylinder's mantle")
            self.gui_start = gui.add_dropdown("Start", tuple(START_LABELS), initial_value="pull down from equilibrium")
            self.gui_disp = gui.add_slider("Pull down [mm]", min=self.disp_range[0], max=self.disp_range[1],
                                           step=1.0, initial_value=live.displacement * 1e3)
            self.gui_twist = gui.add_slider("Initial twist [deg]", min=self.twist_range[0], max=self.twist_range[1],
                                            step=1.0, initial_value=0.0)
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
            self.plot_lumped = _plot(gui, "FE model (solid) and lumped model (dashed)", "t [s]", (
                vu.Series(label="FE displacement [mm]", stroke="#1f77b4", width=2),
                vu.Series(label="lumped", stroke="#1f77b4", width=1.5, dash=(6, 4)),
                vu.Series(label="FE twist [deg]", stroke="#d62728", width=2),
                vu.Series(label="lumped", stroke="#d62728", width=1.5, dash=(6, 4))))
            self.plot_crossing = _plot(gui, "normal frequencies [Hz] against e [mm]: the avoided crossing", "e [mm]", (
                vu.Series(label="lower", stroke="#1f77b4", width=2),
                vu.Series(label="upper", stroke="#d62728", width=2),
                vu.Series(label="bounce alone", stroke="#7f7f7f", width=1, dash=(4, 4)),
                vu.Series(label="twist alone", stroke="#bcbd22", width=1, dash=(4, 4))), aspect=1.6)
            self.gui_crossing_now = gui.add_markdown("")
        with gui.add_folder("Measurement", expand_by_default=False):
            self.gui_measure_info = gui.add_markdown(
                "A measured series drawn dashed over the live plots, the run restarted from its release: a CSV "
                "of t [s], z [m], theta [rad], or a phone's phyphox export (acceleration and gyroscope; CSV or "
                ".zip). `wilberviz fit` identifies it.")
            self.gui_measure_upload = gui.add_upload_button("Load measured CSV", icon=viser.Icon.UPLOAD,
                                                            mime_type=".csv,.txt,.zip")
            self.gui_measure_clear = gui.add_button("Clear measurement", disabled=True)
        with gui.add_folder("View", expand_by_default=False):
            self.gui_thickness = gui.add_slider("Wire thickness (projector)", min=1.0, max=6.0, step=0.5,
                                                initial_value=scene.thickness)
            self.gui_detail = gui.add_dropdown("Spring detail", tuple(DETAIL), initial_value=scene.detail)
            self.gui_stripe = gui.add_checkbox("Twist marker (stripe)", scene.stripe)
        with gui.add_folder("Record", expand_by_default=False):
            self.gui_record = gui.add_checkbox("Record to .rrd", False)
            self.gui_record_info = gui.add_markdown("Writes the run being shown to a Rerun file.")
        self._connect()

    def _connect(self) -> None:
        pending, session, scene, actions = self.pending, self.session, self.scene, self.actions

        @self.gui_e.on_update
        def _(event) -> None:
            pending.add(eccentricity=self.clamped(self.gui_e, self.e_range, "nut eccentricity", "mm", event) * 1e-3)

        @self.gui_disp.on_update
        def _(event) -> None:
            pending.add(displacement=self.clamped(self.gui_disp, self.disp_range, "pull down", "mm", event) * 1e-3)

        @self.gui_twist.on_update
        def _(event) -> None:
            deg = self.clamped(self.gui_twist, self.twist_range, "initial twist", "deg", event)
            pending.add(twist=math.radians(deg))

        @self.gui_start.on_update
        def _(event) -> None:
            start = START_LABELS[self.gui_start.value]
            pending.add(start=start)
            self.gui_disp.disabled = self.gui_twist.disabled = start == "unloaded"

        self.gui_tune.on_click(lambda event: actions.tune_nuts())
        self.gui_mode_lo.on_click(lambda event: actions.launch_mode(0))
        self.gui_mode_hi.on_click(lambda event: actions.launch_mode(1))

        @self.gui_play.on_click
        def _(event) -> None:
            session.playing = not session.playing
            self.gui_play.label = "Pause" if session.playing else "Play"

        @self.gui_restart.on_click
        def _(event) -> None:
            pending.cancel()
            actions.restart()

        self.gui_speed.on_update(lambda event: session.set_rate(float(self.gui_speed.value.rstrip("x"))))
        self.gui_thickness.on_update(lambda event: scene.set_thickness(self.gui_thickness.value))
        self.gui_detail.on_update(lambda event: scene.set_detail(self.gui_detail.value))
        self.gui_stripe.on_update(lambda event: scene.set_stripe(self.gui_stripe.value))

        @self.gui_measure_upload.on_upload
        def _(event) -> None:
            f = self.gui_measure_upload.value
            actions.load_measurement(f.name, f.content, client=getattr(event, "client", None))

        self.gui_measure_clear.on_click(lambda event: actions.clear_measurement())

        @self.gui_record.on_update
        def _(event) -> None:
            if self.gui_record.value:
                actions.start_recording()
            else:
                actions.stop_recording()

    def clamped(self, handle, rng: tuple[float, float], name: str, unit: str, event=None) -> float:
        """The handle's value, clamped to ``rng`` with a visible message if it was outside."""
        v = float(handle.value)
        lo, hi = rng
        if not (lo <= v <= hi) or not math.isfinite(v):
            c = min(max(v, lo), hi) if math.isfinite(v) else lo
            self.actions.notify("Out of range", f"{name} = {v:g} {unit} must lie in [{lo:g}, {hi:g}] {unit}: "
                                f"set to {c:g} {unit}", error=True, client=getattr(event, "client", None))
            handle.value = c
            return c
        return v

    def show_start(self, start: str, displacement: float, twist: float) -> None:
        """Set the Pendulum folder to a start chosen elsewhere (a launched mode), without a restart of
        its own: the caller restarts. ``displacement`` [m], ``twist`` [rad]."""
        self.gui_start.value = next(label for label, s in START_LABELS.items() if s == start)
        self.gui_disp.value, self.gui_twist.value = round(displacement * 1e3, 1), round(math.degrees(twist), 1)
        self.pending.cancel()
