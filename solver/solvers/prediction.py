"""The start of a step's Newton iteration: (v', la) extrapolated from the last steps of one step size.

A polynomial extrapolation (the last value, a line through two, a parabola through three) cannot
follow what vibrates from step to step - after the paper's release the spring's fast modes, which the
scheme damps but the bob keeps exciting. :class:`History` keeps the last steps' values and fits, at
every step, a linear recurrence to their second differences ``D_j = x_j - 2 x_{j-1} + x_{j-2}`` (the
line's misses): ``D_j ~ sum_i c_i D_{j-1-i}`` (i < ``order``), by weighted least squares over the
last ``window`` steps, all unknowns sharing the coefficients c. The prediction is the line plus the
recurrence's next D. It is exact for a straight line plus up to ``order`` geometric modes (a damped
oscillation is two): what a linear system's free vibration at a fixed step is, mode by mode. Measured
on the paper's run (docs/performance.md, "A predictor that follows the vibration"), it misses the
converged (v', la) by 2-3 times less than the parabola. Where the step is too long for the vibration
(the app's live step after the paper's release) it can miss by more: both are made at every step, and
the one whose misses have been smaller lately (running means) starts the iteration. An option of
:class:`~wilberviz.solver.solvers.generalized_alpha.NewtonOptions`, not its default: Newton stops within
its tolerance of where it began, and a start that continues the fast vibration keeps a little of what
the scheme's damping should take out - the damped scheme then gains energy (1e-5 J in the paper's
first 4 s, where the parabola's run only loses it).
"""

from __future__ import annotations

import numba as nb
import numpy as np

PREDICTORS = ("constant", "linear", "quadratic", "autoregressive")


@nb.njit(cache=True, nogil=True)
def spd_solve(A, b):
    """(x with A x = b, True) for a small symmetric positive definite A by Cholesky (A is overwritten);
    (b, False) if a pivot is not positive (A numerically singular). The normal equations of this
    module's fit and of the integrator's Anderson acceleration."""
    k = b.shape[0]
    for j in range(k):
        for i in range(j):
            A[j, j] -= A[j, i] * A[j, i]
        if not A[j, j] > 0.0:
            return b, False
        A[j, j] = np.sqrt(A[j, j])
        for r in range(j + 1, k):
            for i in range(j):
                A[r, j] -= A[r, i] * A[j, i]
            A[r, j] /= A[j, j]
    x = b.copy()
    for j in range(k):
        for i in range(j):
            x[j] -= A[j, i] * x[i]
        x[j] /= A[j, j]
    for j in range(k - 1, -1, -1):
        for i in range(j + 1, k):
            x[j] -= A[i, j] * x[i]
        x[j] /= A[j, j]
    return x, True


@nb.njit(cache=True, nogil=True)
def _equal(x, y):
    """x == y entry by entry (np.array_equal of two float vectors of one length, without temporaries)."""
    for i in range(x.shape[0]):
        if x[i] != y[i]:
            return False
    return True


@nb.njit(cache=True, nogil=True)
def _push(D, M, w2, d, nd):
    """Store the difference ``d`` as number ``nd`` in the ring D (row nd % len(D)) and its weighted
    products with every row into the ring's Gram table M (M[a, b] = sum w2 D[a] D[b])."""
    L, n = D.shape
    r = nd % L
    for i in range(n):
        D[r, i] = d[i]
    for a in range(L):
        s = 0.0
        row = D[a]
        for i in range(n):
            s += row[i] * w2[i] * d[i]
        M[r, a] = M[a, r] = s


@nb.njit(cache=True, nogil=True)
def _recurrence(D, M, nd, window, order, x1, x2):
    """2 x1 - x2 plus the next difference of the recurrence fitted to the ``window`` newest of the nd
    stored differences (module docstring); the line alone if the fit is singular."""
    L, n = D.shape
    G = np.zeros((order, order))
    b = np.zeros(order)
    for j in range(nd - window, nd):
        for i in range(order):
            ri = (j - 1 - i) % L
            b[i] += M[j % L, ri]
            for m in range(order):
                G[i, m] += M[ri, (j - 1 - m) % L]
    tr = 0.0
    for i in range(order):
        tr += G[i, i]
    out = 2.0 * x1 - x2
    if not tr > 0.0:              # (no differences: the line is exact)
        return out
    for i in range(order):
        G[i, i] += 1e-12 * tr
    c, ok = spd_solve(G, b)
    if ok:
        for i in range(order):
            ci = c[i]
            row = D[(nd - 1 - i) % L]
            for k in range(n):
                out[k] += ci * row[k]
    return out


