"""The tuned nuts on the FE model: `tune_nuts` here (one process) and on a dask LocalCluster of 2
workers started at the search's first map (what `wilberviz tune` does), then a 30 s FE run at the tuned eccentricity.

Run: python benchmarks/tune.py [--elements 128] [--t-end 30] [--workers 2]
Prints for each engine the wall time, the FE runs and the tuned eccentricity, the speed-up of the
cluster (its start-up counted, and without it), the tuned inertia against the paper's 1.247e-4 kg m^2,
and for the 30 s run (released 5 mm below the equilibrium; `--t-end 0` skips it) the largest fraction
of the energy in twisting (uncoupled-oscillator energies, smoothed over a carrier period) and the beat
period; the same for the paper's inertia. Targets: `wilberviz tune` under 20 s on the reference host,
at least 95 % exchanged at the tuned e. The static solutions come from the disk cache where warm (as
in `wilberviz tune`).
"""

import argparse
import sys
import time
from contextlib import ExitStack
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _host import print_host_speed  # noqa: E402

from wilberviz.engine import FirstCallMap, command_process  # noqa: E402
from wilberviz.solver.pendulum.bob import eccentricity_for_inertia  # noqa: E402
from wilberviz.solver.pendulum.model import Pendulum  # noqa: E402
from wilberviz.solver.pendulum.params import Parameters  # noqa: E402
from wilberviz.solver.studies.tune import PAPER_INERTIA_ZZ, exchange_run, tune_nuts  # noqa: E402


def timed_tune(params, run_map=None):
    t0 = time.perf_counter()
    res = tune_nuts(params, progress=lambda m: print("  " + m, flush=True), **({"run_map": run_map} if run_map else {}))
    return res, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--elements", type=int, default=128)
    ap.add_argument("--t-end", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    command_process()          # its clusters start as the command's do (forked on Linux)
    params = Parameters().with_values(discretization={"elements": args.elements})
    Pendulum(params).static_equilibrium()          # compiled kernels and the cached statics, for both
    print("-- here, one process", flush=True)
    res, wall_here = timed_tune(params)
    print(f"tune_nuts here: {wall_here:.1f} s wall, {len(res.runs)} FE runs, e = {res.eccentricity * 1e3:.3f} mm",
          flush=True)
    print(f"-- a local cluster of {args.workers} workers", flush=True)
    with ExitStack() as stack:      # started at the map's first call, forked from here: as `wilberviz tune`
        res2, wall_there = timed_tune(params, FirstCallMap(stack, args.workers, lambda c: None,
                                                           dashboard_address=None))
        t0 = time.perf_counter()
    t_close = time.perf_counter() - t0
    print(f"tune_nuts on {args.workers} workers: {wall_there:.1f} s wall (the cluster's start included; "
          f"+ {t_close:.1f} s to close it), {len(res2.runs)} FE runs, e = {res2.eccentricity * 1e3:.3f} mm", flush=True)
    print(f"speed-up: {wall_here / (wall_there + t_close):.2f}x with the cluster's close "
          f"({wall_here / wall_there:.2f}x without); the two searches' e differ by "
          f"{abs(res.eccentricity - res2.eccentricity) * 1e3:.3f} mm")
    print(f"tuned e = {res2.eccentricity * 1e3:.3f} mm (linear estimate {res2.estimate * 1e3:.3f} mm); "
          f"I_zz = {res2.inertia_zz:.5e} kg m^2 = {res2.inertia_zz / PAPER_INERTIA_ZZ:.4f} x the paper's "
          f"{PAPER_INERTIA_ZZ:.4e}", flush=True)
    if args.t_end > 0:
        eq = Pendulum(params).static_equilibrium()
        for label, e in (("tuned", res2.eccentricity),
                         ("paper", eccentricity_for_inertia(params.bob, PAPER_INERTIA_ZZ))):
            t = time.perf_counter()
            r = exchange_run(params, eq, e, res2.lumped, args.t_end)
            beat = f"{r.beat_period:.2f} s" if r.beat_period else "-"
            print(f"{label:5s} e = {e * 1e3:.3f} mm, {args.t_end:g} s FE run: {100 * r.exchange_fraction:.2f} % of "
                  f"the energy moved into twisting, first twist maximum -> beat {beat} "
                  f"({time.perf_counter() - t:.0f} s wall)", flush=True)
    print_host_speed()


if __name__ == "__main__":
    main()
