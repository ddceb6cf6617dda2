"""Figures of `wilberviz serve`'s live mode (128 elements unless --elements).

Run: python benchmarks/live.py [--minutes 10] [--skip-accuracy] [--paper-start] [--only SECTIONS]

Prints, in this order (--only picks some: compute,delivery,load,latency,cold,memory,accuracy):
1. compute: the worker's real-time factor (simulated seconds per wall second of stepping) for the
   lecture start (pulled down 30 mm) and, with --paper-start, for the paper's release;
2. delivery: one line per spring detail, ``delivery detail=NAME: N kB/s per tab``, for a tab of the
   lecturer's server at each detail and for a tab of the viewers' server (detail=viewers), each over
   15 s, with the frames per second pushed and the kB per frame (then also at the player's full 30
   frames a second: this host's solver may play fewer);
3. load: 30 viewers' tabs (websocket clients on loopback, in a process of their own, 20 s) beside one
   lecturer's tab, against the lecturer's tab alone: the server's frame rate and CPU, and the frames
   the lecturer's tab lost (pushed but never received);
4. latency: from a restart (the slider's effect, after its debounce) to the first frame of the new run
   on the server, for five eccentricities, then for the same five again from a run cache (a run stopped
   after 1 s is cached);
5. cold start: `wilberviz serve` started twice (the second with the disk cache warm) with a tab
   connecting as soon as it can: ``first motion N s after serve`` (the first frame of the run in the
   tab's readout), and when the URL and the pendulum at rest came;
6. memory: the server's resident set size every 30 s over a --minutes session with a restart every
   minute and two tabs (a lecturer's and a viewer's, in a process of their own), and its slope;
7. accuracy: the bob's path over 20 s at the live dt against dt 5e-4 (max |dz| in mm, max |d alpha| in
   deg), for the lecture start (the dt 5e-4 run takes a few minutes).

Tabs are scripted websocket clients (stack-notes: a camera message registers them): what they are sent
is what a browser is sent, counted by message length. ``--clients`` runs such tabs and prints their
counts as JSON (the load test and the memory session start this file so).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import resource
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.3, -0.4, -0.1], "fov": 0.8,
          "near": 0.01, "far": 100.0, "image_height": 800, "image_width": 1280, "look_at": [0.0, 0.0, -0.2],
          "up_direction": [0.0, 0.0, 1.0]}
LOAD_TABS, LOAD_SECONDS, DELIVERY_SECONDS = 30, 20.0, 15.0


# -- scripted tabs -----------------------------------------------------------------------------------
def messages(payload: bytes) -> list[dict]:
    """The messages of one websocket message of viser 1.1.1 (their binary buffers left out)."""
    import msgspec
    import zstandard

    n_inner, n_comp = int.from_bytes(payload[0:8], "little"), int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(payload[16:16 + n_comp], max_output_size=n_inner)
    return msgspec.msgpack.decode(inner)["messages"]


def frame_key(payload) -> tuple | None:
    """The first three numbers of the spring's update (its vertices or spline points) in one websocket
    message, None if it has none: a frame of the run, told apart from the others by them."""
    import msgspec
    import zstandard

    if not isinstance(payload, bytes):
        return None
    n_inner, n_comp = int.from_bytes(payload[0:8], "little"), int.from_bytes(payload[8:16], "little")
    data = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(payload[16:16 + n_comp],
                                                                          max_output_size=n_inner))
    for m in data["messages"]:
        if m["type"] == "SceneNodeUpdateMessage" and m.get("name") == "/spring":
            ref = next(iter(m["updates"].values()))
            if isinstance(ref, dict) and "__binary_index" in ref:
                offset = 16 + n_comp
                for i, n in enumerate(data["binaryBufferLengths"]):
                    offset += (8 - offset % 8) % 8
                    if i == ref["__binary_index"]:
                        return tuple(np.frombuffer(payload, np.float32, 3, offset).tolist())
                    offset += n
    return None


async def _tab(url: str, stats: dict, keys: bool, measuring: dict, connected: asyncio.Event, stop: asyncio.Event):
    import msgspec
    import viser
    from websockets.asyncio.client import connect

    async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=60,
                       ping_interval=None) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))
        connected.set()
        while not stop.is_set():
            try:
                payload = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            if measuring["on"]:
                stats["bytes"] += len(payload)
                key = frame_key(payload)
                if key is not None:
                    stats["frames"] += 1
                    if keys:
                        stats["keys"].append(key)


async def _clients(lecturer: str, viewer: str, n_viewers: int, seconds: float, settle: float) -> dict:
    stop = asyncio.Event()
    measuring = {"on": False}
    tabs = [(lecturer, True)] * (1 if lecturer else 0) + [(viewer, False)] * n_viewers
    stats = [{"bytes": 0, "frames": 0, "keys": []} for _ in tabs]
    events = [asyncio.Event() for _ in tabs]
    tasks = [asyncio.create_task(_tab(u, s, f, measuring, e, stop)) for (u, f), s, e in zip(tabs, stats, events)]
    await asyncio.wait_for(asyncio.gather(*(e.wait() for e in events)), 120)
    await asyncio.sleep(settle)                    # the backlog (the scene, the panel) drains first
    print("ready", flush=True)
    measuring["on"] = True
    t0 = time.monotonic()
    await asyncio.sleep(seconds)
    measuring["on"] = False
    wall = time.monotonic() - t0
    print("done", flush=True)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"wall": wall, "lecturer": stats[0] if lecturer else None, "viewers": stats[1:] if lecturer else stats}


def run_clients(args) -> None:
    lecturer, viewer, n, seconds = args.clients
    out = asyncio.run(_clients(lecturer if lecturer != "-" else "", viewer, int(n), float(seconds), args.settle))
    print(json.dumps(out), flush=True)


class Clients:
    """Scripted tabs in a process of their own (their CPU is not the server's): ``start`` returns once
    they are connected and measuring; ``result`` waits for their counts. ``window`` is the server-side
    (start, end) of their measurement, as monotonic times."""

    def __init__(self, lecturer: str | None, viewer: str, n_viewers: int, seconds: float, settle: float = 3.0):
        cmd = [sys.executable, __file__, "--clients", lecturer or "-", viewer, str(n_viewers), str(seconds),
               "--settle", str(settle)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        self.window = [None, None]
        self.marks: list[tuple[float, ...]] = []
        self._on = {}

    def start(self, on_ready=None, on_done=None) -> None:
        self._on = {"ready": on_ready, "done": on_done}
        for line in self.proc.stdout:
            if line.strip() == "ready":
                self.window[0] = time.monotonic()
                if on_ready:
                    on_ready()
                return
        raise RuntimeError("the scripted tabs did not connect")

    def result(self) -> dict:
        for line in self.proc.stdout:
            if line.strip() == "done":
                self.window[1] = time.monotonic()
                if self._on.get("done"):
                    self._on["done"]()
            elif line.startswith("{"):
                self.proc.wait(30)
                return json.loads(line)
        raise RuntimeError("the scripted tabs ended without their counts")


def cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the sections ---------------------------------------------------------------------------------------
def compute_rtf(params, statics, live, seconds: float) -> None:
    from wilberviz.live import LiveSession

    s = LiveSession(params, live, statics, ahead=20 * seconds)   # never waits for the consumer in ``seconds``
    try:
        while s.worker.first_frame_wall is None and s.worker.status != "failed":
            time.sleep(0.05)
        prep = s.worker.first_frame_wall - s.worker.started_wall
        time.sleep(seconds)
        w = s.worker
        print(f"  start={live.start:11s} dt={live.dt:g}: {w.t_computed:.2f} s simulated in {w.compute_seconds:.1f} s "
              f"of stepping -> real-time factor {w.realtime_factor:.2f} (first frame {prep:.2f} s after start)",
              flush=True)
    finally:
        s.stop()


def measure_tab(app, url: str, seconds: float) -> tuple[float, float, float]:
    """(bytes per second, frames per second pushed, bytes per frame) of one tab of ``url``."""
    c = Clients(url, url, 0, seconds)
    marks = {}
    c.start(on_ready=lambda: marks.update(p0=app.pushed), on_done=lambda: marks.update(p1=app.pushed))
    out = c.result()
    pushed = marks["p1"] - marks["p0"]
    tab = out["lecturer"]
    return tab["bytes"] / out["wall"], pushed / out["wall"], tab["bytes"] / max(tab["frames"], 1)


def delivery(app, seconds: float) -> None:
    from wilberviz.player import FRAME_HZ
    from wilberviz.scene import DETAIL, VIEWER_DETAIL, VIEWER_HZ

    main = f"ws://127.0.0.1:{app.port}"
    for detail in DETAIL:
        app.controls.gui_detail.value = detail          # (its callback draws the new tube)
        time.sleep(1.0)
        rate, fps, per_frame = measure_tab(app, main, seconds)
        print(f"delivery detail={detail}: {rate / 1e3:.0f} kB/s per tab", flush=True)
        print(f"  ({fps:.1f} frames/s pushed, {per_frame / 1e3:.1f} kB a frame with the plots: "
              f"{per_frame * FRAME_HZ / 1e3:.0f} kB/s at {FRAME_HZ:g} frames/s)", flush=True)
    app.controls.gui_detail.value = "normal"
    if app.viewer_port is None:
        print(f"delivery detail={VIEWER_DETAIL}: no viewers' server", flush=True)
        return
    rate, fps, per_frame = measure_tab(app, f"ws://127.0.0.1:{app.viewer_port}", seconds)
    most = min(FRAME_HZ, VIEWER_HZ)
    print(f"delivery detail={VIEWER_DETAIL}: {rate / 1e3:.0f} kB/s per tab", flush=True)
    print(f"  ({fps:.1f} frames/s pushed, at most {most:g} to a viewer; {per_frame / 1e3:.2f} kB a frame with "
          f"the plots: at most {per_frame * most / 1e3:.0f} kB/s)", flush=True)


def load(app, tabs: int, seconds: float) -> None:
    """The frames the lecturer's tab lost are those pushed (their first tube vertex recorded as they
    are drawn) that it never received, over the measurement less half a second at each end."""
    main, viewers = f"ws://127.0.0.1:{app.port}", f"ws://127.0.0.1:{app.viewer_port}"
    pushed_keys: list[tuple[float, tuple]] = []
    scene = app.scene
    tube_vertices = scene._tube_vertices

    def recording(frame):
        v = tube_vertices(frame)
        pushed_keys.append((time.monotonic(), tuple(v[0].tolist())))
        return v

    scene._tube_vertices = recording
    rows = {}
    for n in (0, tabs):
        c = Clients(main, viewers, n, seconds)
        marks: dict = {}

        def mark(k, m=marks):
            m[k] = (app.pushed, cpu_seconds(), time.monotonic())

        c.start(on_ready=lambda: mark(0), on_done=lambda: mark(1))
        out = c.result()
        wall = marks[1][2] - marks[0][2]
        pushed = marks[1][0] - marks[0][0]
        cpu = (marks[1][1] - marks[0][1]) / wall
        received = {tuple(k) for k in out["lecturer"]["keys"]}
        inner = [k for t, k in pushed_keys if marks[0][2] + 0.5 <= t <= marks[1][2] - 0.5]
        lost = sum(k not in received for k in inner)
        rows[n] = (pushed / wall, cpu, pushed, lost, [v["bytes"] / out["wall"] for v in out["viewers"]])
        extra = ""
        if n:
            per = np.array(rows[n][4]) / 1e3
            extra = f"; the viewers' tabs got {per.min():.0f} to {per.max():.0f} kB/s each, {per.sum():.0f} kB/s in all"
        print(f"load with {n:2d} viewers' tabs: {pushed / wall:.1f} frames/s pushed, server CPU {100 * cpu:.0f} % "
              f"of a core; the lecturer's tab lost {lost} of {len(inner)} frames" + extra, flush=True)
    scene._tube_vertices = tube_vertices


def latency(app) -> None:
    import tempfile

    from wilberviz.controls import DEBOUNCE
    from wilberviz.runcache import RunCache

    es = (0.009, 0.011, 0.013, 0.0147, 0.00775)
    out, again, cached = [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        kept, app.session.cache = app.session.cache, RunCache(tmp)         # a run cache of its own, for now
        try:
            for series in (out, again):     # the second time each run comes from the run cache
                for e in es:
                    t0 = time.monotonic()
                    gen = app.restart(eccentricity=e)
                    while not any(g == gen for g, _ in app.shown) and time.monotonic() - t0 < 30:
                        time.sleep(0.005)
                    series.append(time.monotonic() - t0)
                    cached += series is again and app.session.worker.source == "cache"
                    time.sleep(1.5)
        finally:
            app.session.cache = kept
    print(f"  restart -> first new frame shown: {', '.join(f'{x:.2f}' for x in out)} s "
          f"(+ the {DEBOUNCE:g} s slider debounce; max {max(out) + DEBOUNCE:.2f} s)", flush=True)
    print(f"  the same again, {cached} of {len(es)} from the run cache: {', '.join(f'{x:.2f}' for x in again)} s "
          f"(+ the debounce; max {max(again) + DEBOUNCE:.2f} s)", flush=True)


def cold_start(elements: int) -> None:
    """`wilberviz serve` as a lecturer starts it; a tab connects as soon as the URL is printed."""
    import msgspec
    import viser
    from websockets.sync.client import connect

    exe = Path(sys.executable).with_name("wilberviz")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "wilberviz.cli"]
    for attempt in ("first", "warm"):
        port = free_port()
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd + ["serve", "--port", str(port), "--elements", str(elements)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        url_at = still_at = moving_at = None
        try:
            for line in proc.stdout:
                if re.search(rf"serving at http://127\.0\.0\.1:{port}", line):
                    url_at = time.monotonic() - t0
                    break
            threading.Thread(target=lambda out=proc.stdout: [None for _ in out], daemon=True).start()
            with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
                ws.send(msgspec.msgpack.encode(CAMERA))
                while moving_at is None and time.monotonic() - t0 < 300:
                    try:
                        payload = ws.recv(timeout=1.0)
                    except TimeoutError:
                        continue
                    for m in messages(payload) if isinstance(payload, bytes) else ():
                        if m["type"] == "SceneNodeUpdateMessage" and m.get("name") == "/spring" and still_at is None:
                            still_at = time.monotonic() - t0
                        if m["type"] == "GuiUpdateMessage" and re.search(r"t = +[\d.]+ s",
                                                                           m["updates"].get("_markdown", "")):
                            moving_at = time.monotonic() - t0
        finally:
            proc.send_signal(2)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
        print(f"first motion {moving_at:.1f} s after serve ({attempt} start: the URL, and the pendulum at rest "
              f"in the tab, after {url_at:.1f} s; its computed equilibrium after "
              + (f"{still_at:.1f} s)" if still_at is not None else "-)"), flush=True)


def memory(app, minutes: float) -> None:
    """RSS of this process (the server) every 30 s, a restart a minute, two tabs in a process of their own."""
    tabs = Clients(f"ws://127.0.0.1:{app.port}", f"ws://127.0.0.1:{app.viewer_port}", 1, minutes * 60 + 20,
                   settle=0.5)
    tabs.start()
    samples = []
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < minutes * 60:
        samples.append((time.monotonic() - t0, rss_mb()))
        time.sleep(30)
        k += 1
        if k % 2 == 0:
            app.restart(eccentricity=0.00775 + 0.0005 * (k % 6), displacement=0.01 + 0.005 * (k % 5))
    samples.append((time.monotonic() - t0, rss_mb()))
    tabs.result()
    print("  RSS [MB] at t [s]: " + ", ".join(f"{t:.0f}:{m:.0f}" for t, m in samples))
    later = [(t, m) for t, m in samples if t >= 60] or samples
    slope = np.polyfit([t for t, _ in later], [m for _, m in later], 1)[0] * 3600 if len(later) > 1 else 0.0
    print(f"  {samples[0][1]:.0f} MB at start, {samples[-1][1]:.0f} MB after {samples[-1][0] / 60:.1f} min "
          f"and {k // 2} restarts; slope from minute 1: {slope:+.0f} MB/hour", flush=True)


def accuracy(params, statics, dt_live: float) -> None:
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.studies.simulation import Run, RunSettings, collect

    model = Pendulum(params)
    eq = statics.equilibrium(model)
    out = {}
    for dt in (5e-4, dt_live):
        t = time.perf_counter()
        settings = RunSettings(t_end=20.0, dt=dt, start="equilibrium", displacement=0.03)
        traj, err = collect(Run(model, settings, equilibrium=eq))
        if err:
            print(f"  dt={dt:g}: {err}")
            return
        every = int(round(dt_live / dt))
        out[dt] = traj.steps[::every]
        print(f"  dt={dt:g}: 20 s in {time.perf_counter() - t:.0f} s", flush=True)
    a, b = out[5e-4], out[dt_live]
    n = min(len(a), len(b))
    dz = np.abs(a[:n, 3] - b[:n, 3]).max()
    da = np.abs(a[:n, 4] - b[:n, 4]).max()
    amp_z = np.abs(a[:n, 3] - a[0, 3]).max()
    amp_a = np.abs(a[:n, 4] - a[0, 4]).max()
    print(f"  live dt {dt_live:g} vs 5e-4 over 20 s (pulled down 30 mm): max |dz| = {dz * 1e3:.3f} mm "
          f"(of a {amp_z * 1e3:.0f} mm swing), max |d alpha| = {np.degrees(da):.3f} deg "
          f"(of {np.degrees(amp_a):.0f} deg)",
          flush=True)


SECTIONS = ("compute", "delivery", "load", "latency", "cold", "memory", "accuracy")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--elements", type=int, default=128)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--dt", type=float, default=None)
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--paper-start", action="store_true", help="also the compute rate of the paper's violent release")
    ap.add_argument("--only", default=",".join(SECTIONS), help="the sections to run, comma separated")
    ap.add_argument("--clients", nargs=4, metavar=("LECTURER_URL", "VIEWER_URL", "VIEWERS", "SECONDS"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--settle", type=float, default=3.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.clients:
        run_clients(args)
        return
    only = set(args.only.split(","))
    if not only <= set(SECTIONS):
        ap.error(f"--only: {', '.join(sorted(only - set(SECTIONS)))} unknown; choose from {', '.join(SECTIONS)}")
    if args.skip_accuracy or args.minutes <= 0:
        only -= {"accuracy"} if args.skip_accuracy else set()
        only -= {"memory"} if args.minutes <= 0 else set()

    from _host import print_host_speed

    from wilberviz.live import LIVE_DT, LiveSettings, Statics
    from wilberviz.serve import App
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.pendulum.params import Parameters

    dt = args.dt or LIVE_DT
    params = Parameters().with_values(discretization={"elements": args.elements})
    statics = Statics()
    statics.equilibrium(Pendulum(params))
    print(f"live mode, {args.elements} elements, dt {dt:g}, {os.cpu_count()} cores", flush=True)
    if "compute" in only:
        print("1. compute", flush=True)
        compute_rtf(params, statics, LiveSettings(eccentricity=params.bob.eccentricity, dt=dt), 30.0)
        if args.paper_start:
            paper_start = LiveSettings(eccentricity=params.bob.eccentricity, dt=dt, start="unloaded")
            compute_rtf(params, statics, paper_start, 30.0)
    if only & {"delivery", "load", "latency", "memory"}:
        app = App(params, port=free_port(), dt=dt, log=lambda msg: None, statics=statics, viewers=0)
        try:
            while not app.shown:
                time.sleep(0.1)
            if "delivery" in only:
                print("2. delivery", flush=True)
                delivery(app, DELIVERY_SECONDS)
            if "load" in only:
                print(f"3. load: {LOAD_TABS} viewers' tabs", flush=True)
                load(app, LOAD_TABS, LOAD_SECONDS)
            if "latency" in only:
                print("4. latency", flush=True)
                latency(app)
            if "memory" in only:
                print("6. memory", flush=True)
                memory(app, args.minutes)
        finally:
            app.stop()
    if "cold" in only:
        print("5. cold start", flush=True)
        cold_start(args.elements)
    if "accuracy" in only:
        print("7. accuracy", flush=True)
        accuracy(params, statics, dt)
    print_host_speed()


if __name__ == "__main__":
    main()
