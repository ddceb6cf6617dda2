"""`wilberviz serve` for a hall and a projector, in headless Chromium (issue 17): a viewer's tab on the
viewers' URL beside the lecturer's tab.

One server (the 100-element model) and two tabs for all tests here, in this order:

- the viewer's tab receives at most 100 kB/s (also at the player's full 30 frames a second), the
  spring's centreline and the bob's pose, while the lecturer's tab gets the full tube; in what the
  viewer's tab receives and in what it draws the spring's end stays at the bob's attachment point;
- the initial camera frames the pendulum, clamp to the bob's lowest point, filling most of the view's
  height; "Fit view" frames it again in both tabs after the lecturer has zoomed out;
- "Projector layout" docks the panel at a third of the screen's width (the plots as wide), enlarges
  the fonts and keeps the readout in view while the panel scrolls.
"""

import re
import time

import numpy as np
import pytest
from test_browser import served
from test_serve_browser import decode

from wilberviz.player import FRAME_HZ
from wilberviz.scene import DETAIL, view_span
from wilberviz.solver.pendulum.params import Parameters

pytestmark = pytest.mark.browser

ELEMENTS = 100
PARAMS = Parameters().with_values(discretization={"elements": ELEMENTS})
SCREEN = {"width": 1920, "height": 1080}     # the projector's (SwiftShader draws it slowly: only when needed)
SMALL = {"width": 800, "height": 450}
PHONE = {"width": 412, "height": 800}
BUDGET = 100e3               # [bytes/s] a viewer's tab

# the spring's end in the bob's body frame (the model's joint: the helix's end, half the wire's diameter
# above the cylinder's top; within 0.01 mm)
JOINT = np.array([PARAMS.spring.coil_radius, 0.0, PARAMS.bob.cylinder_height / 2 + PARAMS.spring.wire_diameter / 2])

# after each render of the viewer's tab: the spring's first drawn point (the bob's end of the spline) in
# the bob's body frame, through the inverse of the bob's drawn instance matrix; installed with the page
# (an init script), as soon as the scene exists
VIEWER_RENDER_HOOK = """window.__drawn = [];
const install = setInterval(() => {
  const m = window.__viserMutable;
  if (!m || !m.scene) return;
  clearInterval(install);
  const find = (name, pred) => { let f = null; const o = m.nodeRefFromName[name];
    o && o.traverse((c) => { if (!f && pred(c)) f = c; }); return f; };
  m.scene.onAfterRender = () => {
    const line = find("/spring", (c) => c.geometry && c.geometry.attributes.instanceStart);
    const bob = find("/bob", (c) => c.isInstancedMesh2 && c.instancesCount > 0);
    if (!line || !bob) return;
    const a = line.geometry.attributes.instanceStart;
    const v = line.position.clone().set(a.getX(0), a.getY(0), a.getZ(0)).applyMatrix4(line.matrixWorld);
    const M = bob.matrixWorld.clone();
    bob.getMatrixAt(0, M);
    M.premultiply(bob.matrixWorld).invert();
    v.applyMatrix4(M);
    window.__drawn.push([v.x, v.y, v.z]);
  };
}, 100);"""

# the camera's projection of world points given in viser's coordinates (z up), as normalized device
# coordinates (x, y in [-1, 1] on the screen)
PROJECT = """(points) => {
  const m = window.__viserMutable, cam = m.camera, root = m.nodeRefFromName["/clamp"].parent;
  cam.updateMatrixWorld();
  return points.map(([x, y, z]) => {
    const v = cam.position.clone().set(x, y, z).applyMatrix4(root.matrixWorld).project(cam);
    return [v.x, v.y];
  });
}"""

PLOT_WIDTHS = """() => Object.values(window.__viserTestpoints?.uplots ?? {})
  .filter(({chart}) => chart.root.offsetParent !== null && chart.width > 0).map(({chart}) => chart.width)"""

# the readout (its line "t = ... displacement = ...") as the tab shows it: an element inside the window
# that no other element covers at its centre
READOUT_SHOWN = """() => {
  const els = [...document.querySelectorAll('p, div, span')].filter((e) =>
    /displacement = /.test(e.textContent) && e.children.length === 0);
  return els.some((e) => { const r = e.getBoundingClientRect();
    if (r.width === 0 || r.bottom <= 0 || r.top >= innerHeight || r.right <= 0 || r.left >= innerWidth) return false;
    const x = Math.min(Math.max(r.left + r.width / 2, 0), innerWidth - 1);
    const y = Math.min(Math.max(r.top + r.height / 2, 0), innerHeight - 1);
    const hit = document.elementFromPoint(x, y);
    return hit !== null && (e.contains(hit) || hit.contains(e)); });
}"""

