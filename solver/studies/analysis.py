"""What Fig. 3 of the paper claims, measured on a trajectory: envelopes, beat period, phase shift,
the energy moved from bouncing into twisting; and fits of oscillation frequencies.

The bouncing signal is the vertical deflection z - z_eq, the twisting signal alpha - alpha_eq. Their
envelopes are the moduli of the analytic signals (Hilbert transform), smoothed over one carrier
period. For the ideal beating of two normal modes, z ~ cos(W t) cos(w t) and alpha ~ sin(W t) sin(w t):
the envelopes |cos W t| and |sin W t| repeat with the exchange period T = pi / W = 2 pi / (w+ - w-),
and the twisting envelope peaks T/2 after the bouncing one, a phase shift of pi/2 in W t.

The energies that trade places are those of the two uncoupled oscillators of the lumped model
(:mod:`.lumped`, Berg & Marshall): :func:`uncoupled_energies`, the one place they are written (the
paper's Fig. 3 claim, the tuning runs of :mod:`.tune` and the app's energy plot all take them from
here), and :func:`twist_share`, the fraction of their sum in twisting.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import least_squares

# scipy.signal (find_peaks, hilbert) is imported where used: it takes 0.7-1.4 s to import, which every
# process that only tunes or steps (tune's workers) would pay


def envelope(t: np.ndarray, x: np.ndarray, carrier_period: float) -> np.ndarray:
    """|analytic signal| of x - mean(x), smoothed by a moving average over one carrier period."""
    from scipy.signal import hilbert

    y = np.abs(hilbert(x - x.mean()))
    return moving_average(y, max(1, int(round(carrier_period / (t[1] - t[0])))))


def moving_average(y: np.ndarray, n: int) -> np.ndarray:
    """``y`` averaged over ``n`` samples around each, the ends continued by their values.

    >>> moving_average(np.array([0.0, 0.0, 3.0, 0.0, 0.0]), 3)
    array([0., 1., 1., 1., 0.])
    """
    return np.convolve(np.pad(y, (n, n), mode="edge"), np.ones(n) / n, mode="same")[n:-n]


def first_peak(y: np.ndarray, prominence: float) -> int | None:
    """The index of the first maximum of ``y`` that stands out by ``prominence`` or more, or None:
    scipy.signal.find_peaks' first peak with that prominence (the peak's height above the higher of
    the lowest values on its two sides before a higher value or the end; a flat top counts at its
    middle), without importing scipy.signal.

    >>> first_peak(np.array([0.0, 1.0, 0.8, 3.0, 3.0, 3.0, 0.0]), 0.5)
    4
    """
    y = np.asarray(y, dtype=float)
    d = np.diff(y)
    nz = np.flatnonzero(d)                               # steps up or down, flat runs skipped
    up = d[nz] > 0
    for k in np.flatnonzero(up[:-1] & ~up[1:]):          # a rise followed by a fall: a top
        p = (nz[k] + 1 + nz[k + 1]) // 2
        higher_left = np.flatnonzero(y[:p] > y[p])
        higher_right = np.flatnonzero(y[p + 1:] > y[p])
        left = y[(higher_left[-1] + 1 if len(higher_left) else 0):p + 1].min()
        right = y[p:(p + 1 + higher_right[0] if len(higher_right) else len(y))].min()
        if y[p] - max(left, right) >= prominence:
            return int(p)
    return None


def uncoupled_energies(z, theta, k: float, delta: float, kinetic_z, kinetic_theta):
    """(E_b, E_t) [J]: the bouncing and the twisting energy of the lumped model's uncoupled oscillators,
    ``E_b = T_z + k z^2/2`` and ``E_t = T_theta + delta theta^2/2`` (docs/model.md, "Energies").

    ``z`` [m] and ``theta`` [rad] are measured from the static equilibrium, ``k`` [N/m] and ``delta``
    [N m/rad] are the loaded spring's tangent stiffnesses (:func:`wilberviz.solver.pendulum.model.tuning`), and
    ``kinetic_z``, ``kinetic_theta`` [J] the kinetic energies of the bounce and the twist: ``m z'^2/2``
    and ``I theta'^2/2`` (:func:`uncoupled_energies_of_motion`), or the FE bob's translational and
    rotational kinetic energies, which the app plots. Arrays or scalars.

    >>> uncoupled_energies(0.01, 0.1, 2.0, 1e-3, 0.5, 0.25)
    (0.5001, 0.250005)
    """
    return kinetic_z + 0.5 * k * z**2, kinetic_theta + 0.5 * delta * theta**2


def uncoupled_energies_of_motion(z, zdot, theta, thetadot, m: float, I: float, k: float, delta: float):
    """:func:`uncoupled_energies` of a motion (z, theta) with rates ``zdot`` [m/s], ``thetadot`` [rad/s]
    of the lumped model with mass ``m`` [kg] and axial inertia ``I`` [kg m^2]: ``E_b = m z'^2/2 + k z^2/2``,
    ``E_t = I theta'^2/2 + delta theta^2/2``."""
    return uncoupled_energies(z, theta, k, delta, 0.5 * m * zdot**2, 0.5 * I * thetadot**2)


def twist_share(E_b, E_t):
    """E_t / (E_b + E_t): the fraction of the uncoupled energies in twisting (0 where both vanish)."""
    return E_t / np.maximum(E_b + E_t, 1e-300)


def potential_above(E: dict, E_ref: dict) -> float:
    """The potential energy of the energies ``E`` (``System.energies``: strain, paper eq. (2), plus
    gravity on the wire and the bob) above that of ``E_ref`` (the static equilibrium's) [J]."""
    return (E["E_strain"] + E["E_grav"]) - (E_ref["E_strain"] + E_ref["E_grav"])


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
    from scipy.signal import find_peaks

    mx, _ = find_peaks(env, distance=distance, prominence=0.05 * np.ptp(env))
    mn, _ = find_peaks(-env, distance=distance, prominence=0.05 * np.ptp(env))
    return list(map(float, t[mx])), list(map(float, t[mn]))


def beat_summary(t, z, alpha, vz, omega_z, z_eq, alpha_eq, m, I_zz, k, delta, carrier_period) -> BeatSummary:
    """Envelope extrema, exchange period, phase shift (units of pi) and energy moved into twisting.

    Bounce and twist energies are those of the uncoupled oscillators (:func:`uncoupled_energies_of_motion`
    of z - z_eq, alpha - alpha_eq with mass m and inertia I_zz); the fraction is max_t E_t / (E_b + E_t).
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
    Eb, Et = uncoupled_energies_of_motion(z - z_eq, vz, alpha - alpha_eq, omega_z, m, I_zz, k, delta)
    frac = float(np.max(twist_share(Eb, Et)))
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
