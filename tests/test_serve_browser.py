"""`wilberviz serve` in headless Chromium: what a tab receives and draws (issue 17, items 3-5).

One server (the 100-element model: its first frame comes ~15 s after the URL) and one tab, opened
before the first frame, for all tests here, in this order:

- the plots of a tab opened before the first frame draw their lines once frames come;
- the spring's end stays at the bob's attachment point, in every websocket message the tab receives
  (viser's wire format decoded here) and in every picture it draws (read back from three.js);
- the number boxes: a value typed beyond its range is clamped with a message, text that is no number
  is replaced by the model's value, a launched mode's start is shown to 0.0001, disabled boxes take
  no input.
"""

import functools
import re
import time

import msgspec
import numpy as np
import pytest
import zstandard
from test_browser import served

from wilberviz.meshes import bob_parts
from wilberviz.scene import DETAIL
from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.params import Parameters

pytestmark = pytest.mark.browser

ELEMENTS = 100
PARAMS = Parameters().with_values(discretization={"elements": ELEMENTS})
SIDES = DETAIL["normal"][1]          # the tube's sides at the default detail


# -- viser's wire format ------------------------------------------------------------------------------
def decode(payload: bytes) -> list[dict]:
    """The messages of one websocket message of viser 1.1.1: [8 bytes msgpack size][8 bytes zstd size]
    [zstd(msgpack)][binary buffers, each 8-byte aligned], arrays replaced by {"__binary_index", "dtype"}."""
    n_inner, n_comp = int.from_bytes(payload[0:8], "little"), int.from_bytes(payload[8:16], "little")
    data = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(payload[16:16 + n_comp],
                                                                          max_output_size=n_inner))
    buffers, offset = [], 16 + n_comp
    for n in data.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(payload[offset:offset + n])
        offset += n

    def arrays(v):
        if isinstance(v, dict):
            if "__binary_index" in v and "dtype" in v:
                return np.frombuffer(buffers[v["__binary_index"]], dtype=np.dtype(v["dtype"]))
            return {k: arrays(x) for k, x in v.items()}
        if isinstance(v, list):
            return [arrays(x) for x in v]
        return v

    return [arrays(m) for m in data["messages"]]


# -- the bob's attachment point --------------------------------------------------------------------------
CYLINDER = bob_parts(PARAMS.bob)[0][1].vertices[:6]  # the first vertices of the bob's cylinder, body frame


@functools.cache
def attachment() -> np.ndarray:
    """The spring's end in the bob's body frame [m] (the model's joint)."""
    return Pendulum(PARAMS).joint.f2.p


def attachment_point(cylinder_world: np.ndarray) -> np.ndarray:
    """Where the drawn bob holds the spring: the rigid motion taking the cylinder's first vertices
    (body frame) to ``cylinder_world`` (Kabsch), applied to the body-frame attachment point."""
    a, b = CYLINDER - CYLINDER.mean(0), cylinder_world - cylinder_world.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    assert np.abs(a @ R.T - b).max() < 1e-5, "the drawn cylinder is not the bob's cylinder moved rigidly"
    return R @ (attachment() - CYLINDER.mean(0)) + cylinder_world.mean(0)


# read back in the page after each render: the spring's end (the mean of its first ring) and the first
# vertices of the bob's first mesh (its cylinder), both in world coordinates as drawn
RENDER_HOOK = """([sides, n]) => {
  const m = window.__viserMutable;
  if (!m || !m.scene || !m.nodeRefFromName["/spring"]) return false;
  const firstMesh = (o) => { let f = null; o && o.traverse((c) => {
    if (!f && c.isMesh && c.geometry && c.geometry.attributes.position) f = c; }); return f; };
  const bobNode = m.nodeRefFromName["/bob/cylinder"] || m.nodeRefFromName["/bob"];
  window.__drawn = [];
  m.scene.onAfterRender = () => {
    const spring = firstMesh(m.nodeRefFromName["/spring"]), bob = firstMesh(bobNode);
    if (!spring || !bob) return;
    const v = spring.position.clone(), row = [];
    const sp = spring.geometry.attributes.position, bp = bob.geometry.attributes.position;
    let c = [0, 0, 0];
    for (let i = 0; i < sides; i++) {
      v.fromBufferAttribute(sp, i).applyMatrix4(spring.matrixWorld);
      c = [c[0] + v.x / sides, c[1] + v.y / sides, c[2] + v.z / sides];
    }
    row.push(...c);
    for (let i = 0; i < n; i++) { v.fromBufferAttribute(bp, i).applyMatrix4(bob.matrixWorld); row.push(v.x, v.y, v.z); }
    window.__drawn.push(row);
  };
  return true;
}"""


