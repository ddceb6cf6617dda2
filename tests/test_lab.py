"""`wilberviz fit`: the lumped model identified from measured series (wilberviz.solver.studies.identification,
wilberviz/lab.py). The data are made by the lumped model with chosen parameters and by the FE model (a run at
known e, sampled at 100 Hz with a sensor's noise and drift, as positions and as a phone's acceleration and
rotation rate); the bad-data cases are one-line errors with exit code 2."""

import io
import json
import math
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from wilberviz.cli import app
from wilberviz.solver.pendulum.model import tuning
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.identification import Series, fit_modes, identify, release_state
from wilberviz.solver.studies.lumped import LumpedModel
from wilberviz.solver.studies.lumped import identify as lumped_of
from wilberviz.solver.studies.simulation import Run, RunSettings, collect
from wilberviz.solver.studies.tune import linear_estimate

RATE = 100.0                                         # [Hz] a phone's (and a motion sensor's) sampling rate
CHOSEN = LumpedModel(m=0.52, I=1.6e-4, k=17.0, delta=5.4e-3, coupling=0.03)    # not the paper's pendulum
SPRING = Parameters().spring                         # the spring whose third `fit` adds without --config
SPRING_M, SPRING_I = SPRING.mass / 3, SPRING.mass * SPRING.coil_radius**2 / 3


def fit_cli(*args):
    return CliRunner().invoke(app, ["fit", *map(str, args)])


def write_csv(path, header, *cols):
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.9g")
    return path


