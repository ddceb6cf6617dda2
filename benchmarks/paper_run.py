"""The paper's full run: 128 elements, dt 5e-4, T 20 s, rho_inf 0.5, released from the unloaded helix.

Run: python benchmarks/paper_run.py [--t-end 20] [--dt 5e-4] [--account | --profile] [--save PATH.npz]
Prints the preparation time (static equilibrium, initial accelerations), wall time, steps/s,
real-time factor, Newton iterations per step, factorizations, substeps, peak RSS and the host-speed
lines. Where the time goes: with --account each compiled kernel called from Python is timed by a
clock around the call, which splits the run into the linear algebra (factorizations, solves), the
Newton matrix's kernels, the other kernels, and the Python around them with the calls' own cost (the
clock adds about 1.3 us a call, some 3 % of the paper run, mostly to that last line); with --profile
cProfile's own times and the top functions (cProfile slows the Python part by some 20 %, so its split
overstates Python). ``--save`` keeps the bob's path (t, x, y, z, alpha, beta, gamma per step) for
comparing two solvers.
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


class KernelClock:
    """Times every call from Python into the solver's compiled kernels (--account).

    Each module attribute of the solver that is a numba dispatcher is replaced by a timed wrapper;
    kernels calling kernels inside compiled code are bound at compile time and stay unwrapped, so
    every second of compiled work is counted once, under the kernel Python called."""

    GROUPS = (("linear algebra (factor, solve)", ("blocktri.", "linalg.")),
              ("Newton matrix (blocks, assembly)", ("_beam_kernels.iteration_blocks", "assembly.")),
              ("other compiled kernels", ("",)))

    def __init__(self):
        import collections
        import importlib
        import pkgutil

        import numba.core.registry

        import wilberviz.solver as solver

        self.seconds, self.calls = collections.Counter(), collections.Counter()
        for info in pkgutil.walk_packages(solver.__path__, "wilberviz.solver."):
            mod = importlib.import_module(info.name)
            short = info.name.rsplit(".", 1)[-1]
            for name, obj in list(vars(mod).items()):
                if isinstance(obj, numba.core.registry.CPUDispatcher):
                    setattr(mod, name, self._timed(f"{short}.{name}", obj))
        linalg = importlib.import_module("wilberviz.solver.solvers.linalg")
        for name in ("_band_factor", "_band_solve"):             # LAPACK through ctypes (BandLU)
            setattr(linalg, name, self._timed(f"linalg.{name}", getattr(linalg, name)))

    def _timed(self, key, fn):
        clock, seconds, calls = time.perf_counter, self.seconds, self.calls

        def timed(*args, **kwargs):
            t = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds[key] += clock() - t
                calls[key] += 1
        return timed

    def report(self, wall: float) -> None:
        groups = dict.fromkeys((g for g, _ in self.GROUPS), 0.0)
        for key, sec in self.seconds.items():
            for g, prefixes in self.GROUPS:
                if any(key.startswith(p) for p in prefixes):
                    groups[g] += sec
                    break
        print("where the time goes (a clock around each call into a compiled kernel):")
        for g, sec in groups.items():
            print(f"  {g:34s} {sec:7.1f} s  {100 * sec / wall:4.0f} %")
        rest = wall - sum(groups.values())
        print(f"  {'Python and the calls into kernels':34s} {rest:7.1f} s  {100 * rest / wall:4.0f} %  "
              f"({sum(self.calls.values())} calls)")
        print("  the largest kernels:")
        for key, sec in self.seconds.most_common(8):
            n = self.calls[key]
            print(f"    {key:40s} {sec:6.1f} s  {n:8d} calls  {1e6 * sec / n:7.1f} us a call")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=5e-4)
    ap.add_argument("--elements", type=int, default=128)
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--account", action="store_true", help="time each call into a compiled kernel")
    how.add_argument("--profile", action="store_true", help="cProfile (slows the Python part)")
    ap.add_argument("--save", default=None, help="keep the bob's path in this .npz")
    args = ap.parse_args()
    from wilberviz.solver.pendulum.model import Pendulum
    from wilberviz.solver.pendulum.params import Parameters
    from wilberviz.solver.studies.simulation import Run, RunSettings, collect

    clock = KernelClock() if args.account else None
    model = Pendulum(Parameters().with_values(discretization={"elements": args.elements}))
    st = RunSettings(t_end=args.t_end, dt=args.dt)
    t0 = time.perf_counter()
    run = Run(model, st)
    prep = time.perf_counter() - t0
    if clock:
        clock.seconds.clear()
        clock.calls.clear()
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
    if clock:
        clock.report(wall)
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
