"""`wilberviz serve` in headless Chromium (Debian's chromium driven by playwright; .ci/run installs both).

Starts the real command on a free loopback port, waits for the scene, saves a screenshot to
``test-artifacts/serve.png`` (or $WILBERVIZ_ARTIFACTS), moves the eccentricity slider from the page and
checks that the server restarted with the new value and that the pose streamed to the page changes.
"""

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(os.environ.get("WILBERVIZ_ARTIFACTS", ROOT / "test-artifacts"))
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
                 "--use-angle=swiftshader"]
READOUT = re.compile(r"t = +([\d.]+) s\s+displacement = ([+-][\d.]+) mm\s+twist = ([+-][\d.]+) deg")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sigint_default() -> None:
    """``preexec_fn`` of a command that a test stops with SIGINT (Ctrl-C): SIGINT at its default in the
    child also where the suite itself runs with it ignored - started in the background of a
    non-interactive shell, whose children inherit the ignore, so that Python installs no
    KeyboardInterrupt handler in them."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_command(*args: str, **kw) -> subprocess.Popen:
    """``python -m wilberviz.cli ARGS`` as a child with its stdout and stderr piped as text, which a
    test may stop with SIGINT (:func:`sigint_default`); ``kw`` goes to Popen."""
    return subprocess.Popen([sys.executable, "-m", "wilberviz.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default, **kw)


def group_gone(pgid: int, timeout: float = 10.0) -> bool:
    """Whether every process of the group ``pgid`` (a command started in a session of its own, its
    workers or the run beside it included) has ended within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)


class Server:
    """`wilberviz serve` as a child process (``args``: more of its options); its stdout lines are
    collected by a thread."""

    def __init__(self, port: int, *args: str, env: dict | None = None):
        self.lines: list[str] = []
        exe = Path(sys.executable).with_name("wilberviz")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "wilberviz.cli"]
        self.proc = subprocess.Popen(cmd + ["serve", "--port", str(port), *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                                     start_new_session=True, preexec_fn=sigint_default,
                                     env={**os.environ, **(env or {})})
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines:
                m = re.search(pattern, line)
                if m:
                    return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"no line matching {pattern!r}; server said:\n" + "\n".join(self.lines[-30:]))

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            return self.proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            return -9


def chromium_context(playwright, profile: Path, **kw):
    """Debian's headless chromium (playwright's own browsers are never installed)."""
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is not installed (.ci/run installs it: apt-get install chromium)"
    return playwright.chromium.launch_persistent_context(str(profile), executable_path=chromium, headless=True,
                                                         args=CHROMIUM_ARGS, **kw)


@contextmanager
def served(profile: str, *args: str, viewport: dict, env: dict | None = None):
    """`wilberviz serve` (more options ``args``, environment ``env``) on a free port once it prints its
    URL, and a headless Chromium context with its profile in ARTIFACTS/``profile``: yields
    ``(server, port, context)``, then closes both; Ctrl-C must stop the server cleanly."""
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    port = free_port()
    server = Server(port, *args, env=env)
    try:
        server.wait_for(rf"serving at http://127\.0\.0\.1:{port}", 120)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as p:
            ctx = chromium_context(p, ARTIFACTS / profile, viewport=viewport)
            try:
                yield server, port, ctx
            finally:
                ctx.close()
    finally:
        code = server.stop()
    assert code == 0, f"Ctrl-C did not stop the server cleanly (exit {code}):\n" + "\n".join(server.lines[-20:])


def readout(page) -> tuple[float, float, float]:
    text = page.get_by_text("displacement =").first.inner_text()
    m = READOUT.search(" ".join(text.split()))
    assert m, f"unreadable readout {text!r}"
    return tuple(float(x) for x in m.groups())


def test_serve_in_a_browser():
    with served("chromium-profile", viewport={"width": 1400, "height": 900}) as (server, port, ctx):
        page = ctx.new_page()
        page.goto(f"http://127.0.0.1:{port}")
        page.get_by_text("displacement =").first.wait_for(timeout=120_000)
        t1, z1, a1 = readout(page)
        deadline = time.monotonic() + 60        # a cold numba cache compiles for a few seconds
        time.sleep(4.0)
        while (t2 := readout(page)[0]) <= t1 + 0.5 and time.monotonic() < deadline:
            time.sleep(0.2)
        t2, z2, a2 = readout(page)
        assert t2 > t1, "the simulated time on the page did not advance"
        assert (z2, a2) != (z1, a1), "the bob's pose streamed to the page did not change"
        page.screenshot(path=str(ARTIFACTS / "serve.png"))
        # let the first run play 2 s, so that a restarted run's clock is recognisably below it
        deadline = time.monotonic() + 60
        while (t_old := readout(page)[0]) < 2.0 and time.monotonic() < deadline:
            time.sleep(0.2)

        slider = page.get_by_role("slider").first      # the nut eccentricity [mm]
        before = float(slider.get_attribute("aria-valuenow"))
        slider.focus()
        for _ in range(4):
            page.keyboard.press("ArrowRight")
        expected = before + 4 * 0.05
        page.wait_for_function(
            "v => Math.abs(parseFloat(document.querySelector('[role=slider]')"
            ".getAttribute('aria-valuenow')) - v) < 1e-6",
            arg=expected, timeout=10_000)
        # each pause longer than the debounce restarts the run; the last restart has the final value
        server.wait_for(rf"restart \d+: eccentricity {expected:.2f} mm", 30)
        page.get_by_text(f"e = {expected:.2f} mm").first.wait_for(timeout=30_000)
        t3, _, _ = readout(page)
        time.sleep(3.0)
        t4, z4, a4 = readout(page)
        assert t3 < t_old, "the page still shows the old run's clock"
        assert t4 > t3, "the restarted run does not play"
    assert any("stopped" == line.strip() for line in server.lines)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # like any server: TIME_WAIT is free
        s.bind(("127.0.0.1", port))           # the port is free again
