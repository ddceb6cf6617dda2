"""The lecture's scenes: the app's presets, and preset files (TOML) of the app's own settings.

A :class:`Preset` sets what the app's Pendulum folder sets - the nuts' eccentricity, the start (pulled
down from the equilibrium, or the paper's release from the unloaded spring), the pull-down and the
twist - and nothing of the model (spring, elements, time step stay the server's). Two of the built-in
scenes depend on the model: the tuned nuts (the eccentricity that makes the uncoupled frequencies
equal, :func:`~wilberviz.solver.pendulum.model.tuning`), and the normal modes, released along a mode
shape of the lumped model at the tuned nuts (:func:`~wilberviz.solver.studies.tune.mode_start`).
:func:`resolve` turns a preset into the changes of :meth:`wilberviz.serve.App.restart`.

A preset file::

    # wilberviz preset (wilberviz serve --preset FILE, or the app's "Load preset")
    [preset]
    label = "tuned, twisted"
    eccentricity_mm = 15.26      # nut eccentricity e [mm]
    start = "equilibrium"        # or "unloaded": the paper's release
    displacement_mm = 30.0       # pulled down from the equilibrium [mm]
    twist_deg = 45.0             # turned from the equilibrium [deg]

>>> p = parse_preset(preset_toml("demo", 0.01, "equilibrium", 0.02, 0.5), "demo.toml", (0.003, 0.03))
>>> p.label, round(p.eccentricity * 1e3, 6), p.start, round(p.displacement * 1e3, 6), round(p.twist, 6)
('demo', 10.0, 'equilibrium', 20.0, 0.5)
>>> parse_preset("[preset]\\neccentricity_mm = 50", "bad.toml", (0.003, 0.03))
Traceback (most recent call last):
...
wilberviz.presets.PresetError: preset file 'bad.toml': eccentricity_mm = 50 is out of range: must lie in [3, 30] mm
"""

from __future__ import annotations

import math
import threading
import tomllib
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from wilberviz.solver.pendulum.model import Tuning
from wilberviz.solver.pendulum.params import Bob
from wilberviz.solver.studies.lumped import LumpedModel
from wilberviz.solver.studies.simulation import START_MODES
from wilberviz.solver.studies.tune import mode_start

from .live import DISPLACEMENT_RANGE, TWIST_RANGE

PAPER_E = Bob().eccentricity            # [m] the paper's nuts (its bob's inertia)
MODE_AMPLITUDE, MODE_MAX_TWIST = 0.02, 0.6     # [m], [rad] a released mode's start (as Launch mode's)
TUNED = "tuned"


class PresetError(ValueError):
    """A preset that cannot be used; the message is one line."""


class NotReady(PresetError):
    """A preset that needs the tuning, which is still being computed."""


@dataclass(frozen=True)
class Preset:
    """``eccentricity`` [m], or ``"tuned"``; ``displacement`` [m] pulled down and ``twist`` [rad] (for the
    start ``equilibrium``); ``mode`` 0 or 1: released along that normal mode instead (at the nuts given)."""

    name: str                   # on the command line: wilberviz serve --preset NAME
    label: str                  # in the app's Scene dropdown
    eccentricity: float | str
    start: str = "equilibrium"
    displacement: float = 0.03
    twist: float = 0.0
    mode: int | None = None
    note: str = ""              # what the scene shows, one line


PRESETS = (
    Preset("paper-nuts", "paper's nuts (e = 7.75 mm)", PAPER_E,
           note="The paper's nuts: the bouncing turns into twisting and back, but only part of the energy moves."),
    Preset("tuned", "tuned nuts", TUNED,
           note="Tuned nuts (equal uncoupled frequencies): the bouncing dies away almost completely, then returns."),
    Preset("detuned", "detuned (e = 30 mm)", 0.030,
           note="Nuts at the screws' ends: detuned, little energy moves and the beat is faster."),
    Preset("lower-mode", "lower normal mode", TUNED, mode=0,
           note="Released along the lower normal mode (tuned nuts): bouncing and twisting together, no exchange."),
    Preset("upper-mode", "upper normal mode", TUNED, mode=1,
           note="Released along the upper normal mode (tuned nuts): bouncing and twisting in opposition, "
                "no exchange."),
    Preset("paper-release", "the paper's release", PAPER_E, start="unloaded", displacement=0.0,
           note="The paper's run: released at rest from the unloaded spring; violent, the solver is slower here."),
)
BY_NAME = {p.name: p for p in PRESETS}
BY_LABEL = {p.label: p for p in PRESETS}
KEYS = ("label", "eccentricity_mm", "start", "displacement_mm", "twist_deg")


