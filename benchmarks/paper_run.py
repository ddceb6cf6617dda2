"""The paper's full run: 128 elements, dt 5e-4, T 20 s, rho_inf 0.5, released from the unloaded helix.

Run: python benchmarks/paper_run.py [--t-end 20] [--dt 5e-4] [--profile]
Prints wall time, steps/s, real-time factor, Newton iterations per step, factorizations, peak RSS,
and (with --profile) where the time goes.
"""

import argparse
import cProfile
import pstats
import resource
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=5e-4)
    ap.add_argument("--elements", type=int, default=128)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    from solver.params import Parameters
    from solver.pendulum import Pendulum
    from solver.simulation import Run, RunSettings, collect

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
    print(f"completed                {'yes' if error is None else f'NO: {error}'} ({steps} steps to t = {traj.t[-1]:.4f} s)")
    print(f"preparation              {prep:.2f} s (static equilibrium, consistent initial accelerations)")
    print(f"wall time                {wall:.1f} s")
    print(f"steps/s                  {steps / wall:.0f}")
    print(f"real-time factor         {traj.t[-1] / wall:.3f} (simulated s per wall s)")
    print(f"Newton iterations/step   {s['newton_iterations'] / max(steps, 1):.2f}")
    print(f"factorizations           {s['factorizations']} (one per {steps / max(s['factorizations'], 1):.0f} steps)")
    print(f"half steps               {s['substeps']} (taken where a full step's Newton failed; each split gives two)")
    print(f"max constraint residual  {traj.constraint_residual.max():.2e}")
    print(f"peak RSS                 {rss:.0f} MB")
    E = traj.column("E_total")
    print(f"total energy             {E[0]:.5f} J -> {E[-1]:.5f} J (dissipated by rho_inf < 1)")
    if prof:
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
