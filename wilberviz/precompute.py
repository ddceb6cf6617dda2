"""``wilberviz precompute``: the lecture's scenes computed into the run cache before class.

Each scene (:data:`wilberviz.presets.PRESETS`) is one FE run of the app's own pipeline (a
:class:`wilberviz.live.Worker`: the same settings, the same frames, the same cache key as ``wilberviz
serve`` with the same ``--config``, ``--elements`` and ``--dt``), run on the study's engine (a local
dask cluster, one single-threaded worker per core: :func:`wilberviz.engine.engine_map`). The tuning
that two scenes need is computed first, here. A scene already cached for long enough is skipped
(``--force`` computes it again); one cached for less goes on from where its entry ends. Progress: each
run writes its simulated time to a small file that the command reads for its bar.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import typer

from .options import ConfigOpt, ElemOpt, WorkersOpt

SECONDS_RANGE = (2.0, 120.0)      # [s] MIN_CACHE_SECONDS .. CACHE_SECONDS of wilberviz.live


def compute_scene(item: dict) -> dict:
    """On a worker: the run of one scene to ``item["seconds"]`` into the run cache at
    ``item["cache_dir"]``; its simulated time written to ``item["progress"]`` as it goes."""
    from wilberviz.solver.pendulum.params import Parameters

    from .live import LiveSettings, Statics, Worker
    from .runcache import RunCache

    params = Parameters().with_values(**item["params"])
    live = LiveSettings(**item["live"])
    cache = RunCache(item["cache_dir"], item["limit"])
    t0 = time.perf_counter()
    w = Worker(0, params, live, Statics(), ahead=math.inf, cache=cache, stop_after=item["seconds"])
    w.start()
    progress = Path(item["progress"])
    while w.is_alive():
        _write_progress(progress, w.t_computed)
        w.join(0.5)
    _write_progress(progress, w.t_computed)
    saved = w.saved or (str(cache.path(params, live.run_settings())) if w.source == "cache" else None)
    size = os.path.getsize(saved) if saved and os.path.exists(saved) else 0
    return {"label": item["label"], "status": w.status, "error": w.error, "seconds": w.t_computed,
            "from_cache": w.cached_seconds, "path": saved, "bytes": size, "wall": time.perf_counter() - t0}


def _write_progress(path: Path, t: float) -> None:
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(f"{t:.6f}")
        os.replace(tmp, path)
    except OSError:
        pass


def _read_progress(path: Path) -> float:
    try:
        return float(path.read_text())
    except (OSError, ValueError):
        return 0.0


class Bar:
    """A progress bar on stderr over the scenes' simulated seconds, redrawn by a thread."""

    def __init__(self, items: list[dict], stream=None):
        self.items, self.stream = items, stream or sys.stderr
        self.total = sum(i["seconds"] for i in items)
        self.t0 = time.perf_counter()
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._halt.set()
        self._thread.join()
        self.draw()
        self.stream.write("\n")
        self.stream.flush()

    def draw(self) -> None:
        done = sum(min(_read_progress(Path(i["progress"])), i["seconds"]) for i in self.items)
        frac = done / self.total if self.total else 1.0
        wall = time.perf_counter() - self.t0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        scenes = sum(_read_progress(Path(i["progress"])) >= i["seconds"] - 1e-6 for i in self.items)
        self.stream.write(f"\rprecomputing [{bar}] {done:6.1f} / {self.total:g} s simulated, {scenes} of "
                          f"{len(self.items)} scenes, {wall:5.0f} s ")
        self.stream.flush()

    def _loop(self) -> None:
        while not self._halt.wait(0.5):
            self.draw()