def lumped_series(L=CHOSEN, t_end=40.0, seed=0):
    """L released 20 mm below its equilibrium, at 100 Hz, with 0.3 mm / 0.01 rad noise and a linear drift."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, t_end, 1 / RATE)
    z, th = L.simulate(t, z0=-0.02)
    return (t, z + 3e-4 * rng.standard_normal(len(t)) + 0.4 + 2e-4 * t,
            th + 1e-2 * rng.standard_normal(len(t)) + 1.5 + 5e-3 * t)


def rel(a, b):
    return abs(a / b - 1)


# -- the lumped model's data ---------------------------------------------------------------------

def test_lumped_data_give_back_the_chosen_parameters():
    fit = fit_modes(Series(*lumped_series()))
    # the frequencies to 1e-4 (their uncertainty is ~1e-5 at this noise), the truth within 4 sigma of them
    for f, s, f0 in zip(fit.frequencies, fit.frequency_sigmas, CHOSEN.frequencies):
        assert rel(f, f0) < 1e-4 and abs(f - f0) < 4 * s and s < 1e-4 * f0
    assert rel(fit.beat_period, CHOSEN.beat_period) < 2e-3
    # I from the mode shapes: the twist per bounce of the weaker mode is the least certain figure, ~0.3 %
    free = identify(fit, m=CHOSEN.m)
    for name, value in (("k", CHOSEN.k), ("delta", CHOSEN.delta), ("coupling", CHOSEN.coupling), ("inertia", CHOSEN.I)):
        assert rel(getattr(free, name), value) < 1e-2, name
        assert abs(getattr(free, name) - value) < 4 * free.sigma(name), name
    # I given: three unknowns from four observables, the given I consistent with the mode shapes (chi2 of 1 dof)
    given = identify(fit, m=CHOSEN.m, I=CHOSEN.I)
    for name, value in (("k", CHOSEN.k), ("delta", CHOSEN.delta), ("coupling", CHOSEN.coupling)):
        assert rel(getattr(given, name), value) < 2e-3, name
    assert given.consistency_chi2 < 16
    assert rel(given.tuning_inertia, CHOSEN.tuning_inertia) < 2e-3


def test_a_given_inertia_at_odds_with_the_mode_shapes_shows():
    """Twice the true inertia: the mode shapes' estimate stays at the truth and the fit's chi2 is huge."""
    found = identify(fit_modes(Series(*lumped_series())), m=CHOSEN.m, I=2 * CHOSEN.I)
    assert rel(found.inertia_from_modes, CHOSEN.I) < 1e-2
    assert found.consistency_chi2 > 100


def test_release_state_is_the_release():
    """Released at rest at t = 0: the quietest instant of the first period is within a sample of it."""
    t, z, th = lumped_series()
    t_s, z_s, th_s, kinetic = release_state(fit_modes(Series(t, z, th)))
    assert abs(t_s) < 2 / RATE and abs(z_s + 0.02) < 5e-4 and abs(th_s) < 0.02 and kinetic < 1e-3


def test_fit_command_on_lumped_data(tmp_path):
    t, z, th = lumped_series()
    data = write_csv(tmp_path / "run.csv", "time,height,angle", t, z, th)
    r = fit_cli(data, "--columns", "time,height,angle", "--mass", CHOSEN.m - SPRING_M,
                "--inertia", CHOSEN.I - SPRING_I, "--json", "--out", tmp_path / "out")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    for key in ("frequency_low_hz", "frequency_high_hz", "beat_period_s", "axial_stiffness_N_per_m",
                "torsional_stiffness_Nm_per_rad", "coupling_N", "tuning_inertia_kgm2"):
        assert got[key] > 0 and got[key + "_uncertainty"] > 0, key
    # 2e-3: as in test_lumped_data_give_back_the_chosen_parameters, the effective m and I made of --mass,
    # --inertia and the paper's spring
    assert rel(got["axial_stiffness_N_per_m"], CHOSEN.k) < 2e-3
    assert rel(got["torsional_stiffness_Nm_per_rad"], CHOSEN.delta) < 2e-3
    assert rel(got["coupling_N"], CHOSEN.coupling) < 2e-3
    assert rel(got["tuning_inertia_kgm2"], CHOSEN.tuning_inertia - SPRING_I) < 2e-3    # the bob's share
    assert (tmp_path / "out" / "fit.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "out" / "fit.json").read_text()) == got


def test_without_the_mass_only_the_frequencies(tmp_path):
    """No --mass, no --config: frequencies and beat, the stiffnesses null (they need m)."""
    r = fit_cli(write_csv(tmp_path / "run.csv", "t,z,theta", *lumped_series()), "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert rel(got["frequency_low_hz"], CHOSEN.frequencies[0]) < 1e-4
    assert got["axial_stiffness_N_per_m"] is None and got["coupling_N"] is None


# -- bad data: one line, exit code 2 -------------------------------------------------------------

def _missing_column(tmp_path):
    t, z, th = lumped_series()
    return [write_csv(tmp_path / "d.csv", "t,z,angle", t, z, th)], ["no column 'theta'", "'angle'", "--columns"]


def _time_goes_back(tmp_path):
    t, z, th = lumped_series()
    t[500], t[501] = t[501], t[500]
    return [write_csv(tmp_path / "d.csv", "t,z,theta", t, z, th)], ["line 503", "does not increase"]


def _too_short(tmp_path):
    t, z, th = lumped_series(t_end=0.6 * CHOSEN.beat_period)
    return [write_csv(tmp_path / "d.csv", "t,z,theta", t, z, th)], ["less than one beat", "record at least"]


def _nan_rows(tmp_path):
    t, z, th = lumped_series()
    z[10:13] = np.nan
    th[700] = np.nan
    path = write_csv(tmp_path / "d.csv", "t,z,theta", t, z, th)
    path.write_text(path.read_text().replace("nan", ""))        # empty cells, as a logger leaves them
    return [path], ["4 rows", "lines 12-14, 702", "'z', 'theta'"]


def _acceleration_in_g(tmp_path):
    t, _, _ = lumped_series()
    a = 1.0 + 0.05 * np.sin(2 * math.pi * t)              # in g: averages 1
    path = write_csv(tmp_path / "d.csv", '"Time (s)","Acceleration z (m/s^2)","Gyroscope z (rad/s)"', t, a, a - 1)
    return [path, "--phyphox"], ["averages 1", "wrong units", "m/s^2"]


def _position_in_mm(tmp_path):
    t, z, th = lumped_series()
    return [write_csv(tmp_path / "d.csv", "t,z,theta", t, 1e3 * z, th)], ["wrong units", "not mm"]


@pytest.mark.parametrize("case", [_missing_column, _time_goes_back, _too_short, _nan_rows, _acceleration_in_g,
                                  _position_in_mm])
def test_bad_data_is_one_line_with_exit_code_2(tmp_path, case):
    args, words = case(tmp_path)
    r = fit_cli(*args, "--mass", 0.5)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_phyphox_export_directory_with_two_sensors(tmp_path):
    """phyphox's "export all": Accelerometer.csv and Gyroscope.csv on their own time axes (here 100 and
    90 Hz, semicolons and decimal commas), interpolated onto one axis."""
    L = CHOSEN
    Phi, w = L.mode_shapes, np.array(L.omegas)
    eta0 = Phi.T @ L.M @ np.array([-0.02, 0.0])

    def motion(t, order):              # the exact modal solution's order-th derivative
        c = eta0[:, None] * np.real((1j * w[:, None]) ** order * np.exp(1j * w[:, None] * t))
        return Phi @ c

    ta, tw = np.arange(0, 40, 0.01), np.arange(0.003, 40, 1 / 90)
    d = tmp_path / "export"
    d.mkdir()
    for name, t, col, values in (("Accelerometer.csv", ta, "Acceleration z (m/s^2)", motion(ta, 2)[0] + 9.81),
                                 ("Gyroscope.csv", tw, "Gyroscope z (rad/s)", motion(tw, 1)[1] + 0.01)):
        rows = [f'"Time (s)";"Acceleration x (m/s^2)";"{col}"'] + [
            f"{a:.6f};0,0;{b:.8f}".replace(".", ",") for a, b in zip(t, values)]
        (d / name).write_text("\n".join(rows) + "\n")
    r = fit_cli(d, "--phyphox", "--mass", L.m - SPRING_M, "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    # 1e-3: linear interpolation of the 90 Hz gyroscope onto the 100 Hz axis errs by (w h)^2/8 ~ 6e-4 in amplitude
    assert rel(got["frequency_low_hz"], L.frequencies[0]) < 1e-4
    assert rel(got["axial_stiffness_N_per_m"], L.k) < 1e-3
    assert rel(got["inertia_kgm2"], L.I) < 1e-2


# -- the FE model's data -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fe_data(paper_card):
    """12 s (1.4 beats) of the paper's pendulum (e = 7.75 mm) released 20 mm below its equilibrium, at the
    app's step 2.5e-3 s, and what the model says of it: its lumped model and its own tuning eccentricity."""
    _, model, eq = paper_card
    traj, err = collect(Run(model, RunSettings(t_end=12.0, dt=2.5e-3, start="equilibrium", displacement=0.02),
                            equilibrium=eq))
    assert err is None
    qb = model.bob_coordinates(eq.q)
    L = lumped_of(model, tuning(model, eq))
    return dict(t=traj.t, z=traj.column("z") - qb[2], alpha=traj.column("alpha") - qb[3], lumped=L,
                e_tune=linear_estimate(model, L), dt=2.5e-3)


