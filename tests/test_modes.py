"""Normal modes, the lumped 2-DOF model and its identification, mode launches, sweep input."""

import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg as sla

from wilberviz.solver.parts.loads import BodyLoad
from wilberviz.solver.pendulum.model import ALPHA, Z, tuning
from wilberviz.solver.studies.lumped import LumpedModel, identify
from wilberviz.solver.studies.modes import Linearization, bounce_twist_pair
from wilberviz.solver.studies.simulation import Run, RunSettings, collect
from wilberviz.solver.studies.tune import modal_energies, mode_start
from wilberviz.solver.system import System


@pytest.fixture(scope="module")
def lumped(paper_card):
    _, model, eq = paper_card
    return identify(model, tuning(model, eq))


def test_lumped_modes_match_a_direct_eigensolution():
    L = LumpedModel(m=0.47, I=1.3e-4, k=16.2, delta=5.0e-3, coupling=0.027)
    w2, V = sla.eigh(L.K, L.M)
    assert np.allclose(np.array(L.omegas) ** 2, w2, rtol=1e-12)
    Phi = L.mode_shapes
    for j in range(2):                                   # the same shapes up to sign, M-normalized
        assert abs(abs(Phi[:, j] @ L.M @ V[:, j]) - 1) < 1e-12
    # the instant simulation solves M x'' + K x = 0 (second differences, error O(h^2 w^4) ~ 1e-9)
    h = 1e-4
    t = np.linspace(0, 5, 501)
    x = np.array(L.simulate(t, z0=0.01))
    xpp = (np.array(L.simulate(t + h, z0=0.01)) - 2 * x + np.array(L.simulate(t - h, z0=0.01))) / h**2
    res = L.M @ xpp + L.K @ x
    scale = np.abs(L.K @ x).max(axis=1)
    assert np.all(np.abs(res).max(axis=1) < 1e-5 * scale)


def test_identified_parameters_reproduce_the_static_response_to_small_loads(paper_card, lumped):
    """Extra vertical force dF (1 % of the weight) and axial couple dM on the bob: the FE statics, by
    central differences, against the lumped model's K^-1 [dF, dM] (agreement to 0.5 %: both are
    tangents at the same state; the central difference cancels the second-order terms)."""
    _, model, eq = paper_card
    W = model.mass_properties.mass * 9.81
    load = BodyLoad(model.bob)
    system = System(model.parts + [load])
    solver = model.solver(system)
    dF, dM = 0.01 * W, lumped.delta * 0.05
    b = model.system.coordinates(model.bob)
    resp = []
    for force, moment in (((0, 0, dF), (0, 0, 0)), ((0, 0, 0), (0, 0, dM))):
        dq = []
        for sign in (1, -1):
            load.force, load.moment = sign * np.array(force, float), sign * np.array(moment, float)
            st = solver.newton(eq.q, eq.la)
            dq.append(st.q[b][[Z, ALPHA]] - eq.q[b][[Z, ALPHA]])
        resp.append((dq[0] - dq[1]) / 2)
    fe = np.column_stack(resp)                                # d(z, alpha) / d(F, M) * (dF, dM)
    lumped_resp = np.linalg.solve(lumped.K, np.diag([dF, dM]))
    assert np.allclose(fe, lumped_resp, rtol=5e-3, atol=5e-3 * np.abs(lumped_resp).max(axis=0)), (fe, lumped_resp)


def test_fe_linearization_matches_the_lumped_model_and_classifies_the_modes(paper_card, lumped):
    _, model, eq = paper_card
    lin = Linearization(model, eq)
    assert lin.asymmetry < 1e-8                     # a conservative system at rest: K is symmetric
    modes = lin.modes(6)
    kinds = [m.kind for m in modes]
    assert kinds == ["swing", "swing", "bounce-twist", "bounce-twist", "rocking", "rocking"]
    # the sway and the tilt: each mode's kinetic energy almost all in its own kind of the bob's motion
    for m in modes:
        own = {"swing": m.swing_share, "rocking": m.rocking_share, "bounce-twist": m.bounce_share + m.twist_share}
        assert own[m.kind] > 0.95
    lo, hi = bounce_twist_pair(modes)
    # the wire's mass enters the lumped model as a third of it: agreement to 0.2 %
    assert np.allclose([lo.frequency_hz, hi.frequency_hz], lumped.frequencies, rtol=2e-3)
    assert lo.bounce_share > lo.twist_share and hi.twist_share > hi.bounce_share   # paper e: twist above


@pytest.mark.slow
@pytest.mark.parametrize("which", [0, 1])
def test_a_run_launched_along_a_normal_mode_stays_in_it(paper_card, lumped, which):
    """Released along a mode shape, the pendulum bounces and twists without exchanging energy:
    over 10 s more than 95 % of the energy stays in the launched mode."""
    _, model, eq = paper_card
    disp, twist = mode_start(lumped, which, amplitude=0.01)
    settings = RunSettings(t_end=10.0, dt=5e-3, start="equilibrium", displacement=disp, twist=twist)
    run = Run(model, settings, equilibrium=eq)
    traj, err = collect(run)
    assert err is None
    qb = model.bob_coordinates(eq.q)
    t = traj.t
    z, th = traj.column("z") - qb[Z], traj.column("alpha") - qb[ALPHA]
    E = modal_energies(lumped, z, th, np.gradient(z, t), np.gradient(th, t))
    share = E[which] / E.sum(axis=0)
    assert share[5:-5].min() > 0.95, share.min()


@pytest.mark.slow          # seven command-line starts of 2 s each: the whole suite checks them
@pytest.mark.parametrize("arg, words", [
    ("0:25:0.5", "0 mm is off the screw"),
    ("10:5:0.5", "empty or reversed"),
    ("5:5:0.5", "empty or reversed"),
    ("5:10:0", "must be > 0"),
    ("5:10:-1", "must be > 0"),
    ("5:35:1", "35 mm is off the screw"),
    ("5-10", "expected START:STOP:STEP"),
])
def test_bad_sweep_ranges_are_one_line_errors(tmp_path, arg, words):
    r = subprocess.run([sys.executable, "-m", "wilberviz.cli", "sweep", "--eccentricity", arg,
                        "--out", str(tmp_path / "s")], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "--eccentricity" in lines[0], r.stderr


@pytest.mark.slow
def test_modes_cli_json_and_bad_input():
    import json

    r = subprocess.run([sys.executable, "-m", "wilberviz.cli", "modes", "--count", "4", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    modes = json.loads(r.stdout)
    assert [m["kind"] for m in modes] == ["swing", "swing", "bounce-twist", "bounce-twist"]
    assert all({"frequency_hz", "kind", "bounce_share"} <= set(m) for m in modes)
    assert modes[2]["bounce_share"] > 0.5 > modes[3]["bounce_share"]
    for args in (["--eccentricity", "31"], ["--count", "0"]):
        r = subprocess.run([sys.executable, "-m", "wilberviz.cli", "modes", *args], capture_output=True, text=True)
        assert r.returncode == 2 and "must lie in" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
