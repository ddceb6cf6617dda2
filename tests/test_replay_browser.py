"""`wilberviz replay FILE --web` in headless Chromium: the printed URL opens the recording.

Rerun's web viewer draws everything on a canvas, so the page has no text to read. What the viewer holds
is read from the page instead: its start script keeps the viewer's handle as ``window._handle``, whose
``save_recording()`` encodes the active recording as .rrd bytes (it throws "No active recording" on the
welcome screen). The test decodes them with Rerun's own reader and compares the recording id and entity
paths with the file that was replayed. A screenshot goes to ``test-artifacts/replay.png``.
"""

import base64
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from rerun.chunk import RrdReader
from test_browser import ARTIFACTS, CHROMIUM_ARGS, ROOT, Server, free_port, sigint_default

pytestmark = pytest.mark.browser

ENTITIES = {"/world/spring", "/world/bob/mesh", "/world/clamp", "/plots/motion/displacement", "/plots/motion/twist",
            "/plots/exchange/bouncing", "/plots/exchange/twisting"}
URL = r"Rerun web viewer: (http://127\.0\.0\.1:(\d+)\S*)"
# the active recording of the viewer's page as base64 .rrd bytes, or "ERR" and why not
SAVE = """() => {
    if (window._handle === undefined) return "ERR the viewer has not started";
    let b;
    try { b = window._handle.save_recording(); } catch (e) { return "ERR " + e; }
    let s = "";
    for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
    return btoa(s);
}"""


def wilberviz() -> list[str]:
    exe = Path(sys.executable).with_name("wilberviz")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "wilberviz.cli"]


class Replay(Server):
    """`wilberviz replay FILE --web --port PORT` as a child process in its own process group."""

    def __init__(self, path: Path, port: int):
        self.lines: list[str] = []
        self.proc = subprocess.Popen(wilberviz() + ["replay", str(path), "--web", "--port", str(port)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                                     start_new_session=True, preexec_fn=sigint_default)
        threading.Thread(target=self._read, daemon=True).start()


def recording_id(path: Path) -> str:
    return RrdReader(str(path)).recordings()[0].recording_id


def shown(page, tmp: Path, timeout: float = 45.0) -> tuple[str, set[str]]:
    """(recording id, entity paths) of the recording the viewer on ``page`` shows, once it holds the
    entities of a wilberviz recording; fails with the viewer's last answer after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    answer = "nothing"
    while time.monotonic() < deadline:
        got = page.evaluate(SAVE)
        if got.startswith("ERR"):
            answer = got[4:]
        else:
            tmp.write_bytes(base64.b64decode(got))
            try:
                reader = RrdReader(str(tmp))
                entities = {str(ch.entity_path) for ch in reader.store().stream()}
                answer = f"a recording with {sorted(entities)}"
                if ENTITIES <= entities:
                    return reader.recordings()[0].recording_id, entities
            except ValueError as exc:          # the first bytes: the store's header only
                answer = str(exc)
        time.sleep(0.5)
    raise AssertionError(f"after {timeout:.0f} s the viewer shows no wilberviz recording: {answer}")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Two short recordings (two recording ids), recorded at the same time."""
    d = tmp_path_factory.mktemp("replay")
    paths = (d / "first.rrd", d / "second.rrd")
    runs = [subprocess.Popen(wilberviz() + ["record", "--t-end", t_end, "--out", str(path)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
            for t_end, path in zip(("0.1", "0.05"), paths)]
    try:
        for run in runs:
            _, err = run.communicate(timeout=240)
            assert run.returncode == 0, err[-2000:]
    finally:
        for run in runs:
            if run.poll() is None:
                os.killpg(run.pid, signal.SIGKILL)
                run.wait()
    assert recording_id(paths[0]) != recording_id(paths[1])
    return paths


@pytest.fixture(scope="module")
def browser():
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is not installed (.ci/run installs it: apt-get install chromium)"
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(profile, executable_path=chromium, headless=True,
                                                   args=CHROMIUM_ARGS, viewport={"width": 800, "height": 500})
        # offline and deterministic: only the replay's own servers on loopback (no fonts, no examples list)
        ctx.route("**/*", lambda route: route.continue_() if route.request.url.startswith("http://127.0.0.1:")
                  else route.abort())
        try:
            yield ctx
        finally:
            ctx.close()


def started(path: Path) -> tuple[Replay, str]:
    """A replay of ``path`` on a free web port and the URL it printed."""
    port = free_port()
    rp = Replay(path, port)
    try:
        m = rp.wait_for(URL, 60)
    except BaseException:
        rp.stop()
        raise
    assert int(m.group(2)) == port
    return rp, m.group(1)


def proxy_port(url: str) -> int:
    """The port of the gRPC proxy that the viewer's URL opens (Rerun's ``?url=rerun+http://.../proxy``)."""
    m = re.search(r"[?&]url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)%2Fproxy", url)
    assert m, f"the printed URL {url} names no gRPC proxy for the viewer to open"
    return int(m.group(1))


@pytest.fixture(scope="module")
def first(recordings):
    """The replay of the first recording, serving for both tests."""
    rp, url = started(recordings[0])
    try:
        yield rp, url
    finally:
        rp.stop()


def test_printed_url_opens_the_recording(first, recordings, browser, tmp_path):
    rp, url = first
    page = browser.new_page()
    page.goto(url)
    rid, _ = shown(page, tmp_path / "shown.rrd")
    assert rid == recording_id(recordings[0]), "the viewer shows another recording than the file replayed"
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "replay.png"))
    page.close()
    assert rp.proc.poll() is None, "the replay stopped while serving:\n" + "\n".join(rp.lines[-20:])


def test_two_replays_side_by_side(first, recordings, browser, tmp_path):
    """A second replay starts while the first serves (each on its own gRPC port), its URL opens its own
    run, the first keeps serving; Ctrl-C stops each."""
    a, url_a = first
    b, url_b = started(recordings[1])
    try:
        grpc = [proxy_port(url) for url in (url_a, url_b)]
        assert grpc[0] != grpc[1]
        page = browser.new_page()
        page.goto(url_b)
        rid, _ = shown(page, tmp_path / "shown.rrd")
        assert rid == recording_id(recordings[1]), "the second page shows another recording than its file"
        page.close()
        for rp, port in zip((a, b), grpc):
            assert rp.proc.poll() is None, "a replay stopped while the other served:\n" + "\n".join(rp.lines[-20:])
            socket.create_connection(("127.0.0.1", port), timeout=5).close()      # its proxy still listens
    finally:
        codes = [b.stop(), a.stop()]
    assert codes == [130, 130], "Ctrl-C did not stop the replays:\n" + "\n".join(a.lines[-10:] + b.lines[-10:])