SCROLL_PANELS_DOWN = """() => { let n = 0;
  for (const e of document.querySelectorAll('*')) {
    const s = getComputedStyle(e);
    if (/(auto|scroll)/.test(s.overflowY) && e.scrollHeight > e.clientHeight + 20) {
      e.scrollTop = e.scrollHeight; n++; }
  }
  return n; }"""


class Tab:
    def __init__(self, page):
        self.page = page
        self.received: list[tuple[float, bytes]] = []
        page.on("websocket", lambda ws: ws.on(
            "framereceived", lambda payload: self.received.append((time.monotonic(), payload))))

    def window(self, t0: float, t1: float) -> list[bytes]:
        return [p for t, p in self.received if t0 <= t < t1 and isinstance(p, bytes)]

    def span_on_screen(self) -> tuple[float, float, float]:
        """(y of the clamp's top, y of the bob's lowest point, the largest |x|) in the view, NDC."""
        top, bottom = view_span(PARAMS, None, "equilibrium", 0.03)
        (xt, yt), (xb, yb) = self.page.evaluate(PROJECT, [[0.0, 0.0, top], [0.0, 0.0, bottom]])
        return yt, yb, max(abs(xt), abs(xb))


@pytest.fixture(scope="module")
def tabs():
    with served("chromium-profile-viewers", "--elements", str(ELEMENTS), viewport=SMALL) as (server, port, ctx):
        viewers = server.wait_for(r"viewers .* at http://[\d.]+:(\d+)", 5)
        lecturer, viewer = Tab(ctx.new_page()), Tab(ctx.new_page())
        viewer.page.set_viewport_size(PHONE)
        viewer.page.add_init_script(VIEWER_RENDER_HOOK)
        lecturer.page.goto(f"http://127.0.0.1:{port}")
        viewer.page.goto(f"http://127.0.0.1:{viewers.group(1)}")
        for t in (lecturer, viewer):
            t.page.get_by_text("displacement =").first.wait_for(timeout=90_000)
        yield server, lecturer, viewer


