"""The live pipeline of `wilberviz serve` without a browser: the worker, the playback clock, restarts,
failures and the server's lifetime (the server's own handles, no websocket)."""

import math
import os
import re
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from wilberviz.controls import DEBOUNCE, TEXT_REST, Debounce, format_number
from wilberviz.live import LiveError, LiveSession, LiveSettings, Statics
from wilberviz.record import rerun_executable
from wilberviz.serve import App, PortBusy
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.solvers.generalized_alpha import GeneralizedAlpha, StepError

PARAMS = Parameters().with_values(discretization={"elements": 100})    # the smallest valid model: fast


@pytest.fixture(scope="module")
def statics():
    return Statics()


def play(session, seconds, wall_step=0.05, rate=4.0):
    """Drive the clock like the player thread does, for ``seconds`` of wall time once the run has a
    frame past its start (the static solve comes first, then the first steps, which compile the
    stepping kernels on a fresh checkout: up to two minutes on a loaded CI machine)."""
    session.set_rate(rate)
    deadline = time.monotonic() + 120
    w = session.worker
    while not w.t_computed > 0 and w.status not in ("failed", "finished") and time.monotonic() < deadline:
        time.sleep(0.05)
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gen, frames = session.advance(wall_step)
        out += [(gen, f.t) for f in frames]
        time.sleep(wall_step)
    return out


@pytest.mark.slow
def test_frames_arrive_in_time_order_and_a_restart_discards_the_old_run(statics):
    s = LiveSession(PARAMS, LiveSettings(eccentricity=PARAMS.bob.eccentricity, displacement=0.02), statics)
    try:
        first = play(s, 8.0)
        assert len(first) > 10, "no frames within 8 s"
        t = np.array([ft for _, ft in first])
        assert t[0] == 0.0 and np.all(np.diff(t) > 0), "frames out of time order"
        every = s.live.run_settings().frame_every * s.live.dt
        assert np.allclose(np.diff(t), every, atol=1e-9), "no frame may be skipped or repeated"
        old = s.worker
        gen = s.restart(*s.with_changes(eccentricity=0.012, displacement=0.01))
        after = play(s, 4.0)
        assert after and all(g == gen for g, _ in after), "a frame of the old run was shown after the restart"
        assert after[0][1] == 0.0, "the new run starts at t = 0"
        old.join(5.0)
        assert not old.is_alive(), "the old worker kept computing"
        assert s.worker.model.mass_properties.Theta[2, 2] > old.model.mass_properties.Theta[2, 2]
    finally:
        s.stop()


def test_the_pulled_down_start_is_solved_once_for_every_eccentricity():
    # the nuts change the bob's inertia, not its weight: the held static state is the same for every
    # e (against a fresh static solve at another e, to the statics' tolerance), so a slider restart skips it
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.studies.simulation import pulled_down
    own = Statics()
    live = LiveSettings(eccentricity=0.009, displacement=0.02, twist=0.1)
    m1 = Pendulum(PARAMS.with_values(bob={"eccentricity": 0.009}))
    m2 = Pendulum(PARAMS.with_values(bob={"eccentricity": 0.013}))
    q1 = own.start_q(m1, live)
    assert own.start_q(m2, live) is q1
    fresh = pulled_down(m2, own.equilibrium(m2), 0.02, 0.1)
    assert np.abs(fresh - q1).max() < 1e-9
    assert own.start_q(m1, LiveSettings(eccentricity=0.009, start="unloaded")) is None


@pytest.mark.slow
def test_the_clock_never_runs_past_the_newest_finished_frame(statics):
    s = LiveSession(PARAMS, LiveSettings(eccentricity=PARAMS.bob.eccentricity), statics)
    try:
        got = play(s, 3.0, rate=4.0)          # 4x asks for more than the worker can compute
        assert got
        assert s.t <= s.worker.t_computed + 1e-12
        s.playing = False
        t_paused = s.t
        assert play(s, 4.0) == [] and s.t == t_paused, "a paused clock moved"
        banked = s.buffered()
        assert banked > 0.5, f"the solver did not compute ahead while paused ({banked:.2f} s)"
        s.playing = True
        s.set_rate(1.0)
        for _ in range(8):                      # 0.4 s of wall time from the banked frames: no waiting
            s.advance(0.05)
        assert abs(s.t - (t_paused + 0.4)) < 1e-9 and not s.waiting
    finally:
        s.stop()


def test_bad_live_settings_are_refused_and_keep_the_run(statics):
    s = LiveSession(PARAMS, LiveSettings(eccentricity=PARAMS.bob.eccentricity), statics)
    try:
        gen = s.generation
        with pytest.raises(LiveError, match=r"displacement = 500 mm is out of range: must lie in \[-60, 120\] mm"):
            s.with_changes(displacement=0.5)
        with pytest.raises(ValueError, match=r"bob.eccentricity = 0.05 is out of range"):
            s.with_changes(eccentricity=0.05)
        assert s.generation == gen
        assert s.set_rate(10.0) == 4.0 and s.set_rate(0.01) == 0.25
    finally:
        s.stop()


@pytest.mark.slow
def test_a_failing_solve_reports_and_keeps_the_last_good_state(statics, monkeypatch):
    original = GeneralizedAlpha.step

    def failing(self, st):
        if st.t >= 0.1:
            raise StepError(st.t + self.dt, 3.5, self.dt, "Newton did not converge")
        return original(self, st)

    monkeypatch.setattr(GeneralizedAlpha, "step", failing)
    s = LiveSession(PARAMS, LiveSettings(eccentricity=PARAMS.bob.eccentricity), statics)
    try:
        got = play(s, 6.0)
        w = s.worker
        assert w.status == "failed"
        assert "time step failed at t = 0.1" in w.error and "dt = 0.0025" in w.error
        assert got and abs(got[-1][1] - 0.1) < 1 / 60 + 1e-9, "the frames up to the failure are kept"
    finally:
        s.stop()