def precompute(
    preset: list[str] | None = typer.Option(None, "--preset", help="A scene to compute (repeat for more; default: "
                                            "all six): paper-nuts, tuned, detuned, lower-mode, upper-mode, "
                                            "paper-release, or a preset file (.toml)."),
    seconds: float = typer.Option(SECONDS_RANGE[1], "--seconds", help="Simulated seconds of each scene, 2 to 120 "
                                  "(the app keeps 120 s for scrubbing)."),
    config: Path | None = ConfigOpt,
    elements: int | None = ElemOpt,
    dt: float | None = typer.Option(None, "--dt", help="Live time step [s] as given to serve (default 2.5e-3)."),
    workers: int | None = WorkersOpt,
    force: bool = typer.Option(False, "--force", help="Compute again scenes that are cached already."),
    cache_size: str | None = typer.Option(None, "--cache-size", help="The run cache's bound, e.g. 2G or 500M "
                                          "(default $WILBERVIZ_RUN_CACHE_SIZE, else 2G); least recently used out."),
) -> None:
    """Fill the run cache with the lecture's scenes before class, on a local dask cluster (a worker
    per core): `wilberviz serve` with the same --config, --elements and --dt then plays them at once."""
    from .cli import build_parameters, fail
    from .engine import engine_map
    from .live import LiveSettings, Statics
    from .presets import PRESETS, NotReady, PresetError, find, resolve
    from .runcache import CacheSizeError, RunCache, parse_size

    if not (math.isfinite(seconds) and SECONDS_RANGE[0] <= seconds <= SECONDS_RANGE[1]):
        fail(f"--seconds {seconds:g} is out of range: must lie in [{SECONDS_RANGE[0]:g}, {SECONDS_RANGE[1]:g}] s")
    if dt is not None and not (math.isfinite(dt) and 0 < dt <= 0.02):
        fail(f"--dt {dt:g} is out of range: must lie in (0, 0.02] s")
    try:
        limit = parse_size(cache_size, "--cache-size") if cache_size is not None else None
        cache = RunCache.default(limit)
    except CacheSizeError as exc:
        fail(str(exc))
    if not cache.enabled:
        fail("the run cache is off (WILBERVIZ_CACHE_DIR=off or a size of 0): nothing to fill")
    params = build_parameters(config, None, elements)
    try:
        scenes = [find(name, params.bob.eccentricity_range) for name in preset] if preset else list(PRESETS)
    except PresetError as exc:
        fail(str(exc))

    statics = Statics()
    tuning = None
    if any(s.eccentricity == "tuned" for s in scenes):
        from wilberviz.solver.pendulum.model import Pendulum
        from wilberviz.solver.solvers.statics import ConvergenceError

        t0 = time.perf_counter()
        try:
            tuning = statics.tuning(Pendulum(params))
        except ConvergenceError as exc:
            fail(f"static equilibrium failed: {exc}")
        e = f"e = {tuning.eccentricity * 1e3:.2f} mm" if tuning.eccentricity else "no nut position on the screw"
        typer.echo(f"tuning: {e} ({time.perf_counter() - t0:.1f} s)", err=True)

    progress_dir = Path(tempfile.mkdtemp(prefix="wilberviz-precompute-"))
    items, skipped = [], []
    for n, scene in enumerate(scenes):
        try:
            changes = resolve(scene, tuning, lambda e: statics.lumped(params.with_values(bob={"eccentricity": e})))
        except (NotReady, PresetError) as exc:
            fail(str(exc))
        p = params.with_values(bob={"eccentricity": changes.pop("eccentricity")})
        live = LiveSettings(eccentricity=p.bob.eccentricity, **changes, **({"dt": dt} if dt else {}))
        try:
            live.validate()
        except ValueError as exc:
            fail(f"{scene.label}: {exc}")
        path = cache.path(p, live.run_settings())
        if force:
            cache._remove(path)
        else:
            entry = cache.load(p, live.run_settings())
            if entry is not None and (entry.seconds >= seconds - live.frame_interval or entry.meta.get("error")):
                skipped.append(f"  {scene.label}: cached already ({entry.seconds:.1f} s, "
                               f"{entry.path.stat().st_size / 1e6:.1f} MB)")
                continue
        items.append({"label": scene.label, "params": p.to_dict(), "live": dict(live.__dict__),
                      "seconds": float(seconds), "cache_dir": str(cache.directory), "limit": cache.limit,
                      "progress": str(progress_dir / f"scene-{n}")})
    for line in skipped:
        typer.echo(line, err=True)
    if not items:
        typer.echo(f"nothing to compute: every scene is in the run cache ({cache.directory})", err=True)
        return
    t0 = time.perf_counter()
    with engine_map(None, workers) as run_map, Bar(items):
        results = run_map(compute_scene, items)
    wall = time.perf_counter() - t0
    failed = 0
    for r in results:
        where = f"{r['bytes'] / 1e6:.1f} MB" if r["path"] else "not written"
        line = f"  {r['label']}: {r['seconds']:.1f} s simulated in {r['wall']:.0f} s, {where}"
        if r["from_cache"]:
            line += f" (went on from {r['from_cache']:.1f} s cached)"
        if r["status"] == "failed":
            line += f"; the run failed: {r['error']} (the frames up to it are cached)"
            failed += r["path"] is None
        typer.echo(line, err=True)
    typer.echo(f"precomputed {len(results)} scenes in {wall:.0f} s into {cache.directory} "
               f"({cache.size() / 1e6:.0f} MB of {cache.limit / 1e9:g} GB)", err=True)
    if failed:
        raise typer.Exit(1)
