"""Figures of the integrator's sparse LU on the pendulum's Newton matrix: BandLU (LAPACK band LU) against
BlockTriLU (wilberviz.solver.solvers.blocktri, compiled block-tridiagonal LU).

Run: python benchmarks/linalg.py [--mid-run] [--repeat 5]
     OPENBLAS_CORETYPE=Haswell python benchmarks/linalg.py     (another LAPACK kernel for BandLU)

Prints, for float64 and float32 factors of each: the median time of a factorization and of a solve
(after the first, checked solve), the ratio new/band, the blocks found, the largest relative error
of a solve against scipy.linalg.solve (dense; float32: the first solve, refined by the check, and a
later one), then the lines of ../shared/tools/host-speed.py, to read the figures against the host.
--mid-run takes the matrix after 0.2 s of integration (the bob turning) instead of at the start.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections import deque
from functools import partial
from pathlib import Path

import numpy as np
import scipy.linalg as sl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wilberviz.solver.pendulum.model import Pendulum  # noqa: E402
from wilberviz.solver.pendulum.params import Parameters  # noqa: E402
from wilberviz.solver.solvers.blocktri import BlockTriLU  # noqa: E402
from wilberviz.solver.solvers.generalized_alpha import GeneralizedAlpha, Scales  # noqa: E402
from wilberviz.solver.solvers.linalg import BandLU  # noqa: E402

HOST_SPEED = Path(__file__).resolve().parents[2] / "shared" / "tools" / "host-speed.py"


def pendulum_matrix(mid_run: bool):
    """The integrator's iteration matrix (CSC) at the start, or after 0.2 s, and its weights."""
    m = Pendulum(Parameters())
    s = m.system
    it = GeneralizedAlpha(s, 5e-4, 0.5, scales=Scales(m.force_scale, m.length_scale, m.mass_scale))
    st = it.initial_state(0.0, s.q0, np.zeros(s.nq))
    if mid_run:
        st = deque(it.integrate(st, 0.2), maxlen=1).pop()       # the state at 0.2 s
    return it.iteration_matrix(st.t + it.dt, st.q, st.u, st.udot, st.la), it.weights()


def times(f, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return out


def run_lengths(b) -> str:
    """Block sizes as '1, 12, 65, 54 x 42, 18, 12'."""
    out, i = [], 0
    while i < len(b):
        j = i
        while j < len(b) and b[j] == b[i]:
            j += 1
        out.append(f"{b[i]}" if j - i == 1 else f"{b[i]} x {j - i}")
        i = j
    return ", ".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mid-run", action="store_true", help="the matrix after 0.2 s of integration")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (each: 40 factorizations, 400 solves per case)")
    args = ap.parse_args()

    J, weights = pendulum_matrix(args.mid_run)
    n = J.shape[0]
    rng = np.random.default_rng(0)
    b = rng.standard_normal(n)
    x_ref = sl.solve(J.toarray(), b)
    err = lambda x: float(np.abs(x - x_ref).max() / np.abs(x_ref).max())  # noqa: E731

    cases = [(name, cls, single) for name, cls in (("band", BandLU), ("block", BlockTriLU)) for single in (False, True)]
    lus = {c: c[1](weights=weights) for c in cases}
    errors = {}
    for c, lu in lus.items():                       # warm up (compiles the kernels), first errors
        lu.factor(J, single=c[2])
        x1 = lu.solve(b)
        errors[c] = (err(x1), err(lu.solve(b)), lu.solving_in_single, lu.single_error)
    fac = {c: [] for c in cases}
    sol = {c: [] for c in cases}
    for _ in range(args.repeat):                    # interleaved rounds: a shared host drifts
        for c, lu in lus.items():
            fac[c] += times(partial(lu.factor, J, single=c[2]), 40)
            lu.factor(J, single=c[2])
            lu.solve(b)                             # the checked first solve
            sol[c] += times(partial(lu.solve, b), 400)

    print(f"pendulum iteration matrix{' after 0.2 s' if args.mid_run else ''}: n = {n}, nnz = {J.nnz}; "
          f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}")
    block = lus[("block", BlockTriLU, False)]
    band = lus[("band", BandLU, False)]
    print(f"BandLU: kl = {band.kl}, ku = {band.ku}; BlockTriLU blocks: {run_lengths(list(block.blocks))}")
    print(f"{'':14s}{'factor ms':>10s}{'solve ms':>10s}   max rel. error vs dense (first solve, later)")
    med = {c: (np.median(fac[c]) * 1e3, np.median(sol[c]) * 1e3) for c in cases}
    for c in cases:
        name = f"{c[0]} {'float32' if c[2] else 'float64'}"
        e1, e2, single, serr = errors[c]
        note = f"  (kept float32, check {serr:.1e})" if single else ("  (check failed: float64)" if c[2] else "")
        print(f"{name:14s}{med[c][0]:10.3f}{med[c][1]:10.4f}   {e1:.1e}, {e2:.1e}{note}")
    for single in (False, True):
        a, r = med[("block", BlockTriLU, single)], med[("band", BandLU, single)]
        print(f"block / band {'float32' if single else 'float64'}: factor {a[0] / r[0]:.2f}, solve {a[1] / r[1]:.2f}")
    if HOST_SPEED.exists():
        out = subprocess.run([sys.executable, str(HOST_SPEED)], capture_output=True, text=True)
        for line in (out.stdout + out.stderr).splitlines():
            print("host-speed:", line)
    else:
        print(f"host-speed: {HOST_SPEED} not found")


if __name__ == "__main__":
    main()
