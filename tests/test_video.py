"""`wilberviz video` (wilberviz/video.py): a run rendered as the app draws it beside its energy plot, to
an mp4 that PyAV decodes back or a GIF; bad input is one line with exit code 2.

One 2 s run, pulled down 20 mm from the equilibrium, is computed once and written both as simulate's
files (run.csv, run.npz) and as record's run.rrd."""

import sys

import av
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from wilberviz.cli import app
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.video import GIF_MAX_FRAMES, PANEL_3D, load_npz, load_rrd, statics


def video_cli(*args):
    return CliRunner().invoke(app, ["video", *map(str, args)])


@pytest.fixture(scope="module")
def run2(tmp_path_factory):
    """The folder holding run.csv, run.npz and run.rrd of one 2 s run (dt 2.5e-3, 60 frames per s)."""
    from wilberviz.progress import run_with_progress
    from wilberviz.record import RrdLogger
    from wilberviz.solver.pendulum.model import ALPHA, Z
    from wilberviz.solver.pendulum.params import Parameters
    from wilberviz.solver.studies.simulation import RunSettings

    d = tmp_path_factory.mktemp("video")
    st = RunSettings(t_end=2.0, dt=2.5e-3, start="equilibrium", displacement=0.02, fps=60.0)

    def logger(run):
        eq = run.model.bob_coordinates(run.equilibrium.q)
        return RrdLogger(d / "run.rrd", run.model, st, z_equilibrium=eq[Z], alpha_equilibrium=eq[ALPHA])

    done = run_with_progress(Parameters(), st, "simulating", sink=logger)
    assert done.error is None
    done.trajectory.write_csv(d / "run.csv")
    done.trajectory.write_npz(d / "run.npz")
    return d


def decoded(path):
    """(frames as RGB arrays, the stream's average rate) of a video file."""
    with av.open(str(path)) as c:
        rate = c.streams.video[0].average_rate
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)], rate


