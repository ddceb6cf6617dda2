"""The engine that ``tune``, ``sweep`` and ``study`` share (wilberviz/engine.py: dask.distributed as
a run map) and the batched search that lets ``tune`` use it (wilberviz.solver.studies.tune)."""

import json
import math
import os
import pickle
import signal
import socket
import subprocess
import sys
import time

import pytest
from test_browser import group_gone, start_command
from typer.testing import CliRunner

from wilberviz.cli import app
from wilberviz.engine import DaskMap, dask_client, start_method
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.solvers.generalized_alpha import StepError
from wilberviz.solver.solvers.step_control import StepFailed
from wilberviz.solver.studies.modes import sweep
from wilberviz.solver.studies.tune import batched_maximum


def lorentzian(x0: float, w: float):
    return lambda xs: [1.0 / (1.0 + ((x - x0) / w) ** 2) for x in xs]


# -- quick: the search and the command line --------------------------------------------------------

@pytest.mark.parametrize("peak", [0.123, 0.37, 0.5, 0.81])
@pytest.mark.parametrize("points", [3, 4, 8])
def test_batched_search_finds_a_peak_between_its_points(peak, points):
    batches = []

    def f(xs):
        batches.append(len(xs))
        return lorentzian(peak, 0.2)(xs)

    h = 0.05
    x, seen = batched_maximum(f, 0.0, 1.0, points, h)
    # the three-point parabola misplaces the vertex of a peak of half-width w sampled at spacing h by
    # O(h (h / w)^2): 3e-3 here, a sixteenth of the last spacing
    assert abs(x - peak) < h * (h / 0.2) ** 2
    assert batches[0] == points and len(seen) == sum(batches)             # no point evaluated twice
    # an odd count meets the best point (a bracket's middle) once a round after the first
    assert set(batches[1:]) <= {points - points % 2}
    assert (1.0 / (points + 1)) * (2.0 / (points + 1)) ** (len(batches) - 1) <= h     # it stopped at the spacing


def test_batched_search_at_the_window_edge_stays_inside():
    x, _ = batched_maximum(lambda xs: list(xs), 0.0, 1.0, 4, 0.05)          # largest at the upper end
    assert 1.0 - 0.05 / 4 <= x <= 1.0          # an end is found to a quarter of the spacing


def test_batched_search_stops_after_one_round_with_its_peak_inside():
    # tune's case: one round of points at most the spacing apart whose best lies between two others
    batches = []

    def f(xs):
        batches.append(len(xs))
        return lorentzian(0.45, 0.3)(xs)

    x, _ = batched_maximum(f, 0.0, 1.0, 4, 0.25)
    assert batches == [4] and abs(x - 0.45) < 0.2 * (0.2 / 0.3) ** 2          # O(h (h / w)^2), as above


def test_a_step_failure_pickles_whole():
    # a run on a worker raises it in the command's process
    e = pickle.loads(pickle.dumps(StepFailed(1.25, 3e4, 2.5e-3, "Newton did not converge")))
    assert isinstance(e, StepError) and (e.t, e.residual, e.dt) == (1.25, 3e4, 2.5e-3)
    assert "t = 1.25 s" in str(e) and "Newton did not converge" in str(e)


def _free_port() -> int:
    with socket.socket() as s:                 # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("command", [["tune"], ["sweep", "--eccentricity", "5:6:1", "--out", "OUT"]])
@pytest.mark.parametrize("engine, message", [
    (["--workers", "0"], "--workers 0 is out of range: must lie in [1, 512]"),
    (["--scheduler", "nowhere"], "--scheduler 'nowhere': expected tcp://HOST:PORT"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "--workers sizes the local cluster"),
    (["--scheduler", "tcp://127.0.0.1:FREE"], "--scheduler tcp://127.0.0.1:FREE: no dask scheduler answers there"),
])
def test_engine_options_are_one_line_errors(tmp_path, command, engine, message):
    port = str(_free_port())
    args = [a.replace("OUT", str(tmp_path / "o")) for a in command] + [a.replace("FREE", port) for a in engine]
    t0 = time.monotonic()
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message.replace("FREE", port) in lines[0], res.output
    assert time.monotonic() - t0 < 30          # the connection gives up after 3 s (the statics come first in tune)


# -- slow: the run map on a LocalCluster of two workers -------------------------------------------

PARAMS = Parameters().with_values(discretization={"elements": 100})


@pytest.fixture(scope="module")
def cluster_map():
    with dask_client(workers=2, dashboard_address=None) as client:
        yield DaskMap(client)


@pytest.mark.slow
def test_sweep_on_the_cluster_is_the_sweep_here(cluster_map):
    assert cluster_map.workers == 2
    es = [0.006, 0.009, 0.012, 0.015, 0.018]
    here, there = sweep(PARAMS, es), sweep(PARAMS, es, run_map=cluster_map)
    assert [r["eccentricity_mm"] for r in there] == pytest.approx([e * 1e3 for e in es])   # in order
    for a, b in zip(here, there):
        # the same computation; only the BLAS threads differ (one on a worker), so rounding
        assert b == pytest.approx(a, rel=1e-9)