def check_against_the_model(got, fe):
    L = fe["lumped"]
    # the acceptance: frequencies 0.5 %, k and delta 2 %, coupling 10 %, tuning e 1 mm
    assert rel(got["frequency_low_hz"], L.frequencies[0]) < 5e-3
    assert rel(got["frequency_high_hz"], L.frequencies[1]) < 5e-3
    assert rel(got["axial_stiffness_N_per_m"], L.k) < 2e-2
    assert rel(got["torsional_stiffness_Nm_per_rad"], L.delta) < 2e-2
    assert rel(got["coupling_N"], L.coupling) < 0.1
    assert abs(got["tuning_eccentricity_mm"] - fe["e_tune"] * 1e3) < 1.0
    assert abs(got["model"]["tuning_eccentricity_mm"] - fe["e_tune"] * 1e3) < 1e-6     # the same model beside


@pytest.fixture()
def paper_config(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[bob]\neccentricity = 0.00775\n")
    return path


@pytest.mark.slow
def test_fe_positions_identified(fe_data, paper_config, tmp_path):
    """z and theta at 100 Hz with 0.3 mm and 0.01 rad of noise, offsets and drifts of 0.2 mm/s and 5 mrad/s;
    with --out, fit.png holds an FE run from the measured release."""
    rng = np.random.default_rng(1)
    k = slice(None, None, int(round(1 / (RATE * fe_data["dt"]))))
    t, z, a = fe_data["t"][k], fe_data["z"][k], fe_data["alpha"][k]
    data = write_csv(tmp_path / "run.csv", "t,z,theta", t, z + 3e-4 * rng.standard_normal(len(t)) + 0.35 + 2e-4 * t,
                     a + 1e-2 * rng.standard_normal(len(t)) + 0.2 + 5e-3 * t)
    r = fit_cli(data, "--config", paper_config, "--json", "--out", tmp_path / "out")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    check_against_the_model(got, fe_data)
    assert got["inertia_from"] == "config"
    assert (tmp_path / "out" / "fit.png").stat().st_size > 10_000


def phone(fe, seed=2):
    """The FE run as a phone on the bob records it: the vertical acceleration with gravity, 0.02 m/s^2 of
    noise and a 0.05 m/s^2 bias; the rotation rate with 5 mrad/s of noise and a bias drifting from
    10 mrad/s by 0.2 mrad/s^2. (Central differences of the FE steps, at 100 Hz from the first sample after t = 0.)"""
    rng = np.random.default_rng(seed)
    h = fe["dt"]
    q = int(round(1 / (RATE * h)))
    n = np.arange(q, len(fe["t"]) - 1, q)
    acc = (fe["z"][n + 1] - 2 * fe["z"][n] + fe["z"][n - 1]) / h**2
    rate = (fe["alpha"][n + 1] - fe["alpha"][n - 1]) / (2 * h)
    t = fe["t"][n]
    return (t, acc + 9.81 + 0.05 + 0.02 * rng.standard_normal(len(t)),
            rate + 0.01 + 2e-4 * t + 5e-3 * rng.standard_normal(len(t)))


@pytest.mark.slow
def test_fe_acceleration_and_rotation_rate_identified(fe_data, paper_config, tmp_path):
    t, acc, rate = phone(fe_data)
    data = write_csv(tmp_path / "phone.csv", '"Time (s)","Acceleration z (m/s^2)","Gyroscope z (rad/s)"', t, acc, rate)
    r = fit_cli(data, "--phyphox", "--config", paper_config, "--json")
    assert r.exit_code == 0, r.output
    check_against_the_model(json.loads(r.stdout), fe_data)


@pytest.mark.slow
def test_fe_phone_data_give_the_inertia_from_the_mode_shapes(fe_data):
    """Without a given I, the mode shapes give it: 2 %, as k and delta (the twist per bounce of the weaker
    mode carries the rotation rate's noise and the run's nonlinear harmonics)."""
    L = fe_data["lumped"]
    found = identify(fit_modes(Series(*phone(fe_data), rates=True)), m=L.m)
    assert found.inertia_source == "mode shapes"
    for name, value in (("k", L.k), ("delta", L.delta), ("inertia", L.I)):
        assert rel(getattr(found, name), value) < 2e-2, name
    assert rel(found.coupling, L.coupling) < 0.1


# -- the app: a measured CSV over the live plots -------------------------------------------------

def _csv_bytes(header, *cols) -> bytes:
    buf = io.BytesIO()
    np.savetxt(buf, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.9g")
    return buf.getvalue()


@pytest.mark.slow
def test_app_draws_a_measurement_over_the_live_plots_from_its_release():
    from wilberviz.serve import App

    said = []
    app = App(Parameters().with_values(discretization={"elements": 100}), port=0, log=said.append)
    try:
        deadline = time.monotonic() + 60
        while not app.shown and time.monotonic() < deadline:
            time.sleep(0.1)
        motion, energy = len(app.plot_motion.series), len(app.plot_energy.series)
        t, z, th = lumped_series()
        gen = app.load_measurement("lumped.csv", _csv_bytes("t,z,theta", t, z, th))
        live = app.session.live
        # the run restarted at rest from the measured release: 20 mm down, untwisted (to the fit's noise)
        assert gen == app.session.generation and live.start == "equilibrium"
        assert abs(live.displacement - 0.02) < 5e-4 and abs(live.twist) < 0.02
        assert app.gui_disp.value == round(live.displacement * 1e3, 1)
        deadline = time.monotonic() + 30          # (the readouts' thread updates one plot, then the other)
        while not (len(app.plot_motion.series) == len(app.plot_motion.data) == motion + 2
                   and len(app.plot_energy.series) == len(app.plot_energy.data) == energy + 2) \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(app.plot_motion.series) == len(app.plot_motion.data) == motion + 2
        assert len(app.plot_energy.series) == len(app.plot_energy.data) == energy + 2
        # (t, z, twist, the playhead's cursor, measured z, measured twist): readouts.with_cursor, MEASURED_MOTION
        run_t, run_z, measured_z = app.plot_motion.data[0], app.plot_motion.data[1], app.plot_motion.data[4]
        assert run_t[0] == 0.0 and abs(measured_z[0] - (z[0] - 0.4) * 1e3) < 2.0     # 2 mm: the noise and fit
        assert abs(run_z[0] - measured_z[0]) < 2.0, "the run does not start where the measurement does"
        assert "lumped.csv" in app.gui_measure_info.content and not app.gui_measure_clear.disabled
        # bad data: a notification, the measurement and the run stay
        n = len(app.shown)
        assert app.load_measurement("bad.csv", _csv_bytes("t,z,angle", t, z, th)) is None
        assert any(m.startswith("Measurement not loaded: bad.csv: no column 'theta'") for m in said), said[-3:]
        assert app.session.generation == gen and app.readouts.measurement is not None
        deadline = time.monotonic() + 10
        while len(app.shown) == n and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(app.shown) > n, "the app stopped playing after bad data"
        app.clear_measurement()
        deadline = time.monotonic() + 10
        while len(app.plot_motion.series) != motion and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(app.plot_motion.series) == len(app.plot_motion.data) == motion
    finally:
        app.stop()


@pytest.mark.browser
def test_upload_in_a_browser(tmp_path):
    """The Measurement folder's upload control in headless Chromium: the file reaches the server, the
    run restarts from its release, the legend shows the measured curves, and the page has no errors."""
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    import shutil

    from test_browser import CHROMIUM_ARGS, Server, free_port

    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is not installed (.ci/run installs it: apt-get install chromium)"
    path = write_csv(tmp_path / "measured.csv", "t,z,theta", *lumped_series())
    port = free_port()
    server = Server(port)
    errors = []
    try:
        server.wait_for(rf"serving at http://127\.0\.0\.1:{port}", 120)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, headless=True, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{port}")
                page.get_by_text("displacement =").first.wait_for(timeout=120_000)
                page.get_by_text("Measurement", exact=True).first.click()
                # the Measurement folder's input: the panel's last file input (the preset upload is first)
                page.locator("input[type=file]").last.set_input_files(str(path))
                server.wait_for(r"measurement measured\.csv: release at t = 0\.00 s, 20\.0 mm", 60)
                server.wait_for(r"restart \d+: .*start equilibrium, displacement 20\.0", 30)
                page.get_by_text("measured displacement [mm]").first.wait_for(timeout=30_000)
                page.get_by_text("Drawn dashed over the live plots").first.wait_for(timeout=30_000)
            finally:
                browser.close()
    finally:
        code = server.stop()
    assert code == 0
    assert not errors, errors


def test_fit_out_without_matplotlib_says_how_to_install_it(tmp_path):
    """The figure is the plots extra's: without matplotlib `fit --out` is one line naming it, before any work."""
    import subprocess
    import sys

    from test_plots_extra import WITHOUT_MATPLOTLIB

    data = write_csv(tmp_path / "run.csv", "t,z,theta", *lumped_series())
    r = subprocess.run([sys.executable, "-c", WITHOUT_MATPLOTLIB, "fit", str(data), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'pip install "wilberviz[plots]"' in lines[0], r.stderr
    assert not (tmp_path / "out" / "fit.json").exists()
