"""``wilberviz fit``: a measured pendulum beside the model, for a lab course.

Reads a measured series - z and theta from a CSV file (``--columns``), or a phone's vertical
acceleration and rotation rate from a phyphox export (``--phyphox``: one CSV, or the directory or
.zip of phyphox's "export all", with ``Accelerometer.csv`` or ``Linear Accelerometer.csv`` and
``Gyroscope.csv``) - identifies the lumped model (:mod:`wilberviz.solver.studies.identification`) and
prints it; with ``--config`` the FE model of the user's spring and bob stands beside it and the
eccentricity that would tune their pendulum is named; with ``--out DIR`` it draws ``DIR/fit.png``
(the measurement, the identified lumped model, an FE run started from the measurement's release,
the energy exchange and the residuals) and writes ``DIR/fit.json``.

Bad data is a one-line error (:class:`DataError`): a missing column, a time that does not increase,
NaN rows (how many, on which lines), a series shorter than one beat, wrong units.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import typer

from wilberviz.solver.pendulum.bob import eccentricity_for_inertia, mass_properties
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.identification import (
    Identification,
    IdentificationError,
    ModalFit,
    Series,
    fit_modes,
    identify,
    measured_motion,
    release_state,
)
from wilberviz.solver.studies.lumped import spring_share

POSITION_COLUMNS = ("t", "z", "theta")
# phyphox's column names (its accelerometer with or without g, its gyroscope), matched case-insensitively
PHYPHOX_TIME = re.compile(r"^time\b", re.I)
PHYPHOX_ACCELERATION = re.compile(r"^(linear )?acceleration z\b", re.I)
PHYPHOX_GYROSCOPE = re.compile(r"^gyroscope z\b", re.I)
FIGURE = "wilberviz fit --out draws fit.png"      # what needs matplotlib (wilberviz/plots.py)
FE_DT = 2.5e-3                 # [s] the FE run's step: the app's live step (README, "The app")


class DataError(ValueError):
    """A measured file that cannot be used; the message is one line."""


# -- reading ---------------------------------------------------------------------------------------

@dataclass
class Table:
    """One CSV table: its name (for messages), column names, its rows (floats, NaN where empty,
    :class:`_NotANumber` where not a number: an error only if the column is used) and the file line of
    each row."""

    name: str
    columns: list[str]
    rows: list
    lines: np.ndarray

    def find(self, wanted: str | re.Pattern) -> int | None:
        """The index of the column named ``wanted`` (exactly, then case-insensitively) or matching it."""
        if isinstance(wanted, re.Pattern):
            hits = [i for i, c in enumerate(self.columns) if wanted.search(c)]
            return hits[0] if hits else None
        for same in (lambda c: c == wanted, lambda c: c.lower() == wanted.lower()):
            hits = [i for i, c in enumerate(self.columns) if same(c)]
            if hits:
                return hits[0]
        return None


def parse_table(text: str, name: str) -> Table:
    """A CSV table from ``text``: comment lines (#) skipped, the first other line the header; the
    delimiter comma, tab or semicolon (then with a decimal comma, as phyphox writes it)."""
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if start is None:
        raise DataError(f"{name}: no header line (the file is empty)")
    header = lines[start]
    delimiter = "\t" if "\t" in header else ";" if ";" in header else ","
    decimal_comma = delimiter == ";"
    rows = list(csv.reader(io.StringIO("\n".join(lines[start:])), delimiter=delimiter))
    columns = [c.strip() for c in rows[0]]
    values, numbers = [], []
    for k, row in enumerate(rows[1:], start=start + 2):
        if not any(cell.strip() for cell in row):
            continue
        out = []
        for j in range(len(columns)):
            cell = row[j].strip() if j < len(row) else ""
            if decimal_comma:
                cell = cell.replace(",", ".")
            if cell == "" or cell.lower() in ("nan", "na", "null"):
                out.append(math.nan)
                continue
            try:
                out.append(float(cell))
            except ValueError:
                out.append(_NotANumber(cell))
        values.append(out)
        numbers.append(k)
    return Table(name, columns, values, np.array(numbers, dtype=int))


class _NotANumber(str):
    """A cell that is not a number (reported only if its column is used)."""


def _column(table: Table, j: int) -> np.ndarray:
    col = [row[j] for row in table.rows]
    for line, v in zip(table.lines, col):
        if isinstance(v, _NotANumber):
            raise DataError(f"{table.name}, line {line}, column {table.columns[j]!r}: {str(v)!r} is not a number")
    return np.array(col, dtype=float)


def _ranges(lines: np.ndarray, at_most: int = 4) -> str:
    """'12-14, 40' for the sorted line numbers ``lines`` (the first ``at_most`` runs, then '...')."""
    runs, start = [], None
    for i, v in enumerate(lines):
        if start is None:
            start = v
        if i + 1 == len(lines) or lines[i + 1] != v + 1:
            runs.append(f"{start}" if start == v else f"{start}-{v}")
            start = None
    return ", ".join(runs[:at_most]) + (", ..." if len(runs) > at_most else "")


def _checked(table: Table, idx: list[int]) -> tuple[np.ndarray, ...]:
    """The columns ``idx`` (the first is time) of ``table``, with NaN rows and a time that does not
    increase reported as one-line :class:`DataError`."""
    cols = [_column(table, j) for j in idx]
    names = [table.columns[j] for j in idx]
    if len(cols[0]) == 0:
        raise DataError(f"{table.name}: no data rows")
    bad = np.zeros(len(cols[0]), dtype=bool)
    for c in cols:
        bad |= ~np.isfinite(c)
    if bad.any():
        which = [n for n, c in zip(names, cols) if (~np.isfinite(c)).any()]
        n = int(bad.sum())
        raise DataError(f"{table.name}: {n} row{'s' if n > 1 else ''} with missing or NaN values in "
                        f"{', '.join(repr(w) for w in which)}, on line{'s' if n > 1 else ''} "
                        f"{_ranges(table.lines[bad])} (of {len(bad)} rows): remove or fill them")
    t = cols[0]
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = int(back[0]) + 1
        raise DataError(f"{table.name}, line {table.lines[i]}: time {names[0]!r} does not increase "
                        f"({t[i]:g} s after {t[i - 1]:g} s on line {table.lines[i - 1]})")
    return tuple(cols)


def _missing(table: Table, wanted, hint: str) -> DataError:
    shown = ", ".join(repr(c) for c in table.columns[:12]) + (", ..." if len(table.columns) > 12 else "")
    what = wanted.pattern if isinstance(wanted, re.Pattern) else repr(wanted)
    return DataError(f"{table.name}: no column {what} (columns: {shown}); {hint}")


def read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot be read as text ({exc})") from None


def read_positions(path: Path, columns: tuple[str, str, str] = POSITION_COLUMNS) -> Series:
    """z [m] and theta [rad] against t [s] from the CSV file ``path``, columns named ``columns``."""
    return positions_of(parse_table(read_text(path), str(path)), columns)


def positions_of(table: Table, columns: tuple[str, str, str] = POSITION_COLUMNS,
                 hint: str = "name the time, z and theta columns with --columns T,Z,THETA") -> Series:
    """z [m] and theta [rad] against t [s] from ``table``, columns named ``columns`` (else ``hint``)."""
    idx = []
    for c in columns:
        j = table.find(c)
        if j is None:
            raise _missing(table, c, hint)
        idx.append(j)
    t, z, theta = _checked(table, idx)
    return Series(t, z, theta)


def _zip_tables(data, name: str) -> list[Table]:
    """The CSV tables in the .zip ``data`` (a path or a file-like object)."""
    try:
        with zipfile.ZipFile(data) as zf:
            return [parse_table(zf.read(n).decode("utf-8-sig"), f"{name}:{n}")
                    for n in sorted(zf.namelist()) if n.lower().endswith(".csv")]
    except (zipfile.BadZipFile, OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{name}: cannot be read as a .zip of CSV files ({exc})") from None


def _tables(path: Path) -> list[Table]:
    """The CSV tables of a phyphox export: a file, a directory or a .zip of files."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".csv")
        return [parse_table(read_text(p), str(p)) for p in files]
    if path.suffix.lower() == ".zip":
        return _zip_tables(path, str(path))
    return [parse_table(read_text(path), str(path))]


def read_phyphox(path: Path, columns: tuple[str, str, str] | None = None) -> Series:
    """The vertical acceleration [m/s^2] and the rotation rate about the spring axis [rad/s] against
    time [s] from a phyphox export (module docstring); ``columns`` names (time, acceleration, rate) if
    not phyphox's own (:func:`phyphox_of`)."""
    if not path.exists():
        raise DataError(f"{path}: no such file or directory")
    return phyphox_of(_tables(path), str(path), columns)


def phyphox_of(tables: list[Table], name: str, columns: tuple[str, str, str] | None = None,
               hint: str = "name other columns with --columns T,A,W") -> Series:
    """The vertical acceleration and the rotation rate from the ``tables`` of a phyphox export. The
    phone lies flat on the bob: its z axis is the spring's. Where the two sensors have their own time
    axes, both are interpolated linearly onto one uniform axis at the slower sensor's step, over the
    time both cover."""
    if not tables:
        raise DataError(f"{name}: no CSV files in it")
    time_key, acc_key, rate_key = columns or (PHYPHOX_TIME, PHYPHOX_ACCELERATION, PHYPHOX_GYROSCOPE)
    found = {}
    for role, key in (("acceleration", acc_key), ("rate", rate_key)):
        for table in tables:
            j = table.find(key)
            if j is not None:
                tj = table.find(time_key)
                if tj is None:
                    raise _missing(table, time_key, hint)
                found[role] = _checked(table, [tj, j])
                break
        else:
            what = ("a phyphox export has 'Acceleration z (m/s^2)' (Accelerometer.csv) and 'Gyroscope z (rad/s)' "
                    f"(Gyroscope.csv); {hint}")
            everything = Table(name, sum((t.columns for t in tables), []), [], np.empty(0, dtype=int))
            raise _missing(tables[0] if len(tables) == 1 else everything, key, what)
    (ta, a), (tw, w) = found["acceleration"], found["rate"]
    if len(ta) == len(tw) and np.array_equal(ta, tw):
        return Series(ta, a, w, rates=True)
    lo, hi = max(ta[0], tw[0]), min(ta[-1], tw[-1])
    if not hi > lo:
        raise DataError(f"{name}: the accelerometer ({ta[0]:g} to {ta[-1]:g} s) and the gyroscope "
                        f"({tw[0]:g} to {tw[-1]:g} s) do not overlap in time")
    h = max(float(np.median(np.diff(ta))), float(np.median(np.diff(tw))))
    grid = lo + h * np.arange(int(math.floor((hi - lo) / h + 1e-9)) + 1)
    return Series(grid, np.interp(grid, ta, a), np.interp(grid, tw, w), rates=True)


def read_series(path: Path, columns: str | None, phyphox: bool) -> Series:
    """:func:`read_positions` or :func:`read_phyphox`, ``columns`` as given on the command line."""
    names = None
    if columns is not None:
        names = tuple(c.strip() for c in columns.split(","))
        if len(names) != 3 or not all(names):
            raise DataError(f"--columns {columns!r}: expected three column names, e.g. t,z,theta")
    if phyphox:
        return read_phyphox(path, names)
    if path.is_dir():
        raise DataError(f"{path} is a directory: a phyphox export? then add --phyphox")
    return read_positions(path, names or POSITION_COLUMNS)


UPLOAD_HINT = "the app reads the columns t, z, theta, or phyphox's acceleration z and gyroscope z"


def series_from_upload(name: str, content: bytes) -> Series:
    """The series in an uploaded file (the app's upload control): a .zip of phyphox's export, or one
    CSV holding phyphox's acceleration and gyroscope columns, or else t, z, theta columns."""
    if name.lower().endswith(".zip"):
        return phyphox_of(_zip_tables(io.BytesIO(content), name), name, hint=UPLOAD_HINT)
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataError(f"{name}: not a text (CSV) file") from None
    table = parse_table(text, name)
    if table.find(PHYPHOX_ACCELERATION) is not None or table.find(PHYPHOX_GYROSCOPE) is not None:
        return phyphox_of([table], name, hint=UPLOAD_HINT)
    return positions_of(table, hint=UPLOAD_HINT)


@dataclass
class Overlay:
    """A measurement on the time axis of a run started at rest from its release
    (:func:`~wilberviz.solver.studies.identification.release_state`): ``t`` [s] is 0 at the release;
    z, theta [m, rad] about the equilibrium and their rates (drift removed,
    :func:`~wilberviz.solver.studies.identification.measured_motion`). The app draws it over its live
    plots (``wilberviz serve``)."""

    name: str
    t: np.ndarray
    z: np.ndarray
    zdot: np.ndarray
    theta: np.ndarray
    thetadot: np.ndarray
    release_time: float        # [s] in the file
    displacement: float        # [m] pulled down at the release
    twist: float               # [rad] turned at the release
    kinetic_share: float       # of the energy at the release (0: at rest)
    fit: ModalFit

    def at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(z, z', theta, theta') at the run times ``t``, 0 outside the measurement."""
        return tuple(np.interp(t, self.t, x, left=0.0, right=0.0) for x in (self.z, self.zdot, self.theta,
                                                                           self.thetadot))

    def summary(self) -> str:
        f, sf = self.fit.frequencies, self.fit.frequency_sigmas
        return (f"**{self.name}**: {pm(f[0], sf[0], 'Hz')} and {pm(f[1], sf[1], 'Hz')}, beat "
                f"{pm(self.fit.beat_period, self.fit.beat_period_sigma, 's')}; released at t = "
                f"{self.release_time:.2f} s of the file, {self.displacement * 1e3:.1f} mm down, twist "
                f"{math.degrees(self.twist):.1f} deg. Drawn dashed over the live plots for "
                f"{self.t[-1]:.1f} s of the run.")


def overlay_from_upload(name: str, content: bytes) -> Overlay:
    """:class:`Overlay` of an uploaded file; :class:`DataError` or
    :class:`~wilberviz.solver.studies.identification.IdentificationError` (one line) if it cannot be used."""
    fit = fit_modes(series_from_upload(name, content))
    t_s, z_s, th_s, kinetic = release_state(fit)
    mm = measured_motion(fit)
    return Overlay(name, mm["t"] - t_s, mm["z"], mm["zdot"], mm["theta"], mm["thetadot"], t_s, -z_s, th_s,
                   kinetic, fit)


# -- the user's pendulum ---------------------------------------------------------------------------

@dataclass
class Pendulum:
    """What is known of the user's pendulum: the effective mass and inertia of the lumped model
    (the bob's plus a third of the spring's, docs/model.md#lumped-model), where they came from, and
    the spring's share that the bob's inertia does not hold."""

    mass: float | None              # effective [kg]
    inertia: float | None           # effective [kg m^2]
    mass_source: str                # in words, for the table
    inertia_source: str
    spring_mass: float              # [kg]
    spring_inertia: float           # a third of m_spring R^2 [kg m^2]
    mass_from: str | None = None    # "--mass", "config" or None (unknown)
    inertia_from: str = "mode shapes"   # "--inertia", "config" or "mode shapes"


def pendulum_of(params: Parameters, config_given: bool, mass: float | None, inertia: float | None) -> Pendulum:
    """The effective m and I: the bob's from ``--mass``/``--inertia``, else from the config's bob
    (with ``--config``), else m unknown and I from the mode shapes; plus a third of the spring's mass
    and of its axial inertia m_spring R^2 (the config's spring, the paper's without ``--config``)."""
    sp = params.spring
    m_s = sp.mass
    m_third, I_s = spring_share(m_s, sp.coil_radius)
    spring = "the config's" if config_given else "the paper's; --config for yours"
    mp = mass_properties(params.bob)
    if mass is not None:
        m, m_src = mass + m_third, f"--mass plus a third of the spring's {m_s * 1e3:.2f} g ({spring})"
    elif config_given:
        m, m_src = mp.mass + m_third, f"the config's bob plus a third of its spring's {m_s * 1e3:.2f} g"
    else:
        m, m_src = None, "unknown: give --mass KG (the bob's) or --config FILE for the stiffnesses"
    if inertia is not None:
        I, I_src = inertia + I_s, "--inertia plus the spring's third"
    elif config_given:
        I, I_src = (mp.Theta[2, 2] + I_s,
                    f"the config's bob at e = {params.bob.eccentricity * 1e3:g} mm plus the spring's third")
    else:
        I, I_src = None, "from the mode shapes (their M-orthogonality, m + I r- r+ = 0)"
    m_from = "--mass" if mass is not None else "config" if config_given else None
    I_from = "--inertia" if inertia is not None else "config" if config_given else "mode shapes"
    return Pendulum(m, I, m_src, I_src, m_s, I_s, m_from, I_from)


@dataclass
class ModelSide:
    """The FE model of the config's pendulum: its lumped model (tangent stiffnesses, effective m and
    I) and the eccentricity of its own tuning."""

    lumped: object
    tuning_eccentricity: float | None     # [m]
    tuning_inertia: float                 # [kg m^2] the bob's


def model_side(params: Parameters) -> ModelSide:
    from wilberviz.solver.pendulum.model import Pendulum as FE
    from wilberviz.solver.pendulum.model import tuning
    from wilberviz.solver.studies.lumped import identify as lumped_of
    from wilberviz.solver.studies.tune import linear_estimate

    model = FE(params)
    eq = model.static_equilibrium()
    L = lumped_of(model, tuning(model, eq))
    I_bob = L.tuning_inertia - (L.I - model.mass_properties.Theta[2, 2])
    return ModelSide(L, linear_estimate(model, L), I_bob)


@dataclass
class Result:
    """Everything ``wilberviz fit`` reports."""

    series: Series
    source: str
    fit: ModalFit
    ident: Identification
    pendulum: Pendulum
    params: Parameters
    config_given: bool
    model: ModelSide | None
    tuning_eccentricity: float | None = None       # [m] for the identified stiffnesses, on the config's screw
    tuning_eccentricity_sigma: float | None = None

    @property
    def bob_tuning_inertia(self) -> float:
        """The bob's axial inertia that tunes the identified pendulum: delta m / k less the spring's third."""
        return self.ident.tuning_inertia - self.pendulum.spring_inertia

    def to_json(self) -> dict:
        out = self.ident.to_json()
        known = self.ident.mass is not None
        out["tuning_inertia_kgm2"] = self.bob_tuning_inertia if known else None
        out["tuning_inertia_kgm2_uncertainty"] = self.ident.tuning_inertia_sigma if known else None
        out["mass_from"], out["inertia_from"] = self.pendulum.mass_from, self.pendulum.inertia_from
        out["spring_mass_kg"] = self.pendulum.spring_mass
        out["rates"] = self.series.rates
        if self.config_given:
            out["eccentricity_mm"] = self.params.bob.eccentricity * 1e3
            e, s = self.tuning_eccentricity, self.tuning_eccentricity_sigma
            out["tuning_eccentricity_mm"] = None if e is None else e * 1e3
            out["tuning_eccentricity_mm_uncertainty"] = None if s is None else s * 1e3
        if self.model is not None:
            L = self.model.lumped
            f = L.frequencies
            e = self.model.tuning_eccentricity
            out["model"] = {"frequency_low_hz": f[0], "frequency_high_hz": f[1], "beat_period_s": L.beat_period,
                            "axial_stiffness_N_per_m": L.k, "torsional_stiffness_Nm_per_rad": L.delta,
                            "coupling_N": L.coupling, "tuning_inertia_kgm2": self.model.tuning_inertia,
                            "tuning_eccentricity_mm": None if e is None else e * 1e3,
                            "exchange_fraction": L.exchange_fraction}
        return out


def analyse(series: Series, source: str, params: Parameters, config_given: bool, mass: float | None,
            inertia: float | None, with_model: bool = True) -> Result:
    """Fit, identify and (with a config) compare: the whole of ``wilberviz fit`` but its output."""
    fit = fit_modes(series)
    pend = pendulum_of(params, config_given, mass, inertia)
    ident = identify(fit, pend.mass, pend.inertia)
    model = model_side(params) if (config_given and with_model) else None
    res = Result(series, source, fit, ident, pend, params, config_given, model)
    if config_given and pend.mass is not None:
        I, s = res.bob_tuning_inertia, ident.tuning_inertia_sigma
        res.tuning_eccentricity = eccentricity_for_inertia(params.bob, I)
        lo, hi = eccentricity_for_inertia(params.bob, I - s), eccentricity_for_inertia(params.bob, I + s)
        if res.tuning_eccentricity is not None and lo is not None and hi is not None:
            res.tuning_eccentricity_sigma = 0.5 * (hi - lo)
    return res


# -- the table -------------------------------------------------------------------------------------

def pm(value: float | None, sigma: float | None, unit: str, scale: float = 1.0) -> str:
    """'value +- sigma unit', sigma to two significant digits and value to the same place; small or
    large values as '(value +- sigma)e-3 unit'.

    >>> pm(0.0050762, 1.6e-5, "N m/rad"), pm(16.2335, 0.0022, "N/m"), pm(1.0299688, None, "Hz")
    ('(5.076 +- 0.016)e-3 N m/rad', '16.2335 +- 0.0022 N/m', '1.0300 Hz')
    """
    if value is None:
        return "-"
    v = value * scale
    s = None if sigma is None or not math.isfinite(sigma) or sigma <= 0 else sigma * scale
    exp = 0 if v == 0 or 1e-2 <= abs(v) < 1e5 else 3 * int(math.floor(math.log10(abs(v)) / 3))
    v, s = v / 10**exp, None if s is None else s / 10**exp
    if s is None:
        text = f"{v:#.5g}".rstrip(".")
    else:
        digits = max(0, 1 - int(math.floor(math.log10(s))))
        text = f"{v:.{digits}f} +- {s:.{digits}f}"
    if exp:
        text = f"({text})e{exp}" if s is not None else f"{text}e{exp}"
    return f"{text} {unit}".rstrip()


def table(res: Result) -> str:
    """The human-readable report."""
    ident, fit, pend = res.ident, res.fit, res.pendulum
    s = res.series
    f, sf = fit.frequencies, fit.frequency_sigmas
    known = ident.mass is not None
    L = res.model.lumped if res.model is not None else None
    kinds = "vertical acceleration and rotation rate" if s.rates else "z and theta"
    rows = [f"wilberviz fit: {res.source} - {len(s.t)} samples over {s.duration:.2f} s "
            f"({1 / s.dt:.4g} Hz), {kinds}"]
    rows.append((f"  {'':26s}{'measured (identified)':38s}" + ("model (--config)" if L is not None else "")).rstrip())

    def row(name, measured, model=None, unit=""):
        if model is not None and not isinstance(model, str):
            model = pm(model, None, unit)
        rows.append(f"  {name:26s}{measured:38s}{model or ''}".rstrip())

    row("frequency f-", pm(f[0], sf[0], "Hz"), L and L.frequencies[0], "Hz")
    row("frequency f+", pm(f[1], sf[1], "Hz"), L and L.frequencies[1], "Hz")
    row("beat period", pm(fit.beat_period, fit.beat_period_sigma, "s"), L and L.beat_period, "s")
    row("energy exchanged", f"{100 * ident.lumped.exchange_fraction:.1f} %", L and f"{100 * L.exchange_fraction:.1f} %")
    if known:
        row("axial stiffness k", pm(ident.k, ident.sigma("k"), "N/m"), L and L.k, "N/m")
        row("torsional stiffness delta", pm(ident.delta, ident.sigma("delta"), "N m/rad"), L and L.delta, "N m/rad")
        row("coupling K", pm(ident.coupling, ident.sigma("coupling"), "N"), L and L.coupling, "N")
        row("mass m (effective)", pm(ident.mass, None, "kg"), L and L.m, "kg")
        row("inertia I (effective)", pm(ident.inertia, ident.inertia_sigma or None, "kg m^2"), L and L.I, "kg m^2")
        if ident.inertia_source == "given":
            row("  I from the mode shapes", pm(ident.inertia_from_modes, ident.inertia_from_modes_sigma, "kg m^2"))
        row("tuning inertia (bob)", pm(res.bob_tuning_inertia, ident.tuning_inertia_sigma, "kg m^2"),
            L and res.model.tuning_inertia, "kg m^2")
        if res.config_given:
            e = res.tuning_eccentricity
            ours = (pm(e, res.tuning_eccentricity_sigma, "mm", 1e3) if e is not None
                    else "off the screw")
            me = res.model.tuning_eccentricity if res.model else None
            row("tuning eccentricity", ours, me and me * 1e3, "mm")
    else:
        row("stiffnesses", "need the mass: --mass KG or --config FILE")
    rows.append(f"  m: {pend.mass_source}")
    rows.append(f"  I: {pend.inertia_source if known else 'from the mode shapes (per unit mass)'}")
    if res.config_given:
        e = res.tuning_eccentricity
        if e is not None:
            rows.append(f"  -> set the nuts to e = {e * 1e3:.1f} mm (now {res.params.bob.eccentricity * 1e3:g} mm) "
                        "for equal uncoupled frequencies: the whole energy moves into twisting")
        elif known:
            lo, hi = res.params.bob.eccentricity_range
            rows.append(f"  -> no nut position on the screw ({lo * 1e3:.2f} to {hi * 1e3:.2f} mm) gives the bob the "
                        f"tuning inertia {res.bob_tuning_inertia:.4g} kg m^2")
    u0, u1 = ("m/s^2", "rad/s") if s.rates else ("m", "rad")
    rows.append(f"  fit residual rms: {fit.residual_rms[0]:.3g} {u0} and {fit.residual_rms[1]:.3g} {u1}; "
                f"decay rates {fit.decay_rates[0]:.2g} and {fit.decay_rates[1]:.2g} 1/s")
    return "\n".join(rows)


# -- the figure ------------------------------------------------------------------------------------

def fe_run(res: Result):
    """The FE run of the config's pendulum started at rest from the measurement's release state
    (:func:`wilberviz.solver.studies.identification.release_state`) over the rest of the series;
    returns (time offset [s], trajectory, z_eq, alpha_eq, error) or raises SimulationError."""
    from wilberviz.solver.pendulum.model import ALPHA, Z
    from wilberviz.solver.studies.simulation import RunSettings

    from .progress import run_with_progress

    t_s, z_s, th_s, _ = release_state(res.fit)
    t_end = float(res.series.t[-1] - t_s)
    st = RunSettings(t_end=t_end, dt=FE_DT, start="equilibrium", displacement=-z_s, twist=th_s, fps=4.0)
    done = run_with_progress(res.params, st, "FE run")
    eq = done.model.bob_coordinates(done.run.equilibrium.q)
    return t_s, done.trajectory, float(eq[Z]), float(eq[ALPHA]), done.error


def _share(L, z, zdot, theta, thetadot, period: float, dt: float) -> np.ndarray:
    """The twist share of the uncoupled energies (docs/model.md#energies), smoothed over a period."""
    from wilberviz.solver.studies.analysis import twist_share, uncoupled_energies_of_motion

    r = twist_share(*uncoupled_energies_of_motion(z, zdot, theta, thetadot, L.m, L.I, L.k, L.delta))
    n = max(1, int(round(period / dt)))
    return np.convolve(np.pad(r, (n, n), mode="edge"), np.ones(n) / n, mode="same")[n:-n]


def plot(res: Result, path: Path, fe=None) -> None:
    """fit.png: z and theta (measured, lumped model, FE run), the energy exchange and the residuals."""
    from .plots import pyplot

    plt = pyplot(FIGURE)
    fit, ident = res.fit, res.ident
    s = fit.series.uniform()
    t = np.asarray(s.t)
    meas = measured_motion(fit)
    zf, thf = fit.positions(t)
    vzf, vtf = fit.velocities(t)
    L = ident.lumped
    period = 1 / float(np.mean(fit.frequencies))
    fig, axes = plt.subplots(4, 1, figsize=(12, 12), sharex=True, gridspec_kw={"height_ratios": [3, 3, 2, 2]})
    label = "measured (integrated)" if s.rates else "measured"
    axes[0].plot(t, meas["z"] * 1e3, color="0.6", lw=2.5, label=label)
    axes[0].plot(t, zf * 1e3, color="tab:blue", lw=1.2, label="identified lumped model")
    axes[1].plot(t, meas["theta"], color="0.6", lw=2.5, label=label)
    axes[1].plot(t, thf, color="tab:red", lw=1.2, label="identified lumped model")
    axes[2].plot(t, 100 * _share(L, meas["z"], meas["zdot"], meas["theta"], meas["thetadot"], period, s.dt),
                 color="0.6", lw=2.5, label="measured")
    axes[2].plot(t, 100 * _share(L, zf, vzf, thf, vtf, period, s.dt), color="tab:purple", lw=1.2,
                 label="identified lumped model")
    if fe is not None:
        t_s, traj, z_eq, a_eq, _ = fe
        tf = t_s + traj.t
        zt, at = traj.column("z") - z_eq, traj.column("alpha") - a_eq
        axes[0].plot(tf, zt * 1e3, "k--", lw=1.0, label="FE model (--config), from the release")
        axes[1].plot(tf, at, "k--", lw=1.0, label="FE model (--config), from the release")
        if len(tf) > 3:
            axes[2].plot(tf, 100 * _share(L, zt, np.gradient(zt, tf), at, np.gradient(at, tf), period, FE_DT),
                         "k--", lw=1.0, label="FE model")
    r0, r1 = fit.residuals()
    u0, u1, k0 = ("vertical acc. [m/s^2]", "rotation rate [rad/s]", 1.0) if s.rates else ("z [mm]", "theta [rad]", 1e3)
    axes[3].plot(fit.series.t, r0 * k0, color="tab:blue", lw=0.8)
    axes[3].set_ylabel(f"residual {u0}", color="tab:blue")
    ax3 = axes[3].twinx()
    ax3.plot(fit.series.t, r1, color="tab:red", lw=0.8)
    ax3.set_ylabel(f"residual {u1}", color="tab:red")
    axes[0].set_ylabel("z [mm]")
    axes[1].set_ylabel("theta [rad]")
    axes[2].set_ylabel("energy in twisting [%]")
    axes[2].set_ylim(0, 100)
    axes[3].set_xlabel("time [s]")
    for ax in axes[:3]:
        ax.legend(loc="upper right", fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3)
    f, sf = fit.frequencies, fit.frequency_sigmas
    title = (f"{res.source}: f- = {pm(f[0], sf[0], 'Hz')}, f+ = {pm(f[1], sf[1], 'Hz')}, "
             f"beat {pm(fit.beat_period, fit.beat_period_sigma, 's')}")
    if ident.mass is not None:
        title += (f"\nk = {pm(ident.k, ident.sigma('k'), 'N/m')}, "
                  f"delta = {pm(ident.delta, ident.sigma('delta'), 'N m/rad')}, "
                  f"K = {pm(ident.coupling, ident.sigma('coupling'), 'N')}")
    axes[0].set_title(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- the command -----------------------------------------------------------------------------------

def fit(
    data: Path = typer.Argument(..., help="The measured series: a CSV file (or with --phyphox a phyphox export: "
                                          "CSV, directory or .zip)."),
    columns: str | None = typer.Option(None, "--columns", help="T,Z,THETA: time (s), z (m) and theta (rad) "
                                          "columns (default t,z,theta); with --phyphox: time, acceleration, rate."),
    phyphox: bool = typer.Option(False, "--phyphox", help="The vertical acceleration (m/s^2) and rotation rate "
                                 "(rad/s) of a phone on the bob (phyphox's Accelerometer and Gyroscope)."),
    mass: float | None = typer.Option(None, "--mass", help="The bob's mass in kg (default: the config's bob)."),
    inertia: float | None = typer.Option(None, "--inertia", help="The bob's axial inertia in kg m^2 (default: "
                                            "the config's bob, else from the mode shapes)."),
    config: Path | None = typer.Option(None, "--config", help="TOML file of your spring and bob: the FE model "
                                          "beside the identification, and the tuning eccentricity."),
    t_from: float | None = typer.Option(None, "--from", help="Fit from this time (s) on (e.g. the release)."),
    t_to: float | None = typer.Option(None, "--to", help="Fit up to this time (s)."),
    out: Path | None = typer.Option(None, "--out", help="Directory for fit.png and fit.json."),
    run_fe: bool = typer.Option(True, "--run/--no-run", help="With --config and --out: draw an FE run over the "
                                "measurement (as long as the series)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON (SI units)."),
) -> None:
    """Identify a measured pendulum: normal frequencies, beat, stiffnesses k, delta and the coupling."""
    from wilberviz.cli import build_parameters, fail, need_plots

    for name, v in (("--mass", mass), ("--inertia", inertia)):
        if v is not None and not (math.isfinite(v) and v > 0):
            fail(f"{name} {v:g} is out of range: must be > 0")
    if out is not None:
        need_plots(FIGURE)                 # before any work
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"--out {out}: cannot create the directory ({exc.strerror})")
    params = build_parameters(config, None, None)
    from wilberviz.solver.solvers.statics import ConvergenceError

    try:
        series = read_series(data, columns, phyphox).window(t_from, t_to)
        res = analyse(series, data.name, params, config is not None, mass, inertia)
    except (DataError, IdentificationError) as exc:
        fail(str(exc))
    except ConvergenceError as exc:
        fail(f"static equilibrium of the config's pendulum failed: {exc}")
    report = res.to_json()
    typer.echo(json.dumps(report, indent=2) if as_json else table(res))
    if out is None:
        return
    fe = None
    if config is not None and run_fe:
        from wilberviz.solver.studies.simulation import SimulationError

        try:
            fe = fe_run(res)
        except SimulationError as exc:
            fail(f"the FE run from the measured release: {exc}")
        if isinstance(fe[4], KeyboardInterrupt):
            typer.echo("FE run interrupted: fit.png shows it up to then", err=True)
        elif fe[4] is not None:
            typer.echo(f"FE run: {fe[4]}; fit.png shows it up to the last converged step", err=True)
    plot(res, out / "fit.png", fe)
    (out / "fit.json").write_text(json.dumps(report, indent=2) + "\n")
    typer.echo(f"wrote {out / 'fit.png'} and {out / 'fit.json'}", err=True)
