"""`wilberviz study`'s engine: the same 8-run grid on a dask LocalCluster of 1 and of 2 workers.

Run: python benchmarks/study.py [--t-end 5] [--dt 2.5e-3]

The grid is e = 10, 15, 20, 25 mm x pull-down 10, 40 mm, each a full FE run (statics, run, the
study's measurements; the disk cache off, so that every run solves its own statics in both passes).
For each cluster size it prints the cluster's start-up, the workers' warm-up (imports, compiled
kernels loaded: once per worker), the grid's wall time from the first submission to the last row
in the table, the runs' own time (the sum of the tasks' wall_s) and the engine's overhead per run,
(wall x workers - sum of wall_s) / runs: on one worker the runs follow each other, so that is what
the engine adds to each (scheduling, sending the task and its row, rewriting the table); on two it
also holds the idle tail of the last round. Then the speed-up from 1 to 2 workers (target >= 1.7x on
2 cores, overhead target < 2 % of a run) and the host-speed lines. The load average is printed
beside each pass: other work on the host slows the pass it overlaps.
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ["WILBERVIZ_CACHE_DIR"] = "off"      # (before the workers start: they inherit it)

from _host import print_host_speed  # noqa: E402

from wilberviz.engine import command_process, dask_client  # noqa: E402
from wilberviz.study import ResultsTable, Spec, StudyProgress, plan_study, run_study  # noqa: E402


def _warm():
    """On a worker: import the solver and build a model once (loads the compiled kernels)."""
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.studies import measure  # noqa: F401

    Pendulum()
    return os.getpid()


def one_pass(plan, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        table = ResultsTable(Path(d) / "results.parquet")
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        with dask_client(None, workers, dashboard_address=None) as client:
            t_start = time.perf_counter() - t0
            t1 = time.perf_counter()
            client.run(_warm)
            t_warm = time.perf_counter() - t1
            out = run_study(plan, table, client, progress=StudyProgress(len(plan.runs), workers=workers))
        failed = [r for r in out.rows if r.get("error")]
        if failed:
            print(f"  {len(failed)} runs failed: {failed[0]['error']}")
        task = sum(r["wall_s"] for r in out.rows)
        run = sum(r["run_s"] or 0.0 for r in out.rows)
        n = len(out.rows)
        over = (out.elapsed_s * workers - task) / n
        return dict(workers=workers, start=t_start, warm=t_warm, wall=out.elapsed_s, task=task, run=run, n=n,
                    overhead=over, share=over / (task / n), load=load, load_after=os.getloadavg()[0])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=5.0)
    ap.add_argument("--dt", type=float, default=2.5e-3)
    args = ap.parse_args()
    command_process()          # its clusters start as the command's do (forked on Linux)
    plan = plan_study(None, Spec(), eccentricity_mm=[10.0, 15.0, 20.0, 25.0], displacement_mm=[10.0, 40.0],
                      t_end=args.t_end, dt=args.dt)
    print(f"grid: {len(plan.runs)} runs (e 10:25:5 mm x pull-down 10, 40 mm), {args.t_end:g} s each at "
          f"dt {args.dt:g} s, disk cache off; host: {os.cpu_count()} cores", flush=True)
    res = []
    for w in (1, 2):
        print(f"-- {w} worker{'s' if w > 1 else ''}", flush=True)
        r = one_pass(plan, w)
        res.append(r)
        print(f"  cluster start {r['start']:.1f} s, warm-up {r['warm']:.1f} s; grid {r['wall']:.1f} s wall, "
              f"runs {r['task']:.1f} s (of which time stepping {r['run']:.1f} s), {r['task'] / r['n']:.2f} s per run; "
              f"engine overhead {r['overhead'] * 1e3:.0f} ms per run = {100 * r['share']:.2f} % of a run "
              f"(load average {r['load']:.2f} before, {r['load_after']:.2f} after)", flush=True)
    one, two = res
    print(f"speed-up 1 -> 2 workers: {one['wall'] / two['wall']:.2f}x (target >= 1.7x); runs' own time "
          f"{two['task'] / one['task']:.2f}x on 2 workers (1.00 if the two cores do not slow each other)")
    print(f"engine overhead per run: {one['overhead'] * 1e3:.0f} ms on 1 worker ({100 * one['share']:.2f} % of a run, "
          f"target < 2 %), {two['overhead'] * 1e3:.0f} ms on 2 ({100 * two['share']:.2f} %, with the last round's "
          "idle tail)")
    print_host_speed()


if __name__ == "__main__":
    main()