def test_app_serves_restarts_and_frees_its_port_on_stop(statics):
    app = App(PARAMS, port=0, log=lambda msg: None)
    port = app.port
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200
        with pytest.raises(PortBusy, match=rf"--port {port}: port {port} on 127.0.0.1 is busy"):
            App(PARAMS, port=port, log=lambda msg: None)
        deadline = time.monotonic() + 30
        while not app.shown and time.monotonic() < deadline:
            time.sleep(0.1)
        assert app.shown, "the player showed no frame"
        assert app.restart(eccentricity=0.05) is None, "an out-of-range eccentricity restarted the run"
        gen = app.restart(eccentricity=0.01)
        assert gen == app.session.generation and app.session.params.bob.eccentricity == 0.01
        deadline = time.monotonic() + 30
        while not any(g == gen for g, _ in app.shown) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert any(g == gen for g, _ in app.shown)
        said = []
        app.log = said.append
        app.gui_e.value = 55.0        # a typed value beyond the slider's range: its callback clamps it
        deadline = time.monotonic() + 10
        while app.gui_e.value != app.gui_e.max and time.monotonic() < deadline:
            time.sleep(0.05)
        assert app.gui_e.value == app.gui_e.max == 30.0 and app.e_field.value == app.e_range[1] == 30.0375
        # the box takes the screw's range, as the CLI does (the slider stops at 30 mm, its 0.05 mm grid)
        assert any("nut eccentricity = 55 mm must lie in [2.9625, 30.0375] mm: set to 30.0375 mm" in m
                   for m in said), said
    finally:
        app.stop()
    s = socket.socket()
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # like any server: TIME_WAIT is free
        s.bind(("127.0.0.1", port))             # raises if the server still holds the port
    finally:
        s.close()


@pytest.mark.slow
def test_record_toggle_writes_the_frames_being_shown(tmp_path, statics):
    from test_record import read

    app = App(PARAMS, port=0, log=lambda msg: None, record_dir=tmp_path, statics=statics)
    try:
        deadline = time.monotonic() + 60
        while not app.shown and time.monotonic() < deadline:
            time.sleep(0.1)
        path = app.start_recording()
        assert path is not None and path.parent == tmp_path and path.suffix == ".rrd"
        assert str(path.resolve()) in app.gui_record_info.content, "the panel does not tell where the file is"
        n0 = len(app.shown)
        time.sleep(4.0)
        shown = [t for g, t in app.shown[n0:]]
        assert app.stop_recording() == path
        assert "Saved" in app.gui_record_info.content
    finally:
        app.stop()
    data = read(path)
    assert {"/world/spring", "/world/bob", "/plots/motion/displacement", "/plots/energy/E_kin_rot"} <= set(data)
    times = sorted(t for t, v in data["/plots/motion/displacement"] if t is not None)
    assert len(times) >= len(shown) >= 1, "every frame shown while recording is in the file"
    assert np.all(np.diff(times) > 0)
    assert subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True).returncode == 0


def test_mode_buttons_launch_along_the_lumped_mode_shapes(statics):
    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics)
    try:
        deadline = time.monotonic() + 60
        while app.gui_mode_lo.disabled and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not app.gui_mode_lo.disabled, "the tuning (and so the lumped model) was never computed"
        L = app._lumped()
        for which in (0, 1):
            gen = app.launch_mode(which, amplitude=0.02)
            live = app.session.live
            assert gen == app.session.generation and live.start == "equilibrium"
            phi = L.mode_shapes[:, which]
            assert 0 < live.displacement <= 0.02 + 1e-12 and abs(live.twist) <= 0.6 + 1e-12
            assert abs(live.displacement - 0.02) < 1e-12 or abs(abs(live.twist) - 0.6) < 1e-12, "not the largest start"
            assert abs(live.twist / -live.displacement - phi[1] / phi[0]) < 1e-9 * abs(phi[1] / phi[0])
            assert app.gui_disp.value == round(live.displacement * 1e3, 1)
            # the boxes show the start to 0.0001 mm and deg, not rounded to the sliders' steps
            assert app.disp_field.text.value == format_number(live.displacement * 1e3)
            assert float(app.twist_field.text.value) == pytest.approx(np.degrees(live.twist), abs=6e-5)
        # the avoided crossing: upper branch above the lower one everywhere, the current e named
        es, lo, hi = app.plot_crossing.data[0], app.plot_crossing.data[1], app.plot_crossing.data[2]
        assert len(es) > 50 and np.all(hi > lo) and np.all(np.isfinite(lo))
        assert f"e = {PARAMS.bob.eccentricity * 1e3:.2f} mm, {L.frequencies[0]:.4f} and" in app.gui_crossing_now.content
    finally:
        app.stop()