def scene(img):
    """The 3D panel of a frame, less its left and right quarters (the pendulum hangs in the middle)."""
    w3 = int(round(img.shape[1] * PANEL_3D))
    return img[:, w3 // 4: 3 * w3 // 4].astype(int)


def spring_pixels(img) -> int:
    """How many pixels of the 3D panel are blue like the spring (70, 110, 200), shaded lighter or darker
    and blended with the background at the thin wire's edges (the bob is grey and gold, the
    background a light grey)."""
    r, g, b = (scene(img)[..., i] for i in range(3))
    return int(np.sum((b > r + 30) & (b > g + 15)))


def nut_pixels(img) -> int:
    """Pixels of the bob's gold nuts (212, 160, 40) in the 3D panel."""
    r, g, b = (scene(img)[..., i] for i in range(3))
    return int(np.sum((r > 120) & (r > g + 20) & (g > b + 50)))


def lowest_row(img) -> int:
    """The lowest row of the 3D panel's middle where something other than the background is drawn
    (above the caption in its bottom tenth)."""
    s = scene(img)[: int(0.9 * img.shape[0])]
    background = np.median(s, axis=1, keepdims=True)        # the vertical gradient, row by row
    rows = np.nonzero(np.any(np.abs(s - background).sum(axis=2) > 60, axis=1))[0]
    return int(rows.max())


def twisting_pixels(img) -> int:
    """Pixels of the twisting curve's full red (179, 0, 0) in the plot panel."""
    p = img[:, int(round(img.shape[1] * PANEL_3D)):].astype(int)
    return int(np.sum((p[..., 0] > 140) & (p[..., 1] < 50) & (p[..., 2] < 50)))


@pytest.mark.slow
def test_mp4_of_a_simulate_run_has_every_frame_and_shows_the_moving_pendulum(run2, tmp_path):
    out = tmp_path / "run.mp4"
    r = video_cli(run2 / "run.csv", "--out", out)
    assert r.exit_code == 0, r.output
    frames, rate = decoded(out)
    assert len(frames) == 60 and rate == 30                 # 2 s at 30 frames per second
    assert all(f.shape == (720, 1280, 3) for f in frames)
    first, later = frames[0], frames[15]                    # t = 0 and 0.5 s: the bob low, then high
    for f in (first, later):
        assert spring_pixels(f) > 1500 and nut_pixels(f) > 200
        assert f.std() > 20                                 # not a blank canvas
    # pulled down 20 mm, it has risen by about 40 mm half a bounce later: tens of pixels
    assert lowest_row(first) - lowest_row(later) > 20
    assert np.abs(scene(first) - scene(later)).mean() > 1.0
    # the twisting energy's curve is drawn up to the frame's time: absent at first, there later
    assert twisting_pixels(frames[-1]) > twisting_pixels(frames[0]) + 1000


@pytest.mark.slow
def test_rrd_with_speed_window_and_size(run2, tmp_path):
    out = tmp_path / "part.mp4"
    r = video_cli(run2 / "run.rrd", "--out", out, "--speed", "2", "--t-start", "0.5", "--t-end", "1.5",
                  "--size", "640x360")
    assert r.exit_code == 0, r.output
    frames, rate = decoded(out)
    assert len(frames) == 15 and rate == 30                 # 1 simulated second at twice the speed: 0.5 s of video
    assert frames[0].shape == (360, 640, 3)
    assert spring_pixels(frames[0]) > 300 and nut_pixels(frames[0]) > 40
    assert lowest_row(frames[0]) != lowest_row(frames[-1])


@pytest.mark.slow
def test_gif_of_a_short_clip(run2, tmp_path):
    out = tmp_path / "clip.gif"
    r = video_cli(run2 / "run.rrd", "--out", out, "--fps", "10", "--size", "640x360")
    assert r.exit_code == 0, r.output
    with Image.open(out) as im:
        assert im.n_frames == 20 and im.size == (640, 360)   # 2 s at 10 frames per second
        assert im.info["loop"] == 0 and im.info["duration"] == 100
        im.seek(0)
        first = np.asarray(im.convert("RGB"))
        im.seek(5)
        later = np.asarray(im.convert("RGB"))
    assert spring_pixels(first) > 300 and nut_pixels(first) > 40
    assert lowest_row(first) - lowest_row(later) > 5      # t = 0 low, t = 0.5 s near the top of the bounce


def write_earlier_recording(path, npz, params):
    """The run of simulate's ``npz`` as an earlier ``wilberviz record`` logged it: the motion in m and
    rad and the energies in J, no bouncing and twisting energies (no /plots/exchange)."""
    import json
    import uuid

    import rerun as rr

    from wilberviz.meshes import SpringSampler, bob_mesh, quaternion_xyzw
    from wilberviz.solver.discretization.bspline import Mesh
    from wilberviz.solver.studies.simulation import STEP_COLUMNS

    eq = statics(params)
    with np.load(npz) as f:
        steps, frame_steps, springs = f["steps"], f["frame_steps"], f["spring_frames"]
    col = {name: steps[:, i] for i, name in enumerate(STEP_COLUMNS)}
    sampler = SpringSampler(Mesh(params.discretization.elements, params.discretization.degree))
    rec = rr.RecordingStream("wilberviz", recording_id=str(uuid.uuid4()))
    rec.save(path)
    mesh = bob_mesh(params.bob)
    rec.log("/world/bob/mesh", rr.Mesh3D(vertex_positions=mesh.vertices, triangle_indices=mesh.faces,
                                         vertex_normals=mesh.vertex_normals,
                                         vertex_colors=mesh.visual.vertex_colors[:, :3]), static=True)
    doc = {"parameters (SI)": params.to_dict(), "run": {}}
    rec.log("/parameters", rr.TextDocument("```json\n" + json.dumps(doc) + "\n```",
                                           media_type=rr.MediaType.MARKDOWN), static=True)
    for k, cp in zip(frame_steps, springs):
        x, y, z, a, b, g = steps[k, 1:7]
        rec.set_time("sim_time", duration=col["t"][k])
        r, _ = sampler(cp)
        rec.log("/world/spring", rr.LineStrips3D([r.astype(np.float32)], radii=[5e-4]))
        pose = rr.Transform3D(translation=[x, y, z], quaternion=rr.Quaternion(xyzw=quaternion_xyzw(a, b, g)))
        rec.log("/world/bob", pose)
        rec.log("/plots/motion/displacement", rr.Scalars(z - eq.z))
        rec.log("/plots/motion/twist", rr.Scalars(a - eq.alpha))
        for name in ("E_kin_trans", "E_kin_rot"):
            rec.log(f"/plots/energy/{name}", rr.Scalars(col[name][k]))
    rec.flush()
    rec.disconnect()


@pytest.mark.slow
def test_a_recording_of_an_earlier_record_gets_its_energies_from_its_parameters(run2, tmp_path):
    params = Parameters()
    write_earlier_recording(tmp_path / "earlier.rrd", run2 / "run.npz", params)
    earlier, simulated = load_rrd(tmp_path / "earlier.rrd"), load_npz(run2 / "run.npz", params)
    for name in ("bouncing", "twisting", "displacement", "twist"):
        expected = np.interp(earlier.series_t, simulated.series_t, getattr(simulated, name))
        assert np.allclose(getattr(earlier, name), expected, rtol=1e-6, atol=1e-9), name
    assert np.max(earlier.bouncing) > 1e-3 and np.max(earlier.twisting) > 3e-4     # [J] the exchange, not zeros
    assert len(earlier.times) == len(simulated.times) and earlier.caption == "e = 7.75 mm"


def one_line_error(r, *parts):
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.output, r.output
    for p in parts:
        assert p in lines[0], lines[0]


@pytest.mark.parametrize("args, parts", [
    (["--out", "{tmp}/v.avi"], ["--out", "unknown suffix", ".mp4", ".gif"]),
    (["--out", "{tmp}/missing/v.mp4"], ["--out", "does not exist"]),
    (["--out", "{tmp}"], ["--out"]),
    (["--out", "{tmp}/v.mp4", "--size", "1280"], ["--size", "WIDTHxHEIGHT", "320 to 3840", "180 to 2160"]),
    (["--out", "{tmp}/v.mp4", "--size", "1281x720"], ["--size", "out of range", "even"]),
    (["--out", "{tmp}/v.mp4", "--size", "8000x720"], ["--size", "out of range", "320 to 3840"]),
    (["--out", "{tmp}/v.mp4", "--fps", "0"], ["--fps", "[1, 120]"]),
    (["--out", "{tmp}/v.mp4", "--speed", "nan"], ["--speed", "[0.05, 20]"]),
    (["--out", "{tmp}/v.mp4", "--thickness", "9"], ["--thickness", "[1, 6]"]),
])
def test_bad_options_are_one_line(tmp_path, args, parts):
    run = tmp_path / "run.npz"
    run.write_bytes(b"")
    one_line_error(video_cli(run, *(a.format(tmp=tmp_path) for a in args)), *parts)


def test_bad_runs_are_one_line(tmp_path):
    out = tmp_path / "v.mp4"
    one_line_error(video_cli(tmp_path / "nothing", "--out", out), "RUN", "no such file")
    one_line_error(video_cli(tmp_path / "nothing.rrd", "--out", out), "RUN", "no such file")
    (tmp_path / "notes.txt").write_text("hello")
    one_line_error(video_cli(tmp_path / "notes.txt", "--out", out), "RUN", "not a run", ".rrd", "simulate")
    (tmp_path / "fake.rrd").write_text("hello")
    one_line_error(video_cli(tmp_path / "fake.rrd", "--out", out), "RUN", "not a Rerun recording")
    (tmp_path / "fake.npz").write_text("hello")
    one_line_error(video_cli(tmp_path / "fake.npz", "--out", out), "RUN", "not a run of wilberviz simulate")
    np.savez(tmp_path / "other.npz", steps=np.zeros((3, 14)))
    one_line_error(video_cli(tmp_path / "other.npz", "--out", out), "RUN", "not a run of wilberviz simulate")
    (tmp_path / "only.csv").write_text("t\n0\n")
    one_line_error(video_cli(tmp_path / "only.csv", "--out", out), "RUN", "only.npz", "does not exist")
    assert not out.exists()


def test_a_missing_pyav_says_how_to_install_it(tmp_path, monkeypatch):
    run = tmp_path / "run.npz"
    run.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "av", None)
    one_line_error(video_cli(run, "--out", tmp_path / "v.mp4"), "PyAV", 'pip install "wilberviz[video]"')


@pytest.mark.slow
def test_bad_times_and_a_long_gif_are_one_line(run2, tmp_path):
    rrd, out = run2 / "run.rrd", tmp_path / "v.mp4"
    one_line_error(video_cli(rrd, "--out", out, "--t-start", "5"), "--t-start", "out of range", "[0, 1.995)")
    one_line_error(video_cli(rrd, "--out", out, "--t-start", "1", "--t-end", "0.5"), "--t-end", "(1, 1.995]")
    one_line_error(video_cli(rrd, "--out", out, "--t-end", "inf"), "--t-end", "out of range")
    one_line_error(video_cli(rrd, "--out", out, "--eccentricity", "9"), "--eccentricity", "simulate")
    assert 2.0 / 0.05 * 30 > GIF_MAX_FRAMES              # at 0.05x speed the 2 s need more frames than a GIF holds
    one_line_error(video_cli(rrd, "--out", tmp_path / "v.gif", "--speed", "0.05"), "--out", "GIF", "at most")
    one_line_error(video_cli(run2 / "run", "--out", out, "--elements", "100"), "RUN", "control points", "--elements")
    assert not out.exists()
