"""The tuned nuts on the FE model: `tune_nuts`, then a 30 s FE run at the tuned eccentricity.

Run: python benchmarks/tune.py [--elements 128] [--t-end 30]
Prints the linear estimate and the FE-refined eccentricity, the tuned inertia against the paper's
1.247e-4 kg m^2, and for the 30 s run (released 5 mm below the equilibrium) the largest fraction of
the energy in twisting (uncoupled-oscillator energies, smoothed over a carrier period) and the beat
period; the same for the paper's inertia. Target: at least 95 % exchanged at the tuned e.
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wilberviz.solver.pendulum.bob import eccentricity_for_inertia  # noqa: E402
from wilberviz.solver.pendulum.model import Pendulum  # noqa: E402
from wilberviz.solver.pendulum.params import Parameters  # noqa: E402
from wilberviz.solver.studies.tune import PAPER_INERTIA_ZZ, exchange_run, tune_nuts  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--elements", type=int, default=128)
    ap.add_argument("--t-end", type=float, default=30.0)
    args = ap.parse_args()
    params = Parameters().with_values(discretization={"elements": args.elements})
    t0 = time.perf_counter()
    res = tune_nuts(params, progress=lambda m: print(m, flush=True))
    print(f"tune_nuts: {time.perf_counter() - t0:.0f} s wall, {len(res.runs)} FE runs")
    print(f"tuned e = {res.eccentricity * 1e3:.3f} mm (linear estimate {res.estimate * 1e3:.3f} mm); "
          f"I_zz = {res.inertia_zz:.5e} kg m^2 = {res.inertia_zz / PAPER_INERTIA_ZZ:.4f} x the paper's "
          f"{PAPER_INERTIA_ZZ:.4e}")
    eq = Pendulum(params).static_equilibrium()
    for label, e in (("tuned", res.eccentricity), ("paper", eccentricity_for_inertia(params.bob, PAPER_INERTIA_ZZ))):
        t = time.perf_counter()
        r = exchange_run(params, eq, e, res.lumped, args.t_end)
        beat = f"{r.beat_period:.2f} s" if r.beat_period else "-"
        print(f"{label:5s} e = {e * 1e3:.3f} mm, {args.t_end:g} s FE run: {100 * r.exchange_fraction:.2f} % of the "
              f"energy moved into twisting, first twist maximum -> beat {beat} ({time.perf_counter() - t:.0f} s wall)",
              flush=True)


if __name__ == "__main__":
    main()
