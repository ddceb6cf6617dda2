"""What the panel of ``wilberviz serve`` shows, from finished frames only.

:class:`History` keeps the last ``PLOT_WINDOW`` seconds of the frames the player has shown;
:class:`Readouts` writes the status line, the live plots and the Normal-modes panel into the handles of
:class:`~wilberviz.controls.Controls`. Every quantity with physics in it comes from ``solver/``: the
uncoupled bouncing and twisting energies and the potential energy above the equilibrium from
:mod:`wilberviz.solver.studies.analysis`, the lumped model, its response and the avoided crossing from
:mod:`wilberviz.solver.studies.lumped`. Here they are only converted to the panel's units (mm, deg, mJ).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from wilberviz.solver.pendulum.model import ALPHA, Z
from wilberviz.solver.studies.analysis import potential_above, uncoupled_energies
from wilberviz.solver.studies.lumped import AvoidedCrossing, avoided_crossing
from wilberviz.solver.studies.simulation import Frame

from .controls import Controls
from .live import LiveSession, Worker

PLOT_WINDOW = 20.0          # [s] of simulated time in the live plots
CROSSING_STEP = 0.25        # [mm] grid of the avoided-crossing plot


class History:
    """Sliding window of the plotted series (fixed memory: at most ``PLOT_WINDOW`` of frames), SI units:
    t [s], the bob's displacement z [m] and twist [rad] from the equilibrium, its translational and
    rotational kinetic energy and the potential energy above the equilibrium [J]."""

    KEYS = ("t", "z", "twist", "E_kin_trans", "E_kin_rot", "dV")

    def __init__(self, fps: float):
        self.rows: deque = deque(maxlen=int(PLOT_WINDOW * fps) + 2)

    def add(self, frame: Frame, z_eq: float, alpha_eq: float, E_eq: dict) -> None:
        E = frame.energies
        self.rows.append((frame.t, frame.bob[Z] - z_eq, frame.bob[ALPHA] - alpha_eq,
                          E["E_kin_trans"], E["E_kin_rot"], potential_above(E, E_eq)))

    def columns(self) -> tuple[np.ndarray, ...]:
        a = np.array(self.rows, dtype=float).reshape(-1, len(self.KEYS))
        return tuple(a[:, i].copy() for i in range(a.shape[1]))

    def clear(self) -> None:
        self.rows.clear()


class Readouts:
    """Writes the readouts and plots of ``controls`` for the pendulum of ``session``."""

    def __init__(self, controls: Controls, session: LiveSession):
        self.controls, self.session = controls, session
        self._crossing: tuple[np.ndarray, AvoidedCrossing] | None = None

    def show(self, w: Worker, history: History, frame: Frame | None, initial: tuple[float, float] | None) -> None:
        """The status line and readout of worker ``w`` at the last ``frame`` shown, and the plots of
        ``history``; ``initial`` is (z, twist) at t = 0 of the run shown [m, rad], for the lumped
        model's response beside the FE model's."""
        c, s = self.controls, self.session
        I_zz = w.model.mass_properties.Theta[2, 2] if w.model is not None else None
        tune = s.statics.cached_tuning(s.params)
        lines = []
        if w.status == "preparing":
            lines.append("**Preparing** the run (static equilibrium)...")
        elif w.status == "failed":
            lines.append(f"**Stopped:** {w.error}")
        elif s.waiting:
            lines.append(f"*computing ahead: {w.realtime_factor:.2f}x real time (pause to bank up to "
                         f"{s.ahead:.0f} s of full-speed playback)*")
        elif w.status == "running":
            lines.append(f"*{s.buffered():.1f} s computed ahead*")
        if frame is not None and w.status != "preparing":
            lines.append(f"t = {frame.t:6.2f} s &nbsp; displacement = {(frame.bob[Z] - w.z_eq) * 1e3:+7.1f} mm &nbsp; "
                         f"twist = {math.degrees(frame.bob[ALPHA] - w.alpha_eq):+7.1f} deg")
        tuned = (f"{tune.inertia_zz:.4e} kg m^2 (e = {tune.eccentricity * 1e3:.2f} mm)"
                 if tune and tune.eccentricity else "computing...")
        lines.append(f"e = {s.params.bob.eccentricity * 1e3:.2f} mm &nbsp; I_zz = "
                     + (f"{I_zz:.4e}" if I_zz is not None else "...") + f" kg m^2 &nbsp; tuning I_zz = {tuned}")
        c.gui_readout.content = "\n\n".join(lines)

        t, z, twist, T_trans, T_rot, dV = history.columns()
        if not len(t):
            return
        z_mm, twist_deg = z * 1e3, np.degrees(twist)
        c.plot_motion.data = (t, z_mm, twist_deg)
        if tune is not None:
            E_b, E_t = uncoupled_energies(z, twist, tune.k, tune.delta, T_trans, T_rot)
        else:                                    # until the stiffnesses are known: kinetic parts only
            E_b, E_t = T_trans, T_rot
        c.plot_energy.data = (t,) + tuple(x * 1e3 for x in (E_b, E_t, T_trans, T_rot, dV))
        L = s.statics.lumped(s.params)
        if L is not None and initial is not None:
            z_l, th_l = L.simulate(t, z0=initial[0], theta0=initial[1])
            c.plot_lumped.data = (t, z_mm, z_l * 1e3, twist_deg, np.degrees(th_l))

    def show_modes(self) -> None:
        """The Normal-modes panel: the avoided crossing over the screw (computed once) and the lumped
        model at the current nuts. Nothing before the tuning (and so the lumped model) is known."""
        c, p = self.controls, self.session.params
        L = self.session.statics.lumped(p)
        if L is None:
            return
        if self._crossing is None:
            lo, hi = c.e_range
            es = np.arange(lo, hi + 1e-9, CROSSING_STEP)     # [mm]
            self._crossing = (es, avoided_crossing(L, p.bob, es * 1e-3))
        es, x = self._crossing
        # uPlot draws no NaN gaps here, so the current e is a line of text under the plot
        c.plot_crossing.data = (es, x.lower, x.upper, x.bounce, x.twist)
        fl, fh = L.frequencies
        c.gui_crossing_now.content = (f"**Now:** e = {p.bob.eccentricity * 1e3:.2f} mm, {fl:.4f} and {fh:.4f} Hz "
                                      f"(closest approach of the branches at e = {x.closest_approach * 1e3:.2f} mm)")
        c.gui_modes_info.content = (
            f"Lumped model at e = {p.bob.eccentricity * 1e3:.2f} mm: modes {fl:.4f} and {fh:.4f} Hz, beat "
            f"{L.beat_period:.1f} s, at most {100 * L.exchange_fraction:.0f} % of the energy moves into twisting. "
            "A launched mode bounces and twists without exchanging energy.")
