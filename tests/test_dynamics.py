"""The pendulum in time against conservation laws, the static equilibrium and the linearized model.

Runs are shared (module fixtures); each is 2 s of the paper's violent release or a gentle swing.
"""


from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.solvers.generalized_alpha import NewtonOptions
from wilberviz.solver.studies.analysis import fit_two_modes
from wilberviz.solver.studies.simulation import RunSettings, simulate


@pytest.fixture(scope="module")
def model():
    return Pendulum()


@pytest.fixture(scope="module")
def paper_2s(model):
    return simulate(model, RunSettings(t_end=2.0, dt=5e-4, rho_inf=0.5))


@pytest.fixture(scope="module")
def paper_2s_coarse(model):
    return simulate(model, RunSettings(t_end=2.0, dt=1e-3, rho_inf=0.5))


def assert_within_steps(model, pose, ref, n, qtol, note=""):
    """Two bob poses after n steps that each stop within about qtol of the exact step: the position
    within n qtol, the angles within n qtol over the length scale (the test's unit for them)."""
    assert np.abs(pose[:3] - ref[:3]).max() < n * qtol, note
    assert np.abs(pose[3:] - ref[3:]).max() < n * qtol / model.length_scale, note


def gravity_work(traj):
    Eg = traj.column("E_grav")
    return Eg[0] - Eg.min()


@pytest.mark.slow
def test_no_dissipation_at_rho_inf_one_conserves_energy(model):
    # One bounce (1.2 s) of the lecture start (pulled down 30 mm from the equilibrium) at the app's
    # step. The undamped scheme does not survive the paper's release: there the spring's highest
    # modes, which rho_inf < 1 damps, grow until Newton fails at t ~ 1.6 s.
    traj = simulate(model, RunSettings(t_end=1.2, dt=2.5e-3, rho_inf=1.0, start="equilibrium", displacement=0.03))
    E = traj.column("E_total")
    Eg = traj.column("E_grav")
    work = Eg.max() - Eg.min()          # gravity's work over the swing, ~0.28 J
    # the bound: 0.5 % of the work gravity does (measured: 7e-7 of it; 2e-7 at dt 1e-3 over 2 s)
    assert np.abs(E - E[0]).max() < 5e-3 * work
    assert traj.constraint_residual.max() < 1e-10


def test_numerical_damping_never_adds_energy(paper_2s):
    E = paper_2s.column("E_total")
    work = gravity_work(paper_2s)
    assert np.all(E <= E[0] + 1e-6 * work)          # never above the start (Newton tolerance ~1e-9 J)
    assert E[-1] < E[0]
    # the spring's high modes are damped, the pendulum's motion is not: little of the work is lost in 2 s
    assert E[0] - E[-1] < 0.05 * work


def test_every_step_converged_with_constraints_kept(paper_2s):
    assert len(paper_2s.steps) == 4001 and paper_2s.t[-1] == pytest.approx(2.0)
    assert paper_2s.constraint_residual.max() < 1e-10
    assert paper_2s.column("newton_iterations").max() <= 12


def test_the_bob_falls_about_0_58_m_and_twists(paper_2s, model):
    z = paper_2s.column("z")
    assert 0.55 < z[0] - z.min() < 0.62
    assert np.abs(paper_2s.column("alpha")).max() > 2.0       # several radians: the paper's run is violent


def test_mean_height_is_the_static_equilibrium(paper_2s):
    z = paper_2s.column("z")
    # average over whole bounces: between the first and the last lowest point of the bob
    lows = np.flatnonzero((z[1:-1] < z[:-2]) & (z[1:-1] <= z[2:])) + 1
    assert len(lows) >= 2
    a, b = lows[0], lows[-1]
    mean = z[a:b].mean()
    stretch = z[0] - paper_2s.z_equilibrium
    # within 3 % of the static stretch (the stiffening spring shifts the mean a little)
    assert abs(mean - paper_2s.z_equilibrium) < 0.03 * stretch


@pytest.mark.slow
def test_halving_dt_changes_the_trajectory_little(paper_2s, paper_2s_coarse):
    fine, coarse = paper_2s, paper_2s_coarse
    z_f, z_c = fine.column("z")[::2], coarse.column("z")
    a_f, a_c = fine.column("alpha")[::2], coarse.column("alpha")
    dz = np.abs(z_f - z_c).max()
    da = np.abs(a_f - a_c).max()
    # stated bound: 0.1 mm of height and 5 mrad of twist over 2 s (measured 9.4 um and 0.49 mrad; the
    # scheme is second order, so the fine run's own error is about a third of the difference)
    assert dz < 1e-4
    assert da < 5e-3