class Tab:
    def __init__(self, server, page, port):
        self.server, self.page, self.port = server, page, port
        self.received: list[tuple[float, bytes]] = []

    def first_points(self, title: str, timeout: float, since: int = 0) -> int:
        """How many points the plot ``title`` had when the tab first received it after its message
        ``since`` (waits for it)."""
        deadline, seen = time.monotonic() + timeout, since
        while time.monotonic() < deadline:
            for _, payload in self.received[seen:]:
                seen += 1
                for m in decode(payload) if isinstance(payload, bytes) else ():
                    if m["type"] == "GuiUplotMessage" and m["props"].get("title") == title:
                        return len(m["props"]["data"][0])
            self.page.wait_for_timeout(100)       # (playwright delivers its events while it waits)
        raise AssertionError(f"the tab received no plot {title!r}")

    @staticmethod
    def _has_spring(payload) -> bool:
        return isinstance(payload, bytes) and any(
            m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/spring" and "vertices" in m["updates"]
            for m in decode(payload))

    def box(self, label: str):
        """The text box of the number labelled ``label`` (the first input of its row that is not hidden)."""
        return self.page.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::div"
                                 "[contains(@class,'mantine-Flex-root')][1]//input[not(@type='hidden')]").first

    def type_into(self, label: str, text: str) -> None:
        box = self.box(label)
        box.click()
        box.press("Control+A")
        box.press_sequentially(text, delay=30)

    def wait_value(self, label: str, value: str, timeout: float = 15.0) -> str:
        deadline = time.monotonic() + timeout
        while (got := self.box(label).input_value()) != value and time.monotonic() < deadline:
            self.page.wait_for_timeout(200)
        return got

    def said(self, pattern: str, timeout: float = 15.0) -> bool:
        try:
            self.server.wait_for(pattern, timeout)
            return True
        except AssertionError:
            return False


@pytest.fixture(scope="module")
def tab():
    with served("chromium-profile-serve", "--elements", str(ELEMENTS),
                viewport={"width": 1400, "height": 900}) as (server, port, ctx):
        page = ctx.new_page()
        t = Tab(server, page, port)
        page.on("websocket", lambda ws: ws.on(
            "framereceived", lambda payload: t.received.append((time.monotonic(), payload))))
        page.goto(f"http://127.0.0.1:{port}")
        yield t


