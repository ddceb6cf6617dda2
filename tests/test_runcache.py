"""The run cache (wilberviz/runcache.py): what keys an entry, the size bound (least recently used out),
a corrupt or foreign file ignored, and a run that `wilberviz precompute` wrote played by the app's
pipeline at once and continued by the solver."""

import math
import os
import time
from dataclasses import replace

import numpy as np
import pytest

from wilberviz import runcache
from wilberviz.live import LiveSession, LiveSettings, Statics
from wilberviz.runcache import CacheSizeError, RunCache, parse_size, run_key
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.solvers.generalized_alpha import State

PARAMS = Parameters().with_values(discretization={"elements": 100})
LIVE = LiveSettings(eccentricity=PARAMS.bob.eccentricity)


def fake_run(frames: int, nbasis: int = 8, seed: int = 0) -> tuple[dict, dict, State]:
    """Frame arrays, meta and a state in the layout of wilberviz.live.Timeline.arrays."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) * LIVE.frame_interval
    arrays = {"t": t, "step": np.arange(frames) * 7, "bob": rng.normal(size=(frames, 6)),
              "spring": rng.normal(size=(frames, nbasis, 12)).astype(np.float32),
              "energies": rng.normal(size=(frames, 3)), "newton": np.ones(frames, np.int32),
              "residual": np.zeros(frames), "clearance": rng.normal(size=(frames, 3)),
              "energy_keys": ("E_kin_trans", "E_kin_rot", "E_strain")}
    meta = {"seconds": float(t[-1]), "z_eq": -0.3, "alpha_eq": 0.1, "E_eq": {"E_strain": 1.0}, "error": None}
    q = rng.normal(size=20)
    return arrays, meta, State(float(t[-1]), q, q + 1, q + 2, q + 3, rng.normal(size=5), 3, 1e-9)


def test_the_key_is_everything_that_determines_the_frames_and_not_where_the_run_stops():
    st = LIVE.run_settings()
    base = run_key(PARAMS, st)
    changed = {
        "eccentricity": run_key(PARAMS.with_values(bob={"eccentricity": 0.01}), st),
        "elements": run_key(Parameters().with_values(discretization={"elements": 101}), st),
        "start": run_key(PARAMS, replace(st, start="unloaded", displacement=0.0)),
        "displacement": run_key(PARAMS, replace(st, displacement=0.02)),
        "twist": run_key(PARAMS, replace(st, twist=0.1)),
        "dt": run_key(PARAMS, replace(st, dt=2e-3)),
        "rho_inf": run_key(PARAMS, replace(st, rho_inf=0.6)),
        "fps": run_key(PARAMS, replace(st, fps=30.0)),
        "error_tolerance": run_key(PARAMS, replace(st, error_tolerance=None)),
    }
    digests = {runcache.digest(k) for k in changed.values()} | {runcache.digest(base)}
    assert len(digests) == len(changed) + 1, "two different runs share a key"
    assert run_key(PARAMS, replace(st, t_end=20.0)) == base, "where a run stops changed its key"
    assert base["solver"] and base["wilberviz"] and base["format"] == runcache.FORMAT


def test_a_change_of_the_solvers_source_makes_a_new_entry(tmp_path, monkeypatch):
    cache = RunCache(tmp_path)
    arrays, meta, state = fake_run(10)
    st = LIVE.run_settings()
    path = cache.save(PARAMS, st, arrays, meta, state, 70)
    assert path is not None and cache.load(PARAMS, st) is not None
    monkeypatch.setattr(runcache, "source_fingerprint", lambda: "another solver")
    assert cache.path(PARAMS, st) != path and cache.load(PARAMS, st) is None


def test_an_entry_round_trips_with_the_state_the_solver_goes_on_from(tmp_path):
    cache = RunCache(tmp_path)
    arrays, meta, state = fake_run(12)
    st = LIVE.run_settings()
    cache.save(PARAMS, st, arrays, meta, state, 77)
    e = cache.load(PARAMS, st)
    assert e.frames == 12 and e.seconds == pytest.approx(meta["seconds"])
    for k in runcache.FRAME_ARRAYS:
        assert np.array_equal(e.spring() if k == "spring" else e.arrays[k], arrays[k]), k
    ring = np.zeros((20, 8, 12), np.float32)              # read straight into a bigger buffer's rows
    e.spring(ring[:12])
    assert np.array_equal(ring[:12], arrays["spring"]) and not ring[12:].any()
    assert e.spring().dtype == np.float32 and e.arrays["energy_keys"] == arrays["energy_keys"]
    assert e.state_step == 77 and e.state.t == state.t and e.state.iterations == 3
    for k in runcache.STATE_ARRAYS:
        assert np.array_equal(getattr(e.state, k), getattr(state, k)), k
    # a failed run: the frames and the reason, no state
    cache.save(PARAMS, replace(st, twist=0.2), arrays, {**meta, "error": "time step failed at t = 1"})
    failed = cache.load(PARAMS, replace(st, twist=0.2))
    assert failed.state is None and failed.meta["error"] == "time step failed at t = 1"


def test_the_cache_keeps_to_its_bound_least_recently_used_out(tmp_path):
    st = LIVE.run_settings()
    runs = [replace(st, displacement=0.01 * (i + 1)) for i in range(4)]
    arrays, meta, state = fake_run(50, nbasis=20)
    probe = RunCache(tmp_path / "probe")
    size = probe.save(PARAMS, st, arrays, meta, state, 0).stat().st_size
    cache = RunCache(tmp_path / "runs", limit=int(3.5 * size))       # room for three entries
    now = time.time()
    for i, r in enumerate(runs[:3]):
        os.utime(cache.save(PARAMS, r, arrays, meta, state, 0), (now - 100 + i, now - 100 + i))
    assert len(cache.entries()) == 3
    assert cache.load(PARAMS, runs[0]) is not None       # a use: runs[0] becomes the most recently used
    cache.save(PARAMS, runs[3], arrays, meta, state, 0)
    kept = {p for p, _, _ in cache.entries()}
    assert cache.path(PARAMS, runs[1]) not in kept, "the least recently used entry was kept"
    assert {cache.path(PARAMS, r) for r in (runs[0], runs[2], runs[3])} == kept
    assert cache.size() <= cache.limit
    # an entry larger than the whole bound is not kept either
    tiny = RunCache(tmp_path / "tiny", limit=size // 2)
    tiny.save(PARAMS, st, arrays, meta, state, 0)
    assert tiny.entries() == []


def test_a_corrupt_or_foreign_file_is_ignored_and_the_run_computed(tmp_path):
    cache = RunCache(tmp_path)
    st = LIVE.run_settings()
    path = cache.path(PARAMS, st)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a zip file at all")
    assert cache.load(PARAMS, st) is None and not path.exists(), "a corrupt entry was read or kept"
    arrays, meta, state = fake_run(10)
    good = cache.save(PARAMS, st, arrays, meta, state, 0)
    good.write_bytes(good.read_bytes()[: good.stat().st_size // 2])      # truncated (a full disk, a kill)
    assert cache.load(PARAMS, st) is None and not good.exists()
    # another run's entry under this run's name (a digest collision, a copied file): not taken
    other = RunCache(tmp_path / "other")
    src = other.save(PARAMS, replace(st, twist=0.3), arrays, meta, state, 0)
    path.write_bytes(src.read_bytes())
    assert cache.load(PARAMS, st) is None
    # unwritable: no error, nothing cached
    ro = tmp_path / "ro"
    ro.write_text("a file where the directory should be")
    assert RunCache(ro / "runs").save(PARAMS, st, arrays, meta, state, 0) is None


def test_sizes_and_the_switches(tmp_path, monkeypatch):
    assert parse_size("2G") == 2_000_000_000 and parse_size("500 MB") == 500_000_000 and parse_size("0") == 0
    for bad in ("abc", "-1G", "2X", ""):
        with pytest.raises(CacheSizeError, match=r"is not a size: give bytes or a number with K, M or G"):
            parse_size(bad)
    monkeypatch.setenv("WILBERVIZ_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("WILBERVIZ_RUN_CACHE_SIZE", "lots")
    with pytest.raises(CacheSizeError, match=r"WILBERVIZ_RUN_CACHE_SIZE = 'lots' is not a size"):
        RunCache.default()
    monkeypatch.setenv("WILBERVIZ_RUN_CACHE_SIZE", "1.5G")
    c = RunCache.default()
    assert c.directory == tmp_path / "runs" and c.limit == 1_500_000_000
    monkeypatch.setenv("WILBERVIZ_RUN_CACHE_SIZE", "0")
    assert not RunCache.default().enabled
    monkeypatch.delenv("WILBERVIZ_RUN_CACHE_SIZE")
    assert RunCache.default().limit == runcache.DEFAULT_LIMIT
    monkeypatch.setenv("WILBERVIZ_CACHE_DIR", "off")
    assert not RunCache.default().enabled


@pytest.mark.slow
def test_a_precomputed_scene_plays_at_once_and_the_solver_goes_on_from_its_end(tmp_path, monkeypatch):
    monkeypatch.setenv("WILBERVIZ_CACHE_DIR", str(tmp_path))
    from typer.testing import CliRunner

    from wilberviz.cli import app

    def precompute(*args):
        r = CliRunner().invoke(app, ["precompute", *args])
        return r.exit_code, r.output + (getattr(r, "stderr", "") or "")

    args = ("--preset", "paper-nuts", "--seconds", "2", "--elements", "100", "--workers", "1")
    code, out = precompute(*args)
    assert code == 0, out
    assert "precomputing [" in out and "paper's nuts (e = 7.75 mm): 2.0 s simulated" in out, out
    code, out = precompute(*args)
    assert code == 0 and "cached already (2.0 s" in out and "nothing to compute" in out, out
    code, out = precompute("--preset", "nope")
    assert code == 2 and "--preset nope: no such scene: choose one of paper-nuts, tuned" in out, out
    code, out = precompute("--seconds", "500")
    assert code == 2 and "--seconds 500 is out of range: must lie in [2, 120] s" in out, out

    cache = RunCache.default()
    entry = cache.load(PARAMS, LIVE.run_settings())       # the app's key: what serve computes for these nuts
    assert entry is not None and entry.seconds == pytest.approx(2.0, abs=LIVE.frame_interval)
    assert np.all(np.isfinite(entry.arrays["clearance"][:, 0])), "the entry lacks the coil clearance"
    s = LiveSession(PARAMS, LIVE, Statics(), cache=cache)
    try:
        t0 = time.perf_counter()
        while s.worker.first_frame_wall is None and time.perf_counter() - t0 < 30:
            time.sleep(0.005)
        hit = s.worker.first_frame_wall - s.worker.started_wall
        assert s.worker.source == "cache" and hit < 0.5, f"the cached run's first frame came after {hit:.2f} s"
        s.set_rate(4.0)
        frames = []
        deadline = time.monotonic() + 90
        while (not frames or frames[-1].t < entry.seconds + 0.3) and time.monotonic() < deadline:
            frames += s.advance(0.05)[1]
            time.sleep(0.05)
        t = np.array([f.t for f in frames])
        assert t[0] == 0.0 and np.allclose(np.diff(t), LIVE.frame_interval), "a frame skipped or repeated"
        n = entry.frames
        assert np.array_equal(np.array([f.bob for f in frames[:n]]), entry.arrays["bob"]), "not the cached frames"
        # the solver went on from the entry's last state: its first frames continue the motion smoothly
        z = np.array([f.bob[2] for f in frames])
        jump = abs(z[n] - 2 * z[n - 1] + z[n - 2])
        typical = np.abs(np.diff(z[:n], 2)).max()
        assert jump <= 1.5 * typical + 1e-9, f"the motion jumps where the cache ends ({jump:.2e} m vs {typical:.2e})"
        assert s.worker.realtime_factor > 0 and math.isfinite(s.worker.realtime_factor)
    finally:
        s.stop()
