"""The ``wilberviz`` command line."""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from pathlib import Path

import typer

from wilberviz.solver.pendulum.params import ParameterError, Parameters, load_parameters

from .options import ConfigOpt, ElemOpt, SchedulerOpt, WorkersOpt

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, rich_markup_mode=None,
                  help="Nonlinear director-beam simulation of the Wilberforce pendulum.")


@app.callback()
def _root() -> None:
    """Nonlinear director-beam simulation of the Wilberforce pendulum."""


def fail(message: str) -> None:
    """One line on stderr, exit code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def need_plots(what: str) -> None:
    """Fail in one line, before any work, if matplotlib (the ``plots`` extra) that ``what`` needs is missing."""
    from .plots import PlotsMissing, pyplot

    try:
        pyplot(what)
    except PlotsMissing as exc:
        fail(str(exc))


def option_error(exc: Exception, option: str, scale: float = 1.0, unit: str | None = None) -> str:
    """The message of a validation error (:class:`ParameterError` or ``SimulationError``) for the
    command-line ``option`` whose value is ``scale`` times the validated one, in ``unit``: the range
    comes from the validation's own bounds, never restated here."""
    bounds = getattr(exc, "bounds", None)
    if bounds is not None:
        return bounds.for_option(option, scale, unit)
    setting = getattr(exc, "setting", None)
    msg = str(exc)
    if setting and msg.startswith(setting + " = "):
        return f"{option} {msg[len(setting) + 3:]}"
    return f"{option}: {msg}"


def build_parameters(config: Path | None, eccentricity_mm: float | None, elements: int | None) -> Parameters:
    """The config file's (or the paper's) parameters with the command-line overrides, validated."""
    try:
        params = load_parameters(config)
    except ParameterError as exc:
        fail(str(exc))
    if eccentricity_mm is not None:
        try:
            params = params.with_values(bob={"eccentricity": eccentricity_mm * 1e-3})
        except ParameterError as exc:
            fail(option_error(exc, "--eccentricity", 1e3, "mm"))
    if elements is not None:
        try:
            params = params.with_values(discretization={"elements": elements})
        except ParameterError as exc:
            fail(f"--elements: {exc}")
    return params


EccOpt = typer.Option(None, "--eccentricity", help="Nut eccentricity e [mm], the nut on its screw (2.9625 to "
                      "30.0375 mm on the paper's bob; default: 7.75 mm, the paper's inertia).")


@app.command()
def info(
    eccentricity: float | None = EccOpt,
    elements: int | None = ElemOpt,
    config: Path | None = ConfigOpt,
    as_json: bool = typer.Option(False, "--json", help="Print the model card as JSON (SI units)."),
) -> None:
    """Print the model card: sizes, bob, static equilibrium, tangent stiffnesses, tuning."""
    params = build_parameters(config, eccentricity, elements)
    from wilberviz.solver.pendulum.model_card import cached_card

    try:
        card = cached_card(params)        # from the disk cache: without importing the solver (scipy.sparse)
    except RuntimeError as exc:
        from wilberviz.solver.solvers.statics import ConvergenceError

        if not isinstance(exc, ConvergenceError):
            raise
        fail(f"static equilibrium failed: {exc}")
    if as_json:
        typer.echo(json.dumps(card.to_json(), indent=2))
        return
    e_t = card.tuning_eccentricity_mm
    I = card.bob_inertia_kgm2
    lines = [
        "wilberviz model card",
        f"  spring        {params.spring.coils:g} coils, R = {params.spring.coil_radius * 1e3:g} mm, "
        f"d = {params.spring.wire_diameter * 1e3:g} mm, wire length {card.wire_length_m:.4f} m, "
        f"wire mass {card.wire_mass_kg * 1e3:.2f} g",
        f"  beam          {params.discretization.elements} B-spline elements of degree {params.discretization.degree}: "
        f"{card.unknowns_q} coordinates q, {card.unknowns_lambda} multipliers lambda",
        f"  helix fit     centreline error {card.fit.centreline_error * 1e6:.2f} um (wire radius "
        f"{params.spring.wire_diameter * 5e5:.0f} um), director error {card.fit.director_error:.2e}",
        f"  bob           m = {card.bob_mass_kg:.4f} kg, Theta = diag({I[0]:.4e}, {I[1]:.4e}, {I[2]:.4e}) kg m^2 "
        f"at e = {card.eccentricity_mm:g} mm",
        f"  equilibrium   stretch {card.static_stretch_m * 1e3:.2f} mm, twist {card.static_twist_rad:.4f} rad "
        f"({card.load_steps} load step{'s' if card.load_steps != 1 else ''}, {card.newton_iterations} Newton "
        f"iterations; residuals "
        f"{card.equilibrium_residual_N:.1e} N, |g| {card.constraint_residual:.1e})",
        f"  stiffness     k = {card.axial_stiffness_N_per_m:.4f} N/m, "
        f"delta = {card.torsional_stiffness_Nm_per_rad:.4e} N m/rad, "
        f"coupling = {card.coupling_N:.4e} N",
        f"  frequencies   vertical {card.vertical_frequency_hz:.4f} Hz, torsional {card.torsional_frequency_hz:.4f} Hz",
        f"  tuning        I_zz = delta m / k = {card.tuning_inertia_kgm2:.4e} kg m^2 -> "
        + (f"e = {e_t:.3f} mm" if e_t is not None else "no eccentricity on the screw reaches it"),
        f"  computed in   {card.seconds:.2f} s" + (" (read from the disk cache)" if card.from_cache else ""),
    ]
    typer.echo("\n".join(lines))


