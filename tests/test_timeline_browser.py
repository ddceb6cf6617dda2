"""`wilberviz serve` in headless Chromium: the timeline, the lecture scenes and the run cache (issue 18).

One server (the 100-element model, its run cache and static cache in a fresh directory) and one tab,
in this order:

- scrubbing: the clock typed back to a moment shows the bob exactly as it was then and moves the
  plots' playhead line there; a frame back, and the jump to the start;
- each scene of the Scene dropdown starts its run: the nuts, the start, the pull-down and the twist
  the server sends to the panel, and the first readout of the new run (displacement and twist at
  t = 0, as the server computes them);
- a scene played before comes from the run cache: the status line says so and the frames it cached
  are there with its first frame (how soon after the click is a figure: `benchmarks/live.py`'s
  latency section, restarts from a run cache).
"""

import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from test_browser import READOUT, served
from test_serve_browser import Tab, decode

from wilberviz.controls import format_number
from wilberviz.live import LiveSettings
from wilberviz.presets import BY_NAME, MODE_AMPLITUDE, MODE_MAX_TWIST, PRESETS
from wilberviz.solver.pendulum.params import Parameters

pytestmark = pytest.mark.browser

ELEMENTS = 100
PARAMS = Parameters().with_values(discretization={"elements": ELEMENTS})
INTERVAL = LiveSettings(eccentricity=PARAMS.bob.eccentricity).frame_interval


def readout(page) -> tuple[float, float, float]:
    text = " ".join(page.get_by_text("displacement =").first.inner_text().split())
    m = READOUT.search(text)
    assert m, f"unreadable readout {text!r}"
    return tuple(float(x) for x in m.groups())


def panel(page) -> str:
    """The readout markdown's whole text (status line, readout, inertia line)."""
    return " ".join(page.get_by_text("displacement =").first.locator("xpath=ancestor::div[1]").inner_text().split())


