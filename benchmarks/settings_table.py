"""Does every setting of the app's ranges complete? The paper's release and the pulled-down starts at
e = 3, 7.75, 15, 22 and 30 mm, at dt 5e-4 and at the app's live step, 20 s each.

Run: python benchmarks/settings_table.py [--t-end 20] [--dt 5e-4 2.5e-3] [--eccentricity 3 7.75 ...]
       [--start unloaded pulled] [--jobs 1]

Prints one row per run: whether every step converged (and if not, where it stopped), the wall time,
steps per second, the real-time factor, Newton iterations per step, factorizations, and how many
steps were split into substeps (by a failed Newton iteration or by the local error estimate), then
the host-speed lines. ``--jobs 2`` runs two settings at once (both cores; the wall times are then
those of a shared machine). It prints figures and asserts nothing.
"""

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from _host import print_host_speed

PULL_DOWN = 0.03        # [m] the app's default pull-down


def one(args):
    e_mm, start, dt, t_end = args
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.pendulum.params import Parameters
    from wilberviz.solver.studies.simulation import Run, RunSettings, collect

    model = Pendulum(Parameters().with_values(bob={"eccentricity": e_mm * 1e-3}))
    st = RunSettings(t_end=t_end, dt=dt, start="unloaded" if start == "unloaded" else "equilibrium",
                     displacement=0.0 if start == "unloaded" else PULL_DOWN)
    t0 = time.perf_counter()
    run = Run(model, st)
    prep = time.perf_counter() - t0
    traj, error = collect(run)
    s = traj.stats
    steps = max(len(traj.steps) - 1, 1)
    return dict(e=e_mm, start=start, dt=dt, done=error is None, t=float(traj.t[-1]), error=str(error or ""),
                prep=prep, wall=traj.wall_seconds, steps=steps, it=s["newton_iterations"] / steps,
                fact=s["factorizations"], substeps=s["substeps"], rejected=s["rejected"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--dt", type=float, nargs="+", default=None, help="default: 5e-4 and the app's live step")
    ap.add_argument("--eccentricity", type=float, nargs="+", default=[3.0, 7.75, 15.0, 22.0, 30.0])
    ap.add_argument("--start", nargs="+", choices=("unloaded", "pulled"), default=["unloaded", "pulled"])
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    if args.dt is None:
        from wilberviz.live import LIVE_DT
        args.dt = [5e-4, LIVE_DT]
    tasks = [(e, start, dt, args.t_end) for dt in args.dt for start in args.start for e in args.eccentricity]
    print(f"{'start':9s} {'e [mm]':>6s} {'dt [s]':>7s} {'completed':>10s} {'wall [s]':>9s} {'steps/s':>8s} "
          f"{'RT factor':>9s} {'it/step':>7s} {'fact.':>6s} {'substeps':>8s} {'rejected':>8s}", flush=True)
    failed = 0
    with ProcessPoolExecutor(args.jobs) as pool:
        for r in pool.map(one, tasks):
            done = "yes" if r["done"] else f"NO {r['t']:.2f}s"
            failed += not r["done"]
            print(f"{r['start']:9s} {r['e']:6.2f} {r['dt']:7.1e} {done:>10s} {r['wall']:9.1f} "
                  f"{r['steps'] / r['wall']:8.0f} {r['t'] / r['wall']:9.3f} {r['it']:7.2f} {r['fact']:6d} "
                  f"{r['substeps']:8d} {r['rejected']:8d}", flush=True)
            if r["error"]:
                print(f"          {r['error']}", flush=True)
    print(f"{len(tasks) - failed} of {len(tasks)} settings completed {args.t_end:g} s")
    print_host_speed()


if __name__ == "__main__":
    main()