StartOpt = typer.Option("unloaded", "--start", help="unloaded (the paper's release) or equilibrium.")
TEndOpt = typer.Option(20.0, "--t-end", help="End time [s].")
DtOpt = typer.Option(5e-4, "--dt", help="Time step [s].")
RhoOpt = typer.Option(0.5, "--rho-inf",
                      help="Spectral radius at infinity of the generalized-alpha scheme (1: no damping).")
DispOpt = typer.Option(0.0, "--displacement", help="Pull-down from equilibrium [mm] (--start equilibrium).")
TwistOpt = typer.Option(0.0, "--twist", help="Turn from equilibrium [deg] (--start equilibrium).")


# RunSettings field -> (option, option value per SI value, option unit)
SETTING_OPTIONS = {"t_end": ("--t-end", 1.0, None), "dt": ("--dt", 1.0, None), "rho_inf": ("--rho-inf", 1.0, None),
                   "start": ("--start", 1.0, None), "displacement": ("--displacement", 1e3, "mm"),
                   "twist": ("--twist", 180 / math.pi, "deg"), "fps": ("--fps", 1.0, None)}


def run_settings(t_end, dt, rho_inf, start, displacement_mm, twist_deg, fps=60.0):
    """Validated RunSettings from command-line values (mm, degrees)."""
    from wilberviz.solver.studies.simulation import RunSettings, SimulationError

    st = RunSettings(t_end=t_end, dt=dt, rho_inf=rho_inf, start=start, displacement=displacement_mm * 1e-3,
                     twist=math.radians(twist_deg), fps=fps)
    try:
        st.validate()
    except SimulationError as exc:
        option, scale, unit = SETTING_OPTIONS.get(exc.setting, (exc.setting, 1.0, None))
        fail(option_error(exc, option, scale, unit))
    if start == "unloaded" and (displacement_mm or twist_deg):
        fail("--displacement and --twist apply to --start equilibrium only")
    return st


