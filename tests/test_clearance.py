"""The coil clearance (wilberviz.solver.studies.clearance) against the closed form of the uniform helix."""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from wilberviz.solver.discretization.bspline import Mesh
from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.studies.clearance import (
    coil_clearance,
    helix_clearance,
    polyline_clearance,
    spring_clearance,
)
from wilberviz.solver.studies.simulation import Run, RunSettings, collect


def helix(radius, pitch, coils, per_coil):
    phi = np.linspace(0.0, 2 * math.pi * coils, int(per_coil * coils) + 1)
    return np.c_[radius * np.cos(phi), radius * np.sin(phi), pitch * phi / (2 * math.pi)]


@pytest.mark.parametrize("radius, pitch", [(0.016, 0.001), (0.016, 0.0158), (0.010, 0.004)])
def test_closed_form_is_the_least_distance_half_a_coil_or_more_apart(radius, pitch):
    # d(D)^2 = 2 R^2 (1 - cos D) + b^2 D^2 for points D apart in angle, minimized over D >= pi numerically
    b = pitch / (2 * math.pi)
    d2 = lambda x: 2 * radius**2 * (1 - math.cos(x)) + b**2 * x**2  # noqa: E731
    best = min(minimize_scalar(d2, bounds=(lo, lo + math.pi), method="bounded", options={"xatol": 1e-12}).fun
               for lo in (math.pi, 2 * math.pi - 0.5))
    eps = 2 * math.pi * b**2 / (radius**2 + b**2)      # the minimum lies eps short of one coil
    assert helix_clearance(radius, pitch) == pytest.approx(math.sqrt(best), rel=eps**4)     # the order neglected
    # = the pitch square to the wire, c cos(alpha)
    assert helix_clearance(radius, pitch) == pytest.approx(pitch * math.cos(math.atan2(pitch, 2 * math.pi * radius)),
                                                           rel=1e-12)


@pytest.mark.parametrize("per_coil", [37.3, 48, 64.5])
def test_polyline_of_the_helix(per_coil):
    R, c, n = 0.016, 0.001, 20
    P = helix(R, c, n, per_coil)
    d, pair = polyline_clearance(P, np.linspace(0.0, 1.0, len(P)), 0.5 / n)
    assert d[0] == pytest.approx(helix_clearance(R, c), rel=1e-4)
    i, j = pair[0]
    assert (j - i) / per_coil == pytest.approx(1.0, abs=2 / per_coil)     # the nearest pair: one coil apart


def test_a_straight_wire_never_meets_itself():
    # pairs half a coil apart along a straight wire lie on one line: the wire running on, not an approach
    s = np.linspace(0.0, 1.0, 201)
    d, pair = polyline_clearance(np.c_[2 * s, 0 * s, 0 * s], s, 0.1)
    assert d[0] == math.inf and tuple(pair[0]) == (-1, -1)
    # many frames at once: a helix opening up frame by frame
    frames = np.stack([helix(0.016, c, 10, 48) for c in (0.001, 0.005, 0.015)])
    d, _ = polyline_clearance(frames, np.linspace(0.0, 1.0, frames.shape[1]), 0.05)
    assert d == pytest.approx([helix_clearance(0.016, c) for c in (0.001, 0.005, 0.015)], rel=1e-4)


def test_the_models_spring_unloaded_and_stretched_straight(paper_card):
    _, model, _ = paper_card
    p = model.params.spring
    q0 = model.beam_coordinates(model.system.q0)
    straight = q0.copy()
    straight[:, :3] = 0.0
    straight[:, 2] = np.linspace(-2.0, 0.0, len(q0))          # the wire's length pulled out along the axis
    gap = coil_clearance(model, np.stack([q0, straight])).distance - p.wire_diameter
    # the unloaded helix: pitch minus wire diameter (0: the paper's coils touch) within 1 um, the
    # closed form's pitch * (1 - cos(helix angle)) = 0.05 um and the helix fit's 27 um error largely
    # alike on neighbouring coils
    assert gap[0] == pytest.approx(p.pitch - p.wire_diameter, abs=1e-6)
    assert gap[1] == math.inf


def test_simulate_writes_the_clearance_of_its_frames(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "wilberviz.cli", "simulate", "--out", str(out), "--t-end", "0.1",
                        "--dt", "2.5e-3", "--start", "equilibrium", "--displacement", "20", "--fps", "50"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    npz = np.load(out.with_suffix(".npz"))
    model = Pendulum()
    want = coil_clearance(model, npz["spring_frames"]).distance - model.params.spring.wire_diameter
    assert npz["clearance"] == pytest.approx(want, abs=1e-12) and len(want) == 6
    # pulled 20 mm below the equilibrium: the coils about (296.8 + 20) / 20 mm further apart than unloaded
    assert np.all((12e-3 < want) & (want < 17e-3))
    with open(out.with_suffix(".csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 41
    col = [row["clearance"] for row in rows]
    assert [float(c) for c in col[::8]] == pytest.approx(want, rel=1e-6) and set(col) - set(col[::8]) == {""}


@pytest.mark.slow
def test_the_paper_run_passes_its_coils_through_each_other():
    # the model has no contact: after the release the wire's centrelines come within a fraction of the
    # wire diameter of each other (at t = 7.7 s of the paper's run: 8 s of it, about 40 s); over the first
    # second, once the release has opened the coils, it stays clear
    model = Pendulum()
    traj, err = collect(Run(model, RunSettings(t_end=8.0, dt=5e-4, fps=60)))
    assert err is None
    gap = traj.add_clearance(model)
    t = traj.t[traj.frame_steps]
    assert gap[(t > 0.05) & (t < 1.0)].min() > 0
    assert gap.min() < -0.5e-3 and 7.0 < t[np.argmin(gap)] < 8.0


@pytest.mark.parametrize("pitch", [0.001, 0.0158])
def test_spring_clearance_of_a_fitted_helix(pitch):
    # the centreline as the model holds it: cubic B-spline control points fitted to the helix
    mesh, n = Mesh(128, 3), 20
    xi = np.linspace(0.0, 1.0, 4000)
    pts = helix(0.016, pitch, n, (len(xi) - 1) / n)
    cp = mesh.fit(xi, pts)
    cl = spring_clearance(mesh.knots, mesh.degree, np.stack([cp, cp]), n)
    f, d, xa, xb = cl.smallest()
    assert d == pytest.approx(helix_clearance(0.016, pitch), rel=2e-3)
    assert xb - xa == pytest.approx(1 / n, abs=2 / (48 * n))