def spring_updates(payload: bytes) -> list[dict]:
    return [m for m in decode(payload) if m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/spring"]


def test_a_viewers_tab_gets_at_most_100_kB_per_second_and_the_lecturers_the_full_tube(tabs):
    server, lecturer, viewer = tabs
    t0 = time.monotonic()
    viewer.page.wait_for_timeout(5000)                  # (playwright delivers the frames while it waits)
    t1 = time.monotonic()
    drawn = np.array(viewer.page.evaluate("window.__drawn") or np.zeros((0, 3)))

    # the lecturer's tab: the tube's vertices, as before
    sides = DETAIL["normal"][1]
    tube = [m["updates"]["vertices"] for p in lecturer.window(t0, t1) for m in spring_updates(p)
            if "vertices" in m["updates"]]
    assert len(tube) >= 10, f"the lecturer's tab received {len(tube)} spring meshes in {t1 - t0:.0f} s"
    assert all(len(v) == (ELEMENTS * DETAIL["normal"][0] + 1) * sides * 3 for v in tube), "not the full tube"

    # the viewer's tab: bytes per second, as received and at the player's full frame rate
    payloads = viewer.window(t0, t1)
    frames = [p for p in payloads if spring_updates(p)]
    total = sum(len(p) for p in payloads)
    rate = total / (t1 - t0)
    per_frame = sum(len(p) for p in frames) / max(len(frames), 1)
    at_full_rate = per_frame * FRAME_HZ + (total - sum(len(p) for p in frames)) / (t1 - t0)
    assert len(frames) >= 20, f"the viewer's tab received {len(frames)} frames in {t1 - t0:.0f} s"
    assert not any("vertices" in m["updates"] for p in frames for m in spring_updates(p)), "a tube sent to a viewer"
    assert rate <= BUDGET and at_full_rate <= BUDGET, (
        f"a viewer's tab receives {rate / 1e3:.1f} kB/s ({len(frames) / (t1 - t0):.1f} frames/s; "
        f"{per_frame / 1e3:.2f} kB a frame: {at_full_rate / 1e3:.1f} kB/s at {FRAME_HZ:g} frames/s)")

    # the spring's end at the bob's attachment point, in what the viewer received...
    points = pose = None
    misses = []
    for p in viewer.window(0.0, t1):
        for m in decode(p):
            if m["type"] != "SceneNodeUpdateMessage":
                continue
            u = m["updates"]
            if m["name"] == "/spring" and "points" in u:
                points = u["points"].reshape(-1, 3)
            elif m["name"] == "/bob" and "batched_positions" in u:
                pose = (u["batched_positions"].reshape(3), pose[1] if pose else None)
            elif m["name"] == "/bob" and "batched_wxyzs" in u:
                pose = (pose[0] if pose else None, u["batched_wxyzs"].reshape(4))
        if points is not None and pose and pose[0] is not None and pose[1] is not None:
            w, x, y, z = pose[1].astype(float)
            R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                          [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                          [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            misses.append(np.linalg.norm(R.T @ (points[0] - pose[0]) - JOINT))
    assert len(misses) >= 20 and max(misses) < 1e-3, (
        f"the received spring's end is up to {max(misses, default=np.nan) * 1e3:.1f} mm from the bob "
        f"({len(misses)} states)")
    # ... and in what it drew
    assert len(drawn) >= 5, f"only {len(drawn)} renders of the viewer's tab"
    drawn_misses = np.linalg.norm(drawn - JOINT, axis=1)
    assert drawn_misses.max() < 1e-3, (f"the drawn spring's end is up to {drawn_misses.max() * 1e3:.1f} mm from "
                                       f"the bob ({(drawn_misses >= 1e-3).sum()} of {len(drawn)} renders)")


def fills_the_view(tab: Tab) -> tuple[bool, tuple]:
    yt, yb, x = tab.span_on_screen()
    return (yt <= 1.0 and yb >= -1.0 and x <= 1.0 and (yt - yb) / 2 >= 0.65), (yt, yb, x)


def test_the_pendulum_fills_the_view_at_start_and_fit_view_frames_it_again(tabs):
    _server, lecturer, viewer = tabs
    for t in (lecturer, viewer):
        ok, s = fills_the_view(t)
        assert ok, f"at start the clamp's top and the bob's lowest point are at y = {s[0]:.2f}, {s[1]:.2f} (NDC)"
    for t in (lecturer, viewer):                        # both zoom out
        t.page.mouse.move(150, 200)
        for _ in range(4):
            t.page.mouse.wheel(0, 600)
    for t in (lecturer, viewer):
        deadline = time.monotonic() + 10
        while (ok := fills_the_view(t))[0] and time.monotonic() < deadline:
            t.page.wait_for_timeout(200)
        assert not ok[0], f"zooming out did not move the camera: {ok[1]}"
    lecturer.page.get_by_role("button", name="Fit view").click()
    for t in (lecturer, viewer):
        deadline = time.monotonic() + 15
        while not (ok := fills_the_view(t))[0] and time.monotonic() < deadline:
            t.page.wait_for_timeout(300)
        assert ok[0], f"after Fit view the pendulum spans y = {ok[1][0]:.2f} to {ok[1][1]:.2f} (NDC): not framed"


def test_the_projector_layout_is_one_click_away(tabs):
    _server, lecturer, viewer = tabs
    page = lecturer.page
    viewer.page.close()                                 # (one tab less for SwiftShader to draw)
    page.set_viewport_size(SCREEN)
    page.wait_for_timeout(500)
    label = page.get_by_text("Nut eccentricity [mm]").first
    font_before = float(page.evaluate("(e) => parseFloat(getComputedStyle(e).fontSize)", label.element_handle()))
    before = page.evaluate(PLOT_WIDTHS)
    assert before and max(before) < SCREEN["width"] / 3, f"plots {before} px wide before the projector layout"
    page.get_by_role("button", name="Projector layout").click()
    deadline = time.monotonic() + 15
    while (min(widths := page.evaluate(PLOT_WIDTHS) or [0]) < SCREEN["width"] / 3 and time.monotonic() < deadline):
        page.wait_for_timeout(300)
    assert min(widths) >= SCREEN["width"] / 3, f"plots {widths} px wide on a {SCREEN['width']} px screen"
    font_after = float(page.evaluate("(e) => parseFloat(getComputedStyle(e).fontSize)", label.element_handle()))
    assert font_after >= 1.25 * font_before, f"fonts {font_before} -> {font_after} px"
    assert page.evaluate(SCROLL_PANELS_DOWN) >= 1, "the panel does not scroll"
    page.wait_for_timeout(800)
    assert page.evaluate(READOUT_SHOWN), "the readout scrolled out of view in the projector layout"
    text = " ".join(page.get_by_text("displacement =").first.inner_text().split())
    assert re.search(r"t = +[\d.]+ s", text), text