def output_stem(out: Path) -> Path:
    """FILE or FILE.csv/.npz -> FILE; the directory must exist and be writable (checked now)."""
    stem = out.with_suffix("") if out.suffix in (".csv", ".npz") else out
    parent = stem.parent if str(stem.parent) else Path(".")
    if not parent.is_dir():
        fail(f"--out {out}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        fail(f"--out {out}: directory {str(parent)!r} is not writable")
    return stem


def simulated(params, st, label: str, sink=None):
    """:func:`wilberviz.progress.run_with_progress`; a run that cannot be prepared is a one-line error."""
    from wilberviz.solver.studies.simulation import SimulationError

    from .progress import run_with_progress

    try:
        return run_with_progress(params, st, label, sink)
    except SimulationError as exc:
        fail(str(exc))


def run_to_files(params, st, stem: Path, label: str = "simulating"):
    """Simulate with a progress bar and write STEM.csv and STEM.npz (also after Ctrl-C or a failed step)."""
    import numpy as np

    done = simulated(params, st, label)
    traj = done.trajectory
    gap = traj.add_clearance(done.model)
    traj.write_csv(stem.with_suffix(".csv"))
    traj.write_npz(stem.with_suffix(".npz"))
    typer.echo(f"wrote {stem.with_suffix('.csv')} and {stem.with_suffix('.npz')} "
               f"({len(traj.steps)} steps, {len(traj.frame_steps)} frames, {traj.wall_seconds:.1f} s wall)", err=True)
    if len(gap) and gap.min() < 0:
        f = int(np.argmin(gap))
        typer.echo(f"note: the coils touch or pass through each other (the model has no contact): least clearance "
                   f"{gap[f] * 1e3:.3f} mm at t = {traj.t[traj.frame_steps[f]]:.3f} s, "
                   f"{int(np.sum(gap < 0))} of {len(gap)} frames below zero", err=True)
    end_of_run(traj, done.error, "the files hold")
    return done


def end_of_run(traj, error, holder: str) -> None:
    """Exit 130 after Ctrl-C, 1 after a failed step (saying what the output holds), else return."""
    from wilberviz.solver.solvers.generalized_alpha import StepError

    if isinstance(error, KeyboardInterrupt):
        typer.echo(f"interrupted at t = {traj.t[-1]:.4f} s; {holder} the run up to then", err=True)
        raise typer.Exit(130)
    if isinstance(error, StepError):
        typer.echo(f"error: {error}; {holder} the run up to the last converged step", err=True)
        raise typer.Exit(1)


@app.command()
def simulate(
    out: Path = typer.Option(..., "--out",
                             help="Output stem: writes OUT.csv (per step) and OUT.npz (+ spring frames)."),
    t_end: float = TEndOpt,
    dt: float = DtOpt,
    rho_inf: float = RhoOpt,
    elements: int | None = ElemOpt,
    eccentricity: float | None = EccOpt,
    start: str = StartOpt,
    displacement: float = DispOpt,
    twist: float = TwistOpt,
    fps: float = typer.Option(60.0, "--fps", help="Stored spring frames per simulated second."),
    config: Path | None = ConfigOpt,
) -> None:
    """Integrate the pendulum in time (generalized-alpha, index 3); default: the paper's 20 s run."""
    st = run_settings(t_end, dt, rho_inf, start, displacement, twist, fps)
    params = build_parameters(config, eccentricity, elements)
    stem = output_stem(out)
    run_to_files(params, st, stem)


@app.command()
def paper(
    out: Path = typer.Option(..., "--out", help="Directory for fig3.png, fig3.csv and summary.json."),
    t_end: float = typer.Option(20.0, "--t-end", help="End time [s] (the paper's: 20)."),
    dt: float = typer.Option(5e-4, "--dt", help="Time step [s] (the paper's: 5e-4)."),
    config: Path | None = ConfigOpt,
) -> None:
    """Reproduce the paper's Fig. 3 with its inertia and with the model's own tuning."""
    st = run_settings(t_end, dt, 0.5, "unloaded", 0.0, 0.0, 60.0)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"--out {out}: cannot create the directory ({exc.strerror})")
    if not os.access(out, os.W_OK):
        fail(f"--out {out}: directory is not writable")
    params = build_parameters(config, None, None)
    from .paper import PLOTS, reproduce_fig3
    from .progress import ctrl_c_between_steps

    need_plots(PLOTS)

    try:
        with ctrl_c_between_steps():         # also between the runs: each run checks the same flag
            summary = reproduce_fig3(params, st, out)
    except RuntimeError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        typer.echo("interrupted: the figure needs whole runs, nothing was written", err=True)
        raise typer.Exit(130) from None
    typer.echo(json.dumps(summary, indent=2))


@app.command()
def record(
    out: Path = typer.Option(..., "--out", help="The .rrd file to write."),
    t_end: float = TEndOpt,
    dt: float = DtOpt,
    rho_inf: float = RhoOpt,
    elements: int | None = ElemOpt,
    eccentricity: float | None = EccOpt,
    start: str = StartOpt,
    displacement: float = DispOpt,
    twist: float = TwistOpt,
    fps: float = typer.Option(60.0, "--fps", help="Logged frames per simulated second."),
    config: Path | None = ConfigOpt,
) -> None:
    """Simulate and log the run to a Rerun .rrd file (no viewer); Ctrl-C keeps what was recorded."""
    from .record import check_output

    problem = check_output(out)
    if problem:
        fail(problem)
    st = run_settings(t_end, dt, rho_inf, start, displacement, twist, fps)
    params = build_parameters(config, eccentricity, elements)
    from wilberviz.solver.pendulum.model import ALPHA, Z

    from .record import RrdLogger

    def open_logger(run):
        eq = run.model.bob_coordinates(run.equilibrium.q)
        return RrdLogger(out, run.model, st, z_equilibrium=eq[Z], alpha_equilibrium=eq[ALPHA])

    done = simulated(params, st, "recording", sink=open_logger)
    size = out.stat().st_size / 1e6
    typer.echo(f"wrote {out} ({done.sink.frames} frames, {size:.1f} MB); replay: wilberviz replay {out}", err=True)
    end_of_run(done.trajectory, done.error, f"{out} holds")


