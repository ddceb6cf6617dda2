"""What the panel of ``wilberviz serve`` shows, from finished frames only.

:class:`Readouts` writes the status line, the live plots and the Normal-modes panel into the handles of
:class:`~wilberviz.controls.Controls`, from the run's :class:`~wilberviz.live.Timeline` around the
playback clock: the plots show the chosen window (``PLOT_WINDOWS``) up to the clock and, where it has
been computed, a fifth of the window beyond it, with a vertical line (the "playhead" series) at the
clock, so that they follow a scrubbed clock too; at most ``MAX_POINTS`` points per curve, every k-th
frame of the run (a sliding window keeps its points). Every quantity with physics in it comes from
``solver/``: the uncoupled bouncing and twisting energies and the potential energy above the
equilibrium from :mod:`wilberviz.solver.studies.analysis`, the lumped model, its response, its normal
modes' energies and the avoided crossing from :mod:`wilberviz.solver.studies.lumped` and
:mod:`~wilberviz.solver.studies.tune`, the coil clearance from :mod:`~wilberviz.solver.studies.clearance`
(computed by the physics thread). Here they are only converted to the panel's units (mm, deg, mJ).
"""

from __future__ import annotations

import math

import numpy as np
import viser.uplot as vu

from wilberviz.solver.pendulum.model import ALPHA, Z
from wilberviz.solver.studies.analysis import potential_above, uncoupled_energies, uncoupled_energies_of_motion
from wilberviz.solver.studies.lumped import AvoidedCrossing, avoided_crossing
from wilberviz.solver.studies.simulation import Frame
from wilberviz.solver.studies.tune import modal_energies

from .controls import Controls, phase_scales
from .live import INTERPENETRATION, LiveSession, Worker

PLOT_WINDOWS = (20.0, 60.0, 120.0)     # [s] of simulated time in the live plots (the Plot window dropdown)
AHEAD_FRACTION = 0.2        # of the window shown beyond the clock, where computed
MAX_POINTS = 600            # per curve and plot update
CROSSING_STEP = 0.25        # [mm] grid of the avoided-crossing plot
# a loaded measurement (wilberviz.lab.Overlay) over the live plots: dashed, in the colours of the run's curves
MEASURED_MOTION = (vu.Series(label="measured displacement [mm]", stroke="#1f77b4", width=1.5, dash=(6, 4)),
                   vu.Series(label="measured twist [deg]", stroke="#d62728", width=1.5, dash=(6, 4)))
MEASURED_ENERGY = (vu.Series(label="measured bouncing", stroke="#0b3d91", width=2, dash=(6, 4)),
                   vu.Series(label="measured twisting", stroke="#b30000", width=2, dash=(6, 4)))


def with_cursor(t: np.ndarray, columns: tuple, t_now: float) -> tuple:
    """(x, columns..., cursor): the times with ``t_now`` inserted twice and each column interpolated
    there, and the cursor series, 0 before the second copy and 1 from it on: drawn on a fixed scale
    whose range lies between 0 and 1, only its jump shows, a vertical line at ``t_now``."""
    k = int(np.searchsorted(t, t_now, "left"))
    x = np.concatenate([t[:k], [t_now, t_now], t[k:]])
    out = [np.concatenate([c[:k], [v, v], c[k:]]) for c in columns for v in (float(np.interp(t_now, t, c)),)]
    cursor = np.concatenate([np.zeros(k + 1), np.ones(len(t) - k + 1)])
    return (x, *out, cursor)


def nice_range(extent: float) -> float:
    """The smallest of 1, 2, 5 times a power of ten above ``extent`` (> 0)."""
    e = max(extent, 1e-9)
    p = 10 ** math.floor(math.log10(e))
    return next(m * p for m in (1, 2, 5, 10) if m * p > e)


