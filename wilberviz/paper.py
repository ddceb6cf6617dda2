"""``wilberviz paper``: the paper's Fig. 3 with its inertia and with the model's own tuning."""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import wait as wait_for
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from wilberviz.solver.pendulum.bob import mass_properties
from wilberviz.solver.pendulum.model import Pendulum
from wilberviz.solver.pendulum.model_card import model_card
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.analysis import beat_summary
from wilberviz.solver.studies.simulation import Run, RunSettings, SimulationError, collect

from .plots import pyplot
from .progress import Progress, ctrl_c_between_steps, run_with_progress

PLOTS = "wilberviz paper draws its figure"     # what needs matplotlib (wilberviz.plots)


def _run(params: Parameters, st: RunSettings, label: str):
    """A whole run (:func:`wilberviz.progress.run_with_progress`): Ctrl-C raises KeyboardInterrupt, a
    failed step RuntimeError, since the figure needs whole runs."""
    done = run_with_progress(params, st, label)
    if isinstance(done.error, KeyboardInterrupt):
        raise done.error
    if done.error is not None:
        raise RuntimeError(f"{label}: {done.error}")
    return done.model, done.run, done.trajectory


def _summary(traj, run, card, I_zz: float) -> dict:
    t = traj.t
    z, alpha = traj.column("z"), traj.column("alpha")
    vz = np.gradient(z, t)
    wz = np.gradient(alpha, t)
    eq = run.model.bob_coordinates(run.equilibrium.q)
    carrier = 1.0 / card.vertical_frequency_hz
    s = beat_summary(t, z, alpha, vz, wz, eq[2], eq[3], card.bob_mass_kg, I_zz,
                     card.axial_stiffness_N_per_m, card.torsional_stiffness_Nm_per_rad, carrier)
    return s.to_json()


def _clearance(model, traj) -> dict:
    """The least clearance between the coils over the run's frames, when, and how often below zero."""
    gap = traj.add_clearance(model)
    f = int(np.argmin(gap))
    return dict(clearance_min_mm=float(gap[f] * 1e3), clearance_t_s=float(traj.t[traj.frame_steps[f]]),
                frames_below_zero=int(np.sum(gap < 0)), frames=len(gap))


def _label(name: str, p: Parameters, more: str = "") -> str:
    return f"{name} run (e = {p.bob.eccentricity * 1e3:.3f} mm{more})"


def _results(p: Parameters, model, run, traj, card) -> dict:
    """What the figure and the summary take from one run."""
    I_zz = mass_properties(p.bob).Theta[2, 2]
    return dict(traj=traj, summary=_summary(traj, run, card, I_zz), I_zz=I_zz, e_mm=p.bob.eccentricity * 1e3,
                wall_s=traj.wall_seconds, stats=traj.stats, clearance=_clearance(model, traj))


def _compute(runs: dict[str, Parameters], st: RunSettings, card) -> dict:
    """{name: _results} of every run: the first here with its progress bar, the second (the tuned run)
    at the same time in a process of its own, on the second core (the two runs are independent: the
    paper's 20 s took 80 s so against 156 s one after the other, docs/performance.md). Ctrl-C stops
    both between time steps."""
    (first, p1), *rest = runs.items()
    if not rest:
        return {first: _results(p1, *_run(p1, st, _label(first, p1)), card)}
    [(second, p2)] = rest
    ctx = multiprocessing.get_context("spawn")
    stop, t_now = ctx.Event(), ctx.Value("d", 0.0)
    with ctrl_c_between_steps() as interrupted, \
            ProcessPoolExecutor(1, mp_context=ctx, initializer=_beside_init, initargs=(stop, t_now)) as pool:
        begun = time.perf_counter()
        with _started_ignoring_ctrl_c():
            beside = pool.submit(_beside, p2, st, card, _label(second, p2))
        try:
            out = {first: _results(p1, *_run(p1, st, _label(first, p1, f"; the {second} run beside it")), card)}
            bar = Progress(st.t_end, st.steps, _label(second, p2))
            bar.t0 = begun
            while not wait_for([beside], timeout=0.25).done:
                if interrupted():
                    raise KeyboardInterrupt
                bar(t_now.value, int(round(t_now.value / st.dt)))
        except BaseException:
            stop.set()                      # the other process stops at its next step; the pool waits for it
            raise
        try:
            got = beside.result()
        except BrokenProcessPool as exc:
            raise RuntimeError(f"{_label(second, p2)}: its process ended without a result ({exc})") from None
        if got is None:                     # stopped by Ctrl-C here
            raise KeyboardInterrupt
        bar(st.t_end, st.steps)
        bar.close()
        out[second] = got
    return out


