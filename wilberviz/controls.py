"""The GUI of ``wilberviz serve``: every handle in the order the panel shows it, and the callbacks.

``server.gui`` is shared, so every browser tab sees the same controls. Each number of the panel is a
:class:`NumberField`: a text box the server reads (what was typed, ``1e-3`` included) above a slider to
drag. A value beyond its range is clamped with a message naming the parameter and the range, text that
is no number is replaced by the model's value with a message, and a disabled field takes no input.
A change is collected by :class:`Debounce` and restarts the run once the control has rested (longer
for a client that sends its updates slowly, so that one drag is one restart; the player applies it).
The callbacks only set values or call the app's :class:`Actions`: the readouts and plots are written by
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
from .presets import BY_LABEL, PRESETS
from .scene import DETAIL, Scene

START_LABELS = {"pull down from equilibrium": "equilibrium", "release from unloaded spring (paper)": "unloaded"}
SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")
CUSTOM_SCENE = "custom (the Pendulum folder)"
FRAME_BUTTONS = ("|< start", "< frame", "frame >")
PLOT_WINDOW_LABELS = ("20 s", "60 s", "120 s")       # readouts.PLOT_WINDOWS
DEBOUNCE = 0.5              # [s] a control restarts the run once it has rested this long (at least)
MAX_REST = 2.0              # [s] ... and at most this long, however slowly its client sends
REST_PER_GAP = 3.0          # a drag has settled after this many of its client's longest update intervals
TEXT_REST = 0.8             # [s] a typed number is read once its box has rested this long
# viser 1.1.1's slider draws a number box of its own that drops an exponent ("1e9" becomes 19), keeps a
# blank box blank, rounds to the slider's step and stays editable when the slider is disabled: it is
# hidden, and each slider has a text box above it that the server reads (NumberField)
HIDE_SLIDER_BOXES = "<style>.mantine-Slider-root + .mantine-NumberInput-root { display: none !important; }</style>"


class Actions(Protocol):
    """What the controls ask of the app (:class:`wilberviz.serve.App`)."""

    def restart(self, **changes) -> int | None: ...
    def tune_nuts(self) -> int | None: ...
    def launch_mode(self, which: int) -> int | None: ...
    def start_recording(self): ...
    def stop_recording(self): ...
    def load_measurement(self, name: str, content: bytes, client=None) -> int | None: ...
    def clear_measurement(self) -> None: ...
    def apply_preset(self, preset) -> int | None: ...
    def save_preset(self, client=None): ...
    def load_preset(self, name: str, content: bytes, client=None) -> int | None: ...
    def notify(self, title: str, body: str, error: bool = False, client=None) -> None: ...


class Debounce:
    """Control changes (keyword arguments of :meth:`Actions.restart`) collected until they rest.

    They rest once no change has come for ``wait`` seconds, or for ``REST_PER_GAP`` times the longest
    interval between consecutive updates of the client that sent them (at most ``max_wait``): a slow
    client's drag arrives as updates a few tenths of a second apart, and is still one restart.
    ``clock``: the seconds it measures rest in (a test's own clock: no wall time involved)."""

    def __init__(self, wait: float = DEBOUNCE, max_wait: float = MAX_REST, clock=time.monotonic):
        self.wait, self.max_wait, self._clock = wait, max_wait, clock
        self._lock = threading.Lock()
        self._since = 0.0
        self._rest = wait
        self._changes: dict | None = None
        self._last: dict = {}           # client id -> time of its last update
        self._gap: dict = {}            # client id -> its longest recent interval between updates [s]

    def add(self, client=None, **changes) -> None:
        """Collect ``changes`` from ``client`` (an id; None for the server's own changes)."""
        now = self._clock()
        with self._lock:
            prev = self._last.get(client)
            if prev is not None and now - prev < self.max_wait:
                # updates this close belong to one drag: remember how slowly this client sends them
                self._gap[client] = max(now - prev, 0.7 * self._gap.get(client, 0.0))
            self._last[client] = now
            rest = min(max(self.wait, REST_PER_GAP * self._gap.get(client, 0.0)), self.max_wait)
            self._rest = max(rest, self._rest) if self._changes is not None else rest
            self._since = now
            self._changes = {**(self._changes or {}), **changes}

    def cancel(self) -> None:
        with self._lock:
            self._changes = None

    def due(self) -> dict | None:
        """The collected changes once they have rested (then forgotten), else None."""
        with self._lock:
            if self._changes is None or self._clock() - self._since < self._rest:
                return None
            changes, self._changes = self._changes, None
            return changes


def _client_id(event) -> int | None:
    return getattr(event, "client_id", None)


def format_number(v: float, digits: int = 4) -> str:
    """``v`` with up to ``digits`` decimals, trailing zeros dropped (3.258312 -> '3.2583', 30.0 -> '30').

    >>> format_number(3.258312), format_number(30.0), format_number(-0.00001), format_number(-34.5)
    ('3.2583', '30', '0', '-34.5')
    """
    text = f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


class NumberField:
    """One number of the panel in its display unit (mm, deg): a text box labelled ``label`` that the
    server reads, and a slider under it to drag. ``value`` is the model's value; ``on_change(value,
    client)`` is called for a new one (not for :meth:`show`). Typed text is read once the box has
    rested ``TEXT_REST`` seconds: a number beyond ``rng`` is clamped and ``notify`` says so with the
    parameter ``name`` and its range, text that is no number is replaced by the model's value (with a
    message). While ``disabled``, neither control takes input (a stale tab's update is undone)."""

    def __init__(self, gui, label: str, name: str, unit: str, rng: tuple[float, float], step: float,
                 initial: float, notify, on_change, hint: str | None = None, digits: int = 4):
        self.name, self.unit, self.range, self.digits = name, unit, rng, digits
        self.notify, self.on_change = notify, on_change
        self.value = float(initial)
        self._lock = threading.RLock()
        self._timer: threading.Timer | None = None
        self._input_at = -math.inf          # time.monotonic() of the last input from a tab
        self._disabled = False
        self._slider_digits = max(1, -math.floor(math.log10(step)))     # step 1 -> 0.1, 0.05 -> 0.01
        self._text_echo = format_number(self.value, digits)
        self._step = step
        self.text = gui.add_text(label, initial_value=self._text_echo,
                                 hint=(hint + " " if hint else "") + f"Type a number in {unit} (e.g. 12.5 or 1e-3): "
                                 f"[{rng[0]:g}, {rng[1]:g}] {unit}")
        lo, hi = self.grid_range()
        self.slider = gui.add_slider("", min=lo, max=hi, step=step, initial_value=self._slider_value(initial))
        self._slider_echo = self.slider.value
        self.slider.on_update(self._slid)
        self.text.on_update(self._typed)

    def grid_range(self) -> tuple[float, float]:
        """The range on the slider's grid of ``step``, within the typed range (its ends rounded inwards:
        the screw's 2.9625..30.0375 mm is 3..30 mm on a 0.05 mm slider; the box takes the exact ends).

        >>> f = NumberField.__new__(NumberField); f.range, f._step = (2.9625, 30.0375), 0.05; f.grid_range()
        (3.0, 30.0)
        """
        (lo, hi), step = self.range, self._step
        a, b = math.ceil(lo / step - 1e-9) * step, math.floor(hi / step + 1e-9) * step
        return (round(a, 12), round(b, 12)) if a <= b else (lo, hi)

    def _slider_value(self, v: float) -> float:
        lo, hi = self.grid_range()
        return min(max(round(v, self._slider_digits), lo), hi)

    # -- showing a value -------------------------------------------------------------------------
    def _push(self, v: float, slider: bool = True) -> None:
        """Show the model's value ``v`` in the text box (and on the slider) without a change of its own."""
        self._text_echo = format_number(v, self.digits)
        self.text.value = self._text_echo
        if slider:
            self._slider_echo = self._slider_value(v)
            self.slider.value = self._slider_echo

    def show(self, v: float) -> None:
        """Set the model's value to ``v`` (chosen elsewhere: a launched mode, the tuning), no callback."""
        with self._lock:
            self._cancel_timer()
            self.value = float(v)
            self._push(self.value)

    def idle(self, seconds: float) -> bool:
        """No input from a tab for ``seconds`` and no typed text waiting to be read."""
        return self._timer is None and time.monotonic() - self._input_at >= seconds

    def set_range(self, lo: float, hi: float) -> None:
        """A new range (the slider's too), for a number whose valid values grow (the timeline's time)."""
        with self._lock:
            if (lo, hi) == self.range:
                return
            self.range = (lo, hi)
            a, b = self.grid_range()
            self.slider.min, self.slider.max = a, max(b, a + 1e-9)

    @property
    def disabled(self) -> bool:
        return self._disabled

    @disabled.setter
    def disabled(self, on: bool) -> None:
        with self._lock:
            self._disabled = bool(on)
            self.slider.disabled = self.text.disabled = self._disabled
            if self._disabled:
                self._cancel_timer()
                self._push(self.value)

    # -- input -----------------------------------------------------------------------------------
    def _slid(self, event) -> None:
        with self._lock:
            v = float(self.slider.value)
            if v == self._slider_echo:
                return                                   # our own assignment coming back
            if self._disabled:
                self._push(self.value)
                return
            self._input_at = time.monotonic()
            self._slider_echo = v
            self._apply(v, _client_id(event), event)

    def _typed(self, event) -> None:
        with self._lock:
            if self.text.value == self._text_echo:
                return
            if self._disabled:
                self._push(self.value, slider=False)
                return
            self._input_at = time.monotonic()
            self._cancel_timer()
            self._timer = threading.Timer(TEXT_REST, self._read_text, args=(event,))
            self._timer.daemon = True
            self._timer.start()

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _read_text(self, event) -> None:
        with self._lock:
            self._timer = None
            text = self.text.value
            if text == self._text_echo or self._disabled:
                return
            try:
                v = float(text.strip().replace(",", "."))
            except ValueError:
                v = math.nan
            if math.isnan(v):
                self.notify("Not a number", f"{self.name}: {text.strip()!r} is not a number; kept "
                            f"{format_number(self.value, self.digits)} {self.unit}", error=True,
                            client=getattr(event, "client", None))
                self._push(self.value, slider=False)
                return
            self._apply(v, _client_id(event), event)

    def _apply(self, v: float, client, event) -> None:
        lo, hi = self.range
        c = min(max(v, lo), hi)
        if c != v:
            self.notify("Out of range", f"{self.name} = {v:g} {self.unit} must lie in [{lo:g}, {hi:g}] {self.unit}: "
                        f"set to {c:g} {self.unit}", error=True, client=getattr(event, "client", None))
        slider_moved = self._slider_echo != self._slider_value(c)
        self.value = c
        self._push(c, slider=slider_moved)
        self.on_change(c, client)


# the playhead in a time plot: a series on a scale of its own whose fixed range lies between its two
# values, 0 before the clock and 1 from it (readouts.with_cursor), so that only its jump, a vertical line
# at the clock, is drawn
PLAYHEAD = vu.Series(label="playhead", stroke="#333333", width=1.5, scale="playhead")
PLAYHEAD_SCALE = vu.Scale(auto=False, range=(0.2, 0.8))


def _plot(gui, title: str, x_label: str, series: tuple, aspect: float = 2.0, playhead: bool | str = True):
    """A uPlot of ``series`` against x (and the playhead's line, labelled ``playhead`` if a text), both
    axes auto-scaled, one point at the origin until data come.

    Never zero points: viser 1.1.1's plot keeps its x range relative to the data's extent, and from an
    empty first data set (extent +-inf) that range becomes NaN for good; the tab then draws axes only,
    with no x ticks, until it is reloaded."""
    extra = ((PLAYHEAD if playhead is True else {**PLAYHEAD, "label": playhead}),) if playhead else ()
    scales = {"x": vu.Scale(time=False, auto=True), "y": vu.Scale(auto=True)}
    if playhead:
        scales["playhead"] = PLAYHEAD_SCALE
    return gui.add_uplot(data=(np.zeros(1),) * (len(series) + len(extra) + 1), title=title, aspect=aspect,
                         series=(vu.Series(label=x_label),) + series + extra, scales=scales)


def phase_scales(z_mm: float, twist_deg: float) -> dict:
    """The phase portrait's scales: both fixed, [-z_mm, z_mm] and [-twist_deg, twist_deg]. uPlot draws
    a series only between the data indices nearest its x range's ends (found by bisection, which
    assumes sorted x): with a range wider than the data on both sides they are the first and the last,
    and the curve is drawn whole, in time order, however its x (the displacement) runs."""
    return {"x": vu.Scale(time=False, auto=False, range=(-z_mm, z_mm)),
            "y": vu.Scale(auto=False, range=(-twist_deg, twist_deg))}


class Controls:
    """The handles (``gui_*`` inputs and readouts, ``plot_*`` plots) and their callbacks."""

    def __init__(self, server: viser.ViserServer, params: Parameters, live: LiveSettings, session: LiveSession,
                 scene: Scene, actions: Actions):
        self.session, self.scene, self.actions = session, scene, actions
        self.server = server
        self.pending = Debounce()
        self._scene_echo = CUSTOM_SCENE
        self._phase_lock = threading.Lock()
        gui = server.gui
        lo, hi = params.bob.eccentricity_range
        self.e_range = (lo * 1e3, hi * 1e3)           # [mm], the screw's (the CLI's); the slider on its grid
        self.disp_range = (DISPLACEMENT_RANGE[0] * 1e3, DISPLACEMENT_RANGE[1] * 1e3)        # [mm]
        self.twist_range = (math.degrees(TWIST_RANGE[0]), math.degrees(TWIST_RANGE[1]))    # [deg]

        gui.add_html(HIDE_SLIDER_BOXES)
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
        notify = actions.notify
        with gui.add_folder("Scenes"):
            self.gui_scene = gui.add_dropdown("Scene", (CUSTOM_SCENE,) + tuple(p.label for p in PRESETS),
                                              initial_value=CUSTOM_SCENE,
                                              hint="One click: the nuts and the start of a lecture scene, restarted")
            self.gui_scene_info = gui.add_markdown("Choose a scene, or set the Pendulum folder yourself.")
            self.gui_preset_save = gui.add_button("Save settings as preset", icon=viser.Icon.DOWNLOAD,
                                                  hint="A .toml file of the nuts and the start (serve --preset FILE)")
            self.gui_preset_load = gui.add_upload_button("Load preset (.toml)", icon=viser.Icon.UPLOAD,
                                                         mime_type=".toml,.txt")
        with gui.add_folder("Pendulum"):
            self.e_field = NumberField(
                gui, "Nut eccentricity [mm]", "nut eccentricity", "mm", self.e_range, 0.05,
                params.bob.eccentricity * 1e3, notify,
                lambda v, client: self.pending.add(client, eccentricity=v * 1e-3),
                hint="Distance of each nut's centre from the cylinder's mantle.")
            self.gui_start = gui.add_dropdown("Start", tuple(START_LABELS), initial_value="pull down from equilibrium")
            self.disp_field = NumberField(
                gui, "Pull down [mm]", "pull down", "mm", self.disp_range, 1.0, live.displacement * 1e3,
                notify, lambda v, client: self.pending.add(client, displacement=v * 1e-3))
            self.twist_field = NumberField(
                gui, "Initial twist [deg]", "initial twist", "deg", self.twist_range, 1.0, math.degrees(live.twist),
                notify, lambda v, client: self.pending.add(client, twist=math.radians(v)))
        self.gui_tune = gui.add_button("Tune nuts", disabled=True, hint="Set e so that bouncing and twisting "
                                           "have equal frequencies (computing the tuning...)")
        with gui.add_folder("Playback"):
            self.gui_play = gui.add_button("Pause")
            self.gui_restart = gui.add_button("Restart")
            self.gui_speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
            self.time_field = NumberField(
                gui, "Time [s]", "time", "s", (0.0, 1.0), 0.01, 0.0, notify,
                lambda v, client: session.seek(v),
                hint="The playback clock: drag or type to go back to any moment computed (at least the last "
                     "120 s are kept).", digits=3)
            self.gui_frame = gui.add_button_group("Frame", FRAME_BUTTONS)
            self.gui_window = gui.add_dropdown("Plot window", PLOT_WINDOW_LABELS, initial_value=PLOT_WINDOW_LABELS[0])
        with gui.add_folder("Normal modes", expand_by_default=False):
            self.gui_modes_info = gui.add_markdown("Lumped 2-DOF model (Berg & Marshall) with the FE model's "
                                                   "stiffnesses: computing...")
            self.gui_mode_lo = gui.add_button("Launch lower mode", disabled=True)
            self.gui_mode_hi = gui.add_button("Launch upper mode", disabled=True)
            # the lumped curves dark, dashed and drawn last, over the FE model's wide light ones
            self.plot_lumped = _plot(gui, "FE model (wide, light) and lumped model (dashed, dark)", "t [s]", (
                vu.Series(label="FE displacement [mm]", stroke="#9ecae1", width=4),
                vu.Series(label="FE twist [deg]", stroke="#f4a6a6", width=4),
                vu.Series(label="bounce (lumped) [mm]", stroke="#08306b", width=1.5, dash=(7, 4)),
                vu.Series(label="twist (lumped) [deg]", stroke="#67000d", width=1.5, dash=(2, 3))))
            self.plot_crossing = _plot(gui, "normal frequencies [Hz] against e [mm]: the avoided crossing", "e [mm]", (
                vu.Series(label="lower", stroke="#1f77b4", width=2),
                vu.Series(label="upper", stroke="#d62728", width=2),
                vu.Series(label="bounce alone", stroke="#7f7f7f", width=1, dash=(4, 4)),
                vu.Series(label="twist alone", stroke="#bcbd22", width=1, dash=(4, 4))), aspect=1.6,
                playhead="current e")
            self.gui_crossing_now = gui.add_markdown("")
        with gui.add_folder("Phase portrait and modes", expand_by_default=False) as self.phase_folder:
            self.gui_phase_info = gui.add_markdown(
                "The bob's displacement against its twist over the plot window (a Lissajous figure: its shape "
                "shows the phase shift between bouncing and twisting), and the energy in each of the lumped "
                "model's two normal modes: constant where no energy moves between the modes.")
            self.gui_phase = gui.add_checkbox("Show the phase portrait and the modes' energies", False)
        self.plot_phase = self.plot_modes = None
        with gui.add_folder("Measurement", expand_by_default=False):
            self.gui_measure_info = gui.add_markdown(
                "A measured series drawn dashed over the live plots, the run restarted from its release: a CSV "
                "of t [s], z [m], theta [rad], or a phone's phyphox export (acceleration and gyroscope; CSV or "
                ".zip). `wilberviz fit` identifies it.")
            self.gui_measure_upload = gui.add_upload_button("Load measured CSV", icon=viser.Icon.UPLOAD,
                                                            mime_type=".csv,.txt,.zip")
            self.gui_measure_clear = gui.add_button("Clear measurement", disabled=True)
        with gui.add_folder("View", expand_by_default=False):
            self.thickness_field = NumberField(
                gui, "Wire thickness (projector) [x]", "wire thickness", "x", (1.0, 6.0), 0.5, scene.thickness,
                notify, lambda v, client: scene.set_thickness(v), hint="The drawn wire's radius over the true one.")
            self.gui_detail = gui.add_dropdown("Spring detail", tuple(DETAIL), initial_value=scene.detail)
            self.gui_stripe = gui.add_checkbox("Twist marker (stripe)", scene.stripe)
        with gui.add_folder("Record", expand_by_default=False):
            self.gui_record = gui.add_checkbox("Record to .rrd", False)
            self.gui_record_start = gui.add_checkbox(
                "From the start of the run", True,
                hint="The file begins at t = 0 (the frames kept so far are written first, then it goes on live); "
                     "untick to begin at the frame shown")
            self.gui_record_info = gui.add_markdown("Writes the run being shown to a Rerun file.")
        # the sliders by their old names (tests, benchmarks); their text boxes are the fields' ``text``
        self.gui_e, self.gui_disp, self.gui_twist = self.e_field.slider, self.disp_field.slider, self.twist_field.slider
        self.gui_thickness = self.thickness_field.slider
        self._connect()

    def _connect(self) -> None:
        pending, session, scene, actions = self.pending, self.session, self.scene, self.actions

        @self.gui_start.on_update
        def _(event) -> None:
            start = START_LABELS[self.gui_start.value]
            pending.add(_client_id(event), start=start)
            self.disp_field.disabled = self.twist_field.disabled = start == "unloaded"

        @self.gui_scene.on_update
        def _(event) -> None:
            preset = BY_LABEL.get(self.gui_scene.value)
            if preset is not None and self.gui_scene.value != self._scene_echo:
                self._scene_echo = self.gui_scene.value
                actions.apply_preset(preset)

        self.gui_preset_save.on_click(lambda event: actions.save_preset(client=getattr(event, "client", None)))

        @self.gui_preset_load.on_upload
        def _(event) -> None:
            f = self.gui_preset_load.value
            actions.load_preset(f.name, f.content, client=getattr(event, "client", None))

        @self.gui_frame.on_click
        def _(event) -> None:
            which = event.target.value
            if which == FRAME_BUTTONS[0]:
                session.seek(-math.inf)
            else:
                session.step_frames(-1 if which == FRAME_BUTTONS[1] else 1)
            self.gui_play.label = "Pause" if session.playing else "Play"

        self.gui_phase.on_update(lambda event: self.show_phase(self.gui_phase.value))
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

    def show_scene(self, label: str) -> None:
        """Show ``label`` in the Scene dropdown without applying it (a scene started elsewhere, or custom)."""
        self._scene_echo = label
        self.gui_scene.value = label

    def show_timeline(self, span: tuple[float, float], t: float, has_start: bool) -> None:
        """The time field over the frames kept, at the clock ``t`` (left alone while a tab uses it)."""
        f = self.time_field
        lo, hi = round(span[0], 3), max(round(span[1], 3), round(span[0], 3) + 0.001)
        f.set_range(lo, hi)
        t = min(max(round(t, 3), lo), hi)          # (the span was read a moment before the clock)
        if f.idle(1.0) and abs(f.value - t) > 5e-4:
            f.show(t)
        on = has_start
        if self.gui_record_start.disabled == on:
            self.gui_record_start.disabled = not on
            self.gui_record_start.hint = ("The file begins at t = 0 (the frames kept so far are written first, then "
                                          "it goes on live)" if on else "The run's start is no longer kept: the file "
                                          "begins at the frame shown")

    def show_phase(self, on: bool) -> None:
        """Add (or remove) the phase portrait and the modes' energy plots in their folder."""
        with self._phase_lock:
            if on and self.plot_phase is None:
                with self.phase_folder:
                    self.plot_phase = self.server.gui.add_uplot(
                        data=(np.zeros(1), np.zeros(1)), title="twist [deg] against displacement [mm]",
                        series=(vu.Series(label="displacement [mm]"),
                                vu.Series(label="twist [deg]", stroke="#6a3d9a", width=1.5)),
                        scales=phase_scales(10.0, 10.0), aspect=1.2)
                    self.plot_modes = _plot(self.server.gui, "energy [mJ] in the lumped model's normal modes", "t [s]",
                                            (vu.Series(label="lower mode", stroke="#2ca02c", width=2),
                                             vu.Series(label="upper mode", stroke="#ff7f0e", width=2)))
            elif not on and self.plot_phase is not None:
                self.plot_phase.remove()
                self.plot_modes.remove()
                self.plot_phase = self.plot_modes = None

    def stop(self) -> None:
        """Forget typed text not read yet (the server is stopping)."""
        for f in (self.e_field, self.disp_field, self.twist_field, self.thickness_field, self.time_field):
            with f._lock:
                f._cancel_timer()

    def show_start(self, start: str, displacement: float, twist: float) -> None:
        """Set the Pendulum folder to a start chosen elsewhere (a launched mode), without a restart of
        its own: the caller restarts. ``displacement`` [m], ``twist`` [rad]; the boxes show them to
        0.0001 mm and deg, the sliders to their tenth."""
        self.pending.cancel()
        self.gui_start.value = next(label for label, s in START_LABELS.items() if s == start)
        self.disp_field.show(displacement * 1e3)
        self.twist_field.show(math.degrees(twist))
        self.pending.cancel()