def wait_for(page, condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = condition()
        if got:
            return got
        page.wait_for_timeout(100)
    raise AssertionError(what)


def bob_states(received, since: int = 0) -> list[tuple[float, np.ndarray]]:
    """(arrival, cylinder vertices) of every bob the tab received after message ``since``."""
    out = []
    for arrived, payload in received[since:]:
        if not isinstance(payload, bytes):
            continue
        for m in decode(payload):
            v = (m.get("updates") or m.get("props") or {}).get("vertices")
            if m.get("name") == "/bob/cylinder" and v is not None:
                out.append((arrived, np.asarray(v, dtype=float).reshape(-1, 3)))
    return out


def settled_bob(tab: Tab, quiet: float = 0.6, timeout: float = 20.0) -> np.ndarray:
    """The bob the tab has once no new one came for ``quiet`` seconds (paused, or after a seek)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        n = len(tab.received)
        tab.page.wait_for_timeout(int(quiet * 1000))
        if len(tab.received) == n or not bob_states(tab.received, n):
            states = bob_states(tab.received)
            assert states, "the tab received no bob"
            return states[-1][1]
    raise AssertionError("the bob never came to rest")


PLAYHEAD = """(title) => {
  const chart = Object.values(window.__viserTestpoints?.uplots ?? {}).map(u => u.chart)
    .find(c => (c.root.querySelector('.u-title')?.textContent ?? '') === title);
  if (!chart) return null;
  const k = chart.series.findIndex(s => s.label === 'playhead');
  const x = chart.data[0], y = chart.data[k];
  for (let i = 0; i < y.length; i++) if (y[i] >= 0.5) return [x[i], x[0], x[x.length - 1]];
  return null;
}"""
MOTION, ENERGY = "displacement [mm] and twist [deg]", "energy [mJ]: bouncing and twisting, the bob's kinetic, potential"


def playhead(page, title: str) -> tuple[float, float, float]:
    got = page.evaluate(PLAYHEAD, title)
    assert got is not None, f"the plot {title!r} has no playhead"
    return tuple(got)


def choose_scene(page, label: str) -> float:
    """Pick ``label`` in the Scene dropdown; the time of the click on the option."""
    page.locator("xpath=//*[normalize-space(text())='Scene']/ancestor::div[contains(@class,'mantine-Flex-root')][1]"
                 "//input").first.click()
    option = page.get_by_role("option", name=label, exact=True)
    option.wait_for(timeout=10_000)
    t = time.monotonic()
    option.click()
    return t


@pytest.fixture(scope="module")
def tab(tmp_path_factory):
    cache_dir = tmp_path_factory.mktemp("cache")          # the run cache on, in a fresh directory
    with served("chromium-profile-timeline", "--elements", str(ELEMENTS), viewport={"width": 1100, "height": 760},
                env={"WILBERVIZ_CACHE_DIR": str(cache_dir)}) as (server, port, ctx):
        page = ctx.new_page()
        page.set_default_timeout(90_000)     # SwiftShader on a loaded host holds the page for seconds
        t = Tab(server, page, port)
        t.cache_dir = Path(cache_dir)
        page.on("websocket", lambda ws: ws.on(
            "framereceived", lambda payload: t.received.append((time.monotonic(), payload))))
        page.goto(f"http://127.0.0.1:{port}")
        page.get_by_text("displacement =").first.wait_for(timeout=120_000)
        yield t


def at_playhead(page, title: str, t: float, tol: float = 0.006) -> bool:
    """The plot the tab has draws its playhead line at ``t``, among its data (not at an end of them:
    the plot shows time on both sides of a clock moved back)."""
    x, lo, hi = playhead(page, title)
    return abs(x - t) < tol and lo < x < hi


def test_scrubbing_moves_the_bob_and_the_plots_playhead_to_the_chosen_time(tab):
    page = tab.page
    wait_for(page, lambda: readout(page)[0] >= 0.1, 90, "the run did not play")
    page.get_by_role("button", name="Pause").click()
    bob_then = settled_bob(tab)                         # the bob as played, at the paused clock
    tab.page.wait_for_timeout(500)                      # (the panel is written 5 times a second)
    t_then, z_then, a_then = readout(page)
    box = tab.box("Time [s]").input_value()
    assert abs(float(box) - t_then) < 0.006, f"the time box shows {box} at t = {t_then}"
    # forward into what the solver computed meanwhile, then back to the moment paused at
    slider = page.locator("xpath=//*[normalize-space(text())='Time [s]']/following::*[@role='slider'][1]")
    later = f"{float(box) + 0.3:.3f}"
    wait_for(page, lambda: float(slider.get_attribute("aria-valuemax")) >= float(later), 90,
             "the solver computed nothing ahead while paused")
    tab.type_into("Time [s]", later)
    wait_for(page, lambda: abs(readout(page)[0] - float(later)) < 0.015, 15, f"the clock did not go to {later} s")
    assert not np.allclose(settled_bob(tab), bob_then, atol=1e-4), "the bob did not move 0.3 s on"
    wait_for(page, lambda: at_playhead(page, MOTION, float(later), INTERVAL / 2 + 0.001), 10,
             f"the playhead is not at {later}: {playhead(page, MOTION)}")   # (the frame nearest the time typed)

    tab.type_into("Time [s]", box)
    wait_for(page, lambda: abs(readout(page)[0] - t_then) < 0.006, 15, f"the clock did not go back to {box} s")
    bob_now = settled_bob(tab)
    assert np.abs(bob_now - bob_then).max() < 1e-6, "the bob is not where it was at that time"
    assert readout(page) == (t_then, z_then, a_then)
    for title in (MOTION, ENERGY):
        wait_for(page, lambda title=title: at_playhead(page, title, float(box)), 10,
                 f"{title}: the playhead is at {playhead(page, title)}, not {box}")

    page.get_by_role("button", name="< frame").click()
    back = float(box) - INTERVAL
    wait_for(page, lambda: abs(float(tab.box("Time [s]").input_value()) - back) < 0.0015, 15, "no frame back")
    wait_for(page, lambda: abs(readout(page)[0] - back) < 0.006, 10, "the readout did not go a frame back")
    assert np.abs(settled_bob(tab) - bob_then).max() > 1e-6, "a frame back shows the same bob"
    wait_for(page, lambda: at_playhead(page, MOTION, back), 10, "the playhead did not go a frame back")
    page.get_by_role("button", name="|< start").click()
    wait_for(page, lambda: readout(page)[0] == 0.0, 15, "no jump to the start")
    assert readout(page)[1:] == (-30.0, 0.0), "the start is not the pulled-down rest"


def expected_scenes(cache_dir: Path) -> dict:
    """{label: (e [mm], start, pull-down [mm], twist [deg])} as the server resolves them (its tuning read
    from the static cache it wrote)."""
    from wilberviz.live import Statics
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.studies.tune import mode_start

    os.environ["WILBERVIZ_CACHE_DIR"] = str(cache_dir)
    try:
        statics = Statics()
        tune = statics.tuning(Pendulum(PARAMS))
        out = {}
        for p in PRESETS:
            e = tune.eccentricity if p.eccentricity == "tuned" else p.eccentricity
            d, tw = p.displacement, p.twist
            if p.mode is not None:
                L = statics.lumped(PARAMS.with_values(bob={"eccentricity": e}))
                d, tw = mode_start(L, p.mode, amplitude=MODE_AMPLITUDE, max_twist=MODE_MAX_TWIST)
            out[p.label] = (e * 1e3, p.start, d * 1e3, math.degrees(tw))
        return out
    finally:
        os.environ["WILBERVIZ_CACHE_DIR"] = "off"


def test_each_scene_starts_its_run(tab):
    page = tab.page
    wait_for(page, lambda: not page.get_by_role("button", name="Tune nuts").is_disabled(), 90,
             "the tuning was never computed")
    want = expected_scenes(tab.cache_dir)
    if page.get_by_role("button", name="Pause").count():
        page.get_by_role("button", name="Pause").click()     # paused, a new run shows its first frame
    start_labels = {"equilibrium": "pull down from equilibrium", "unloaded": "release from unloaded spring (paper)"}
    for p in PRESETS:
        e_mm, start, d_mm, tw_deg = want[p.label]
        n = len(tab.server.lines)
        choose_scene(page, p.label)
        assert tab.said(rf"restart \d+: eccentricity {e_mm:.2f} mm, start {start}.*\(scene: {re.escape(p.label)}\)"), \
            "\n".join(tab.server.lines[n:])
        # what the server sends to the panel
        assert tab.wait_value("Nut eccentricity [mm]", format_number(e_mm)) == format_number(e_mm), p.label
        start_box = page.locator("xpath=//*[normalize-space(text())='Start']/ancestor::div"
                                 "[contains(@class,'mantine-Flex-root')][1]//input").first
        wait_for(page, lambda box=start_box, label=start_labels[start]: box.input_value() == label, 10,
                 f"{p.label}: the start shown")
        if start == "equilibrium":
            assert tab.wait_value("Pull down [mm]", format_number(d_mm)) == format_number(d_mm), p.label
            assert tab.wait_value("Initial twist [deg]", format_number(tw_deg)) == format_number(tw_deg), p.label
        page.get_by_text(p.note).first.wait_for(timeout=10_000)
        assert scene_shown(page) == p.label
        # the new run's first frame, as the server computes it: the bob at rest where the scene starts.
        # (Paused, the run before shows its own first frame until the new one comes - at the same e for
        # the modes after the tuned nuts - so the wait is for the scene's start, not for any t = 0.)
        e_line = f"e = {e_mm:.2f} mm"

        def at_start(r, d_mm=d_mm, tw_deg=tw_deg, start=start) -> bool:
            if start == "equilibrium":
                return abs(r[1] + d_mm) < 0.11 and abs(r[2] - tw_deg) < 0.11
            return r[1] > 50             # the paper's release: the unloaded spring, far above the equilibrium

        wait_for(page, lambda line=e_line: (r := readout(page))[0] == 0.0 and line in panel(page) and at_start(r),
                 60, f"{p.label}: no first frame at the scene's start within 60 s")


def scene_shown(page) -> str:
    return page.locator("xpath=//*[normalize-space(text())='Scene']/ancestor::div"
                        "[contains(@class,'mantine-Flex-root')][1]//input").first.input_value()


def test_a_cached_scene_starts_with_its_cached_frames(tab):
    page = tab.page
    release = BY_NAME["paper-release"].label
    if scene_shown(page) != release:                  # (the scenes' test ends with it, paused)
        choose_scene(page, release)
    slider = page.locator("xpath=//*[normalize-space(text())='Time [s]']/following::*[@role='slider'][1]")
    wait_for(page, lambda: float(slider.get_attribute("aria-valuemax")) >= 1.2, 90,
             "the paper's release did not compute 1.2 s")
    before = set(tab.cache_dir.glob("runs/run-*.npz"))
    n = len(tab.received)
    choose_scene(page, BY_NAME["paper-nuts"].label)               # the release stops, and is cached
    wait_for(page, lambda: set(tab.cache_dir.glob("runs/run-*.npz")) - before, 30, "the release was not cached")
    wait_for(page, lambda: readout(page) == (0.0, -30.0, 0.0) and "e = 7.75 mm" in panel(page), 60,
             "the paper's nuts did not start")
    page.wait_for_timeout(300)
    highest = max(v[:, 2].mean() for _, v in bob_states(tab.received, n))     # the pulled-down bob
    n = len(tab.received)
    clicked = choose_scene(page, release)
    arrived = wait_for(page, lambda: next((a for a, v in bob_states(tab.received, n)
                                           if v[:, 2].mean() > highest + 0.05), None),
                       10, "the cached release's first frame did not come")
    wait_for(page, lambda: "from the run cache" in panel(page), 10, "the status line does not say the run is cached")
    extent = float(slider.get_attribute("aria-valuemax"))
    print(f"cached scene: first frame {(arrived - clicked) * 1e3:.0f} ms after the click, {extent:g} s there")
    assert extent >= 1.2, f"the timeline reaches {extent} s: not the cached 1.2 s"
