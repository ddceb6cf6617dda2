"""What a measured pendulum is: the lumped model identified from a measured series
(docs/model.md#identification).

A series holds the bob's vertical motion and its twist about the spring axis, either as positions
(z [m], theta [rad], e.g. from a motion and a rotation sensor) or as rates (the vertical acceleration
[m/s^2] and the rotation rate [rad/s] of a phone on the bob). In Berg & Marshall's lumped model
(docs/model.md#lumped-model) the free motion is the sum of two normal modes: with
lambda_i = -s_i + i w_i (w_i the normal angular frequencies, s_i small decay rates) and the mode
shapes (1, r_i) (twist per unit of bounce, rad/m),

    z(t) = Re sum_i A_i exp(lambda_i t),          theta(t) = Re sum_i r_i A_i exp(lambda_i t),

and a rate channel is the same sum with each term multiplied by lambda_i (rotation rate) or
lambda_i^2 (acceleration). :func:`fit_modes` fits this model, plus a straight line per channel (the
offset and a slow drift of the sensor: the equilibrium position, gravity, a gyroscope's bias), to the
raw channels by nonlinear least squares, from a start found by a grid search over frequency pairs.
Rates are fitted as measured, not integrated, so that no integration drift enters the frequencies;
:func:`integrate` (cumulative integral and a zero-phase high-pass) gives positions for plots and
energies. Uncertainties are one standard deviation from the Jacobian of the weighted residuals, each
channel's weight being its residual rms inflated by the residuals' integrated autocorrelation time
(correlated residuals, as model error and a smooth drift make them, carry less information than
white noise).

:func:`identify` turns the four modal observables o = (w_-, w_+, r_-, r_+) into the stiffnesses of
the lumped model, ``m z'' + k z + K theta = 0``, ``I theta'' + delta theta + K z = 0``, for a given
effective mass m:

- with the inertia I unknown, exactly: the modes are M-orthogonal, ``m + I r_- r_+ = 0``, so
  ``I = -m / (r_- r_+)``, and the stiffness matrix is ``[[k, K], [K, delta]] = M Phi W^2 Phi^-1`` with
  ``Phi = [[1, 1], [r_-, r_+]]``, ``W = diag(w_-, w_+)`` (K Phi = M Phi W^2);
- with I given, by weighted least squares of o(k, delta, K) against the measured o (three unknowns,
  four observables); the mode shapes' estimate of I is reported beside it as a check.

>>> from wilberviz.solver.studies.lumped import LumpedModel
>>> L = LumpedModel(m=0.5, I=1.5e-4, k=16.0, delta=5.0e-3, coupling=0.027)
>>> t = np.arange(0.0, 30.0, 0.01)
>>> z, theta = L.simulate(t, z0=-0.02)
>>> found = identify(fit_modes(Series(t, z, theta)), m=0.5)
>>> [round(v, 4) for v in (found.k, found.delta * 1e3, found.coupling, found.inertia * 1e4)]
[16.0, 5.0, 0.027, 1.5]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .lumped import LumpedModel


def _least_squares(*args, **kwargs):
    """scipy.optimize.least_squares, imported when first used (it takes half a second: the command
    line imports this module for ``wilberviz fit`` and would pay it for every command)."""
    from scipy.optimize import least_squares

    return least_squares(*args, **kwargs)

GRAVITY = 9.81                   # [m/s^2] what an accelerometer reads at rest, beside 0 (linear acceleration)


class IdentificationError(ValueError):
    """Data that cannot be identified (too short, wrong units, no two modes); the message is one line."""


@dataclass(frozen=True)
class Series:
    """A measured series on one time axis (SI units). ``rates=False``: ``vertical`` is the bob's height
    z [m] and ``twist`` its angle theta [rad] (any offset); ``rates=True``: ``vertical`` is the vertical
    acceleration [m/s^2] (with or without gravity) and ``twist`` the rotation rate about the axis
    [rad/s]. ``t`` [s] must increase; a non-uniform step is resampled (:meth:`uniform`)."""

    t: np.ndarray
    vertical: np.ndarray
    twist: np.ndarray
    rates: bool = False

    @property
    def orders(self) -> tuple[int, int]:
        """How often each channel is differentiated from the positions (z, theta)."""
        return (2, 1) if self.rates else (0, 0)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def dt(self) -> float:
        return self.duration / (len(self.t) - 1)

    def check(self) -> None:
        """Raise :class:`IdentificationError` for a series that cannot be a pendulum's (one line)."""
        t, y0, y1 = (np.asarray(a, dtype=float) for a in (self.t, self.vertical, self.twist))
        if not (t.ndim == y0.ndim == y1.ndim == 1 and len(t) == len(y0) == len(y1)):
            raise IdentificationError("time and the two channels must be 1-D and of one length")
        if len(t) < 50:
            raise IdentificationError(f"{len(t)} samples are too few: a fit needs at least 50")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y0)) and np.all(np.isfinite(y1))):
            raise IdentificationError("the series holds NaN or infinite values")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            raise IdentificationError(f"time does not increase at sample {bad[0] + 1} (t = {t[bad[0] + 1]:g} s)")
        names = (("vertical acceleration", "m/s^2"), ("rotation rate", "rad/s")) if self.rates else \
            (("vertical position", "m"), ("twist", "rad"))
        if self.rates:
            mean = abs(float(np.mean(y0)))
            if not (mean <= 0.5 or 7.0 <= mean <= 11.0):
                raise IdentificationError(
                    f"the vertical acceleration averages {float(np.mean(y0)):.3g}, far from 0 (linear acceleration) "
                    f"and from {GRAVITY} m/s^2 (with gravity): wrong units? (it must be in m/s^2, not g)")
            if np.ptp(y1) > 200.0:
                raise IdentificationError(f"the rotation rate spans {np.ptp(y1):.3g}: wrong units? (it must be in "
                                          "rad/s, not deg/s)")
        else:
            if np.ptp(y0) > 1.0:
                raise IdentificationError(f"the vertical position spans {np.ptp(y0):.3g}: wrong units? (it must be "
                                          "in m, not mm)")
            if np.ptp(y1) > 8 * math.pi:
                raise IdentificationError(f"the twist spans {np.ptp(y1):.3g}: wrong units? (it must be in rad, "
                                          "not degrees)")
        for y, (name, _) in zip((y0, y1), names):
            if np.ptp(y) == 0:
                raise IdentificationError(f"the {name} is constant: no motion to fit")

    def uniform(self) -> Series:
        """This series on a uniform time grid (linear interpolation at the median step) if its step
        varies by more than 1 %, else itself."""
        t = np.asarray(self.t, dtype=float)
        steps = np.diff(t)
        h = float(np.median(steps))
        if np.max(np.abs(steps - h)) <= 0.01 * h:
            return self
        grid = t[0] + h * np.arange(int(math.floor((t[-1] - t[0]) / h + 1e-9)) + 1)
        return Series(grid, np.interp(grid, t, self.vertical), np.interp(grid, t, self.twist), self.rates)

    def window(self, start: float | None = None, end: float | None = None) -> Series:
        """The samples with ``start <= t <= end`` [s]."""
        t = np.asarray(self.t)
        keep = np.ones(len(t), dtype=bool)
        if start is not None:
            keep &= t >= start
        if end is not None:
            keep &= t <= end
        return Series(t[keep], np.asarray(self.vertical)[keep], np.asarray(self.twist)[keep], self.rates)