@nb.njit(cache=True, nogil=True)
def _weighted_max(x, y, w):
    """max |w (x - y)|."""
    m = 0.0
    for i in range(x.shape[0]):
        m = max(m, abs(w[i] * (x[i] - y[i])))
    return m


class History:
    """The last steps' x = (v', la) of one step size and their extrapolation to the next step.

    ``push(t0, x0, t1, x1)`` adds the step from (t0, x0) to (t1, x1); ``predict(t, x, kind)`` is the
    start of the step from (t, x): "constant" (x), "linear", "quadratic" or "autoregressive" (module
    docstring), with what the history holds. A history that does not end at (t, x) (another step size
    took the step before, or a converged step was rejected and split) gives x, and the next push
    starts it again from there; a method without enough steps falls back to the next simpler one.
    "autoregressive" gives the parabola instead where the parabola has missed less lately
    (``misses``: running means of both misses, measured at each push).
    ``weights`` measure x's entries as displacements (the fit's least squares); ``recurrence``: keep
    the differences and their products for it (False: "autoregressive" gives the parabola).

    >>> signal = lambda j: np.array([1 + 0.5 * j + 0.9**j * np.cos(0.7 * j), 0.8**j * np.sin(1.9 * j)])
    >>> h = History(np.ones(2), order=4)
    >>> for j in range(30): h.push(float(j), signal(j), j + 1.0, signal(j + 1))
    >>> bool(np.abs(h.predict(30.0, signal(30), "autoregressive") - signal(31)).max() < 1e-9)
    True
    >>> bool(np.abs(h.predict(30.0, signal(30), "quadratic") - signal(31)).max() > 1e-3)
    True
    """

    def __init__(self, weights: np.ndarray, order: int = 6, window: int = 8, recurrence: bool = True):
        self.order, self.window, self.recurrence = order, window, recurrence
        self.w2 = np.ascontiguousarray(weights, dtype=float) ** 2
        n, L = len(weights), order + window
        self.D, self.M = (np.zeros((L, n)), np.zeros((L, L))) if recurrence else (None, None)
        self.w = np.sqrt(self.w2)
        self.misses = np.zeros(2)     # running means of the parabola's and the recurrence's misses
        self._made = None             # (t, parabola, recurrence) of the last prediction
        self.clear()

    def clear(self) -> None:
        self.t = None
        self.x = []          # the last three states, newest first
        self.nd = 0          # differences stored since the chain began

    def _ends_at(self, t: float, x: np.ndarray) -> bool:
        return self.t == t and bool(self.x) and self.x[0].shape == x.shape and _equal(self.x[0], x)

    def _append(self, t: float, x: np.ndarray) -> None:
        x = np.array(x, dtype=float)
        if self.recurrence and len(self.x) >= 2:
            _push(self.D, self.M, self.w2, x - 2.0 * self.x[0] + self.x[1], self.nd)
            self.nd += 1
        self.x = [x] + self.x[:2]
        self.t = t

    def push(self, t0: float, x0: np.ndarray, t1: float, x1: np.ndarray) -> None:
        """Add the step from the state x0 at t0 to x1 at t1."""
        if not self._ends_at(t0, x0):
            self.clear()
            self._append(t0, x0)
        elif self._made is not None and self._made[0] == t0:
            for i, guess in enumerate(self._made[1:]):
                miss = _weighted_max(x1, guess, self.w)
                self.misses[i] += 0.25 * (miss - self.misses[i])
        self._made = None
        self._append(t1, x1)

    def predict(self, t: float, x: np.ndarray, kind: str) -> np.ndarray:
        """The start of the step from the state x at t (a new array)."""
        if kind == "constant" or not self._ends_at(t, x):
            return x.copy()
        xs = self.x
        if kind == "autoregressive" and self.nd >= self.order + self.window:
            parabola = 3.0 * xs[0] - 3.0 * xs[1] + xs[2]
            recurrence = _recurrence(self.D, self.M, self.nd, self.window, self.order, xs[0], xs[1])
            self._made = (t, parabola, recurrence)
            return recurrence if self.misses[1] <= self.misses[0] else parabola
        if kind in ("autoregressive", "quadratic") and len(xs) >= 3:
            return 3.0 * xs[0] - 3.0 * xs[1] + xs[2]
        if len(xs) >= 2:
            return 2.0 * xs[0] - xs[1]
        return x.copy()
