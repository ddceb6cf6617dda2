"""``wilberviz study``: the grid, the table, resuming, failed runs, Ctrl-C and the engine's address
(wilberviz/study.py). The runs go through a real dask LocalCluster of two worker processes."""

import math
import os
import signal
import socket
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest
from test_browser import start_command
from typer.testing import CliRunner

from wilberviz.cli import app
from wilberviz.study import (
    ResultsTable,
    Spec,
    StudyError,
    best_eccentricity,
    load_spec,
    map_findings,
    parse_values,
    plan_study,
    write_map,
)


def study(out, *args, timeout=300):
    """``wilberviz study --out OUT ARGS`` in a subprocess (the cache off, as conftest set)."""
    return subprocess.run([sys.executable, "-m", "wilberviz.cli", "study", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=timeout)


def rows(out):
    return pq.read_table(out / "results.parquet").to_pylist()


# -- quick: the grid and its input ----------------------------------------------------------------

def test_grid_syntax():
    assert parse_values("5:25:10", "--eccentricity", "mm") == [5.0, 15.0, 25.0]
    assert parse_values("5:6:0.4", "--eccentricity", "mm") == [5.0, 5.4, 5.8]      # the stop if on the grid
    assert parse_values("0.1,0.2", "--rho-inf") == [0.1, 0.2]
    assert parse_values("7", "--twist", "deg") == [7.0]
    for bad in ("5:1:1", "5:25", "5:25:0", "a:b:c", "nan", "1:2000:1"):
        with pytest.raises(StudyError, match="--eccentricity"):
            parse_values(bad, "--eccentricity", "mm")


def test_plan_is_validated_and_keyed():
    plan = plan_study(None, Spec(), eccentricity_mm=[10.0, 15.0], displacement_mm=[10.0, 20.0], t_end=1.0)
    assert len(plan.runs) == 4 and len({r.run_id for r in plan.runs}) == 4
    assert set(plan.axes) == {"eccentricity_mm", "displacement_mm"}
    assert plan.fixed["dt_s"] == 2.5e-3 and plan.fixed["start"] == "equilibrium"
    cols = {(r.columns["eccentricity_mm"], r.columns["displacement_mm"]) for r in plan.runs}
    assert cols == {(10.0, 10.0), (10.0, 20.0), (15.0, 10.0), (15.0, 20.0)}
    r = next(r for r in plan.runs if r.columns["eccentricity_mm"] == 15.0 and r.columns["displacement_mm"] == 20.0)
    assert r.params["bob"]["eccentricity"] == 0.015 and r.settings["displacement"] == 0.02
    # the same grid, planned again: the same keys (what resuming relies on)
    again = plan_study(None, Spec(), eccentricity_mm=[10.0, 15.0], displacement_mm=[10.0, 20.0], t_end=1.0)
    assert [r.run_id for r in again.runs] == [r.run_id for r in plan.runs]
    with pytest.raises(StudyError, match=r"--eccentricity 40 mm is out of range: must lie in \[2.9625, 30.0375\] mm"):
        plan_study(None, Spec(), eccentricity_mm=[10.0, 40.0])
    with pytest.raises(StudyError, match=r"--displacement 300 mm is out of range: must lie in \[-200, 200\] mm"):
        plan_study(None, Spec(), displacement_mm=[300.0])
    with pytest.raises(StudyError, match="apply to --start equilibrium only"):
        plan_study(None, Spec(), displacement_mm=[5.0], start="unloaded")


def test_spec_file(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('[spring]\npitch = [0.001, 0.0015]\n[bob]\neccentricity = "0.005:0.009:0.004"\n'
                    "[run]\nt_end = 2.0\ndisplacement = 0.01\n")
    plan = plan_study(None, load_spec(spec))
    assert len(plan.runs) == 4
    assert set(plan.axes) == {"spring.pitch", "eccentricity_mm"}
    assert plan.fixed["t_end_s"] == 2.0 and plan.fixed["displacement_mm"] == 10.0
    # the command line replaces the spec's value of the same key
    plan = plan_study(None, load_spec(spec), eccentricity_mm=[12.0])
    assert {r.columns["eccentricity_mm"] for r in plan.runs} == {12.0}
    for text, message in (("[bob]\nnuts = 4\n", "unknown parameter bob.nuts"),
                          ("[run]\nspeed = 1\n", r"\[run\] speed is not a run setting"),
                          ("[pendulum]\na = 1\n", r"unknown section \[pendulum\]"),
                          ("[spring]\ncoils = [20, -1]\n", r"spring.coils = -1 is out of range"),
                          ("[run]\ndt = -1.0\n", r"\[run\] dt = -1 is out of range")):
        spec.write_text(text)
        with pytest.raises(StudyError, match=message):
            plan_study(None, load_spec(spec))


@pytest.mark.parametrize("args, message", [
    (["--eccentricity", "40"], "--eccentricity 40 mm is out of range: must lie in [2.9625, 30.0375] mm"),
    (["--displacement", "5:1:1"], "--displacement '5:1:1': the range is reversed"),
    (["--twist", "1000"], "--twist 1000 deg is out of range: must lie in [-720, 720] deg"),
    (["--dt", "0"], "--dt 0 s is out of range: must be > 0 s"),
    (["--rho-inf", "1.5"], "--rho-inf 1.5 is out of range: must lie in [0, 1]"),
    (["--workers", "0"], "--workers 0 is out of range: must lie in [1, 512]"),
    (["--scheduler", "nowhere"], "--scheduler 'nowhere': expected tcp://HOST:PORT"),
    (["--start", "dropped"], "--start 'dropped' is not a start mode: must be one of equilibrium, unloaded"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, args, message):
    res = CliRunner().invoke(app, ["study", "--out", str(tmp_path / "o"), *args])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], res.output
    assert not (tmp_path / "o").exists()


def test_unreachable_scheduler_fails_in_one_line(tmp_path):
    with socket.socket() as s:                 # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = CliRunner().invoke(app, ["study", "--out", str(tmp_path / "o"), "--t-end", "1",
                                   "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --scheduler tcp://127.0.0.1:{port}: no dask scheduler"), \
        res.output
    assert not (tmp_path / "o").exists()


def test_table_round_trip_and_replace(tmp_path):
    t = ResultsTable(tmp_path / "results.parquet")
    t.add({"run_id": "a", "eccentricity_mm": 10.0, "displacement_mm": 5.0, "steps": 3, "coils_touch": False,
           "error": None, "spring.pitch": 0.001})
    t.add({"run_id": "b", "eccentricity_mm": 12.0, "displacement_mm": 5.0, "steps": None, "coils_touch": None,
           "error": "StepFailed: no"})
    back = ResultsTable(tmp_path / "results.parquet")
    assert [r["run_id"] for r in back.rows] == ["a", "b"] and back.rows[0]["spring.pitch"] == 0.001
    assert back.done() == {"a", "b"} and back.done(retry_failed=True) == {"a"}
    back.add({"run_id": "b", "eccentricity_mm": 12.0, "displacement_mm": 5.0, "error": None})
    assert [r["error"] for r in ResultsTable(tmp_path / "results.parquet").rows] == [None, None]
    (tmp_path / "bad.parquet").write_text("not parquet")
    with pytest.raises(StudyError, match="not a readable results table"):
        ResultsTable(tmp_path / "bad.parquet")


def test_map_of_a_synthetic_grid(tmp_path):
    # an exchange that peaks at e = 14 + A / 40 mm: the best e found between the grid points
    es, amps = [10.0, 12.0, 14.0, 16.0, 18.0], [10.0, 50.0, 90.0]
    grid = [{"eccentricity_mm": e, "displacement_mm": A, "exchange_fraction": math.exp(-((e - 14 - A / 40) / 3) ** 2),
             "beat_period_s": 10 + abs(e - 14), "swing_tuning_eccentricity_mm": 15.0, "tuning_eccentricity_mm": 15.2,
             "clearance_min_mm": 0.9 if A == 90 and e == 18 else 5.0, "clearance_t_s": 1.0, "wire_diameter_mm": 1.0,
             "coils_touch": A == 90 and e == 18, "error": None} for e in es for A in amps]
    grid[0]["error"] = "StepFailed: test"
    found = write_map(grid, tmp_path / "map.png", {"t_end_s": 20.0, "dt_s": 2.5e-3})
    assert (tmp_path / "map.png").stat().st_size > 10_000
    best = [p["best_eccentricity_mm"] for p in found["per_displacement"]]
    assert best[1] == pytest.approx(15.25, abs=0.3) and best[2] == pytest.approx(16.25, abs=0.3)
    assert found["coils_touch"] == [{"eccentricity_mm": 18.0, "displacement_mm": 90.0, "clearance_min_mm": 0.9,
                                     "clearance_t_s": 1.0}]
    assert map_findings(grid)["failed"] == 1
    assert best_eccentricity([1.0, 2.0], [0.5, None]) == 1.0


# -- slow: real runs on a LocalCluster of two workers ---------------------------------------------

GRID = ["--eccentricity", "10:15:5", "--displacement", "10:20:10", "--t-end", "1", "--workers", "2"]


@pytest.mark.slow
def test_grid_writes_rows_and_resumes(tmp_path):
    out = tmp_path / "study"
    res = study(out, *GRID)
    assert res.returncode == 0, res.stderr
    assert "local cluster of 2 single-threaded workers" in res.stderr and "dashboard" in res.stderr
    got = rows(out)
    assert len(got) == 4
    assert {(r["eccentricity_mm"], r["displacement_mm"]) for r in got} == {(10.0, 10.0), (10.0, 20.0), (15.0, 10.0),
                                                                          (15.0, 20.0)}
    for r in got:
        assert r["error"] is None and r["start"] == "equilibrium" and r["t_end_s"] == 1.0 and r["dt_s"] == 2.5e-3
        assert r["t_reached_s"] == pytest.approx(1.0) and r["steps"] >= 400 and r["wall_s"] > r["run_s"] > 0
        assert 0 < r["exchange_fraction"] < 1 and r["version"] and r["worker"].startswith("tcp://")
        assert r["clearance_min_mm"] > r["wire_diameter_mm"] == 1.0 and r["coils_touch"] is False
        assert r["tuning_eccentricity_mm"] == pytest.approx(15.26, abs=0.05)
    assert len({r["worker"] for r in got}) == 2                     # both workers ran
    assert (out / "map.png").exists() and (out / "map.json").exists()
    # the same command again: nothing runs, the table stays as it was
    again = study(out, *GRID)
    assert again.returncode == 0, again.stderr
    assert "4 already in" in again.stderr and "nothing to run" in again.stderr
    assert "local cluster" not in again.stderr
    assert [r["finished_at"] for r in rows(out)] == [r["finished_at"] for r in got]


@pytest.mark.slow
def test_a_failed_run_is_recorded_and_the_rest_complete(tmp_path):
    # from the paper's release at a 0.2 s step: undamped (rho_inf 1) the spring's highest modes blow up in
    # the first step (no substep converges beyond 0.06 s); damped (0.5) the same run gets through 0.4 s
    # (it fails near 0.54 s). At 0.1 s the undamped run's failure moved with rounding (0.36-0.77 s).
    out = tmp_path / "study"
    args = ("--start", "unloaded", "--dt", "0.2", "--t-end", "0.4", "--rho-inf", "0.5,1", "--workers", "2")
    res = study(out, *args)
    assert res.returncode == 0, res.stderr
    got = {r["rho_inf"]: r for r in rows(out)}
    assert set(got) == {0.5, 1.0}
    assert got[0.5]["error"] is None and got[0.5]["t_reached_s"] == pytest.approx(0.4)
    bad = got[1.0]
    assert bad["error"].startswith("StepFailed: time step failed at t =")
    assert bad["t_reached_s"] < 0.4 and bad["exchange_fraction"] is None and bad["wall_s"] > 0
    assert "1 failed" in res.stderr
    # the failed run counts as done; --retry-failed runs it again
    assert "nothing to run" in study(out, *args).stderr


@pytest.mark.slow
def test_ctrl_c_leaves_a_readable_table(tmp_path):
    out = tmp_path / "study"
    proc = start_command("study", "--out", str(out), "--eccentricity", "8,12,16", "--displacement", "10,20",
                         "--t-end", "1", "--workers", "2", start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not (out / "results.parquet").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1]
        os.killpg(proc.pid, signal.SIGINT)         # as Ctrl-C in a terminal: the whole process group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    got = rows(out)
    assert 1 <= len(got) < 6 and all(r["error"] is None for r in got)
