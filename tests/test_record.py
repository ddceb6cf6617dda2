"""Recording runs to .rrd with Rerun: read back with Rerun's own reader (the plots in the app's units,
the blueprint's views and eye); Ctrl-C; bad output paths; replay's checks of its file and ports."""

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader
from test_browser import sigint_default, start_command

from wilberviz.record import RrdLogger, check_port, check_recording, rerun_executable
from wilberviz.solver.pendulum.model import Pendulum, tuning
from wilberviz.solver.studies.analysis import uncoupled_energies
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


def series(path, entity):
    """The logged values of ``entity`` in the order of sim_time."""
    return np.array([v[0] for _, v in sorted((t, v) for t, v in read(path)[entity] if t is not None)])


def components(path, prefix: str, store=None) -> dict:
    """{entity path: {component column: values}} of the static or blueprint columns whose name starts
    with ``prefix`` (e.g. "SeriesLines:", "ViewBlueprint:", "EyeControls3D:")."""
    reader = RrdReader(str(path))
    out = {}
    for ch in reader.stream(store=reader.blueprints()[0] if store == "blueprint" else None):
        rb = ch.to_record_batch()
        cols = {n: rb.column(n).to_pylist()[-1] for n in rb.schema.names if n.startswith(prefix)}
        if cols:
            out.setdefault(str(ch.entity_path), {}).update(cols)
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
    return path, traj, st, model, run


def test_entity_paths_and_frames_on_sim_time(recorded):
    path, traj, st, _, _ = recorded
    data = read(path)
    expected = {"/world/spring", "/world/bob", "/world/bob/mesh", "/world/clamp", "/parameters",
                "/plots/motion/displacement", "/plots/motion/twist", "/plots/solver/newton_iterations",
                "/plots/exchange/bouncing", "/plots/exchange/twisting", *(f"/plots/energy/{k}" for k in ENERGY_KEYS)}
    assert expected <= set(data)
    frames = len(traj.frame_steps)
    assert frames == st.steps // st.frame_every + 1 == 12
    for entity in ("/world/spring", "/world/bob", "/plots/motion/displacement"):
        times = sorted(t for t, _ in data[entity] if t is not None)
        assert len(times) == frames
        assert np.allclose(times, traj.t[traj.frame_steps], atol=1e-9)


def test_logged_displacement_is_the_simulations_own_series(recorded):
    path, traj, _, _, _ = recorded
    own = (traj.column("z")[traj.frame_steps] - traj.z_equilibrium) * 1e3       # [mm], as the app shows it
    assert np.array_equal(series(path, "/plots/motion/displacement"), own)      # the very same doubles


def test_plots_in_the_apps_units(recorded):
    """Twist in deg, energies in mJ, and the bouncing and twisting energies as the app computes them
    (analysis.uncoupled_energies with the loaded spring's k and delta)."""
    path, traj, _, model, run = recorded
    fs = traj.frame_steps
    dz = traj.column("z")[fs] - traj.z_equilibrium
    da = traj.column("alpha")[fs] - model.bob_coordinates(run.equilibrium.q)[3]
    assert np.allclose(series(path, "/plots/motion/twist"), np.degrees(da), rtol=1e-12, atol=0)
    for k in ENERGY_KEYS:
        assert np.allclose(series(path, f"/plots/energy/{k}"), traj.column(k)[fs] * 1e3, rtol=1e-12, atol=0)
    tune = tuning(model, run.equilibrium)
    E_b, E_t = uncoupled_energies(dz, da, tune.k, tune.delta, traj.column("E_kin_trans")[fs],
                                  traj.column("E_kin_rot")[fs])
    assert np.allclose(series(path, "/plots/exchange/bouncing"), E_b * 1e3, rtol=1e-9, atol=0)
    assert np.allclose(series(path, "/plots/exchange/twisting"), E_t * 1e3, rtol=1e-9, atol=0)
    assert E_b[0] * 1e3 > 100 > E_t[0] * 1e3 > 0      # the paper's release: nearly all of it bouncing


def test_views_and_series_name_their_units(recorded):
    path = recorded[0]
    views = {c["ViewBlueprint:space_origin"][0]: c["ViewBlueprint:display_name"][0]
             for c in components(path, "ViewBlueprint:", "blueprint").values() if "ViewBlueprint:space_origin" in c}
    assert views["/plots/motion"] == "displacement [mm] and twist [deg]"
    assert views["/plots/exchange"] == "bouncing and twisting energy [mJ]"
    assert views["/plots/energy"] == "energies [mJ]"
    names = {e: c["SeriesLines:names"][0] for e, c in components(path, "SeriesLines:").items()}
    assert {e: n for e, n in names.items() if e.startswith("/plots/exchange/")} == {
        "/plots/exchange/bouncing": "bouncing [mJ]", "/plots/exchange/twisting": "twisting [mJ]"}   # exactly these
    assert names["/plots/motion/displacement"] == "displacement [mm]"
    assert names["/plots/motion/twist"] == "twist [deg]"
    assert all(names[f"/plots/energy/{k}"] == f"{k} [mJ]" for k in ENERGY_KEYS)