@pytest.mark.slow
def test_a_task_that_fails_on_a_worker_raises_here(cluster_map):
    assert cluster_map(math.sqrt, [4.0, 9.0]) == [2.0, 3.0]
    with pytest.raises(ValueError, match="math domain error"):
        cluster_map(math.sqrt, [4.0, -1.0])
    assert cluster_map(abs, [-1, -2, -3]) == [1, 2, 3]         # and the map goes on serving


# -- the local cluster forked at the map's first call (tune's) --------------------------------------

PROBE = """
import json, os
from threadpoolctl import threadpool_info
from wilberviz.engine import command_process, engine_map, start_method

STATE_AT_FORK = "as imported"      # what a worker sees of this process: set before the first call


def view(_):
    blas = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    return os.getpid(), STATE_AT_FORK, max(blas, default=1)


if __name__ == "__main__":
    out = {"pid": os.getpid(), "before": start_method()}
    command_process()                  # as the CLI's entry point
    out["method"] = start_method()
    with engine_map(None, 2, dashboard=False, at_first_call=True) as run_map:
        STATE_AT_FORK = "set before the first call"
        out["forks"] = run_map.forks_at_first_call
        out["views"] = run_map(view, range(6))
        out["again"] = run_map(abs, [-1, 2])
        out["forks after"] = run_map.forks_at_first_call
    print(json.dumps(out))
"""


def test_the_local_cluster_spawns_where_configured_or_where_this_process_has_threads(monkeypatch):
    import threading

    import dask

    from wilberviz import engine

    assert start_method() == "spawn"             # this test process is no command's own
    monkeypatch.setattr(engine, "_COMMAND_PROCESS", True)
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        assert start_method() == "forkserver"
    idle = threading.Event()
    other = threading.Thread(target=idle.wait)
    other.start()
    try:
        assert start_method() == "spawn"         # a fork would copy none of the other thread's state
    finally:
        idle.set()
        other.join()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the local cluster forks on Linux only")
def test_a_command_s_map_started_at_its_first_call_forks_its_workers_from_it(tmp_path):
    # in a process of its own that marks itself as the CLI does (this test runner's process spawns)
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["before"] == "spawn" and out["method"] == "fork" and out["again"] == [1, 2]
    assert out["forks"] and not out["forks after"]     # what tune's warm-up steps ask (the workers now run)
    assert res.stderr.strip() == "running on a local cluster of 2 single-threaded workers"   # at the first call
    pids = {pid for pid, _, _ in out["views"]}
    assert len(pids) <= 2 and out["pid"] not in pids                           # the workers' own processes
    # a forked worker has the command's state of the moment (a spawned one would import the script
    # afresh), and one BLAS thread although the variables that set it came after its BLAS was loaded
    assert {state for _, state, _ in out["views"]} == {"set before the first call"}
    assert {threads for _, _, threads in out["views"]} == {1}


def test_a_dashboard_port_in_use_is_no_warning_and_the_line_names_the_port_taken():
    import warnings

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            with dask_client(None, 1, dashboard_address=f"127.0.0.1:{port}") as client:
                link = client.dashboard_link
    assert not [w for w in seen if "already in use" in str(w.message)]
    assert f":{port}/" not in link and link.endswith("/status")     # (dask took another; `where` prints it)


def test_without_the_dashboard_the_scheduler_leaves_its_port_free():
    # its other HTTP routes go anywhere free, not to 8787, where another cluster's dashboard may be
    with dask_client(None, 1, dashboard_address=None) as client:
        assert client.dashboard_link is None or ":8787/" not in client.dashboard_link
        assert client.cluster.scheduler.http_server.port != 8787


@pytest.mark.slow
def test_ctrl_c_in_tune_cancels_its_runs_in_one_line():
    proc = start_command("tune", "--elements", "100", start_new_session=True)
    try:
        err = []
        for line in proc.stderr:                   # until its runs are on the cluster
            err.append(line)
            if line.startswith("running on a local cluster"):
                break
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)         # as Ctrl-C in a terminal: the whole process group
        _, rest = proc.communicate(timeout=60)
        err.append(rest)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = "".join(err)
    assert proc.returncode == 130, err
    assert "interrupted: the runs not finished were cancelled" in err
    assert "Traceback" not in err and "Task exception" not in err, err
    assert group_gone(proc.pid), "a worker of the interrupted tune outlived it"     # its workers with it


def test_a_workers_lost_heartbeat_is_not_printed_other_errors_are():
    import logging

    from wilberviz.engine import _not_a_lost_heartbeat

    def record(msg):
        return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, msg, (), None)

    assert not _not_a_lost_heartbeat(record("Failed to communicate with scheduler during heartbeat."))
    assert _not_a_lost_heartbeat(record("Unexpected exception during heartbeat. Closing worker."))
    assert _not_a_lost_heartbeat(record("Compute Failed"))