# -- the modal fit -------------------------------------------------------------------------------

# parameter vector of the modal fit: w1, w2, s1, s2, b1, b2, Re A1, Im A1, Re A2, Im A2, then per channel
# the offset and the slope of its straight line (in the window's scaled time, -1 to 1). The mode shape
# of mode i is (cos b_i, scale sin b_i): r_i = scale tan b_i, with ``scale`` [rad/m] the ratio of the
# channels' position amplitudes, so that b_i is of order one whichever channel dominates a mode.
_W, _S, _B, _A, _P = slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 10), slice(10, 14)


@dataclass
class ModalFit:
    """The two-mode fit of a :class:`Series` (module docstring), times measured from ``t0``."""

    series: Series
    t0: float
    params: np.ndarray
    covariance: np.ndarray            # of params, one standard deviation squared
    scale: float                      # [rad/m] of the mode-shape angles
    residual_rms: np.ndarray          # per channel, in its units
    correlation_time: np.ndarray      # per channel, in samples (1 for white residuals)
    weights: np.ndarray = field(repr=False, default=None)

    # -- the observables ---------------------------------------------------------------------------
    @property
    def omegas(self) -> np.ndarray:
        """(w-, w+) [rad/s]."""
        return self.params[_W].copy()

    @property
    def frequencies(self) -> np.ndarray:
        """(f-, f+) [Hz]."""
        return self.omegas / (2 * math.pi)

    @property
    def frequency_sigmas(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance)[_W]) / (2 * math.pi)

    @property
    def decay_rates(self) -> np.ndarray:
        """(s-, s+) [1/s]: each mode's amplitude decays as exp(-s t)."""
        return self.params[_S].copy()

    @property
    def shapes(self) -> np.ndarray:
        """(r-, r+) [rad/m]: the twist per unit of bounce in each mode."""
        return self.scale * np.tan(self.params[_B])

    @property
    def beat_period(self) -> float:
        """2 pi / (w+ - w-) [s] (docs/model.md#lumped-model)."""
        w = self.omegas
        return 2 * math.pi / (w[1] - w[0])

    @property
    def beat_period_sigma(self) -> float:
        C = self.covariance[_W, _W]
        var_dw = C[0, 0] + C[1, 1] - 2 * C[0, 1]
        return self.beat_period**2 / (2 * math.pi) * math.sqrt(max(var_dw, 0.0))

    def observables(self) -> tuple[np.ndarray, np.ndarray]:
        """o = (w-, w+, r-, r+) and its covariance."""
        b = self.params[_B]
        G = np.zeros((4, len(self.params)))
        G[0, 0] = G[1, 1] = 1.0
        G[2, 4], G[3, 5] = self.scale / np.cos(b) ** 2
        return np.r_[self.omegas, self.shapes], G @ self.covariance @ G.T

    # -- the fitted motion -------------------------------------------------------------------------
    def _modal(self, t: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        lam = -p[_S] + 1j * p[_W]
        A = p[6:10:2] + 1j * p[7:10:2]
        b = p[_B]
        E = np.exp(np.outer(np.asarray(t, dtype=float) - self.t0, lam)) * (lam**order * A)
        return np.real(E[:, 0] * np.cos(b[0]) + E[:, 1] * np.cos(b[1])), \
            np.real(self.scale * (E[:, 0] * np.sin(b[0]) + E[:, 1] * np.sin(b[1])))

    def positions(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(z [m], theta [rad]) of the fitted modes at ``t`` [s], about the equilibrium."""
        return self._modal(t, 0)

    def velocities(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(z' [m/s], theta' [rad/s]) of the fitted modes at ``t`` [s]."""
        return self._modal(t, 1)

    def drift(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Each channel's fitted straight line (offset and drift, in the channel's units)."""
        tn = self._scaled(t)
        p = self.params[_P]
        return p[0] + p[1] * tn, p[2] + p[3] * tn

    def predict(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Both channels as measured (modes in the channels' orders plus the straight lines)."""
        o0, o1 = self.series.orders
        d0, d1 = self.drift(t)
        return self._modal(t, o0)[0] + d0, self._modal(t, o1)[1] + d1

    def residuals(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured minus fitted, per channel, in its units."""
        f0, f1 = self.predict(self.series.t)
        return np.asarray(self.series.vertical) - f0, np.asarray(self.series.twist) - f1

    def _scaled(self, t) -> np.ndarray:
        T = self.series.duration
        return 2 * (np.asarray(t, dtype=float) - self.t0) / T - 1


def _channels(series: Series) -> list[np.ndarray]:
    return [np.asarray(series.vertical, dtype=float), np.asarray(series.twist, dtype=float)]


def _detrended(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    return y - np.polyval(np.polyfit(t - t[0], y, 1), t - t[0])


def _spectral_peak(series: Series) -> float:
    """The frequency [Hz] of the largest peak of the position spectra (each channel's power spectrum,
    divided by (2 pi f)^(2 order) for a rate, normalized and summed), at least two periods in the record."""
    t = np.asarray(series.t, dtype=float)
    n, dt, T = len(t), series.dt, series.duration
    nfft = 1 << int(math.ceil(math.log2(8 * n)))
    f = np.fft.rfftfreq(nfft, dt)
    total = np.zeros(len(f))
    for y, order in zip(_channels(series), series.orders):
        P = np.abs(np.fft.rfft(_detrended(t, y) * np.hanning(n), nfft)) ** 2
        P = P / np.maximum(2 * math.pi * f, 2 * math.pi * 2 / T) ** (2 * order)
        total += P / max(P.max(), 1e-300)
    band = (f >= 2 / T) & (f <= 0.2 / dt)
    if not band.any():
        raise IdentificationError(f"the series lasts {T:.3g} s: too short for two oscillations")
    return float(f[band][np.argmax(total[band])])


def _grid_start(series: Series) -> tuple[float, float, list[np.ndarray]]:
    """The pair of frequencies (f_a near the spectral peak, f_b anywhere in [f_a/2, 2 f_a]) whose two
    harmonics plus a straight line fit both channels best (linear least squares per pair, the channels
    weighted by their variance). Returns f_a, f_b [Hz] and per channel the complex amplitudes
    ``a - i b`` of ``a cos + b sin`` at f_a and f_b.

    Every inner product of the pairs' normal equations comes out of two matrix products over the
    whole grid (a few BLAS calls, not one per pair: many small ones are slow on a busy host)."""
    fp = _spectral_peak(series)
    T = series.duration
    q = max(1, min(len(series.t) // 3000, int(1.0 / (16 * fp * series.dt))))     # >= 16 samples a period
    t = np.asarray(series.t, dtype=float)[::q]
    ys = [y[::q] for y in _channels(series)]
    tn = 2 * (t - t[0]) / T - 1
    fa_grid = fp + np.arange(-10, 11) * 0.1 / T
    fb_grid = np.arange(0.5 * fp, 2.0 * fp, 0.2 / T)
    na, G = len(fa_grid), len(fb_grid)
    pa, pb = 2 * math.pi * np.outer(t - t[0], fa_grid), 2 * math.pi * np.outer(t - t[0], fb_grid)
    left = np.column_stack([np.cos(pa), np.sin(pa), np.ones_like(t), tn])              # N x (2 na + 2)
    C, S = np.cos(pb), np.sin(pb)
    Y = np.column_stack(ys)
    LL = left.T @ left
    LR = left.T @ np.column_stack([C, S, Y])                                          # (2 na + 2) x (2 G + 2)
    CY, SY = C.T @ Y, S.T @ Y                                                         # G x 2
    CC, SS, CS = (C * C).sum(0), (S * S).sum(0), (C * S).sum(0)
    norms = [float(_detrended(t, y) @ _detrended(t, y)) for y in ys]
    yy = [float(y @ y) for y in ys]
    best = (math.inf, None, None, None)
    for a, fa in enumerate(fa_grid):
        idx = [a, na + a, 2 * na, 2 * na + 1]          # the columns cos f_a, sin f_a, 1, t of ``left``
        A = np.zeros((G, 6, 6))
        A[:, :4, :4] = LL[np.ix_(idx, idx)]
        FC, FS = LR[idx, :G], LR[idx, G:2 * G]
        A[:, :4, 4], A[:, :4, 5] = FC.T, FS.T
        A[:, 4, :4], A[:, 5, :4] = FC.T, FS.T
        A[:, 4, 4], A[:, 5, 5], A[:, 4, 5], A[:, 5, 4] = CC, SS, CS, CS
        A += 1e-12 * np.trace(A, axis1=1, axis2=2)[:, None, None] * np.eye(6)
        cost = np.zeros(G)
        xs = []
        for c, norm in enumerate(norms):
            rhs = np.concatenate([np.broadcast_to(LR[idx, 2 * G + c], (G, 4)), CY[:, c:c + 1], SY[:, c:c + 1]],
                                 axis=1)
            x = np.linalg.solve(A, rhs[..., None])[..., 0]
            cost += (yy[c] - np.einsum("gi,gi->g", rhs, x)) / max(norm, 1e-300)
            xs.append(x)
        cost[np.abs(fb_grid - fa) < 0.5 / T] = math.inf          # not resolvable in the record
        g = int(np.argmin(cost))
        if cost[g] < best[0]:
            amps = [np.array([x[g, 0] - 1j * x[g, 1], x[g, 4] - 1j * x[g, 5]]) for x in xs]
            best = (cost[g], fa, fb_grid[g], amps)
    if best[1] is None:
        raise IdentificationError(f"the series lasts {T:.3g} s: too short to tell two frequencies apart")
    return best[1], best[2], best[3]


def _evaluate(p: np.ndarray, tt: np.ndarray, tn: np.ndarray, orders, scale: float) -> list[np.ndarray]:
    lam = -p[_S] + 1j * p[_W]
    A = p[6:10:2] + 1j * p[7:10:2]
    b = p[_B]
    e0, e1 = np.exp(lam[0] * tt), np.exp(lam[1] * tt)
    shapes = (np.cos(b), scale * np.sin(b))
    line = p[_P]
    out = []
    for c in (0, 1):
        v = shapes[c] * lam ** orders[c] * A            # elementwise, not a matrix product (see _grid_start)
        out.append(np.real(e0 * v[0] + e1 * v[1]) + line[2 * c] + line[2 * c + 1] * tn)
    return out


def _correlation_time(r: np.ndarray) -> float:
    """1 + 2 sum of the autocorrelation of ``r`` up to its first negative value (in samples)."""
    r = r - r.mean()
    n = len(r)
    f = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    if ac[0] <= 0:
        return 1.0
    rho = ac / ac[0]
    neg = np.flatnonzero(rho <= 0)
    end = int(neg[0]) if len(neg) else n
    return max(1.0, 1.0 + 2.0 * float(rho[1:end].sum()))


def fit_modes(series: Series) -> ModalFit:
    """The two-mode fit of ``series`` (module docstring); :class:`IdentificationError` if the series is
    not a pendulum's, or too short to tell its two frequencies apart (less than one beat)."""
    series.check()
    series = series.uniform()
    t = np.asarray(series.t, dtype=float)
    t0, T = float(t[0]), series.duration
    tt, tn = t - t0, 2 * (t - t0) / T - 1
    ys = _channels(series)
    fa, fb, amps = _grid_start(series)
    w = 2 * math.pi * np.array([fa, fb])
    # position amplitudes per channel and mode; the shape angle from the principal direction of (z, theta/scale)
    pos = [a / (1j * w) ** o for a, o in zip(amps, series.orders)]
    scale = float(np.sqrt((np.abs(pos[1]) ** 2).sum() / max((np.abs(pos[0]) ** 2).sum(), 1e-300)))
    b0, A0 = [], []
    for i in range(2):
        v = np.array([pos[0][i], pos[1][i] / scale])
        Rm = np.real(np.outer(v, np.conj(v)))
        ev, vec = np.linalg.eigh(Rm)
        c, s = vec[:, 1]
        if c < 0:
            c, s = -c, -s
        b0.append(math.atan2(s, c))
        A0.append(c * v[0] + s * v[1])
    lines = []
    for y in ys:
        coef = np.polyfit(tn, y, 1)
        lines += [coef[1], coef[0]]
    p0 = np.r_[w, 0.0, 0.0, b0, A0[0].real, A0[0].imag, A0[1].real, A0[1].imag, lines]
    weights = np.array([max(np.std(y), 1e-300) for y in ys]) * 1e-2

    def residual(p, wts):
        m = _evaluate(p, tt, tn, series.orders, scale)
        return np.concatenate([(ys[c] - m[c]) / wts[c] for c in (0, 1)])

    res = None
    for _ in range(3):                  # refit with each channel weighted by its own residual rms
        res = _least_squares(residual, p0 if res is None else res.x, args=(weights,), method="lm", x_scale="jac")
        r = res.fun.reshape(2, -1) * weights[:, None]
        rms = np.sqrt(np.mean(r**2, axis=1))
        new = np.maximum(rms, 1e-12 * np.array([np.ptp(y) for y in ys]))
        converged = np.all(np.abs(new / weights - 1) < 0.05)
        weights = new
        if converged:
            break
    p = res.x.copy()
    p[_W] = np.abs(p[_W])
    if p[0] > p[1]:                     # the lower mode first
        p = np.r_[p[[1, 0, 3, 2, 5, 4]], p[8:10], p[6:8], p[_P]]
    p[_B] = (p[_B] + math.pi / 2) % math.pi - math.pi / 2          # the shape's sign lives in A
    r = residual(p, weights).reshape(2, -1) * weights[:, None]
    tau = np.array([_correlation_time(ri) for ri in r])
    rms = np.sqrt(np.mean(r**2, axis=1))
    eff = np.maximum(rms, 1e-12 * np.array([np.ptp(y) for y in ys])) * np.sqrt(tau)
    typical = np.r_[w, 1e-2, 1e-2, 1.0, 1.0, np.full(4, np.abs(p[_A]).max()), np.repeat(np.ptp(ys, axis=1), 2)]
    J = _jacobian(lambda q: residual(q, eff), p, typical)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(J.T @ J)
    fit = ModalFit(series, t0, p, cov, scale, rms, tau, eff)
    _check_resolved(fit)
    return fit


def _jacobian(f, p: np.ndarray, typical: np.ndarray) -> np.ndarray:
    """Central differences of ``f`` at ``p``, steps 1e-6 of each parameter or of its ``typical`` size."""
    cols = []
    for j in range(len(p)):
        h = 1e-6 * max(abs(p[j]), typical[j])
        e = np.zeros_like(p)
        e[j] = h
        cols.append((f(p + e) - f(p - e)) / (2 * h))
    return np.column_stack(cols)


def _check_resolved(fit: ModalFit) -> None:
    T, dur = fit.beat_period, fit.series.duration
    if not (math.isfinite(T) and T > 0):
        raise IdentificationError("the fit found no two distinct frequencies")
    if dur < T:
        raise IdentificationError(f"the series lasts {dur:.3g} s, less than one beat ({T:.3g} s): "
                                  f"record at least {math.ceil(T)} s to tell the two frequencies apart")
    if fit.beat_period_sigma > T / 3:
        raise IdentificationError(f"the two frequencies are not resolved in {dur:.3g} s (beat {T:.3g} s "
                                  f"+- {fit.beat_period_sigma:.2g} s): record a longer series")


# -- the lumped model's parameters ---------------------------------------------------------------

def _observables_of(m: float, I: float, k: float, delta: float, K: float) -> np.ndarray:
    L = LumpedModel(m, I, k, delta, K)
    Phi = L.mode_shapes
    return np.r_[L.omegas, Phi[1] / Phi[0]]


def _exact(o: np.ndarray, m: float) -> np.ndarray:
    """(k, delta, K, I) of the modal observables o = (w-, w+, r-, r+) and the mass m (module docstring)."""
    w1, w2, r1, r2 = o
    I = -m / (r1 * r2)
    Phi = np.array([[1.0, 1.0], [r1, r2]])
    Kmat = np.diag([m, I]) @ Phi @ np.diag([w1**2, w2**2]) @ np.linalg.inv(Phi)
    return np.array([Kmat[0, 0], Kmat[1, 1], 0.5 * (Kmat[0, 1] + Kmat[1, 0]), I])


@dataclass
class Identification:
    """The lumped model of a measured pendulum (:func:`identify`); uncertainties are one standard
    deviation. ``mass`` and ``inertia`` are the effective m and I (docs/model.md#lumped-model); with
    ``mass`` None the stiffnesses are per unit mass (m = 1 kg) and not reported (:meth:`to_json`)."""

    fit: ModalFit
    mass: float | None
    inertia: float
    inertia_sigma: float
    inertia_source: str                    # "given" or "mode shapes"
    k: float
    delta: float
    coupling: float
    covariance: np.ndarray                 # of (k, delta, K, I)
    inertia_from_modes: float
    inertia_from_modes_sigma: float
    consistency_chi2: float | None         # of the mode shapes with a given I (1 degree of freedom)

    @property
    def lumped(self) -> LumpedModel:
        return LumpedModel(self.mass or 1.0, self.inertia, self.k, self.delta, self.coupling)

    def sigma(self, name: str) -> float:
        i = ("k", "delta", "coupling", "inertia").index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))

    @property
    def tuning_inertia(self) -> float:
        """delta m / k [kg m^2]: the effective inertia with equal uncoupled frequencies."""
        return self.delta * (self.mass or 1.0) / self.k

    @property
    def tuning_inertia_sigma(self) -> float:
        m = self.mass or 1.0
        g = np.array([-self.delta * m / self.k**2, m / self.k, 0.0, 0.0])
        return float(math.sqrt(max(g @ self.covariance @ g, 0.0)))

    def to_json(self) -> dict:
        f, sf = self.fit.frequencies, self.fit.frequency_sigmas
        known = self.mass is not None

        def val(x):
            return float(x) if known else None

        out = {
            "frequency_low_hz": float(f[0]), "frequency_low_hz_uncertainty": float(sf[0]),
            "frequency_high_hz": float(f[1]), "frequency_high_hz_uncertainty": float(sf[1]),
            "beat_period_s": self.fit.beat_period, "beat_period_s_uncertainty": self.fit.beat_period_sigma,
            "axial_stiffness_N_per_m": val(self.k), "axial_stiffness_N_per_m_uncertainty": val(self.sigma("k")),
            "torsional_stiffness_Nm_per_rad": val(self.delta),
            "torsional_stiffness_Nm_per_rad_uncertainty": val(self.sigma("delta")),
            "coupling_N": val(self.coupling), "coupling_N_uncertainty": val(self.sigma("coupling")),
            "mass_kg": self.mass,
            "inertia_kgm2": val(self.inertia), "inertia_kgm2_uncertainty": val(self.inertia_sigma),
            "inertia_from_modes_kgm2": val(self.inertia_from_modes),
            "inertia_from_modes_kgm2_uncertainty": val(self.inertia_from_modes_sigma),
            "exchange_fraction": self.lumped.exchange_fraction,
            "mode_shapes_rad_per_m": [float(v) for v in self.fit.shapes],
            "decay_rates_per_s": [float(v) for v in self.fit.decay_rates],
            "duration_s": self.fit.series.duration, "samples": len(self.fit.series.t),
            "residual_rms": [float(v) for v in self.fit.residual_rms],
        }
        return out


def identify(fit: ModalFit, m: float | None = None, I: float | None = None) -> Identification:
    """The lumped model's k, delta, K [and I] from ``fit`` and the effective mass ``m`` [kg] (and
    inertia ``I`` [kg m^2] if given); module docstring. Without ``m`` the stiffnesses are per unit
    mass. :class:`IdentificationError` if the mode shapes cannot be a coupled pendulum's (r- r+ >= 0)."""
    mass = 1.0 if m is None else float(m)
    o, C = fit.observables()
    if not o[2] * o[3] < 0:
        raise IdentificationError(f"the mode shapes (twist per bounce {o[2]:.3g} and {o[3]:.3g} rad/m) have one "
                                  "sign: the two channels do not show one coupled pendulum")
    G = _jacobian_of(lambda x: _exact(x, mass), o)
    exact = _exact(o, mass)
    cov_exact = G @ C @ G.T
    I_modes, I_modes_sigma = float(exact[3]), float(math.sqrt(max(cov_exact[3, 3], 0.0)))
    if I is None:
        k, delta, K = exact[:3]
        return Identification(fit, m, I_modes, I_modes_sigma, "mode shapes", float(k), float(delta), float(K),
                              cov_exact, I_modes, I_modes_sigma, None)
    # I given: weighted least squares of the observables over (k, delta, K)
    L = np.linalg.cholesky(C + 1e-30 * np.eye(4))
    start = _exact_with_inertia(o, mass, float(I))

    def whitened(p):
        return np.linalg.solve(L, _observables_of(mass, float(I), *p) - o)

    res = _least_squares(whitened, start, method="lm", x_scale=np.abs(start))
    J = _jacobian_of(whitened, res.x)
    cov3 = np.linalg.inv(J.T @ J)
    chi2 = float(2 * res.cost)
    cov3 *= max(1.0, chi2)                           # a given I at odds with the mode shapes widens the errors
    cov = np.zeros((4, 4))
    cov[:3, :3] = cov3
    k, delta, K = res.x
    return Identification(fit, m, float(I), 0.0, "given", float(k), float(delta), float(K), cov,
                          I_modes, I_modes_sigma, chi2)


def _exact_with_inertia(o: np.ndarray, m: float, I: float) -> np.ndarray:
    w1, w2, r1, r2 = o
    Phi = np.array([[1.0, 1.0], [r1, r2]])
    Kmat = np.diag([m, I]) @ Phi @ np.diag([w1**2, w2**2]) @ np.linalg.inv(Phi)
    return np.array([Kmat[0, 0], Kmat[1, 1], 0.5 * (Kmat[0, 1] + Kmat[1, 0])])


def _jacobian_of(f, x: np.ndarray) -> np.ndarray:
    cols = []
    for j in range(len(x)):
        h = 1e-6 * max(abs(x[j]), 1e-12)
        e = np.zeros_like(x)
        e[j] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.column_stack(cols)


# -- the measured motion -------------------------------------------------------------------------

def integrate(t: np.ndarray, rate: np.ndarray, cutoff: float, reference: np.ndarray | None = None) -> np.ndarray:
    """The integral of ``rate`` over ``t`` (cumulative trapezoid) with its drift removed: what a
    sensor's bias (constant or drifting: a line or a parabola after one or two integrations) and its
    noise (a random walk) add below ``cutoff`` [Hz]. The drift is the part of the integral's difference
    from ``reference`` (the fitted motion, whose modes lie above the cut-off: it fixes the integration
    constants and keeps the ends clean) that a quadratic and a zero-phase second-order Butterworth
    low-pass at ``cutoff`` hold; without a reference, the integral itself is high-passed."""
    from scipy.signal import butter, sosfiltfilt  # here: scipy.signal takes a second to import (wilberviz info)

    t = np.asarray(t, dtype=float)
    y = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    d = y - (0.0 if reference is None else np.asarray(reference, dtype=float))
    drift = np.polyval(np.polyfit(t - t[0], d, 2), t - t[0])
    dt = (t[-1] - t[0]) / (len(t) - 1)
    sos = butter(2, cutoff, btype="lowpass", fs=1.0 / dt, output="sos")
    drift += sosfiltfilt(sos, d - drift, padlen=min(len(y) - 1, int(3.0 / (cutoff * dt))))
    return y - drift


def measured_motion(fit: ModalFit) -> dict:
    """The measured motion about the equilibrium on the series' (uniform) time axis: z, z' [m, m/s],
    theta, theta' [rad, rad/s]. Each channel less its fitted straight line (:meth:`ModalFit.drift`);
    positions are differentiated by a Savitzky-Golay filter over a fifth of the shorter period, rates
    integrated by :func:`integrate` with the cut-off at a quarter of the lower frequency and the fitted
    motion as the reference."""
    from scipy.signal import savgol_filter

    s = fit.series
    t = np.asarray(s.t, dtype=float)
    d0, d1 = fit.drift(t)
    y0, y1 = np.asarray(s.vertical) - d0, np.asarray(s.twist) - d1
    cut = 0.25 * fit.frequencies[0]
    n = max(5, int(round(0.2 / (fit.frequencies[1] * s.dt))) | 1)
    out = {"t": t}
    if s.rates:
        z, theta = fit.positions(t)
        vz, _ = fit.velocities(t)
        out["zdot"] = integrate(t, y0, cut, vz)
        out["z"] = integrate(t, out["zdot"], cut, z)
        out["thetadot"] = y1
        out["theta"] = integrate(t, y1, cut, theta)
    else:
        out["z"], out["theta"] = y0, y1
        out["zdot"] = savgol_filter(y0, n, 3, deriv=1, delta=s.dt)
        out["thetadot"] = savgol_filter(y1, n, 3, deriv=1, delta=s.dt)
    return out


def release_state(fit: ModalFit) -> tuple[float, float, float, float]:
    """(t_s [s], z [m], theta [rad], kinetic share) at the quietest instant of the first period of the
    fitted motion: where the kinetic energy of the bounce and the twist, each relative to its
    oscillator's largest energy, is least. A run started at rest from (z, theta) there follows the
    measurement (exactly if it was released from rest at t_s; the kinetic share says how far from
    rest it was)."""
    w = fit.omegas
    tt = fit.t0 + np.linspace(0.0, 2 * math.pi / w[0], 400)
    z, th = fit.positions(tt)
    vz, vt = fit.velocities(tt)
    wm = float(np.mean(w))
    zs, ts = max(np.abs(z).max(), 1e-300), max(np.abs(th).max(), 1e-300)
    kin = (vz / (wm * zs)) ** 2 + (vt / (wm * ts)) ** 2
    pot = (z / zs) ** 2 + (th / ts) ** 2
    i = int(np.argmin(kin))
    return float(tt[i]), float(z[i]), float(th[i]), float(kin[i] / max(kin[i] + pot[i], 1e-300))