def test_the_eye_frames_the_pendulum_from_the_clamp_to_the_bobs_lowest_point(recorded):
    """The 3D view's eye sees the clamp's top and the lowest point the released bob reaches (its
    equilibrium less its start's height above it, less its half height) inside Rerun's vertical field
    of view (55 deg), and the span fills more than half of it."""
    path, traj, _, model, _ = recorded
    eye = next(c for c in components(path, "EyeControls3D:", "blueprint").values()
               if "EyeControls3D:position" in c)
    position, target = np.array(eye["EyeControls3D:position"][0]), np.array(eye["EyeControls3D:look_target"][0])
    z_eq = traj.z_equilibrium
    lowest = z_eq - abs(traj.column("z")[0] - z_eq) - 0.025
    clamp_top = model.Q0[-1, 2] + 0.012
    axis = (target - position) / np.linalg.norm(target - position)

    def angle(a, b):
        return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))

    top, bottom = np.array([0.0, 0.0, clamp_top]) - position, np.array([0.0, 0.0, lowest]) - position
    for p in (top, bottom, np.array([0.05, 0.05, lowest]) - position, np.array([-0.05, -0.05, lowest]) - position):
        assert angle(p, axis) < 27.5
    assert angle(top, bottom) > 0.5 * 55


def test_rrd_verify_accepts_the_file(recorded):
    path = recorded[0]
    r = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True, env=ENV,
                       timeout=120)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_ctrl_c_leaves_a_readable_file(tmp_path):
    path = tmp_path / "interrupted.rrd"
    proc = start_command("record", "--out", str(path), "--t-end", "20", env=ENV)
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


def test_replay_checks_its_file_and_ports(tmp_path, recorded):
    """The checks replay makes before it starts a viewer (their command-line starts: the tests below)."""
    text, csv = tmp_path / "notes.rrd", tmp_path / "run.csv"
    text.write_text("not a recording\n")
    csv.write_text("t,x,y,z,alpha,beta,gamma\n0,0,0,-0.0255,0,0,0\n")
    for bad in (text, csv, tmp_path / "empty.rrd"):
        bad.touch()
        problem = check_recording(bad)
        assert problem and str(bad) in problem and "not a Rerun recording" in problem
    assert check_recording(recorded[0]) is None
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert check_port("--port", port) == f"--port {port}: 127.0.0.1:{port} is busy; choose another"
    assert check_port("--port", port) is None                 # free again
    assert check_port("--grpc-port", 0) == "--grpc-port 0 is out of range: must lie in [1, 65535]"
    assert check_port("--port", 65536) == "--port 65536 is out of range: must lie in [1, 65535]"


def replay_cli(*args: str, timeout: float = 60) -> tuple[int, str, str]:
    """`wilberviz replay ARGS` in its own process group, killed as a whole after ``timeout`` s."""
    proc = subprocess.Popen([sys.executable, "-m", "wilberviz.cli", "replay", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"replay {' '.join(args)} still ran after {timeout} s:\n{out}\n{err}")
    return proc.returncode, out, err


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow          # command-line starts: the whole suite checks them
def test_replay_of_a_file_that_is_not_a_recording_fails_before_any_viewer(tmp_path):
    for bad, content in (("notes.rrd", "some text\n"), ("run.csv", "t,x,y,z\n0,0,0,-0.0255\n")):
        path = tmp_path / bad
        path.write_text(content)
        code, out, err = replay_cli(str(path), "--web", "--port", str(free_port()))
        assert code == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0] and "not a Rerun recording" in lines[0], err
        assert "Rerun web viewer" not in out


@pytest.mark.slow
@pytest.mark.parametrize("option", ["--port", "--grpc-port"])
def test_replay_on_a_busy_port_fails_naming_it(recorded, option):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        other = ("--port", str(free_port())) if option == "--grpc-port" else ()
        code, out, err = replay_cli(str(recorded[0]), "--web", option, str(port), *other)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert lines == [f"error: {option} {port}: 127.0.0.1:{port} is busy; choose another"], err
    assert "Rerun web viewer" not in out


def tree_cpu_seconds(root: int) -> float:
    """User + system CPU time of the live process ``root`` and its descendants [s] (replay starts the
    viewer in a process group of its own)."""
    stats = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        stats[int(pid)] = (int(fields[1]), int(fields[11]) + int(fields[12]))      # ppid, utime + stime

    def descends(pid: int) -> bool:
        while pid in stats and pid != root:
            pid = stats[pid][0]
        return pid == root

    return sum(ticks for pid, (_, ticks) in stats.items() if descends(pid)) / os.sysconf("SC_CLK_TCK")


@pytest.mark.slow
def test_a_serving_replay_sleeps(recorded):
    """Served from a file, Rerun 0.46's gRPC server spins a core; replay feeds it the file on stdin, kept
    open, and then it waits without using the CPU."""
    proc = subprocess.Popen([sys.executable, "-m", "wilberviz.cli", "replay", str(recorded[0]), "--web", "--port",
                             str(free_port())], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV,
                            start_new_session=True, preexec_fn=sigint_default)
    try:
        lines = []                            # Rerun's first run on a machine prints a greeting first
        while not (lines and "Rerun web viewer:" in lines[-1]) and len(lines) < 100:
            lines.append(proc.stdout.readline())
            assert lines[-1], "replay ended:\n" + "".join(lines)
        assert "Rerun web viewer: http://127.0.0.1:" in lines[-1] and "%2Fproxy" in lines[-1], lines[-1]
        time.sleep(1.0)                       # the file read in
        before = tree_cpu_seconds(proc.pid)
        time.sleep(3.0)
        used = tree_cpu_seconds(proc.pid) - before
        assert used < 0.3, f"the serving replay used {used:.2f} s of CPU in 3 s"
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            assert proc.wait(timeout=20) == 130
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