class Clock:
    """A clock the test moves (seconds)."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_one_slow_drag_is_one_restart():
    # a slow client's drag: nine updates 0.3 s apart (longer than the shortest rest); one restart, with
    # the last value, once the drag has settled (on a clock of the test's own, polled every 10 ms)
    clock = Clock()
    pending = Debounce(clock=clock)
    due = []

    def poll(seconds):
        for _ in range(round(seconds / 0.01)):
            clock.t += 0.01
            if (c := pending.due()) is not None:
                due.append((clock.t, c))

    for i in range(9):
        pending.add(client=1, eccentricity=0.010 + i * 1e-4)
        poll(0.3)
    last = clock.t - 0.3
    poll(3.0)
    assert len(due) == 1, f"{len(due)} restarts for one drag: {due}"
    assert due[0][1] == {"eccentricity": 0.010 + 8 * 1e-4}
    assert due[0][0] - last >= 0.8, "restarted before the drag had settled"
    # a single click of a fast client restarts after the shortest rest, at the first poll after it
    pending, due = Debounce(clock=clock), []
    pending.add(client=2, displacement=0.02)
    t0 = clock.t
    poll(3.0)
    assert [c for _, c in due] == [{"displacement": 0.02}]
    assert DEBOUNCE <= due[0][0] - t0 < DEBOUNCE + 0.01 + 1e-9


def wait_until(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert condition(), what


def test_typed_numbers_are_read_clamped_or_restored_and_disabled_fields_take_no_input(statics):
    said = []
    app = App(PARAMS, port=0, log=said.append, statics=statics)
    try:
        f = app.twist_field
        f.text.value = "1e9"                        # what the browser sends: the text as typed
        assert f.value == 0.0, "read before the box had rested"
        wait_until(lambda: f.text.value == "180", TEXT_REST + 3, f"1e9 shows {f.text.value!r}")
        assert f.value == 180.0 and app.gui_twist.value == 180.0
        assert any("initial twist = 1e+09 deg must lie in [-180, 180] deg: set to 180 deg" in m for m in said), said
        d = app.disp_field
        d.text.value = "abc"
        wait_until(lambda: d.text.value == "30", TEXT_REST + 3, f"'abc' leaves {d.text.value!r}")
        assert d.value == 30.0 and any("pull down: 'abc' is not a number; kept 30 mm" in m for m in said), said
        d.text.value = "12.5"
        wait_until(lambda: d.value == 12.5, TEXT_REST + 3, "12.5 typed was not read")
        assert app.gui_disp.value == 12.5
        wait_until(lambda: app.session.live.displacement == 0.0125, 10, "12.5 mm did not restart the run")
        # the paper's start: both fields disabled, and an update from a stale tab is undone
        app.gui_start.value = "release from unloaded spring (paper)"
        assert d.slider.disabled and d.text.disabled and f.slider.disabled and f.text.disabled
        app.gui_disp.value = 50.0
        d.text.value = "70"
        assert app.gui_disp.value == 12.5 and d.text.value == "12.5" and d.value == 12.5
    finally:
        app.stop()


def test_the_status_line_tells_the_speed_achieved_and_the_time_banked_while_paused(statics):
    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics)
    try:
        wait_until(lambda: len(app.shown) > 10, 60, "no frames")
        app.gui_speed.value = "4x"                  # more than the solver computes on this machine
        time.sleep(4.0)
        t0, w0 = app.session.t, time.monotonic()
        time.sleep(2.0)
        measured = (app.session.t - t0) / (time.monotonic() - w0)
        time.sleep(0.3)
        m = re.search(r"playing at ([\d.]+)x of 4x asked: the solver computes ([\d.]+)x real time",
                      app.gui_readout.content)
        assert m, app.gui_readout.content
        achieved = float(m.group(1))
        assert achieved < 3.8 and 0.6 * measured <= achieved <= 1.5 * measured + 0.05, (achieved, measured)
        app.session.playing = False                 # what the Pause button does
        time.sleep(2.5)
        m = re.search(r"\*\*Paused:\*\* ([\d.]+) s computed ahead", app.gui_readout.content)
        assert m, app.gui_readout.content
        assert float(m.group(1)) == pytest.approx(app.session.buffered(), abs=1.0) and float(m.group(1)) > 0.3
    finally:
        app.stop()


def test_serve_paused_shows_the_start_while_the_solver_computes_ahead(statics):
    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics, paused=True)
    try:
        wait_until(lambda: app.session.buffered() > 1.0, 60, "nothing computed ahead")
        time.sleep(0.5)
        assert app.session.t == 0.0 and app.gui_play.label == "Play"
        assert re.search(r"\*\*Paused:\*\* [\d.]+ s computed ahead", app.gui_readout.content), app.gui_readout.content
    finally:
        app.stop()


# -- issue 18: the timeline, the scenes, the phase portrait, the coils that pass through each other ----------------
@pytest.mark.slow
def test_the_timeline_keeps_the_run_for_scrubbing_and_a_failed_step_keeps_it(statics, monkeypatch):
    from dataclasses import replace

    from wilberviz.live import AHEAD, BEHIND, Timeline, timeline_capacity
    from wilberviz.player import Recorder

    original = GeneralizedAlpha.step

    def failing(self, st):
        if st.t >= 1.0:
            raise StepError(st.t + self.dt, 3.5, self.dt, "Newton did not converge")
        return original(self, st)

    monkeypatch.setattr(GeneralizedAlpha, "step", failing)
    live = LiveSettings(eccentricity=PARAMS.bob.eccentricity)
    s = LiveSession(PARAMS, live, statics)
    try:
        s.set_rate(4.0)
        played = []
        deadline = time.monotonic() + 60
        while not (s.worker.status == "failed" and played and played[-1].t >= s.worker.t_computed) \
                and time.monotonic() < deadline:
            played += s.advance(0.05)[1]
            time.sleep(0.05)
        assert s.worker.status == "failed" and "time step failed at t = 1" in s.worker.error
        tl = s.timeline
        assert tl.has_start and tl.span() == (0.0, played[-1].t), "the failed run's frames are not all kept"
        by_t = {round(f.t, 9): f for f in played}
        # scrub back: the frame at that time, as it was played
        t = s.seek(0.5)
        gen, frames = s.advance(0.05)
        assert len(frames) == 1 and frames[0].t == t and abs(t - 0.5) <= live.frame_interval / 2
        assert np.array_equal(frames[0].bob, by_t[round(t, 9)].bob)
        assert np.abs(frames[0].spring - by_t[round(t, 9)].spring).max() < 1e-6, "float32 keeps the spring to 1 um"
        # a frame back and forward pauses; jump to the start
        assert s.step_frames(-1) == pytest.approx(t - live.frame_interval) and not s.playing
        assert s.advance(0.05)[1][0].t == pytest.approx(t - live.frame_interval)
        assert s.step_frames(+1) == t
        assert s.advance(0.05)[1] and s.advance(0.05)[1] == [], "a paused clock handed over frames"
        assert s.seek(-math.inf) == 0.0 and s.advance(0.05)[1][0].step == 0
        # played on from there: every frame again, in order, up to the failure and no further
        s.playing = True
        again = []
        for _ in range(40):
            again += s.advance(0.05)[1]
        tt = np.array([f.t for f in again])
        assert np.allclose(np.diff(tt), live.frame_interval) and tt[-1] == played[-1].t
        # record from the start of the run: the frames kept so far, each once, in order, up to the clock
        written = []
        rec = Recorder(written.append, s, s.worker, -math.inf)
        rec.start()
        logger = rec.finish()
        assert logger == written.append
        assert [f.t for f in written] == [0.0] + [f.t for f in again], "not each frame once, from the start"
    finally:
        s.stop()
    # memory: the ring holds BEHIND s before the clock and AHEAD after it; 6.4 kB a frame at 128 elements
    cap = timeline_capacity(live, AHEAD)
    assert cap * live.frame_interval >= BEHIND + AHEAD
    ring = Timeline(cap)
    ring.append(replace(played[0], spring=np.zeros((131, 12))))          # 128 elements: 131 control points
    per_frame = ring.nbytes / cap
    assert per_frame < 6.6e3 and ring.nbytes < 70e6, f"{per_frame:.0f} B a frame, {ring.nbytes / 1e6:.0f} MB"


def test_the_lecture_scenes_and_preset_files():
    from wilberviz.presets import PRESETS, NotReady, PresetError, find, parse_preset, preset_toml, resolve
    from wilberviz.solver.pendulum.model import Tuning
    from wilberviz.solver.studies.lumped import LumpedModel

    names = [p.name for p in PRESETS]
    assert names == ["paper-nuts", "tuned", "detuned", "lower-mode", "upper-mode", "paper-release"]
    tune = Tuning(k=3.0, delta=8e-4, coupling=1e-3, coupling_asymmetry=0.0, inertia_zz=1.5e-4, eccentricity=0.0153)
    L = LumpedModel(m=0.5, I=1.5e-4, k=3.0, delta=8e-4, coupling=1e-3)
    got = {p.name: resolve(p, tune, lambda e: L) for p in PRESETS}
    assert got["paper-nuts"] == {"eccentricity": 0.00775, "start": "equilibrium", "displacement": 0.03, "twist": 0.0}
    assert got["tuned"]["eccentricity"] == 0.0153 and got["detuned"]["eccentricity"] == 0.030
    assert got["paper-release"]["start"] == "unloaded"
    for which, name in ((0, "lower-mode"), (1, "upper-mode")):
        c = got[name]
        phi = L.mode_shapes[:, which]
        assert c["eccentricity"] == 0.0153 and 0 < c["displacement"] <= 0.02 + 1e-12
        assert c["twist"] / -c["displacement"] == pytest.approx(phi[1] / phi[0]), f"{name}: not along the mode"
    with pytest.raises(NotReady, match="the tuning is still being computed"):
        resolve(find("tuned", (0.003, 0.03)), None, lambda e: None)
    with pytest.raises(PresetError, match=r"--preset nope: no such scene: choose one of paper-nuts, tuned"):
        find("nope", (0.003, 0.03))
    # a file round trip, and one clear line for each bad file
    p = parse_preset(preset_toml("mine", 0.0121, "equilibrium", 0.025, 0.4), "mine.toml", (0.003, 0.03))
    assert (p.label, p.eccentricity, p.start, p.displacement) == ("mine", 0.0121, "equilibrium", 0.025)
    assert p.twist == pytest.approx(0.4, rel=1e-15)        # (through degrees in the file)
    bad = {
        "[preset]\neccentricity_mm = 50": "eccentricity_mm = 50 is out of range: must lie in [3, 30] mm",
        "[preset]\neccentricity_mm = 10\ntwist_deg = 400": "twist_deg = 400 is out of range: must lie in [-180, 180]",
        "[preset]\neccentricity_mm = 10\ndisplacement_mm = 'a'": "displacement_mm = 'a' is not a number [mm]",
        "[preset]\neccentricity_mm = 10\nstart = 'dropped'": "start = 'dropped' is not a start: must be one of",
        "[preset]\neccentricity_mm = 10\nspeed = 2": "unknown key 'speed' in [preset]: valid are label,",
        "[preset]\nstart = 'unloaded'": "[preset] needs eccentricity_mm",
        "eccentricity_mm = 10": "expected one table [preset]",
        "[preset\n": "is not valid TOML",
    }
    for text, message in bad.items():
        with pytest.raises(PresetError) as exc:
            parse_preset(text, "bad.toml", (0.003, 0.03))
        assert str(exc.value).startswith("preset file 'bad.toml'") and message in str(exc.value)
        assert "\n" not in str(exc.value)


@pytest.mark.slow
def test_scenes_phase_portrait_and_cursor_in_the_app(tmp_path, statics):
    from wilberviz.controls import CUSTOM_SCENE
    from wilberviz.presets import BY_NAME, read_preset

    said = []
    app = App(PARAMS, port=0, log=said.append, statics=statics, record_dir=tmp_path)
    try:
        wait_until(lambda: not app.gui_tune.disabled, 90, "the tuning was never computed")
        tune = statics.cached_tuning(PARAMS)
        for p in BY_NAME.values():                   # the dropdown, as a tab sets it
            app.gui_scene.value = p.label
            live, e = app.session.live, app.session.params.bob.eccentricity
            assert app.gui_scene.value == p.label and f"(scene: {p.label})" in said[-1], said[-1]
            want_e = tune.eccentricity if p.eccentricity == "tuned" else p.eccentricity
            assert e == want_e and float(app.e_field.text.value) == pytest.approx(e * 1e3, abs=1e-4)
            assert live.start == p.start and app.disp_field.disabled == (p.start == "unloaded")
            if p.mode is None and p.start == "equilibrium":
                assert (live.displacement, live.twist) == (p.displacement, p.twist)
        app.gui_scene.value = BY_NAME["lower-mode"].label
        app.disp_field.slider.value = 25.0            # a control changes the run: the scene is custom again
        wait_until(lambda: any("displacement 25 mm" in m for m in said), 10, "the slider did not restart the run")
        assert app.gui_scene.value == CUSTOM_SCENE and "(scene:" not in said[-1], said[-1]
        # the settings saved as a preset file start the same scene
        path = app.save_preset()
        p = read_preset(path, PARAMS.bob.eccentricity_range)
        assert (p.start, p.displacement) == ("equilibrium", 0.025)
        assert p.eccentricity == pytest.approx(app.session.params.bob.eccentricity, rel=1e-15)   # (written in mm)
        assert p.twist == pytest.approx(app.session.live.twist, rel=1e-14)
        assert app.load_preset("bad.toml", b"[preset]\neccentricity_mm = 99") is None
        assert any("Preset not loaded: preset file 'bad.toml': eccentricity_mm = 99 is out of range" in m for m in said)
        # a released lower mode: the phase portrait, the modes' energies and the playhead
        app.gui_phase.value = True
        gen = app.apply_preset(BY_NAME["lower-mode"])
        wait_until(lambda: app.session.generation == gen and app.session.t > 0.8, 90, "the mode did not play")
        time.sleep(0.5)
        z, th = app.plot_phase.data
        rng = app.plot_phase.scales
        assert len(z) > 30 and np.abs(z).max() < rng["x"]["range"][1] and np.abs(th).max() < rng["y"]["range"][1]
        assert z[0] == pytest.approx(-app.session.live.displacement * 1e3, abs=0.5), "not from the pulled-down start"
        t, lower, upper, cursor = app.plot_modes.data
        assert np.median(upper) < 0.05 * np.median(lower), "a released lower mode puts energy into the upper one"
        x, cur = app.plot_motion.data[0], app.plot_motion.data[-1]
        assert set(np.unique(cur)) == {0.0, 1.0} and np.all(np.diff(x) >= 0)
        t_line = x[np.argmax(cur > 0.5)]
        assert abs(t_line - app.player.frame.t) < 0.5, "the playhead line is not at the frame shown"
    finally:
        app.stop()


def test_coils_that_pass_through_each_other_are_drawn_red():
    import viser

    from wilberviz.live import clearance_rows
    from wilberviz.player import CONTACT_RADIUS, CoilContact
    from wilberviz.scene import Scene
    from wilberviz.solver.discretization.bspline import basis
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.studies.simulation import Frame

    model = Pendulum(PARAMS)
    helix = model.beam_coordinates(model.system.q0)          # the unloaded spring: its coils touch (-0.05 um)
    squeezed = helix.copy()
    squeezed[:, 2] = helix[:, 2].max() - 0.6 * (helix[:, 2].max() - helix[:, 2])     # pitch 0.6 mm < the wire
    server = viser.ViserServer(port=0, verbose=False)
    try:
        contact = CoilContact(server, PARAMS, Scene(server, PARAMS))
        rows = clearance_rows(model, np.stack([helix, squeezed]))
        assert abs(rows[0, 0]) < 1e-6 and rows[1, 0] == pytest.approx(-0.4e-3, abs=0.02e-3)
        frame = Frame(0, 0.0, np.zeros(6), squeezed, {}, 0, 0.0, 0.0)
        contact.show(frame, tuple(rows[1]))
        assert contact.handle.visible and contact.shown == tuple(rows[1, 1:])
        v = np.asarray(contact.handle.vertices).reshape(2, -1, 3)
        r = contact.radius * CONTACT_RADIUS
        for k, xi in enumerate(rows[1, 1:]):
            centre = (basis(model.mesh.knots, model.mesh.degree, np.array([xi])) @ squeezed)[0, :3]
            assert np.linalg.norm(v[k] - centre, axis=1).min() <= r * 1.01, "the red coil is not where the coils meet"
        contact.show(Frame(0, 0.0, np.zeros(6), helix, {}, 0, 0.0, 0.0), tuple(rows[0]))
        assert not contact.handle.visible and contact.shown is None, "touching coils (the unloaded helix) drawn red"
    finally:
        server.stop()


def test_a_recording_from_the_start_writes_a_long_backlog_in_order():
    from wilberviz.live import Timeline
    from wilberviz.player import Recorder
    from wilberviz.solver.studies.simulation import Frame

    tl = Timeline(3000)
    for k in range(2500):                     # 2500 frames kept before the Record toggle (43 s at 57 fps)
        tl.append(Frame(7 * k, 0.0175 * k, np.full(6, k, float), np.zeros((5, 12)), {"E": float(k)}, 1, 0.0, 0.0))

    class Clock:                              # the session's clock at the newest frame, run 3
        generation = 3

        def clock(self):
            return 3, 0.0175 * 2499

    class Worker:
        generation, timeline = 3, tl

    written = []
    rec = Recorder(written.append, Clock(), Worker(), -math.inf)
    rec.start()
    rec.finish()
    assert [f.step for f in written] == [7 * k for k in range(2500)], "frames lost, repeated or out of order"
    assert written[1234].energies == {"E": 1234.0} and written[-1].bob[0] == 2499


# -- a hall of phones, the view, a cold start (issue 17) ---------------------------------------------------
class ScriptedTab:
    """A tab without a browser (stack-notes): a websocket client that registers with a camera message
    (an 800 x 1280 view) and keeps (time, payload) of what it is sent."""

    def __init__(self, port: int):
        import threading

        import msgspec
        import viser
        from websockets.sync.client import connect

        self.received: list[tuple[float, bytes]] = []
        self._halt = threading.Event()
        self._ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self._ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [1.0, 1.0, 1.0], "fov": 1.0,
            "near": 0.01, "far": 100.0, "image_height": 800, "image_width": 1280, "look_at": [0.0, 0.0, 0.0],
            "up_direction": [0.0, 0.0, 1.0]}))
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        while not self._halt.is_set():
            try:
                self.received.append((time.monotonic(), self._ws.recv(timeout=0.2)))
            except TimeoutError:
                continue
            except Exception:
                return

    def close(self):
        self._halt.set()
        self._thread.join(5)
        self._ws.close()


def wait_for_clients(server, n: int = 1, timeout: float = 20.0):
    wait_until(lambda: len(server.get_clients()) >= n, timeout, "the scripted tab was not registered")
    return list(server.get_clients().values())


def test_the_viewers_server_streams_the_centreline_and_the_bobs_pose_within_100_kB_per_second(statics):
    from test_serve_browser import decode

    from wilberviz.scene import VIEWER_HZ, VIEWER_POINTS_PER_COIL

    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics)
    tab = ScriptedTab(app.viewer_port)
    try:
        assert app.viewer_port not in (None, app.port)
        wait_until(lambda: len(app.shown) > 5, 60, "no frames")
        time.sleep(1.0)
        t0 = time.monotonic()
        time.sleep(5.0)
        t1 = time.monotonic()
        readout = app.controls.gui_readout.content
    finally:
        tab.close()
        app.stop()
    window = [p for t, p in tab.received if t0 <= t < t1]
    rate = sum(len(p) for p in window) / (t1 - t0)
    assert rate <= 100e3, f"a viewer's tab was sent {rate / 1e3:.0f} kB/s"
    joint = np.array([PARAMS.spring.coil_radius, 0.0, PARAMS.bob.cylinder_height / 2 + PARAMS.spring.wire_diameter / 2])
    points = pos = wxyz = None
    frames, misses, plots, texts = 0, [], [], []
    for _, p in tab.received:
        for m in decode(p):
            u = m.get("updates", {})
            if m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/spring":
                assert "vertices" not in u, "a tube sent to a viewer"
                points, frames = u["points"].reshape(-1, 3), frames + 1
                assert len(points) == math.ceil(PARAMS.spring.coils * VIEWER_POINTS_PER_COIL) + 1
            elif m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/bob":
                pos = u.get("batched_positions", pos)
                wxyz = u.get("batched_wxyzs", wxyz)
            elif m["type"] == "GuiUpdateMessage" and "data" in u:
                plots.append(len(u["data"][0]))
            elif m["type"] == "GuiUpdateMessage" and "_markdown" in u:
                texts.append(u["_markdown"])
        if points is not None and pos is not None and wxyz is not None:
            w, x, y, z = wxyz.reshape(4).astype(float)
            R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                          [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                          [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            misses.append(np.linalg.norm(R.T @ (points[0] - pos.reshape(3)) - joint))
    assert frames >= 10 and frames <= VIEWER_HZ * (t1 - t0 + 8), f"{frames} frames"
    assert max(misses) < 1e-3, f"the spring's end {max(misses) * 1e3:.1f} mm from the bob's attachment point"
    assert plots and max(plots) <= 120, f"the viewers' plots hold {max(plots, default=0)} points"
    assert any("displacement =" in t for t in texts) and readout.split("\n")[-1] in "\n".join(texts[-4:]), \
        "the viewers' panel does not show the lecturer's readout"


def ndc_span(position, look_at, fov, top: float, bottom: float) -> tuple[float, float]:
    """y of the points (0, 0, top) and (0, 0, bottom) in the view of a camera at ``position`` looking at
    ``look_at`` (z up, vertical field of view ``fov``), normalized device coordinates."""
    position, look_at = np.asarray(position, float), np.asarray(look_at, float)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    up = np.array([0.0, 0.0, 1.0]) - forward[2] * forward
    up /= np.linalg.norm(up)
    out = []
    for z in (top, bottom):
        d = np.array([0.0, 0.0, z]) - position
        out.append(float(d @ up) / float(d @ forward) / math.tan(fov / 2))
    return out[0], out[1]


def test_the_camera_frames_the_pendulum_at_start_and_fit_view_in_every_tab(statics):
    from wilberviz.scene import view_span

    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics)
    tabs = [ScriptedTab(app.port), ScriptedTab(app.viewer_port)]
    try:
        top, bottom = view_span(PARAMS, None, "equilibrium", 0.03)
        for server in (app.server, app.viewer_server):
            cam = server.initial_camera
            yt, yb = ndc_span(cam.position, cam.look_at, cam.fov, top, bottom)
            assert yt <= 1 and yb >= -1 and (yt - yb) / 2 >= 0.7, f"at start the pendulum spans y = {yt:.2f}..{yb:.2f}"
        clients = wait_for_clients(app.server) + wait_for_clients(app.viewer_server)
        assert app.restart(displacement=0.1) is not None       # pulled down 100 mm: it swings lower
        wait_until(lambda: app.session.worker.z_eq != 0.0, 60, "no equilibrium")
        app.fit_view()
        top, bottom = app.pendulum_span()
        assert bottom < view_span(PARAMS, None, "equilibrium", 0.03)[1] - 0.06
        for c in clients:
            yt, yb = ndc_span(c.camera.position, c.camera.look_at, c.camera.fov, top, bottom)
            assert yt <= 1 and yb >= -1 and (yt - yb) / 2 >= 0.7, f"Fit view: the pendulum spans y = {yt:.2f}..{yb:.2f}"
        wait_until(lambda: all(any(b"SetCameraLookAtMessage" in zstd_inner(p) for _, p in t.received) for t in tabs),
                   10, "a tab was not sent its new camera")
    finally:
        for t in tabs:
            t.close()
        app.stop()


def zstd_inner(payload) -> bytes:
    import zstandard

    if not isinstance(payload, bytes):
        return b""
    n_inner, n_comp = int.from_bytes(payload[0:8], "little"), int.from_bytes(payload[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(payload[16:16 + n_comp], max_output_size=n_inner)


def test_the_pendulum_is_drawn_at_rest_at_once_and_the_tuning_waits_for_the_first_frame():
    from wilberviz.scene import estimated_equilibrium

    said = []
    app = App(PARAMS, port=0, log=said.append, statics=Statics())     # nothing solved yet (the disk cache is off)
    try:
        v = app.scene.spring_handle.vertices.reshape(-1, 3)
        z_attach = estimated_equilibrium(PARAMS) + PARAMS.bob.cylinder_height / 2
        assert abs(v[:, 2].min() - z_attach) < 5e-3 and abs(v[:, 2].max() - PARAMS.spring.height) < 5e-3, \
            "the spring is not drawn from the clamp to the bob at rest before anything is solved"
        points = app.scene.viewers.spline.points
        assert abs(points[:, 2].min() - z_attach) < 5e-3
        assert app.scene.status.visible and app.scene.viewers.status.visible, "no 'preparing' label"
        wait_until(lambda: app.scene.moving, 120, "no first frame")
        assert app.session.statics.cached_tuning(PARAMS) is None, "the tuning came before the first frame"
        assert not app.scene.status.visible
        wait_until(lambda: not app.scene.viewers.status.visible, 5, "the viewers' label stays")
        assert any(m.startswith("equilibrium shown") for m in said), said
        wait_until(lambda: app.session.statics.cached_tuning(PARAMS) is not None, 120, "no tuning after it")
    finally:
        app.stop()


def test_plots_that_teach_distinct_lumped_curves_the_current_e_and_symmetric_ranges(statics):
    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics)
    try:
        wait_until(lambda: not app.gui_mode_lo.disabled, 60, "no tuning")
        wait_until(lambda: len(app.plot_lumped.data[0]) > 10 and len(app.plot_motion.data[0]) > 10, 60, "no plots")
        series = [s["label"] for s in app.plot_lumped.series]
        assert len(set(series)) == len(series), f"legend entries repeat: {series}"
        fe = [s for s in app.plot_lumped.series if s["label"].startswith("FE")]
        lumped = [s for s in app.plot_lumped.series if "lumped" in s["label"]]
        assert len(fe) == 2 and len(lumped) == 2
        assert all(app.plot_lumped.series.index(a) > app.plot_lumped.series.index(b) for a in lumped for b in fe), \
            "the lumped curves are drawn under the FE ones"
        for a, b in zip(fe, lumped):
            assert a["stroke"] != b["stroke"] and a["width"] > b["width"] and b.get("dash") and not a.get("dash")
        # the avoided crossing marks the current e: a vertical line, its series' jump at e (the sweep comes
        # after the tuning, on its own thread: wait for it)
        wait_until(lambda: len(app.plot_crossing.data[0]) > 2, 60, "no avoided crossing")
        data = app.plot_crossing.data
        marker = [s.get("scale") for s in app.plot_crossing.series].index("playhead")
        e = PARAMS.bob.eccentricity * 1e3
        jump = int(np.argmax(np.diff(data[marker]) > 0.5))
        assert data[0][jump] == pytest.approx(e) and data[0][jump + 1] == pytest.approx(e)
        wait_until(lambda: app.gui_crossing_now.content, 10, "no caption")   # written just after the plot's data
        text = app.gui_crossing_now.content
        tune = app.session.statics.cached_tuning(PARAMS)
        for needle in ("vertical line", "Closest approach", f"e = {tune.eccentricity * 1e3:.2f} mm",
                       "Equal uncoupled frequencies", "the bob alone"):
            assert needle in text, f"{needle!r} not in the caption:\n{text}"
        # displacement plots: a symmetric y range of 1, 2, 5 times a power of ten, over all their curves
        for plot, cols in ((app.plot_motion, app.plot_motion.data[1:3]), (app.plot_lumped, app.plot_lumped.data[1:5])):
            lo, hi = plot.scales["y"]["range"]
            m = hi / 10 ** math.floor(math.log10(hi))
            assert lo == -hi and round(m, 9) in (1, 2, 5), plot.scales
            assert max(np.abs(c).max() for c in cols) <= hi < 2.6 * max(np.abs(c).max() for c in cols)
    finally:
        app.stop()


def test_serve_refuses_a_bad_scene_or_cache_size_in_one_line(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from wilberviz.cli import app as cli

    def serve(*args):
        r = CliRunner().invoke(cli, ["serve", "--port", "0", "--elements", "100", *args])
        return r.exit_code, (getattr(r, "stderr", None) or r.output).strip()

    code, out = serve("--preset", "tunned")
    assert code == 2 and out == ("error: --preset tunned: no such scene: choose one of paper-nuts, tuned, detuned, "
                                 "lower-mode, upper-mode, paper-release, or a preset file (.toml)"), out
    code, out = serve("--preset", str(tmp_path / "mine.toml"))
    assert code == 2 and out == f"error: preset file '{tmp_path / 'mine.toml'}' does not exist", out
    (tmp_path / "bad.toml").write_text("[preset]\neccentricity_mm = 31\n")
    code, out = serve("--preset", str(tmp_path / "bad.toml"))
    assert code == 2 and "eccentricity_mm = 31 is out of range: must lie in [2.9625, 30.0375] mm" in out, out
    monkeypatch.setenv("WILBERVIZ_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("WILBERVIZ_RUN_CACHE_SIZE", "two gigs")
    code, out = serve("--preset", "tuned")
    assert code == 2 and out.startswith("error: WILBERVIZ_RUN_CACHE_SIZE = 'two gigs' is not a size"), out


ARENAS_AFTER_RESTARTS = """
import ctypes, os, sys, tempfile, time
import wilberviz.serve as serve
if sys.argv[1] == "unlimited":                    # the control: as before the fix
    serve.limit_malloc_arenas = lambda *a: False
