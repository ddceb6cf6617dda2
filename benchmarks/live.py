"""Figures of `wilberviz serve`'s live mode (128 elements unless --elements).

Run: python benchmarks/live.py [--minutes 10] [--skip-accuracy] [--paper-start]

Prints, in this order:
1. compute: the worker's real-time factor (simulated seconds per wall second of stepping) for the
   lecture start (pulled down 30 mm) and, with --paper-start, for the paper's release;
2. delivery: frames per second pushed by the player and bytes per frame received by one headless
   Chromium tab (its websocket frames counted by playwright), over 20 s;
3. latency: from a restart (the slider's effect, after its 0.25 s debounce) to the first frame of the
   new run on the server, for five eccentricities;
4. memory: resident set size of this process every 30 s over a --minutes session with a restart every
   minute (no growth expected: played frames are dropped, plots keep a 20 s window);
5. accuracy: the bob's path over 20 s at the live dt against dt 5e-4 (max |dz| in mm, max |d alpha| in
   deg), for the lecture start (the dt 5e-4 run takes a few minutes).
"""

from __future__ import annotations

import argparse
import resource
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _host import print_host_speed  # noqa: E402

from wilberviz.live import LIVE_DT, LiveSession, LiveSettings, Statics  # noqa: E402
from wilberviz.serve import App  # noqa: E402
from wilberviz.solver.pendulum.model import Pendulum  # noqa: E402
from wilberviz.solver.pendulum.params import Parameters  # noqa: E402
from wilberviz.solver.studies.simulation import Run, RunSettings, collect  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def compute_rtf(params, statics, live: LiveSettings, seconds: float) -> None:
    s = LiveSession(params, live, statics, ahead=1e9)       # never wait for the consumer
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


def delivery(app: App, seconds: float) -> None:
    """One headless Chromium tab; bytes counted where viser hands them to the websocket (the browser
    opens its websocket in a Web Worker, which playwright does not see)."""
    from playwright.sync_api import sync_playwright
    from websockets.asyncio.server import ServerConnection

    args = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--enable-unsafe-swiftshader",
            "--use-angle=swiftshader", "--disable-background-networking", "--disable-sync"]
    sent = {}
    original = ServerConnection.send

    async def counting_send(self, message, *a, **k):
        n, m = sent.get(id(self), (0, 0))
        sent[id(self)] = (n + len(message), m + 1)
        return await original(self, message, *a, **k)

    ServerConnection.send = counting_send
    try:
        with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
            ctx = p.chromium.launch_persistent_context(profile, executable_path=shutil.which("chromium"), headless=True,
                                                       args=args)
            page = ctx.new_page()
            page.goto(f"http://127.0.0.1:{app.port}")
            page.get_by_text("displacement =").first.wait_for(timeout=120_000)
            time.sleep(2.0)
            b0, n0 = map(sum, zip(*sent.values()))
            shown0, t0 = app.pushed, time.monotonic()
            time.sleep(seconds)
            b1, n1 = map(sum, zip(*sent.values()))
            shown1, t1 = app.pushed, time.monotonic()
            ctx.close()
    finally:
        ServerConnection.send = original
    frames = shown1 - shown0
    print(f"  {frames / (t1 - t0):.1f} frames/s pushed; one tab was sent {(b1 - b0) / 1e6 / (t1 - t0):.2f} MB/s in "
          f"{n1 - n0} websocket messages = {(b1 - b0) / max(frames, 1) / 1e3:.1f} kB per frame "
          f"(spring detail 'normal': {app.scene.tube.samples * app.scene.tube.sides} vertices = "
          f"{app.scene.tube.samples * app.scene.tube.sides * 12 / 1e3:.1f} kB of float32)", flush=True)


def latency(app: App) -> None:
    out = []
    for e in (0.009, 0.011, 0.013, 0.0147, 0.00775):
        t0 = time.monotonic()
        gen = app.restart(eccentricity=e)
        while not any(g == gen for g, _ in app.shown) and time.monotonic() - t0 < 30:
            time.sleep(0.005)
        out.append(time.monotonic() - t0)
        time.sleep(1.5)
    print(f"  restart -> first new frame shown: {', '.join(f'{x:.2f}' for x in out)} s "
          f"(+ the 0.25 s slider debounce; max {max(out) + 0.25:.2f} s)", flush=True)


def memory(app: App, minutes: float) -> None:
    samples = []
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < minutes * 60:
        samples.append((time.monotonic() - t0, rss_mb()))
        time.sleep(30)
        k += 1
        if k % 2 == 0:
            app.restart(eccentricity=0.00775 + 0.0005 * (k % 6))
    samples.append((time.monotonic() - t0, rss_mb()))
    print("  RSS [MB] at t [s]: " + ", ".join(f"{t:.0f}:{m:.0f}" for t, m in samples))
    first_half = [m for t, m in samples if t >= 60][:3]
    growth = samples[-1][1] - (first_half[0] if first_half else samples[0][1])
    print(f"  growth from minute 1 to the end: {growth:+.0f} MB", flush=True)


def accuracy(params, statics, dt_live: float) -> None:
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--elements", type=int, default=128)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--dt", type=float, default=LIVE_DT)
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--paper-start", action="store_true", help="also the compute rate of the paper's violent release")
    args = ap.parse_args()
    params = Parameters().with_values(discretization={"elements": args.elements})
    statics = Statics()
    statics.equilibrium(Pendulum(params))
    print(f"live mode, {args.elements} elements, dt {args.dt:g}, 2 cores", flush=True)
    print("1. compute", flush=True)
    compute_rtf(params, statics, LiveSettings(eccentricity=params.bob.eccentricity, dt=args.dt), 30.0)
    if args.paper_start:
        paper_start = LiveSettings(eccentricity=params.bob.eccentricity, dt=args.dt, start="unloaded")
        compute_rtf(params, statics, paper_start, 30.0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app = App(params, port=port, dt=args.dt, log=lambda msg: None, statics=statics)
    try:
        print("2. delivery", flush=True)
        delivery(app, 20.0)
        print("3. latency", flush=True)
        latency(app)
        if args.minutes > 0:
            print("4. memory", flush=True)
            memory(app, args.minutes)
    finally:
        app.stop()
    if not args.skip_accuracy:
        print("5. accuracy", flush=True)
        accuracy(params, statics, args.dt)
    print_host_speed()


if __name__ == "__main__":
    main()