@contextlib.contextmanager
def _started_ignoring_ctrl_c():
    """Processes started inside begin with SIGINT ignored: a spawned interpreter keeps an ignored
    SIGINT, so a Ctrl-C does not end it with a traceback, not even while it still imports (seconds on
    a slow host). The command's own Ctrl-C handler is back afterwards (a Ctrl-C in the few
    milliseconds of the start is lost)."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


_stop = _t_now = None       # in the process of the run beside: what _beside_init was given


def _beside_init(stop, t_now) -> None:
    """The run beside's process: Ctrl-C reaches it with the whole terminal's process group, but it
    began with SIGINT ignored (:func:`_started_ignoring_ctrl_c`), and the command's process stops it
    (``stop``) between time steps instead."""
    global _stop, _t_now
    _stop, _t_now = stop, t_now


def _beside(p: Parameters, st: RunSettings, card, label: str) -> dict | None:
    """:func:`_results` of a whole run in the run beside's process (None when stopped); a run that
    cannot be prepared or a failed step raises RuntimeError, as :func:`_run` does."""
    try:
        model = Pendulum(p)
        run = Run(model, st)
    except SimulationError as exc:
        raise RuntimeError(f"{label}: {exc}") from None

    def progress(t: float, step: int) -> None:
        _t_now.value = t

    traj, error = collect(run, progress=progress, stop=_stop.is_set)
    if isinstance(error, KeyboardInterrupt):
        return None
    if error is not None:
        raise RuntimeError(f"{label}: {error}")
    return _results(p, model, run, traj, card)


def reproduce_fig3(params: Parameters, st: RunSettings, out: Path) -> dict:
    """Both runs, fig3.csv, fig3.png and summary.json in ``out``; the summary is returned. Run inside
    :func:`wilberviz.progress.ctrl_c_between_steps` to let Ctrl-C stop it between time steps."""
    card, _, _ = model_card(params)
    runs = {"paper": params}
    if card.tuning_eccentricity_mm is not None:
        runs["tuned"] = params.with_values(bob={"eccentricity": card.tuning_eccentricity_mm * 1e-3})
    else:
        print("the model's tuning inertia is out of the nuts' reach: only the paper's run", file=sys.stderr)
    results = _compute(runs, st, card)
    for name in runs:
        c = results[name]["clearance"]
        if c["clearance_min_mm"] < 0:
            print(f"{name} run: the coils touch or pass through each other (the model has no contact): least clearance "
                  f"{c['clearance_min_mm']:.3f} mm at t = {c['clearance_t_s']:.3f} s; "
                  f"{c['frames_below_zero']} of {c['frames']} frames below zero", file=sys.stderr)
    _write_csv(results, out / "fig3.csv")
    _plot(results, out / "fig3.png")
    summary = {
        "model": {k: v for k, v in card.to_json().items()},
        "runs": {name: dict(eccentricity_mm=r["e_mm"], inertia_zz_kgm2=r["I_zz"], wall_seconds=r["wall_s"],
                            solver=r["stats"], **r["summary"], **r["clearance"]) for name, r in results.items()},
        "settings": dict(t_end=st.t_end, dt=st.dt, rho_inf=st.rho_inf, start=st.start),
        "definitions": {
            "deflection": "bob centre-of-mass height minus its unloaded height [m]",
            "beat_period_s": "mean spacing of the bouncing envelope's maxima: the exchange period 2 pi/(w+ - w-)",
            "phase_shift_pi": "lag of the twisting envelope's maxima behind the bouncing envelope's, over the "
                              "exchange period, in units of pi (0.5 = the paper's pi/2)",
            "energy_fraction_to_twist": "max over t of E_twist / (E_bounce + E_twist), uncoupled oscillator energies",
            "clearance_min_mm": "least centreline distance of wire points half a coil or more apart, less the wire "
                                "diameter, over the stored frames (negative: the wire, which has no contact, "
                                "passes through itself), at clearance_t_s",
        },
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _write_csv(results: dict, path: Path) -> None:
    cols, names = [], []
    for name, r in results.items():
        tr = r["traj"]
        every = max(1, int(round(1e-3 / tr.settings.dt)))
        t = tr.t[::every]
        if not cols:
            cols.append(t)
            names.append("t")
        cols.append(tr.column("z")[::every] - tr.column("z")[0])
        cols.append(tr.column("alpha")[::every])
        names += [f"deflection_{name}_m", f"alpha_{name}_rad"]
    n = min(len(c) for c in cols)
    np.savetxt(path, np.column_stack([c[:n] for c in cols]), delimiter=",", header=",".join(names), comments="",
               fmt="%.6e")


def _plot(results: dict, path: Path) -> None:
    plt = pyplot(PLOTS)

    plt.rcParams.update({"font.size": 15})
    fig, axes = plt.subplots(len(results), 1, figsize=(13, 4.6 * len(results)), squeeze=False)
    for ax, (name, r) in zip(axes[:, 0], results.items()):
        tr = r["traj"]
        t = tr.t
        ax.plot(t, (tr.column("z") - tr.column("z")[0]) * 1e3, color="tab:blue", lw=1.2)
        ax.set_ylabel("deflection [mm]", color="tab:blue")
        ax.tick_params(axis="y", colors="tab:blue")
        ax2 = ax.twinx()
        ax2.plot(t, tr.column("alpha"), color="tab:red", lw=1.2)
        ax2.set_ylabel("first Cardan angle [rad]", color="tab:red")
        ax2.tick_params(axis="y", colors="tab:red")
        s = r["summary"]
        ph = s["phase_shift_pi"]
        bp = s["beat_period_s"]
        ax.set_title(f"{name}: e = {r['e_mm']:.2f} mm, I_zz = {r['I_zz']:.4e} kg m^2 - beat period "
                     f"{bp:.2f} s, phase {ph:.2f} pi, {100 * s['energy_fraction_to_twist']:.0f} % to twist"
                     if bp and ph is not None else f"{name}: e = {r['e_mm']:.2f} mm", fontsize=14)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
