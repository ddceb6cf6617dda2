"""What Fig. 3 of the paper claims, measured on a trajectory: envelopes, beat period, phase shift,
the energy moved from bouncing into twisting; and fits of oscillation frequencies.

The bouncing signal is the vertical deflection z - z_eq, the twisting signal alpha - alpha_eq. Their
envelopes are the moduli of the analytic signals (Hilbert transform), smoothed over one carrier
period. For the ideal beating of two normal modes, z ~ cos(W t) cos(w t) and alpha ~ sin(W t) sin(w t):
the envelopes |cos W t| and |sin W t| repeat with the exchange period T = pi / W = 2 pi / (w+ - w-),
and the twisting envelope peaks T/2 after the bouncing one, a phase shift of pi/2 in W t.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import find_peaks, hilbert


def envelope(t: np.ndarray, x: np.ndarray, carrier_period: float) -> np.ndarray:
    """|analytic signal| of x - mean(x), smoothed by a moving average over one carrier period."""
    y = np.abs(hilbert(x - x.mean()))
    dt = t[1] - t[0]
    n = max(1, int(round(carrier_period / dt)))
    kernel = np.ones(n) / n
    return np.convolve(np.pad(y, (n, n), mode="edge"), kernel, mode="same")[n:-n]


@dataclass
class BeatSummary:
    beat_period_s: float | None
    bounce_envelope_maxima_s: list
    bounce_envelope_minima_s: list
    twist_envelope_maxima_s: list
    twist_envelope_minima_s: list
    phase_shift_pi: float | None
    energy_fraction_to_twist: float

    def to_json(self) -> dict:
        return asdict(self)


def _extrema(t, env, distance):
    mx, _ = find_peaks(env, distance=distance, prominence=0.05 * np.ptp(env))
    mn, _ = find_peaks(-env, distance=distance, prominence=0.05 * np.ptp(env))
    return list(map(float, t[mx])), list(map(float, t[mn]))


def beat_summary(t, z, alpha, vz, omega_z, z_eq, alpha_eq, m, I_zz, k, delta, carrier_period) -> BeatSummary:
    """Envelope extrema, exchange period, phase shift (units of pi) and energy moved into twisting.

    Bounce and twist energies are those of the uncoupled oscillators,
    ``E_b = m vz^2/2 + k (z - z_eq)^2/2`` and ``E_t = I_zz omega_z^2/2 + delta (alpha - alpha_eq)^2/2``;
    the fraction is max_t E_t / (E_b + E_t).
    """
    dt = t[1] - t[0]
    ez = envelope(t, z - z_eq, carrier_period)
    ea = envelope(t, alpha - alpha_eq, carrier_period)
    dist = max(1, int(2 * carrier_period / dt))
    zmax, zmin = _extrema(t, ez, dist)
    amax, amin = _extrema(t, ea, dist)
    period = None
    if len(zmax) >= 2:
        period = float(np.mean(np.diff(zmax)))
    elif len(zmin) >= 2:
        period = float(np.mean(np.diff(zmin)))
    elif zmax and zmin:
        period = 2 * abs(zmin[0] - zmax[0])
    phase = None
    if period and amax:
        # lag of each twisting maximum behind the nearest earlier bouncing maximum (or a minimum + T/2)
        refs = np.array(zmax + [x - period / 2 for x in zmin])
        lags = []
        for ta in amax:
            earlier = refs[refs <= ta]
            if len(earlier):
                lags.append((ta - earlier.max()) % period)
        if lags:
            # W = pi / T, so a lag L is a shift W L = pi L / T: in units of pi, L / T (T/2 -> 0.5)
            phase = float(np.mean(lags) / period)
    Eb = 0.5 * m * vz**2 + 0.5 * k * (z - z_eq) ** 2
    Et = 0.5 * I_zz * omega_z**2 + 0.5 * delta * (alpha - alpha_eq) ** 2
    frac = float(np.max(Et / np.maximum(Eb + Et, 1e-300)))
    return BeatSummary(period, zmax, zmin, amax, amin, phase, frac)


def fit_two_modes(t: np.ndarray, x: np.ndarray, w_guess: tuple[float, float]) -> tuple[np.ndarray, float]:
    """Least-squares fit of x - mean(x) by two damped-free harmonics; returns (angular frequencies, rms)."""
    y = x - x.mean()

    def model(p):
        w1, w2, a1, b1, a2, b2 = p
        return a1 * np.cos(w1 * t) + b1 * np.sin(w1 * t) + a2 * np.cos(w2 * t) + b2 * np.sin(w2 * t)

    best = None
    for split in (0.5, 0.2, 0.8):
        amp = np.abs(y).max()
        p0 = [w_guess[0], w_guess[1], split * amp, 0.0, (1 - split) * amp, 0.0]
        res = least_squares(lambda p: model(p) - y, p0, x_scale="jac")
        if best is None or res.cost < best.cost:
            best = res
    w = np.sort(best.x[:2])
    return w, float(np.sqrt(np.mean(best.fun**2)))
