"""The paper's full run: 128 elements, dt 5e-4, T 20 s, rho_inf 0.5, released from the unloaded helix.

Run: python benchmarks/paper_run.py [--t-end 20] [--dt 5e-4] [--profile] [--save PATH.npz]
Prints the preparation time (static equilibrium, initial accelerations), wall time, steps/s,
real-time factor, Newton iterations per step, factorizations, substeps, peak RSS and the host-speed
lines; with --profile (cProfile, which slows the Python part by some 20 %) where the time goes:
linear algebra, compiled kernels and Python, and the top functions. ``--save`` keeps the bob's path
(t, x, y, z, alpha, beta, gamma per step) for comparing two solvers.
"""

import argparse
import cProfile
import pstats
import resource
import time

import numpy as np
from _host import print_host_speed


def _numba_functions() -> dict[tuple, str]:
    """(file, line, name) of every numba-compiled function of the solver -> its module's name."""
    import importlib
    import pkgutil

    import numba.core.registry

    import wilberviz.solver as solver

    out = {}
    for info in pkgutil.walk_packages(solver.__path__, "wilberviz.solver."):
        mod = importlib.import_module(info.name)
        for obj in vars(mod).values():
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                c = obj.py_func.__code__
                out[(c.co_filename, c.co_firstlineno, c.co_name)] = info.name.rsplit(".", 1)[-1]
    return out


def where_the_time_goes(stats: pstats.Stats) -> dict[str, float]:
    """Own time (seconds) of the LU factorizations and solves (LAPACK through ctypes, or compiled
    block kernels), of the other compiled kernels, and of everything else (Python)."""
    compiled = _numba_functions()
    out = {"linear algebra (LU, solves)": 0.0, "compiled kernels (numba)": 0.0, "Python": 0.0}
    for key, (_, _, tottime, _, _) in stats.stats.items():
        file, _, name = key
        if file.endswith("linalg.py") and name in ("_band_factor", "_band_solve") or compiled.get(key) == "blocktri":
            out["linear algebra (LU, solves)"] += tottime
        elif key in compiled:
            out["compiled kernels (numba)"] += tottime
        else:
            out["Python"] += tottime
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=5e-4)
    ap.add_argument("--elements", type=int, default=128)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--save", default=None, help="keep the bob's path in this .npz")
    args = ap.parse_args()
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.pendulum.params import Parameters
    from wilberviz.solver.studies.simulation import Run, RunSettings, collect

    model = Pendulum(Parameters().with_values(discretization={"elements": args.elements}))
    st = RunSettings(t_end=args.t_end, dt=args.dt)
    t0 = time.perf_counter()
    run = Run(model, st)
    prep = time.perf_counter() - t0
    prof = cProfile.Profile() if args.profile else None
    if prof:
        prof.enable()
    traj, error = collect(run)
    if prof:
        prof.disable()
    wall = traj.wall_seconds
    s = traj.stats
    steps = len(traj.steps) - 1
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"run                      {args.elements} elements, dt {args.dt:g} s, T {args.t_end:g} s, rho_inf 0.5")
    completed = "yes" if error is None else f"NO: {error}"
    print(f"completed                {completed} ({steps} steps to t = {traj.t[-1]:.4f} s)")
    print(f"preparation              {prep:.2f} s (static equilibrium, consistent initial accelerations)")
    print(f"wall time                {wall:.1f} s")
    print(f"steps/s                  {steps / wall:.0f}")
    print(f"real-time factor         {traj.t[-1] / wall:.3f} (simulated s per wall s)")
    print(f"Newton iterations/step   {s['newton_iterations'] / max(steps, 1):.2f}")
    print(f"factorizations           {s['factorizations']} (one per {steps / max(s['factorizations'], 1):.0f} steps)")
    print(f"substeps                 {s['substeps']} ({s['rejected']} steps split by the error estimate, the rest "
          f"by a failed Newton iteration)")
    print(f"max constraint residual  {traj.constraint_residual.max():.2e}")
    print(f"peak RSS                 {rss:.0f} MB")
    E = traj.column("E_total")
    print(f"total energy             {E[0]:.5f} J -> {E[-1]:.5f} J (dissipated by rho_inf < 1)")
    if args.save:
        np.savez(args.save, steps=traj.steps)
    if prof:
        stats = pstats.Stats(prof)
        total = sum(v[2] for v in stats.stats.values())
        print("where the time goes (cProfile, own time):")
        for k, v in where_the_time_goes(stats).items():
            print(f"  {k:28s} {v:7.1f} s  {100 * v / total:4.0f} %")
        stats.sort_stats("tottime").print_stats(15)
    print_host_speed()


if __name__ == "__main__":
    main()