@app.command()
def replay(
    path: Path = typer.Argument(..., help="A .rrd file written by wilberviz record."),
    web: bool = typer.Option(False, "--web", help="Serve Rerun's web viewer on loopback instead of the native one."),
    port: int = typer.Option(9090, "--port", help="Web viewer port, 1 to 65535 (with --web)."),
    grpc_port: int | None = typer.Option(None, "--grpc-port", show_default=False,
                                         help="Port of the viewer's gRPC proxy that serves the recording, 1 to "
                                              "65535 (with --web; default: a free one)."),
) -> None:
    """Open a recording in the Rerun viewer; with --web, print the URL that opens it in a browser."""
    if not path.is_file():
        fail(f"{path}: no such file")
    from .record import replay as _replay

    raise typer.Exit(_replay(path, web, port, grpc_port))


@app.command()
def modes(
    eccentricity: float | None = EccOpt,
    count: int = typer.Option(8, "--count", help="How many of the lowest modes (1 to 50)."),
    elements: int | None = ElemOpt,
    config: Path | None = ConfigOpt,
    as_json: bool = typer.Option(False, "--json", help="A JSON list of {frequency_hz, kind, bounce_share, ...}."),
) -> None:
    """Normal modes of the pendulum linearized at its static equilibrium."""
    if not 1 <= count <= 50:
        fail(f"--count {count} is out of range: must lie in [1, 50]")
    params = build_parameters(config, eccentricity, elements)
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.solvers.statics import ConvergenceError
    from wilberviz.solver.studies.modes import normal_modes

    model = Pendulum(params)
    try:
        eq = model.static_equilibrium()
    except ConvergenceError as exc:
        fail(f"static equilibrium failed: {exc}")
    found = normal_modes(model, eq, count)
    if as_json:
        typer.echo(json.dumps([m.to_json() for m in found], indent=2))
        return
    typer.echo(f"normal modes at the static equilibrium, e = {params.bob.eccentricity * 1e3:g} mm "
               "(kinetic-energy shares of the bob's bounce, twist, swing and rocking)")
    for i, m in enumerate(found, 1):
        typer.echo(f"  {i:2d}  {m.frequency_hz:9.4f} Hz  {m.kind:12s}  bounce {m.bounce_share:6.1%}  "
                   f"twist {m.twist_share:6.1%}  swing {m.swing_share:6.1%}  rocking {m.rocking_share:6.1%}")