from wilberviz.solver.pendulum.params import Parameters
app = serve.App(Parameters().with_values(discretization={"elements": 100}), port=0, log=lambda m: None)
deadline = time.monotonic() + 60
while not app.shown and time.monotonic() < deadline:
    time.sleep(0.1)
for k in range(4):                                # four restarts: four worker threads, each filling a timeline
    time.sleep(1.0)
    app.restart(eccentricity=0.008 + 0.001 * k)
time.sleep(1.0)
libc = ctypes.CDLL("libc.so.6")
libc.fopen.restype = ctypes.c_void_p
path = tempfile.mktemp()
f = libc.fopen(path.encode(), b"w")
libc.malloc_info(0, ctypes.c_void_p(f))
libc.fclose(ctypes.c_void_p(f))
print("arenas", open(path).read().count("<heap nr="), flush=True)
os.unlink(path)
os._exit(0)                                       # (not app.stop(): it would wait for the tuning's solves)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc arenas")
def test_restarts_share_two_malloc_arenas_so_the_memory_stays_flat():
    # glibc gave every thread an arena of its own and kept what was freed in it: arena after arena
    # filled with a run's frames (RSS 440 -> 792 MB in 55 minutes of a lecture, issue 17 item 8)
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"}
    runs = {mode: subprocess.Popen([sys.executable, "-c", ARENAS_AFTER_RESTARTS, mode], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env=env) for mode in ("limited", "unlimited")}
    counts = {}
    for mode, proc in runs.items():
        out, err = proc.communicate(timeout=180)
        m = re.search(r"arenas (\d+)", out)
        assert m, out + err
        counts[mode] = int(m.group(1))
    from wilberviz.allocator import MALLOC_ARENAS
    assert counts["limited"] <= MALLOC_ARENAS, counts
    assert counts["unlimited"] > MALLOC_ARENAS, f"the control made no more arenas: the test cannot fail ({counts})"


def test_no_environment_map_to_prefilter_a_tab_is_lit_by_two_lights(statics):
    # a tab prefilters an environment map (PMREM) right after it connects: without a GPU (headless
    # Chromium) that froze it for ~11 s here, ~40 s on a slower host (issue 17, item 7)
    from test_serve_browser import decode

    app = App(PARAMS, port=0, log=lambda msg: None, statics=statics)
    tabs = [ScriptedTab(app.port), ScriptedTab(app.viewer_port)]
    try:
        time.sleep(3.0)
    finally:
        for t in tabs:
            t.close()
        app.stop()
    for t in tabs:
        messages = [m for _, p in t.received for m in decode(p)]
        env = [m for m in messages if m["type"] == "EnvironmentMapMessage"]
        assert env and env[-1]["hdri_data"] is None, "an environment map is sent"
        lights = {m["type"] for m in messages if m["type"].endswith("LightMessage")}
        assert {"HemisphereLightMessage", "DirectionalLightMessage"} <= lights, lights