def names() -> str:
    return ", ".join(BY_NAME)


def resolve(preset: Preset, tuning: Tuning | None, lumped_at) -> dict:
    """The changes of :meth:`wilberviz.serve.App.restart` (SI): ``tuning`` is the model's (None while
    it is computed: :class:`NotReady` for a preset that needs it), ``lumped_at(e)`` the lumped model
    at eccentricity ``e`` [m] (None while unknown)."""
    e = preset.eccentricity
    if e == TUNED:
        if tuning is None:
            raise NotReady(f"{preset.label}: the tuning is still being computed; the scene starts when it is known")
        if tuning.eccentricity is None:
            raise PresetError(f"{preset.label}: no nut position on the screw gives this spring's tuning inertia")
        e = tuning.eccentricity
    changes = {"eccentricity": float(e), "start": preset.start, "displacement": preset.displacement,
               "twist": preset.twist}
    if preset.mode is not None:
        L: LumpedModel | None = lumped_at(e)
        if L is None:
            raise NotReady(f"{preset.label}: the lumped model is still being computed; the scene starts when it "
                           "is known")
        changes["displacement"], changes["twist"] = mode_start(L, preset.mode, amplitude=MODE_AMPLITUDE,
                                                               max_twist=MODE_MAX_TWIST)
        changes["start"] = "equilibrium"
    return changes


def preset_toml(label: str, eccentricity: float, start: str, displacement: float, twist: float) -> str:
    """A preset file of these settings (SI in, the file's mm and deg out; floats to full precision)."""
    q = label.replace("\\", "\\\\").replace('"', '\\"')
    return ("# wilberviz preset (wilberviz serve --preset FILE, or the app's \"Load preset\")\n"
            "[preset]\n"
            f'label = "{q}"\n'
            f"eccentricity_mm = {eccentricity * 1e3!r}      # nut eccentricity e [mm]\n"
            f'start = "{start}"        # or "unloaded": the paper\'s release\n'
            f"displacement_mm = {displacement * 1e3!r}      # pulled down from the equilibrium [mm]\n"
            f"twist_deg = {math.degrees(twist)!r}      # turned from the equilibrium [deg]\n")


def parse_preset(text: str, where: str, e_range: tuple[float, float]) -> Preset:
    """The preset of a file's ``text`` (``where`` names it in messages); ``e_range`` [m] is the screw's.
    A bad file raises :class:`PresetError` naming the key and its valid range."""
    head = f"preset file {where!r}"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{head} is not valid TOML: {exc}") from None
    table = data.get("preset")
    if not isinstance(table, dict) or set(data) - {"preset"}:
        raise PresetError(f"{head}: expected one table [preset] with the keys {', '.join(KEYS)}")
    unknown = sorted(set(table) - set(KEYS))
    if unknown:
        raise PresetError(f"{head}: unknown key {unknown[0]!r} in [preset]: valid are {', '.join(KEYS)}")
    if "eccentricity_mm" not in table:
        raise PresetError(f"{head}: [preset] needs eccentricity_mm (the nut eccentricity [mm])")

    def number(key: str, default: float, lo: float, hi: float, unit: str) -> float:
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise PresetError(f"{head}: {key} = {v!r} is not a number [{unit}]")
        if not lo <= v <= hi:
            raise PresetError(f"{head}: {key} = {v:g} is out of range: must lie in [{lo:g}, {hi:g}] {unit}")
        return float(v)

    e = number("eccentricity_mm", 0.0, e_range[0] * 1e3, e_range[1] * 1e3, "mm") * 1e-3
    start = table.get("start", "equilibrium")
    if start not in START_MODES:
        raise PresetError(f"{head}: start = {start!r} is not a start: must be one of {', '.join(START_MODES)}")
    d = number("displacement_mm", 0.0, DISPLACEMENT_RANGE[0] * 1e3, DISPLACEMENT_RANGE[1] * 1e3, "mm") * 1e-3
    tw = math.radians(number("twist_deg", 0.0, math.degrees(TWIST_RANGE[0]), math.degrees(TWIST_RANGE[1]), "deg"))
    label = table.get("label", Path(where).stem)
    if not isinstance(label, str):
        raise PresetError(f"{head}: label = {label!r} is not a string")
    if start == "unloaded":
        d = tw = 0.0
    return Preset(f"file:{where}", label, e, start, d, tw, note=f"From {where}.")