@app.command()
def tune(
    elements: int | None = ElemOpt,
    config: Path | None = ConfigOpt,
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    scheduler: str | None = SchedulerOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Find the nut eccentricity for complete energy exchange (linear estimate, refined by FE runs on
    a dask cluster: by default a local one, a worker per core)."""
    params = build_parameters(config, None, elements)
    from wilberviz.solver.solvers.generalized_alpha import StepError
    from wilberviz.solver.solvers.statics import ConvergenceError
    from wilberviz.solver.studies.tune import tune_nuts

    from .engine import engine_map

    # seconds: no dashboard to watch; the workers fork once the model and its statics are made
    with engine_map(scheduler, workers, dashboard=False, at_first_call=True) as run_map:
        try:
            res = tune_nuts(params, progress=lambda msg: typer.echo(msg, err=True), run_map=run_map)
        except (ConvergenceError, StepError, ValueError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
    if as_json:
        typer.echo(json.dumps(res.to_json(), indent=2))
        return
    beat = f"{res.beat_period:.2f} s" if res.beat_period else "not reached"
    typer.echo("\n".join([
        f"tuned nut eccentricity  e = {res.eccentricity * 1e3:.3f} mm (linear estimate {res.estimate * 1e3:.3f} mm)",
        f"bob inertia             I_zz = {res.inertia_zz:.5e} kg m^2 (paper: {res.paper_inertia_zz:.4e})",
        f"beat period             {beat}",
        f"energy exchanged        {100 * res.exchange_fraction:.2f} % "
        f"(paper's inertia: {100 * res.paper_exchange_fraction:.2f} %)",
    ]))


@app.command()
def sweep(
    eccentricity: str = typer.Option(..., "--eccentricity", help="START:STOP:STEP in mm, e.g. 3:30:0.5."),
    out: Path = typer.Option(..., "--out", help="Directory for sweep.csv and sweep.png."),
    elements: int | None = ElemOpt,
    config: Path | None = ConfigOpt,
    scheduler: str | None = SchedulerOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Bounce/twist normal frequencies against e: FE linearization and lumped model (the avoided
    crossing); the eccentricities computed on a dask cluster (by default a local one, a worker per core)."""
    params = build_parameters(config, None, elements)
    from .sweep import PLOTS, parse_range, write

    need_plots(PLOTS)

    lo, hi = params.bob.eccentricity_range
    try:
        values = parse_range(eccentricity, lo * 1e3, hi * 1e3)
    except ValueError as exc:
        fail(str(exc))
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a directory")
    if not out.parent.is_dir():
        fail(f"--out {out}: directory {str(out.parent)!r} does not exist")
    from wilberviz.solver.solvers.statics import ConvergenceError
    from wilberviz.solver.studies.modes import sweep as run_sweep

    from .engine import engine_map

    with engine_map(scheduler, workers, at_first_call=True) as run_map:      # forked after the statics
        try:
            rows = run_sweep(params, values, run_map=run_map,
                             progress=lambda i, n: typer.echo(f"\r  {i}/{n} eccentricities", err=True, nl=i == n))
        except ConvergenceError as exc:
            fail(f"static equilibrium failed: {exc}")
    marks = {"paper": 7.75}
    best = min(rows, key=lambda r: r["fe_upper_hz"] - r["fe_lower_hz"])
    marks["closest approach"] = best["eccentricity_mm"]
    csv_path, png_path = write(rows, out, marks)
    typer.echo(f"wrote {csv_path} and {png_path}; closest approach at e = {best['eccentricity_mm']:g} mm "
               f"({best['fe_lower_hz']:.4f} / {best['fe_upper_hz']:.4f} Hz)", err=True)


from .study import study_command  # noqa: E402  (wilberviz/study.py: grids of FE runs on dask.distributed)

app.command("study")(study_command)


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", "--host",
                             help="Interface to listen on; 0.0.0.0 opens it to the network (lecture hall)."),
    port: int = typer.Option(8080, "--port", help="TCP port (0 picks a free one)."),
    config: Path | None = ConfigOpt,
    elements: int | None = ElemOpt,
    eccentricity: float | None = EccOpt,
    dt: float | None = typer.Option(None, "--dt", help="Live time step [s] (default 2.5e-3; see benchmarks/live.py)."),
    record_dir: Path = typer.Option(Path("."), "--record-dir", help="Where the Record toggle writes its .rrd files."),
    preset: str | None = typer.Option(None, "--preset", help="Start with a lecture scene: paper-nuts, tuned, detuned, "
                                      "lower-mode, upper-mode, paper-release, or a preset file (.toml)."),
    paused: bool = typer.Option(False, "--paused", help="Start with playback paused at t = 0 (press Play); the "
                                "solver computes ahead meanwhile."),
) -> None:
    """Serve the interactive 3D pendulum in the browser until Ctrl-C (finished runs are kept in the run
    cache: see wilberviz precompute)."""
    import time

    if not (0 <= port <= 65535):
        fail(f"--port {port} is out of range: must lie in [0, 65535]")
    if dt is not None and not (math.isfinite(dt) and 0 < dt <= 0.02):
        fail(f"--dt {dt:g} is out of range: must lie in (0, 0.02] s")
    if not record_dir.is_dir():
        fail(f"--record-dir {record_dir}: no such directory")
    params = build_parameters(config, eccentricity, elements)
    from .presets import PresetError, find
    from .runcache import CacheSizeError, RunCache

    try:
        scene = find(preset, params.bob.eccentricity_range) if preset is not None else None
        cache = RunCache.default()
    except (PresetError, CacheSizeError) as exc:
        fail(str(exc))
    from .serve import App, PortBusy

    def log(msg: str) -> None:
        typer.echo(msg, err=False)
        sys.stdout.flush()

    try:
        server = App(params, host=host, port=port, dt=dt, record_dir=record_dir, log=log, cache=cache, preset=scene,
                     paused=paused)
    except PortBusy as exc:
        fail(str(exc))
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    log(f"wilberviz serving at http://{shown}:{server.port}  (Ctrl-C stops)")

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        log("stopping...")
    finally:
        server.stop()
    log("stopped")


from .lab import fit as fit_command  # noqa: E402  (wilberviz/lab.py: a measured pendulum beside the model)

app.command("fit")(fit_command)

from .video import video as video_command  # noqa: E402  (wilberviz/video.py: a run rendered to an mp4 or a GIF)

app.command("video")(video_command)


from .precompute import precompute as precompute_command  # noqa: E402  (wilberviz/precompute.py: the run cache)

app.command("precompute")(precompute_command)


def main() -> None:
    from .engine import command_process

    command_process()          # a command's own process: its local cluster may fork (engine.start_method)
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
