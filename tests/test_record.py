"""Recording runs to .rrd with Rerun: read back with Rerun's own reader; Ctrl-C; bad output paths."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from wilberviz.record import RrdLogger, rerun_executable
from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.studies.simulation import ENERGY_KEYS, Run, RunSettings, collect

ENV = {**os.environ, "RERUN_ANALYTICS": "0"}


def read(path):
    """{entity path: [(sim_time [s] or None, record batch row values)]} from the file."""
    out = {}
    for ch in RrdReader(str(path)).store().stream():
        rb = ch.to_record_batch()
        names = rb.schema.names
        times = (rb.column("sim_time").cast("int64").to_numpy() * 1e-9 if "sim_time" in names else [None] * rb.num_rows)
        vals = rb.column("Scalars:scalars").to_pylist() if "Scalars:scalars" in names else [None] * rb.num_rows
        out.setdefault(str(ch.entity_path), []).extend(zip(times, vals))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "short.rrd"
    model = Pendulum()
    st = RunSettings(t_end=0.2, dt=1e-3, fps=60)
    run = Run(model, st)
    eq = model.bob_coordinates(run.equilibrium.q)
    logger = RrdLogger(path, model, st, z_equilibrium=eq[2], alpha_equilibrium=eq[3])
    traj, error = collect(run, on_frame=logger)
    logger.close()
    assert error is None
    return path, traj, st


def test_entity_paths_and_frames_on_sim_time(recorded):
    path, traj, st = recorded
    data = read(path)
    expected = {"/world/spring", "/world/bob", "/world/bob/mesh", "/world/clamp", "/parameters",
                "/plots/motion/displacement", "/plots/motion/twist", "/plots/solver/newton_iterations",
                *(f"/plots/energy/{k}" for k in ENERGY_KEYS)}
    assert expected <= set(data)
    frames = len(traj.frame_steps)
    assert frames == st.steps // st.frame_every + 1 == 12
    for entity in ("/world/spring", "/world/bob", "/plots/motion/displacement"):
        times = sorted(t for t, _ in data[entity] if t is not None)
        assert len(times) == frames
        assert np.allclose(times, traj.t[traj.frame_steps], atol=1e-9)


def test_logged_displacement_is_the_simulations_own_series(recorded):
    path, traj, st = recorded
    rows = sorted((t, v[0]) for t, v in read(path)["/plots/motion/displacement"] if t is not None)
    logged = np.array([v for _, v in rows])
    own = traj.column("z")[traj.frame_steps] - traj.z_equilibrium
    assert np.array_equal(logged, own)          # the very same doubles


def test_rrd_verify_accepts_the_file(recorded):
    path, _, _ = recorded
    r = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True, env=ENV,
                       timeout=120)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_ctrl_c_leaves_a_readable_file(tmp_path):
    path = tmp_path / "interrupted.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "wilberviz.cli", "record", "--out", str(path), "--t-end", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    deadline = time.time() + 240
    first = None
    while time.time() < deadline:                 # wait until frames beyond the static part are on disk
        time.sleep(0.5)
        if path.exists():
            size = path.stat().st_size
            first = first or size
            if size > first + 150_000:
                break
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    r = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True, env=ENV,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    spring = [t for t, _ in read(path)["/world/spring"] if t is not None]
    assert 0 < len(spring) < 1201                  # what was recorded up to then, not the whole run


@pytest.mark.slow          # two command-line starts: the whole suite checks them
@pytest.mark.parametrize("target, words", [("missing/run.rrd", "does not exist"), ("/proc/run.rrd", "cannot write")])
def test_bad_output_path_fails_at_once(tmp_path, target, words):
    out = tmp_path / target if not target.startswith("/") else Path(target)
    r = subprocess.run([sys.executable, "-m", "wilberviz.cli", "record", "--out", str(out)], capture_output=True,
                       text=True, env=ENV, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "--out" in lines[0]
    assert "recording" not in r.stderr              # no simulation ran