class Readouts:
    """Writes the readouts and plots of ``controls`` for the pendulum of ``session``."""

    def __init__(self, controls: Controls, session: LiveSession):
        self.controls, self.session = controls, session
        self._crossing: tuple[np.ndarray, AvoidedCrossing] | None = None
        self.measurement = None             # a wilberviz.lab.Overlay, drawn over the live plots
        self._series = (controls.plot_motion.series, controls.plot_energy.series)
        self._overlaid = False
        self._phase_range: tuple[int, float, float] | None = None     # (generation, z [mm], twist [deg]) drawn
        self._y_ranges: dict[int, float] = {}       # id of a displacement plot -> R of its y range [-R, R]

    def window(self) -> float:
        """The plots' window [s] (the Plot window dropdown)."""
        return float(self.controls.gui_window.value.split()[0])

    def show(self, w: Worker, frame: Frame | None, initial: tuple[float, float] | None) -> None:
        """The status line and readout of worker ``w`` at the last ``frame`` shown, the timeline's time
        field, and the plots around the clock; ``initial`` is (z, twist) at t = 0 of the run shown [m,
        rad], for the lumped model's response beside the FE model's."""
        c, s = self.controls, self.session
        I_zz = w.model.mass_properties.Theta[2, 2] if w.model is not None else None
        tune = s.statics.cached_tuning(s.params)
        tl = w.timeline
        lines = [self.status(w)]
        if frame is not None and w.status != "preparing":
            lines.append(f"t = {frame.t:6.2f} s &nbsp; displacement = {(frame.bob[Z] - w.z_eq) * 1e3:+7.1f} mm &nbsp; "
                         f"twist = {math.degrees(frame.bob[ALPHA] - w.alpha_eq):+7.1f} deg")
            k = tl.nearest(frame.t)
            gap = tl.clearance(k)[0] if k is not None else math.nan
            if gap < -INTERPENETRATION:
                lines.append(f"**Coils pass through each other** (red): their centrelines are "
                             f"{(gap + s.params.spring.wire_diameter) * 1e3:.2f} mm apart, the wire is "
                             f"{s.params.spring.wire_diameter * 1e3:g} mm thick. The model has no contact between "
                             "coils: a real spring's coils would touch here.")
        tuned = (f"{tune.inertia_zz:.4e} kg m^2 (e = {tune.eccentricity * 1e3:.2f} mm)"
                 if tune and tune.eccentricity else "computing...")
        lines.append(f"e = {s.params.bob.eccentricity * 1e3:.2f} mm &nbsp; I_zz = "
                     + (f"{I_zz:.4e}" if I_zz is not None else "...") + f" kg m^2 &nbsp; tuning I_zz = {tuned}")
        c.gui_readout.content = "\n\n".join(lines)

        span = tl.span()
        if span is None:
            return
        gen, t_now = s.clock()
        if gen != w.generation:
            return
        if frame is not None and frame.t <= t_now:
            t_now = frame.t                      # the playhead: the frame shown (the clock runs between frames)
        c.show_timeline(span, t_now, tl.has_start)
        W = self.window()
        hi = min(span[1], t_now + AHEAD_FRACTION * W)
        lo = max(span[0], hi - W)
        stride = max(1, math.ceil((hi - lo) / s.live.frame_interval / MAX_POINTS))
        cols = tl.columns(lo, hi, stride)
        t = cols["t"]
        if len(t) < 2:
            return
        z, twist = cols["bob"][:, Z] - w.z_eq, cols["bob"][:, ALPHA] - w.alpha_eq
        E = cols["energies"]
        T_trans, T_rot = E["E_kin_trans"], E["E_kin_rot"]
        dV = potential_above(E, w.E_eq) if w.E_eq else np.zeros_like(t)
        z_mm, twist_deg = z * 1e3, np.degrees(twist)
        if tune is not None:
            E_b, E_t = uncoupled_energies(z, twist, tune.k, tune.delta, T_trans, T_rot)
        else:                                    # until the stiffnesses are known: kinetic parts only
            E_b, E_t = T_trans, T_rot
        motion = with_cursor(t, (z_mm, twist_deg), t_now)
        energy = with_cursor(t, tuple(x * 1e3 for x in (E_b, E_t, T_trans, T_rot, dV)), t_now)
        x = motion[0]
        m = self.measurement
        if m is not None:
            # the measurement at the run's times; its energies as the run's, with the bob's vertical and
            # axial kinetic energy (the FE model's mass and I_zz) and the same stiffnesses
            zm, vzm, thm, vtm = m.at(x)
            mp = w.model.mass_properties if w.model is not None else None
            m_I = (mp.mass, mp.Theta[2, 2]) if mp else (0.0, 0.0)
            k_delta = (tune.k, tune.delta) if tune else (0.0, 0.0)
            Em_b, Em_t = uncoupled_energies_of_motion(zm, vzm, thm, vtm, *m_I, *k_delta)
            motion += (zm * 1e3, np.degrees(thm))
            energy += (Em_b * 1e3, Em_t * 1e3)
        self._plot(motion, energy, m is not None)
        L = s.statics.lumped(s.params)
        if L is not None and initial is not None:
            z_l, th_l = L.simulate(x, z0=initial[0], theta0=initial[1])
            lumped = (x, motion[1], motion[2], z_l * 1e3, np.degrees(th_l), motion[3])
            with c.server.atomic():
                self._symmetric_y(c.plot_lumped, lumped[1:5])
                c.plot_lumped.data = lumped
        if c.plot_phase is not None:
            self._phase_and_modes(w, tl, t_now, W, L)

    def _phase_and_modes(self, w: Worker, tl, t_now: float, W: float, L) -> None:
        """The z-theta figure of the window up to the clock (every frame), and the lumped model's
        normal-mode energies over the window, from the motion's rates by central differences."""
        c = self.controls
        lo = max(tl.span()[0], t_now - W)
        cols = tl.columns(lo, t_now)
        t = cols["t"]
        if len(t) < 3:
            return
        z, th = cols["bob"][:, Z] - w.z_eq, cols["bob"][:, ALPHA] - w.alpha_eq
        keep = slice(None, None, max(1, math.ceil(len(t) / MAX_POINTS)))
        z_mm, th_deg = z[keep] * 1e3, np.degrees(th[keep])
        # both axes fixed by the server (uPlot draws an unsorted x only within a fixed range; see
        # controls.phase_plot): a nice range above the extent, changed when outgrown or far too big
        rz, rt = nice_range(1.05 * float(np.abs(z_mm).max())), nice_range(1.05 * float(np.abs(th_deg).max()))
        old = self._phase_range
        if old is None or old[0] != w.generation or rz > old[1] or rt > old[2] or rz < old[1] / 4 or rt < old[2] / 4:
            if old is not None and old[0] == w.generation:
                rz, rt = max(rz, old[1]), max(rt, old[2])
            self._phase_range = (w.generation, rz, rt)
            c.plot_phase.scales = phase_scales(rz, rt)
        c.plot_phase.data = (z_mm, th_deg)
        if L is None:
            return
        E = modal_energies(L, z, th, np.gradient(z, t), np.gradient(th, t))
        c.plot_modes.data = with_cursor(t[keep], (E[0][keep] * 1e3, E[1][keep] * 1e3), t_now)

    def status(self, w: Worker) -> str:
        """The status line of worker ``w``: preparing, stopped, paused (with the time banked meanwhile), or
        the playing speed achieved beside the one asked and how much is computed ahead."""
        s = self.session
        ahead = s.buffered()
        cached = (f" (the first {w.cached_seconds:.0f} s from the run cache)" if w.source == "cache" else "")
        if w.status == "preparing":
            return "**Preparing** the run (static equilibrium)..."
        if w.status == "failed":
            return f"**Stopped:** {w.error}"
        if not s.playing:
            return (f"**Paused:** {ahead:.1f} s computed ahead{cached} (the solver banks up to {s.ahead:.0f} s of "
                    "playback while paused)")
        if w.status == "finished" and ahead == 0.0:
            return f"*the run ended at t = {s.t:.1f} s; press Restart*"
        achieved = s.achieved_rate()
        if achieved is None:
            return f"*playing at {s.rate:g}x; {ahead:.1f} s computed ahead{cached}*"
        line = f"*playing at {achieved:.2f}x"
        if achieved < 0.95 * s.rate:
            line += (f" of {s.rate:g}x asked: the solver computes {w.realtime_factor:.2f}x real time "
                     f"(pause to bank up to {s.ahead:.0f} s)")
        return line + f"; {ahead:.1f} s computed ahead{cached}*"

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
            self._symmetric_y(c.plot_motion, motion[1:3] + motion[4:])
            c.plot_motion.data = motion
            c.plot_energy.data = energy

    def _symmetric_y(self, plot, columns) -> None:
        """A displacement plot's y range: [-R, R] with R the least of 1, 2, 5 times a power of ten above
        its curves (mm and deg), so that 0 and +-R are ticks (auto-scaled, a small swing showed one tick:
        "0"). The scales are sent only when R changes."""
        extent = max((float(np.max(np.abs(col))) for col in columns if len(col)), default=0.0)
        R = nice_range(1.02 * extent) if extent > 0 else 1.0
        if self._y_ranges.get(id(plot)) != R:
            self._y_ranges[id(plot)] = R
            plot.scales = {**plot.scales, "y": vu.Scale(auto=False, range=(-R, R))}

    def show_modes(self) -> None:
        """The Normal-modes panel: the avoided crossing over the screw (computed once) and the lumped
        model at the current nuts. Nothing before the tuning (and so the lumped model) is known."""
        c, p = self.controls, self.session.params
        L = self.session.statics.lumped(p)
        if L is None:
            return
        if self._crossing is None:
            lo, hi = c.e_field.grid_range()                 # the slider's (the screw's on its grid)
            es = np.arange(lo, hi + 1e-9, CROSSING_STEP)     # [mm]
            self._crossing = (es, avoided_crossing(L, p.bob, es * 1e-3))
        es, x = self._crossing
        e_now = p.bob.eccentricity * 1e3
        # the current e a vertical line: the playhead's series, its jump at e (readouts.with_cursor)
        c.plot_crossing.data = with_cursor(es, (x.lower, x.upper, x.bounce, x.twist), e_now)
        fl, fh = L.frequencies
        gap = x.upper - x.lower
        diff = x.bounce - x.twist                       # the dashed lines cross where it changes sign
        k = int(np.argmax(np.sign(diff[1:]) != np.sign(diff[:-1]))) if np.any(np.sign(diff) != np.sign(diff[0])) \
            else None
        crossing = (es[k] + (es[k + 1] - es[k]) * diff[k] / (diff[k] - diff[k + 1])) if k is not None else None
        tune = self.session.statics.cached_tuning(p)
        lines = [f"**Now** (the vertical line): e = {e_now:.2f} mm, {fl:.4f} and {fh:.4f} Hz (the normal modes)."]
        lines.append(f"**Closest approach** of the two normal frequencies (solid; they never cross): "
                     f"{gap.min():.4f} Hz apart at e = {x.closest_approach * 1e3:.2f} mm (on this plot's "
                     f"{CROSSING_STEP:g} mm grid).")
        if crossing is not None:
            lines.append(f"**Equal uncoupled frequencies** (the dashed lines, bouncing alone and twisting alone, "
                         f"cross) at e = {crossing:.2f} mm, with a third of the wire's mass and inertia in m and I_zz.")
        if tune is not None and tune.eccentricity is not None:
            lines.append(f"**Tune nuts** sets e = {tune.eccentricity * 1e3:.2f} mm: equal uncoupled frequencies for "
                         f"the bob alone (I_zz = delta m / k); the gap there is "
                         f"{float(np.interp(tune.eccentricity * 1e3, es, gap)):.4f} Hz.")
        lines.append("The closest approach lies a little beyond the crossing: the gap is nearly flat there, and its "
                     "coupling term, 4 K_z_theta^2 / (m I_zz), shrinks as the nuts move out (I_zz grows).")
        c.gui_crossing_now.content = "\n\n".join(lines)
        c.gui_modes_info.content = (
            f"Lumped model at e = {p.bob.eccentricity * 1e3:.2f} mm: modes {fl:.4f} and {fh:.4f} Hz, beat "
            f"{L.beat_period:.1f} s, at most {100 * L.exchange_fraction:.0f} % of the energy moves into twisting. "
            "A launched mode bounces and twists without exchanging energy.")
