"""Time the static equilibrium of the paper's 128-element model (compiled kernels cached to disk).

Run: python benchmarks/static_equilibrium.py [--repeat 3]
Prints the model build time, the first equilibrium (includes any JIT compilation not yet cached),
then the best of the repeated equilibria and the Newton work behind them.
"""

import argparse
import time

from wilberviz.solver.pendulum.model import Pendulum


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--elements", type=int, default=128)
    args = ap.parse_args()
    from wilberviz.solver.pendulum.params import Parameters

    t0 = time.perf_counter()
    model = Pendulum(Parameters().with_values(discretization={"elements": args.elements}))
    t1 = time.perf_counter()
    eq = model.static_equilibrium()
    t2 = time.perf_counter()
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        eq = model.static_equilibrium()
        times.append(time.perf_counter() - t)
    print(f"elements                 {args.elements}")
    print(f"unknowns q / lambda      {model.system.nq} / {model.system.nla}")
    print(f"model build              {t1 - t0:.2f} s (helix fit, projection, tables)")
    print(f"first equilibrium        {t2 - t1:.2f} s")
    print(f"equilibrium (best of {args.repeat})  {min(times):.2f} s")
    print(f"load steps / Newton its  {eq.load_steps} / {eq.iterations}")
    print(f"per Newton iteration     {min(times) / eq.iterations * 1e3:.1f} ms")
    print(f"residuals                force {eq.force_residual:.2e} N, constraints {eq.constraint_residual:.2e}")


if __name__ == "__main__":
    main()
