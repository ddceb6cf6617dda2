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
import viser.uplot as vu

from wilberviz.solver.pendulum.model import ALPHA, Z
from wilberviz.solver.studies.analysis import potential_above, uncoupled_energies, uncoupled_energies_of_motion
from wilberviz.solver.studies.lumped import AvoidedCrossing, avoided_crossing
from wilberviz.solver.studies.simulation import Frame

from .controls import Controls
from .live import LiveSession, Worker

PLOT_WINDOW = 20.0          # [s] of simulated time in the live plots
CROSSING_STEP = 0.25        # [mm] grid of the avoided-crossing plot
# a loaded measurement (wilberviz.lab.Overlay) over the live plots: dashed, in the colours of the run's curves
MEASURED_MOTION = (vu.Series(label="measured displacement [mm]", stroke="#1f77b4", width=1.5, dash=(6, 4)),
                   vu.Series(label="measured twist [deg]", stroke="#d62728", width=1.5, dash=(6, 4)))
MEASURED_ENERGY = (vu.Series(label="measured bouncing", stroke="#0b3d91", width=2, dash=(6, 4)),
                   vu.Series(label="measured twisting", stroke="#b30000", width=2, dash=(6, 4)))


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
        self.measurement = None             # a wilberviz.lab.Overlay, drawn over the live plots
        self._series = (controls.plot_motion.series, controls.plot_energy.series)
        self._overlaid = False

    def show(self, w: Worker, history: History, frame: Frame | None, initial: tuple[float, float] | None) -> None:
        """The status line and readout of worker ``w`` at the last ``frame`` shown, and the plots of
        ``history``; ``initial`` is (z, twist) at t = 0 of the run shown [m, rad], for the lumped
        model's response beside the FE model's."""
        c, s = self.controls, self.session
        I_zz = w.model.mass_properties.Theta[2, 2] if w.model is not None else None
        tune = s.statics.cached_tuning(s.params)
        lines = []
        lines.append(self.status(w))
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
        motion = (t, z_mm, twist_deg)
        if tune is not None:
            E_b, E_t = uncoupled_energies(z, twist, tune.k, tune.delta, T_trans, T_rot)
        else:                                    # until the stiffnesses are known: kinetic parts only
            E_b, E_t = T_trans, T_rot
        energy = (t,) + tuple(x * 1e3 for x in (E_b, E_t, T_trans, T_rot, dV))
        m = self.measurement
        if m is not None:
            # the measurement at the run's times; its energies as the run's, with the bob's vertical and
            # axial kinetic energy (the FE model's mass and I_zz) and the same stiffnesses
            zm, vzm, thm, vtm = m.at(t)
            mp = w.model.mass_properties if w.model is not None else None
            m_I = (mp.mass, mp.Theta[2, 2]) if mp else (0.0, 0.0)
            k_delta = (tune.k, tune.delta) if tune else (0.0, 0.0)
            Em_b, Em_t = uncoupled_energies_of_motion(zm, vzm, thm, vtm, *m_I, *k_delta)
            motion += (zm * 1e3, np.degrees(thm))
            energy += (Em_b * 1e3, Em_t * 1e3)
        self._plot(motion, energy, m is not None)
        L = s.statics.lumped(s.params)
        if L is not None and initial is not None:
            z_l, th_l = L.simulate(t, z0=initial[0], theta0=initial[1])
            c.plot_lumped.data = (t, z_mm, z_l * 1e3, twist_deg, np.degrees(th_l))

    def status(self, w: Worker) -> str:
        """The status line of worker ``w``: preparing, stopped, paused (with the time banked meanwhile), or
        the playing speed achieved beside the one asked and how much is computed ahead."""
        s = self.session
        ahead = s.buffered()
        if w.status == "preparing":
            return "**Preparing** the run (static equilibrium)..."
        if w.status == "failed":
            return f"**Stopped:** {w.error}"
        if not s.playing:
            return (f"**Paused:** {ahead:.1f} s computed ahead (the solver banks up to {s.ahead:.0f} s of playback "
                    f"while paused)")
        if w.status == "finished" and ahead == 0.0:
            return f"*the run ended at t = {s.t:.1f} s; press Restart*"
        achieved = s.achieved_rate()
        if achieved is None:
            return f"*playing at {s.rate:g}x; {ahead:.1f} s computed ahead*"
        line = f"*playing at {achieved:.2f}x"
        if achieved < 0.95 * s.rate:
            line += (f" of {s.rate:g}x asked: the solver computes {w.realtime_factor:.2f}x real time "
                     f"(pause to bank up to {s.ahead:.0f} s)")
        return line + f"; {ahead:.1f} s computed ahead*"

    def _plot(self, motion: tuple, energy: tuple, overlaid: bool) -> None:
        """Write the live plots; with a measurement their series carry its dashed curves (the series and
        the data change in one message, so that a tab never sees them of different lengths)."""
        c = self.controls
        with c.server.atomic():
            if overlaid != self._overlaid:
                extra = (MEASURED_MOTION, MEASURED_ENERGY) if overlaid else ((), ())
                c.plot_motion.series = self._series[0] + extra[0]
                c.plot_energy.series = self._series[1] + extra[1]
                self._overlaid = overlaid
            c.plot_motion.data = motion
            c.plot_energy.data = energy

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