@pytest.mark.slow
def test_small_swing_has_the_linearized_frequencies(paper_card):
    card, model, eq = paper_card
    traj = simulate(model, RunSettings(t_end=12.0, dt=2e-3, rho_inf=0.5, start="equilibrium", displacement=5e-3))
    m, I = card.bob_mass_kg, card.bob_inertia_kgm2[2]
    k, d, K = card.axial_stiffness_N_per_m, card.torsional_stiffness_Nm_per_rad, card.coupling_N
    # normal modes of m z'' + k z + K th = 0, I th'' + d th + K z = 0
    w2 = np.linalg.eigvals(np.linalg.solve(np.diag([m, I]), [[k, K], [K, d]]))
    w_lin = np.sort(np.sqrt(w2.real))
    w_fit, rms = fit_two_modes(traj.t, traj.column("z"), tuple(w_lin))
    assert rms < 0.05 * np.ptp(traj.column("z"))              # two modes describe the swing
    assert np.all(np.abs(w_fit / w_lin - 1) < 0.02), (w_fit, w_lin)
    # and the FE model's own linearization (projected onto the constraints) within 1 %
    from wilberviz.solver.studies.modes import Linearization, bounce_twist_pair

    lo, hi = bounce_twist_pair(Linearization(model, eq).modes(6))
    w_fe = 2 * np.pi * np.array([lo.frequency_hz, hi.frequency_hz])
    assert np.all(np.abs(w_fit / w_fe - 1) < 0.01), (w_fit, w_fe)


@pytest.mark.slow
def test_linear_solvers_land_on_the_same_steps(model):
    # 400 steps of the paper's release with the Newton solves by the block-tridiagonal LU in float32
    # (the default) and float64, and by the band LU (the earlier solver) in float32, each against the
    # band LU in float64. Each step stops within about qtol (1e-7 m) of the exact step, whatever the
    # linear solver, so for this stable scheme n steps may differ by at most about n qtol.
    from wilberviz.solver.solvers.blocktri import BlockTriLU
    from wilberviz.solver.solvers.linalg import BandLU
    from wilberviz.solver.studies.simulation import Run

    poses, iterations = {}, {}
    for key in ((BandLU, False), (BlockTriLU, True), (BlockTriLU, False), (BandLU, True)):
        run = Run(model, RunSettings(t_end=0.2, dt=5e-4))
        gi = run.integrator
        gi.linear_solver = key[0]
        gi.newton = replace(gi.newton, single_precision_solves=key[1])
        s = deque(gi.integrate(run.state0, 0.2), maxlen=1).pop()        # the state at 0.2 s
        lu = gi._size(gi.dt).lu                                         # the LU of the step size dt
        assert isinstance(lu, key[0]) and lu.solving_in_single == key[1]
        poses[key], iterations[key] = model.bob_coordinates(s.q), gi.stats.iterations
    n, ref, qtol = 400, poses[(BandLU, False)], gi.newton.qtol
    for key, pose in poses.items():
        assert_within_steps(model, pose, ref, n, qtol, key)
        # the rounding of float32 factors barely slows the iteration
        assert iterations[key] <= 1.1 * iterations[(BandLU, False)], key


@pytest.mark.slow
def test_refreshes_made_ahead_land_on_the_same_steps(model, monkeypatch):
    # 400 steps of the paper's release with the start-of-step refreshes made for a configuration a step
    # ahead (the default, NewtonOptions.refresh_ahead) and at the step's start: the matrix changes the
    # iteration, not its fixed point, so the steps differ by at most about n qtol (as above).
    from wilberviz.solver.studies.simulation import Run

    ahead = []
    plain = model.system.iteration_matrix

    def spy(*args, stress_q=None, **kw):
        ahead.append(stress_q is not None)
        return plain(*args, stress_q=stress_q, **kw)

    poses = {}
    for refresh_ahead in (0.0, 1.0):
        run = Run(model, RunSettings(t_end=0.2, dt=5e-4))
        gi = run.integrator
        gi.newton = replace(gi.newton, refresh_ahead=refresh_ahead)
        monkeypatch.setattr(model.system, "iteration_matrix", spy)
        ahead.clear()
        s = deque(gi.integrate(run.state0, 0.2), maxlen=1).pop()
        monkeypatch.undo()
        poses[refresh_ahead] = model.bob_coordinates(s.q)
        assert any(ahead) == (refresh_ahead > 0) and len(ahead) > 3, (refresh_ahead, ahead)
    n, qtol = 400, gi.newton.qtol
    assert_within_steps(model, poses[1.0], poses[0.0], n, qtol)


@pytest.mark.slow
def test_stalls_near_the_solution_ride_on_the_kept_matrix(model):
    # 200 steps of the paper's release at the app's live step, where the increments often stall (grow
    # past 0.8 of the one before) near the solution: every stall above 10 qtol refreshed (the earlier
    # rule, stall_refresh = 10) against the default, where a step's first stall below 100 qtol goes
    # on with the kept matrix. A refresh changes the iteration's path, not the steps' fixed points:
    # the default makes fewer factorizations (measured: 42 against 60) and the two land within n qtol
    # of each other (measured: 1e-6 m, 2e-5 rad).
    from wilberviz.solver.studies.simulation import Run

    default = NewtonOptions().stall_refresh
    poses, factorizations = {}, {}
    for floor in (10.0, default):
        run = Run(model, RunSettings(t_end=0.5, dt=2.5e-3))
        gi = run.integrator
        gi.newton = replace(gi.newton, stall_refresh=floor)
        s = deque(gi.integrate(run.state0, 0.5), maxlen=1).pop()
        poses[floor], factorizations[floor] = model.bob_coordinates(s.q), gi.stats.factorizations
    assert factorizations[default] < 0.8 * factorizations[10.0], factorizations
    n, qtol = 200, gi.newton.qtol
    assert_within_steps(model, poses[default], poses[10.0], n, qtol)