PLOTS = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(({chart}) => ({
  title: chart.root.querySelector('.u-title')?.textContent ?? '',
  n: chart.data[0].length, x0: chart.data[0][0], x1: chart.data[0][chart.data[0].length - 1],
  min: chart.scales.x.min, max: chart.scales.x.max,
  ticks: (chart.axes[0]._splits ?? []).filter(Number.isFinite).length,
  shown: chart.root.offsetParent !== null && chart.width > 0}))"""


MODES_PLOT = "energy [mJ] in the lumped model's normal modes"


def assert_plots_draw_their_data(plots) -> None:
    for p in plots:
        assert np.isfinite(p["min"]) and np.isfinite(p["max"]) and p["max"] > p["min"], \
            f"plot {p['title']!r}: x range [{p['min']}, {p['max']}] for data over [{p['x0']}, {p['x1']}]"
        assert p["min"] <= p["x1"] and p["max"] >= p["x0"], f"plot {p['title']!r} shows none of its data: {p}"
        assert p["ticks"] >= 2 or not p["shown"], f"plot {p['title']!r} draws no x ticks: {p}"


def wait_for_plots(page, ok, timeout: float = 60.0) -> list[dict]:
    deadline = time.monotonic() + timeout
    while not ok(plots := page.evaluate(PLOTS)) and time.monotonic() < deadline:
        page.wait_for_timeout(500)
    assert ok(plots), plots
    page.wait_for_timeout(1000)  # a few more data pushes: the x range follows them
    return page.evaluate(PLOTS)


def test_a_plot_sent_before_its_data_draws_its_lines_once_they_come(tab):
    # The defect (issue 17, item 3): a tab opened before the first frame kept its plots empty, with no
    # x ticks - viser's plot takes its x range from its first data, and from none it became NaN. The
    # first frame now comes within a second of the URL, so a tab can no longer be sure to come before
    # it; the normal modes' energy plot is made when the phase portrait is shown: sent to the tab with
    # no data (one point) every time, then filled from the run, the same path as a live plot's.
    page = tab.page
    page.get_by_text("displacement =").first.wait_for(timeout=90_000)
    # the four live plots (the lumped and crossing plots wait for the tuning)
    plots = wait_for_plots(page, lambda ps: len(ps) == 4 and all(p["n"] >= 10 for p in ps))
    assert_plots_draw_their_data(plots)
    assert sum(p["shown"] for p in plots) >= 2, "the live plots are not on the page"
    page.get_by_text("Phase portrait and modes", exact=True).first.click()          # (the folder opens)
    show = page.get_by_text("Show the phase portrait and the modes' energies").first
    # viser sends a new plot's message after the next tick may have filled it (its props are shared
    # until sent): on a loaded host the tab can get it with its data. Then off and on again.
    for _ in range(5):
        since = len(tab.received)
        show.click()
        if tab.first_points(MODES_PLOT, timeout=30, since=since) <= 1:
            break
        show.click()
        page.wait_for_timeout(500)
    else:
        raise AssertionError("the modes' plot came with its data five times: nothing checked")
    plots = wait_for_plots(page, lambda ps: any(p["title"] == MODES_PLOT and p["n"] >= 10 for p in ps))
    modes = [p for p in plots if p["title"] == MODES_PLOT]
    assert modes[0]["shown"], modes
    assert_plots_draw_their_data(modes)


def test_the_springs_end_stays_at_the_bobs_attachment_point(tab):
    page = tab.page
    page.wait_for_function(RENDER_HOOK, arg=[SIDES, len(CYLINDER)], timeout=30_000)
    start = cursor = len(tab.received)
    springs, deadline = 0, time.monotonic() + 40
    while (springs < 100 or page.evaluate("window.__drawn.length") < 10) and time.monotonic() < deadline:
        tab.page.wait_for_timeout(500)
        new = tab.received[cursor:]
        cursor += len(new)
        springs += sum(tab._has_spring(p) for _, p in new)
    drawn = np.array(page.evaluate("window.__drawn"))
    received = list(tab.received[start:])

    # what the tab received: after every websocket message, the spring and the bob it has
    spring = cylinder = None
    misses, states = [], 0
    for _, payload in received:
        if not isinstance(payload, bytes):
            continue
        touched = False
        for m in decode(payload):
            if m["type"] == "SceneNodeUpdateMessage" and "vertices" in m["updates"]:
                if m["name"] == "/spring":
                    spring, touched = m["updates"]["vertices"].reshape(-1, 3), True
                elif m["name"] == "/bob/cylinder":
                    cylinder, touched = m["updates"]["vertices"].reshape(-1, 3), True
        if touched and spring is not None and cylinder is not None:
            states += 1
            miss = np.linalg.norm(spring[:SIDES].mean(0) - attachment_point(cylinder[:len(CYLINDER)].astype(float)))
            misses.append(miss)
    # what the tab drew: after every render
    drawn_misses = [np.linalg.norm(row[:3] - attachment_point(row[3:].reshape(-1, 3))) for row in drawn]
    assert len(drawn_misses) >= 10, f"only {len(drawn_misses)} renders"
    assert max(drawn_misses) < 1e-3, (f"the drawn spring's end is up to {max(drawn_misses) * 1e3:.1f} mm from the "
                                      f"bob's attachment point ({sum(d >= 1e-3 for d in drawn_misses)} of "
                                      f"{len(drawn_misses)} renders)")
    assert states >= 100, f"only {states} spring and bob states received"
    assert max(misses) < 1e-3, (f"the spring's end is up to {max(misses) * 1e3:.1f} mm from the bob's attachment "
                                f"point in {sum(m >= 1e-3 for m in misses)} of {states} received states")


def test_a_number_beyond_its_range_is_clamped_with_a_message(tab):
    tab.type_into("Initial twist [deg]", "1e9")
    got = tab.wait_value("Initial twist [deg]", "180")
    assert got == "180", f"1e9 typed into Initial twist shows {got!r}"
    assert tab.said(r"Out of range: initial twist = 1e\+09 deg must lie in \[-180, 180\] deg: set to 180 deg")
    tab.page.get_by_text("must lie in [-180, 180] deg").first.wait_for(timeout=10_000)


def test_text_that_is_no_number_is_replaced_by_the_models_value(tab):
    tab.type_into("Pull down [mm]", "abc")
    got = tab.wait_value("Pull down [mm]", "30")
    assert got == "30", f"'abc' typed into Pull down leaves {got!r} (the model's pull down is 30 mm)"
    assert tab.said(r"Not a number: pull down: 'abc' is not a number; kept 30 mm")
    twisted, n = float(tab.box("Initial twist [deg]").input_value()) != 0.0, len(tab.server.lines)
    tab.type_into("Initial twist [deg]", "0")          # back to an untwisted start
    assert tab.wait_value("Initial twist [deg]", "0") == "0"
    # and its restart, after the debounce: else it can come after the next test's click, which reads
    # the first restart after it (seen on a loaded host)
    deadline = time.monotonic() + 20
    while twisted and not any(re.search(r"restart \d+: .* twist 0 deg", line) for line in tab.server.lines[n:]):
        assert time.monotonic() < deadline, "typing 0 into Initial twist restarted nothing"
        tab.page.wait_for_timeout(200)


def test_a_launched_modes_start_is_shown_with_its_digits(tab):
    page = tab.page
    page.get_by_text("Normal modes").first.click()
    button = page.get_by_role("button", name="Launch lower mode")
    deadline = time.monotonic() + 60
    while button.is_disabled() and time.monotonic() < deadline:
        tab.page.wait_for_timeout(500)
    n = len(tab.server.lines)
    button.click()
    deadline = time.monotonic() + 20
    m = None
    while m is None and time.monotonic() < deadline:
        m = next((m for line in tab.server.lines[n:]
                  if (m := re.search(r"restart \d+: .* displacement ([-\d.e+]+) mm, twist ([-\d.e+]+) deg", line))),
                 None)
        tab.page.wait_for_timeout(200)
    assert m, "the mode was not launched:\n" + "\n".join(tab.server.lines[n:])
    disp, twist = float(m.group(1)), float(m.group(2))
    deadline = time.monotonic() + 10                  # the boxes follow the restart within a frame or two
    while True:
        shown_disp, shown_twist = tab.box("Pull down [mm]").input_value(), tab.box("Initial twist [deg]").input_value()
        if abs(float(shown_disp) - disp) < 6e-5 or time.monotonic() > deadline:
            break
        tab.page.wait_for_timeout(200)
    assert abs(float(shown_disp) - disp) < 6e-5, f"pull down {disp} mm shown as {shown_disp!r}"
    assert abs(float(shown_twist) - twist) < 6e-5, f"twist {twist} deg shown as {shown_twist!r}"


def test_the_papers_start_disables_the_pull_down_and_twist_boxes(tab):
    page = tab.page
    page.locator("xpath=//*[normalize-space(text())='Start']/ancestor::div[contains(@class,'mantine-Flex-root')][1]"
                 "//input").first.click()
    page.get_by_text("release from unloaded spring (paper)").first.click()
    for label in ("Pull down [mm]", "Initial twist [deg]"):
        box = tab.box(label)
        slider = page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::*[@role='slider'][1]")
        deadline = time.monotonic() + 10
        while not box.is_disabled() and time.monotonic() < deadline:
            tab.page.wait_for_timeout(200)
        assert box.is_disabled(), f"the {label} box stays editable with the paper's start"
        assert slider.get_attribute("aria-disabled") == "true", f"the {label} slider stays enabled"
        shown = page.locator(f"xpath=//*[normalize-space(text())='{label}']/ancestor::div"
                             "[contains(@class,'mantine-Flex-root')][1]//input[not(@type='hidden')]")
        editable = [i for i in range(shown.count()) if shown.nth(i).is_visible() and shown.nth(i).is_enabled()]
        assert not editable, f"a {label} box stays editable with the paper's start"