def read_preset(path: str | Path, e_range: tuple[float, float]) -> Preset:
    """:func:`parse_preset` of a file (one-line :class:`PresetError` if it cannot be read)."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise PresetError(f"preset file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PresetError(f"preset file {str(path)!r} cannot be read: {exc}") from None
    return parse_preset(text, str(path), e_range)


def find(name: str, e_range: tuple[float, float]) -> Preset:
    """A built-in preset by name (or label), or a preset file (a path ending in .toml)."""
    key = name.strip()
    if key in BY_NAME:
        return BY_NAME[key]
    if key in BY_LABEL:
        return BY_LABEL[key]
    if key.endswith(".toml") or Path(key).is_file():
        return read_preset(key, e_range)
    raise PresetError(f"--preset {name}: no such scene: choose one of {names()}, or a preset file (.toml)")


class Scenes:
    """What the app does with presets (:class:`wilberviz.serve.App` delegates here): start one (a
    preset that needs the tuning waits for it), save the current settings as a preset file, start an
    uploaded one; and the Scene dropdown kept true (custom once a control changes the run)."""

    def __init__(self, app):
        self.app = app
        self._lock = threading.Lock()
        self._label: str | None = None       # the preset of the restart under way
        self._waiting: Preset | None = None  # to start once the tuning is known

    def apply(self, preset: Preset) -> int | None:
        """Show the preset's nuts and start in the Pendulum folder and restart (from the run cache if
        the scene was played before)."""
        app = self.app
        s = app.session
        try:
            changes = resolve(preset, s.statics.cached_tuning(s.params),
                              lambda e: s.statics.lumped(s.params.with_values(bob={"eccentricity": e})))
        except NotReady as exc:
            with self._lock:
                ready = s.statics.cached_tuning(s.params) is not None    # (known meanwhile: try again)
                if not ready:
                    self._waiting = preset
            if ready:
                return self.apply(preset)
            app.controls.gui_scene_info.content = str(exc)
            app.notify("Scene", str(exc))
            return None
        except PresetError as exc:
            app.notify("Scene not started", str(exc), error=True)
            return None
        c = app.controls
        c.pending.cancel()
        c.e_field.show(changes["eccentricity"] * 1e3)
        c.show_start(changes["start"], changes["displacement"], changes["twist"])
        c.disp_field.disabled = c.twist_field.disabled = changes["start"] == "unloaded"
        self._label = preset.label
        try:
            gen = app.restart(**changes)
        finally:
            self._label = None
        if gen is not None:
            c.gui_scene_info.content = preset.note
        return gen

    def restarted(self, changed: bool) -> str:
        """After a restart: the Scene dropdown shows the preset started, or custom if controls changed
        the run; the log line's ending."""
        from .controls import CUSTOM_SCENE

        if self._label is not None or changed:
            self.app.controls.show_scene(self._label or CUSTOM_SCENE)
        return f" (scene: {self._label})" if self._label else ""

    def tuning_known(self) -> None:
        with self._lock:
            waiting, self._waiting = self._waiting, None
        if waiting is not None:
            self.apply(waiting)

    def save(self, client=None) -> Path | None:
        """Write the current nuts and start to ``record_dir/wilberviz-preset-<date>.toml`` (and send the
        file to the tab that asked)."""
        app = self.app
        p, live = app.session.params, app.session.live
        label = f"e = {p.bob.eccentricity * 1e3:.2f} mm, " + (
            "the paper's release" if live.start == "unloaded" else
            f"pulled down {live.displacement * 1e3:g} mm, twisted {math.degrees(live.twist):g} deg")
        text = preset_toml(label, p.bob.eccentricity, live.start, live.displacement, live.twist)
        path = app.record_dir / f"wilberviz-preset-{datetime.now():%Y%m%d-%H%M%S}.toml"
        try:
            path.write_text(text)
        except OSError as exc:
            app.notify("Preset not saved", f"{path}: {exc.strerror}", error=True, client=client)
            return None
        if client is not None:
            try:
                client.send_file_download(path.name, text.encode())
            except Exception:           # (a tab that closed meanwhile)
                pass
        app.notify("Preset saved", f"{path.resolve()} (wilberviz serve --preset {path})", client=client)
        return path

    def load(self, name: str, content: bytes, client=None) -> int | None:
        """Start the scene of an uploaded preset file; a bad file is one line in a notification."""
        app = self.app
        try:
            preset = parse_preset(content.decode("utf-8"), name, app.session.params.bob.eccentricity_range)
        except UnicodeDecodeError:
            app.notify("Preset not loaded", f"preset file {name!r} is not text (UTF-8)", error=True, client=client)
            return None
        except PresetError as exc:
            app.notify("Preset not loaded", str(exc), error=True, client=client)
            return None
        return self.apply(preset)
