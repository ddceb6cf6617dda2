"""``wilberviz study``: a grid of full FE runs on dask.distributed, as a resumable table and a map.

- **The grid** (:func:`plan_study`): ``--eccentricity``, ``--displacement``, ``--twist`` and
  ``--rho-inf`` each take a value, a comma list or ``START:STOP:STEP`` (the stop included, as in
  ``wilberviz sweep``); ``--spec SPEC.toml`` adds axes over any key of the TOML config
  (:func:`load_spec`). Every grid point is validated before anything runs.
- **The engine** (:mod:`wilberviz.engine`, shared with ``tune`` and ``sweep``): by default a
  ``LocalCluster`` with one single-threaded worker process per core; ``--scheduler tcp://HOST:PORT``
  submits to a running cluster instead. A task whose workers die twice is recorded as failed. Each
  run is one task, :func:`run_task`, which calls :func:`wilberviz.solver.studies.measure.measure_run`
  and never raises: a failed run comes back as a row with its ``error``.
- **The table** (:class:`ResultsTable`): ``DIR/results.parquet``, one row per run, written again
  (to a temporary file, then renamed over the old one) each time a run finishes, so that the file on
  disk is always a whole table, also after Ctrl-C or a crash. Each row is keyed by ``run_id``, a hash of
  the run's whole parameter set and settings: running the same command again skips the runs already
  in the table (``--retry-failed`` runs those with an error again).
- **The map** (:func:`write_map`): ``DIR/map.png``, the exchange fraction and the beat period over
  eccentricity x pull-down, with the linear tuning at the equilibrium and over the swing and the
  best eccentricity per pull-down.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import typer

from .engine import (
    EngineError,
    SchedulerError,
    check_options,
    check_workers,
    dask_client,
    limit_threads,
    one_line,
    version,
    where,
)
from .options import ConfigOpt, ElemOpt, SchedulerOpt, WorkersOpt

RESULTS = "results.parquet"
MAP = "map.png"
DEFAULT_DT = 2.5e-3             # [s] the app's live step: studies are many runs
DEFAULT_DISPLACEMENT_MM = 30.0  # the lecture start
STUDY_FPS = 100.0               # stored spring frames per simulated second, for the clearance
MAX_RUNS = 20000

#: the columns that say which run a row is (beside the spec's own keys, "section.key", SI units)
PARAM_COLUMNS = ("eccentricity_mm", "displacement_mm", "twist_deg", "start", "rho_inf", "t_end_s", "dt_s", "elements")
META_COLUMNS = ("error", "version", "host", "worker", "finished_at", "run_id", "params_json")
RUN_KEYS = ("t_end", "dt", "start", "displacement", "twist", "rho_inf")   # [run] in a spec (SI units)
SECTIONS = ("spring", "discretization", "bob", "environment")


class StudyError(ValueError):
    """Bad input or an engine that cannot be reached: one line, exit code 2."""




# -- the grid -------------------------------------------------------------------------------------

def canonical(v: float) -> float:
    """``v`` rounded to 12 significant digits, so that a grid's values (and so its run ids) come out
    the same on every machine: ``0.005 + 3 * 0.004`` is 0.017.

    >>> canonical(0.005 + 3 * 0.004)
    0.017
    """
    return float(f"{v:.12g}")


def parse_values(text: str, option: str, unit: str = "") -> list[float]:
    """A grid axis: one value, a comma list, or ``START:STOP:STEP`` (stop included); StudyError with a
    one-line reason. The values' ranges are checked later, against the parameters they set.

    >>> parse_values("5:25:5", "--eccentricity", "mm")
    [5.0, 10.0, 15.0, 20.0, 25.0]
    >>> parse_values("5, 7.5", "--displacement", "mm")
    [5.0, 7.5]
    """
    u = f" {unit}" if unit else ""
    example = f"a value, a comma list or START:STOP:STEP{' in ' + unit if unit else ''}, e.g. 5:25:5"
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise StudyError(f"{option} {text!r}: expected {example}")
            a, b, s = (float(x) for x in parts)
            if not all(math.isfinite(x) for x in (a, b, s)):
                raise StudyError(f"{option} {text!r}: START, STOP and STEP must be finite numbers{u}")
            if not s > 0:
                raise StudyError(f"{option} {text!r}: the step {s:g}{u} must be > 0")
            if b < a:
                raise StudyError(f"{option} {text!r}: the range is reversed (STOP {b:g} is below START {a:g})")
            n = int(math.floor((b - a) / s + 1e-9))
            if n + 1 > 1000:
                raise StudyError(f"{option} {text!r}: {n + 1} values; at most 1000 per axis")
            values = [a + s * k for k in range(n + 1)]
        else:
            values = [float(x) for x in text.split(",")]
    except ValueError as exc:
        if isinstance(exc, StudyError):
            raise
        raise StudyError(f"{option} {text!r}: expected {example}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise StudyError(f"{option} {text!r}: the values must be finite numbers{u}")
    return [canonical(v) for v in values]


@dataclass
class Spec:
    """A study's grid before expansion: the config's keys (``(section, key)``, SI) and the run's
    settings (:data:`RUN_KEYS`, SI), each a list of values (one value: fixed; more: an axis)."""

    params: dict = field(default_factory=dict)      # (section, key) -> [values]
    run: dict = field(default_factory=dict)         # key -> [values]
    source: dict = field(default_factory=dict)      # (section, key) or key -> where it was set (for messages)


def _spec_values(val, where: str) -> list:
    if isinstance(val, list):
        if not val:
            raise StudyError(f"{where}: an empty list")
        for v in val:
            if isinstance(v, (list, dict)):
                raise StudyError(f"{where}: a list of values, not of lists or tables")
        return [canonical(v) if isinstance(v, float) else v for v in val]
    if isinstance(val, dict):
        raise StudyError(f"{where}: a value, a list or \"START:STOP:STEP\", not a table")
    if isinstance(val, str) and ":" in val:
        return parse_values(val, where)
    return [canonical(val) if isinstance(val, float) else val]


def load_spec(path: Path) -> Spec:
    """Read ``SPEC.toml``: the sections of the config (``[spring]``, ``[discretization]``, ``[bob]``,
    ``[environment]``, SI units) and ``[run]`` (t_end, dt, start, displacement [m], twist [rad],
    rho_inf); a key's value is one value, a list (an axis of the grid) or a string
    ``"START:STOP:STEP"`` (an axis, the stop included)::

        [bob]
        eccentricity = "0.005:0.025:0.004"
        [spring]
        pitch = [0.001, 0.0015]
        [run]
        displacement = [0.005, 0.03, 0.06, 0.12]
        t_end = 20.0

    Names are checked here, values against their ranges when the grid is planned."""
    where = f"--spec {path}"
    from wilberviz.solver.pendulum.params import ParameterError, Parameters, read_toml

    try:
        data = read_toml(path, "--spec")
    except ParameterError as exc:
        raise StudyError(str(exc)) from None

    base = Parameters()
    spec = Spec()
    for sec, table in data.items():
        if not isinstance(table, dict):
            raise StudyError(f"{where}: top-level key {sec!r} must be a [section]: valid are "
                             f"{', '.join(SECTIONS + ('run',))}")
        if sec == "run":
            for key, val in table.items():
                if key not in RUN_KEYS:
                    raise StudyError(f"{where}: [run] {key} is not a run setting: valid are {', '.join(RUN_KEYS)}")
                spec.run[key] = _spec_values(val, f"{where}: [run] {key}")
                spec.source[key] = where
            continue
        if sec not in SECTIONS:
            raise StudyError(f"{where}: unknown section [{sec}]: valid are {', '.join(SECTIONS + ('run',))}")
        valid = base.to_dict()[sec]
        for key, val in table.items():
            if key not in valid:
                raise StudyError(f"{where}: unknown parameter {sec}.{key}: valid are {', '.join(valid)}")
            spec.params[(sec, key)] = _spec_values(val, f"{where}: {sec}.{key}")
            spec.source[(sec, key)] = where
    return spec


@dataclass(frozen=True)
class PlannedRun:
    run_id: str
    columns: dict          # the row's parameter columns (PARAM_COLUMNS and the spec's axes)
    params: dict           # Parameters.to_dict() of the run
    settings: dict         # RunSettings fields

    @property
    def task(self) -> dict:
        return {"run_id": self.run_id, "columns": self.columns, "params": self.params, "settings": self.settings}


@dataclass
class StudyPlan:
    runs: list[PlannedRun]
    axes: dict             # column -> values of the grid's axes (more than one value)
    fixed: dict            # column -> the value of the settings that do not vary


def run_id(params: dict, settings: dict) -> str:
    """A run's key in the table: a hash of its whole parameter set and its settings."""
    text = json.dumps({"params": params, "settings": settings}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _option_message(exc: Exception, option: str, scale: float, unit: str) -> str:
    b = getattr(exc, "bounds", None)
    if b is not None and hasattr(b, "for_option"):
        return b.for_option(option, scale=scale, unit=unit)
    return f"{option}: {exc}"


def plan_study(config: Path | None, spec: Spec, eccentricity_mm: list[float] | None = None,
               displacement_mm: list[float] | None = None, twist_deg: list[float] | None = None,
               rho_inf: list[float] | None = None, start: str | None = None, t_end: float | None = None,
               dt: float | None = None, elements: int | None = None) -> StudyPlan:
    """Every run of the grid, validated (StudyError naming the option or spec key and its range).
    Command-line values replace the spec's for the same key; defaults: the config's (or the paper's)
    parameters, start ``equilibrium`` pulled down 30 mm, 20 s at the live step 2.5e-3 s."""
    from wilberviz.solver.pendulum.params import ParameterError, load_parameters
    from wilberviz.solver.studies.simulation import RunSettings, SimulationError

    try:
        base = load_parameters(config)
    except ParameterError as exc:
        raise StudyError(f"--config: {exc}") from None
    pspec = dict(spec.params)
    source = dict(spec.source)
    if eccentricity_mm is not None:
        pspec[("bob", "eccentricity")] = [canonical(v * 1e-3) for v in eccentricity_mm]
        source[("bob", "eccentricity")] = "--eccentricity"
    if elements is not None:
        pspec[("discretization", "elements")] = [elements]
        source[("discretization", "elements")] = "--elements"
    rspec = dict(spec.run)
    for key, vals, scale, opt in (("displacement", displacement_mm, 1e-3, "--displacement"),
                                  ("twist", twist_deg, math.pi / 180, "--twist"),
                                  ("rho_inf", rho_inf, 1.0, "--rho-inf"),
                                  ("start", None if start is None else [start], None, "--start"),
                                  ("t_end", None if t_end is None else [t_end], 1.0, "--t-end"),
                                  ("dt", None if dt is None else [dt], 1.0, "--dt")):
        if vals is not None:
            rspec[key] = [v if scale is None else canonical(v * scale) for v in vals]
            source[key] = opt
    rspec.setdefault("start", ["equilibrium"])
    if len(rspec["start"]) != 1 or rspec["start"][0] not in ("equilibrium", "unloaded"):
        shown = ",".join(map(str, rspec["start"]))
        raise StudyError(f"{source.get('start', '--start')} {shown!r} is not a start mode: must be one of "
                         "equilibrium, unloaded (one per study)")
    unloaded = rspec["start"][0] == "unloaded"
    if unloaded and any(v for k in ("displacement", "twist") for v in rspec.get(k, [])):
        raise StudyError("--displacement and --twist apply to --start equilibrium only")
    rspec.setdefault("displacement", [0.0 if unloaded else DEFAULT_DISPLACEMENT_MM * 1e-3])
    rspec.setdefault("twist", [0.0])
    rspec.setdefault("rho_inf", [0.5])
    rspec.setdefault("t_end", [20.0])
    rspec.setdefault("dt", [DEFAULT_DT])

    pkeys, rkeys = list(pspec), list(rspec)
    n = math.prod(len(v) for v in pspec.values()) * math.prod(len(v) for v in rspec.values())
    if n > MAX_RUNS:
        raise StudyError(f"the grid has {n} runs; at most {MAX_RUNS}")

    # the options' units for messages about the command-line values
    units = {"--eccentricity": (1e3, "mm"), "--displacement": (1e3, "mm"), "--twist": (180 / math.pi, "deg"),
             "--t-end": (1.0, "s"), "--dt": (1.0, "s"), "--rho-inf": (1.0, ""), "--elements": (1.0, "")}
    extra = [k for k in pkeys if k not in (("bob", "eccentricity"), ("discretization", "elements"))]
    runs: list[PlannedRun] = []
    seen = set()
    for pvals in itertools.product(*(pspec[k] for k in pkeys)):
        sections: dict = {}
        for (sec, key), v in zip(pkeys, pvals):
            sections.setdefault(sec, {})[key] = v
        try:
            params = base.with_values(**sections) if sections else base
        except ParameterError as exc:
            bad = next((k for k in pkeys if str(exc).startswith(f"{k[0]}.{k[1]} ")), None)
            where = source.get(bad)
            if where in units:
                raise StudyError(_option_message(exc, where, *units[where])) from None
            raise StudyError(f"{where}: {exc}" if where else str(exc)) from None
        pdict = params.to_dict()
        for rvals in itertools.product(*(rspec[k] for k in rkeys)):
            rs = dict(zip(rkeys, rvals))
            fps = min(STUDY_FPS, 1.0 / rs["dt"]) if isinstance(rs["dt"], (int, float)) and rs["dt"] > 0 else STUDY_FPS
            try:
                st = RunSettings(t_end=rs["t_end"], dt=rs["dt"], rho_inf=rs["rho_inf"], start=rs["start"],
                                 displacement=rs["displacement"], twist=rs["twist"], fps=fps)
                st.validate()
            except (SimulationError, TypeError) as exc:
                name = getattr(exc, "setting", None) or next((k for k in RUN_KEYS if str(exc).startswith(k)), None)
                where = source.get(name)
                if where in units:
                    raise StudyError(_option_message(exc, where, *units[where])) from None
                raise StudyError(f"{where}: [run] {exc}" if where else str(exc)) from None
            settings = {f: getattr(st, f) for f in ("t_end", "dt", "rho_inf", "start", "displacement", "twist",
                                                    "fps", "error_tolerance")}
            rid = run_id(pdict, settings)
            if rid in seen:
                continue
            seen.add(rid)
            cols = {"eccentricity_mm": canonical(params.bob.eccentricity * 1e3),
                    "displacement_mm": canonical(st.displacement * 1e3), "twist_deg": canonical(math.degrees(st.twist)),
                    "start": st.start, "rho_inf": st.rho_inf, "t_end_s": st.t_end, "dt_s": st.dt,
                    "elements": params.discretization.elements}
            for sec, key in extra:
                cols[f"{sec}.{key}"] = pdict[sec][key]
            runs.append(PlannedRun(rid, cols, pdict, settings))
    axes, fixed = {}, {}
    for col in runs[0].columns:
        vals = sorted({r.columns[col] for r in runs}, key=lambda v: (str(type(v)), v))
        (axes if len(vals) > 1 else fixed)[col] = vals if len(vals) > 1 else vals[0]
    return StudyPlan(runs, axes, fixed)


# -- one run on a worker --------------------------------------------------------------------------







def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return ""


def run_task(task: dict) -> dict:
    """One run of a study on a worker: the row of the results table (:data:`PARAM_COLUMNS`, the
    figures of :data:`wilberviz.solver.studies.measure.FIGURES`, :data:`META_COLUMNS`). Never raises:
    a failed run's row holds its error and whatever was measured up to it."""
    t0 = time.perf_counter()
    limit_threads()
    from wilberviz.solver.studies.measure import FIGURES, measure_run

    row = dict(task["columns"])
    row.update(dict.fromkeys(FIGURES))
    try:
        from wilberviz.solver.pendulum.params import Parameters
        from wilberviz.solver.studies.simulation import RunSettings

        params = Parameters().with_values(**task["params"])
        figures, error = measure_run(params, RunSettings(**task["settings"]))
        row.update(figures)
        row["error"] = None if error is None else one_line(error)
    except Exception as exc:             # noqa: BLE001 - a run's failure is a row, not a crash of the study
        row["error"] = one_line(exc)
        row["wall_s"] = time.perf_counter() - t0
    row.update(version=version(), host=socket.gethostname(), worker=_worker_name(),
               finished_at=datetime.now(UTC).isoformat(timespec="seconds"), run_id=task["run_id"],
               params_json=json.dumps(task["params"], sort_keys=True))
    return row


def error_row(run: PlannedRun, message: str) -> dict:
    """The row of a run that never returned (its workers died, it was cancelled)."""
    from wilberviz.solver.studies.measure import FIGURES

    row = dict(run.columns)
    row.update(dict.fromkeys(FIGURES))
    row.update(error=message, version=version(), host="", worker="",
               finished_at=datetime.now(UTC).isoformat(timespec="seconds"), run_id=run.run_id,
               params_json=json.dumps(run.params, sort_keys=True))
    return row


# -- the table ------------------------------------------------------------------------------------

_INT_COLUMNS = {"elements", "steps", "newton_iterations", "factorizations", "substeps", "rejected"}
_BOOL_COLUMNS = {"coils_touch"}
_STR_COLUMNS = {"start", *META_COLUMNS}


class ResultsTable:
    """``results.parquet``: the rows of the runs done so far, each rewritten whole (temporary file,
    then an atomic rename) when a run finishes."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict] = []
        if path.exists():
            import pyarrow.parquet as pq

            try:
                self.rows = pq.read_table(path).to_pylist()
            except Exception as exc:  # noqa: BLE001 - any unreadable file: say so in one line
                raise StudyError(f"{path}: not a readable results table ({one_line(exc)}); move it away") from None
        self._index = {r.get("run_id"): i for i, r in enumerate(self.rows)}

    def done(self, retry_failed: bool = False) -> set[str]:
        """The run ids in the table (without those that failed, with ``retry_failed``)."""
        return {r["run_id"] for r in self.rows if not (retry_failed and r.get("error"))}

    def add(self, row: dict) -> None:
        i = self._index.get(row["run_id"])
        if i is None:
            self._index[row["run_id"]] = len(self.rows)
            self.rows.append(row)
        else:
            self.rows[i] = row
        self.write()

    def _schema(self):
        import pyarrow as pa

        from wilberviz.solver.studies.measure import FIGURES

        names = list(PARAM_COLUMNS)
        for r in self.rows:
            names += [k for k in r if k not in names and k not in FIGURES and k not in META_COLUMNS]
        names += list(FIGURES) + list(META_COLUMNS)
        fields = []
        for n in names:
            if n in _INT_COLUMNS:
                t = pa.int64()
            elif n in _BOOL_COLUMNS:
                t = pa.bool_()
            elif n in _STR_COLUMNS:
                t = pa.string()
            else:
                vals = [r.get(n) for r in self.rows if r.get(n) is not None]
                t = pa.float64() if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals) \
                    else pa.string()
            fields.append(pa.field(n, t))
        return pa.schema(fields)

    def write(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        schema = self._schema()
        rows = []
        for r in self.rows:
            out = {}
            for f in schema:
                v = r.get(f.name)
                if v is not None and f.type == pa.string() and not isinstance(v, str):
                    v = json.dumps(v)
                elif v is not None and f.type == pa.float64():
                    v = float(v)
                out[f.name] = v
            rows.append(out)
        table = pa.Table.from_pylist(rows, schema=schema)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)        # atomic: a reader sees the old table or the new one, whole


# -- progress -------------------------------------------------------------------------------------

def _runs(n: int) -> str:
    return f"{n} run" if n == 1 else f"{n} runs"


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class StudyProgress:
    """Runs done / total, failures, elapsed and ETA on stderr: one line redrawn in a terminal, a line
    per finished run otherwise (a log file, a test)."""

    def __init__(self, total: int, stream=None, workers: int = 0, axes: tuple = ()):
        self.total, self.stream, self.axes = total, stream or sys.stderr, axes or ("eccentricity_mm", "displacement_mm")
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = self.failed = 0
        self.workers = workers
        self.t0 = time.perf_counter()

    def eta(self) -> float:
        wall = time.perf_counter() - self.t0
        return (self.total - self.done) * wall / self.done if self.done else float("nan")

    def line(self) -> str:
        wall = time.perf_counter() - self.t0
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        failed = f", {self.failed} failed" if self.failed else ""
        return (f"study [{bar}] {self.done}/{self.total} runs{failed}  on {self.workers} workers  "
                f"elapsed {_clock(wall)}  ETA {_clock(self.eta())}")

    def tick(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + " ")
            self.stream.flush()

    def finished(self, row: dict) -> None:
        self.done += 1
        self.failed += bool(row.get("error"))
        if self.tty:
            self.tick()
            return
        what = ", ".join(f"{k} {row.get(k):g}" if isinstance(row.get(k), float) else f"{k} {row.get(k)}"
                         for k in self.axes if k in row)
        if row.get("error"):
            res = f"failed: {row['error']}"
        else:
            ex, beat = row.get("exchange_fraction"), row.get("beat_period_s")
            res = (f"exchange {ex:.3f}" if ex is not None else "exchange -") + \
                  (f", beat {beat:.2f} s" if beat else ", no beat") + f" ({row.get('wall_s') or 0:.1f} s)"
        self.stream.write(f"run {self.done}/{self.total} ({what}): {res}; ETA {_clock(self.eta())}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()


# -- running the grid -----------------------------------------------------------------------------

@dataclass
class Outcome:
    submitted: int
    finished: int
    failed: int
    elapsed_s: float              # from the first submission to the last result
    rows: list = field(default_factory=list)


def run_study(plan: StudyPlan, table: ResultsTable, client, retry_failed: bool = False,
              progress: StudyProgress | None = None) -> Outcome:
    """Submit the plan's runs that are not in ``table`` (one task each) and add each row to the table
    as it comes back. Ctrl-C (KeyboardInterrupt) cancels what has not finished and propagates: the
    table holds every run that finished."""
    from distributed import TimeoutError as DaskTimeout
    from distributed import wait

    done = table.done(retry_failed)
    todo = [r for r in plan.runs if r.run_id not in done]
    token = uuid.uuid4().hex[:8]
    t0 = time.perf_counter()
    futures = {client.submit(run_task, r.task, key=f"wilberviz-run-{r.run_id}-{token}", pure=False): r for r in todo}
    pending = set(futures)
    out = Outcome(len(todo), 0, 0, 0.0)
    try:
        while pending:
            try:
                finished, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
            except (DaskTimeout, TimeoutError):
                if progress:
                    progress.tick()
                continue
            for fut in finished:
                run = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:     # noqa: BLE001 - KilledWorker (died twice), a lost task: a row
                    name = type(exc).__name__
                    row = error_row(run, f"{name}: the run's worker died twice (it was retried once)"
                                    if name == "KilledWorker" else one_line(exc))
                fut.release()
                table.add(row)
                out.rows.append(row)
                out.finished += 1
                out.failed += bool(row.get("error"))
                if progress:
                    progress.finished(row)
    except KeyboardInterrupt:
        client.cancel(list(pending))
        raise
    finally:
        out.elapsed_s = time.perf_counter() - t0
    return out


# -- the map --------------------------------------------------------------------------------------

def best_eccentricity(e: list[float], f: list[float]) -> float | None:
    """The e of the largest f: the vertex of the parabola through the grid's best value and its two
    neighbours (the grid value at an edge of the grid or where the three do not bend down).

    >>> best_eccentricity([10.0, 15.0, 20.0], [0.5, 1.0, 0.7])
    15.625
    """
    pts = [(x, y) for x, y in zip(e, f) if y is not None and math.isfinite(y)]
    if not pts:
        return None
    xs, ys = zip(*sorted(pts))
    k = max(range(len(ys)), key=lambda i: ys[i])
    if 0 < k < len(xs) - 1:
        (x0, y0), (x1, y1), (x2, y2) = (xs[k - 1], ys[k - 1]), (xs[k], ys[k]), (xs[k + 1], ys[k + 1])
        d = (x0 - x1) * (x0 - x2) * (x1 - x2)
        a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / d
        b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / d
        if a < 0:
            return float(min(max(-b / (2 * a), x0), x2))
    return float(xs[k])


def _median(vals) -> float | None:
    v = sorted(x for x in vals if x is not None and math.isfinite(x))
    return None if not v else (v[len(v) // 2] if len(v) % 2 else 0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2]))


def map_findings(rows: list[dict]) -> dict:
    """Per pull-down: the best eccentricity of the FE runs (:func:`best_eccentricity`), the linear
    tuning over the swing and at the equilibrium; the least clearance and the runs whose coils came
    closer than the wire diameter."""
    ok = [r for r in rows if not r.get("error")]
    amps = sorted({r["displacement_mm"] for r in rows})
    per = []
    for a in amps:
        rs = sorted((r for r in ok if r["displacement_mm"] == a), key=lambda r: r["eccentricity_mm"])
        best = best_eccentricity([r["eccentricity_mm"] for r in rs], [r["exchange_fraction"] for r in rs])
        top = max((r for r in rs if r["exchange_fraction"] is not None), key=lambda r: r["exchange_fraction"],
                  default=None)
        per.append({"displacement_mm": a, "best_eccentricity_mm": best,
                    "best_exchange_fraction": None if top is None else top["exchange_fraction"],
                    "swing_tuning_eccentricity_mm": _median(r.get("swing_tuning_eccentricity_mm") for r in rs),
                    "beat_period_at_best_s": None if top is None else top["beat_period_s"]})
    bests = [p["best_eccentricity_mm"] for p in per if p["best_eccentricity_mm"] is not None]
    cl = [r for r in rows if r.get("clearance_min_mm") is not None]
    least = min(cl, key=lambda r: r["clearance_min_mm"], default=None)
    touch = [{k: r[k] for k in ("eccentricity_mm", "displacement_mm", "clearance_min_mm", "clearance_t_s")}
             for r in cl if r.get("coils_touch")]
    return {"per_displacement": per,
            "best_eccentricity_shift_mm": (bests[-1] - bests[0]) if len(bests) > 1 else None,
            "tuning_eccentricity_mm": _median(r.get("tuning_eccentricity_mm") for r in ok),
            "least_clearance": None if least is None else
            {k: least.get(k) for k in ("clearance_min_mm", "wire_diameter_mm", "eccentricity_mm", "displacement_mm",
                                       "clearance_t_s", "clearance_xi_a", "clearance_xi_b")},
            "coils_touch": touch, "runs": len(rows), "failed": len(rows) - len(ok)}


def _edges(v: list[float]) -> list[float]:
    if len(v) == 1:
        return [v[0] - 0.5, v[0] + 0.5]
    mids = [(a + b) / 2 for a, b in zip(v[:-1], v[1:])]
    return [v[0] - (mids[0] - v[0])] + mids + [v[-1] + (v[-1] - mids[-1])]


def _settings_note(fixed: dict) -> str:
    """The settings that do not vary, in words: "20 s runs at dt 0.0025 s, start equilibrium, ..."."""
    f = dict(fixed)
    parts = []
    if "t_end_s" in f and "dt_s" in f:
        parts.append(f"{f.pop('t_end_s'):g} s runs at dt {f.pop('dt_s'):g} s")
    if "start" in f:
        parts.append(f"start {f.pop('start')}")
    if "rho_inf" in f:
        parts.append(f"rho_inf {f.pop('rho_inf'):g}")
    if "twist_deg" in f:
        parts.append(f"twist {f.pop('twist_deg'):g} deg")
    if "elements" in f:
        parts.append(f"{f.pop('elements')} elements")
    parts += [f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in f.items()
              if k not in ("eccentricity_mm", "displacement_mm")]
    return ", ".join(parts)


def write_map(rows: list[dict], path: Path, fixed: dict) -> dict:
    """``map.png``: the exchange fraction (left) and the beat period (middle) over eccentricity x
    pull-down, with the linear tuning at the equilibrium (dashed) and over the swing (line), the best
    eccentricity per pull-down (stars), the runs whose coils came closer than the wire diameter
    (crosses) and the failed runs (grey); right, the three tuning lines zoomed in on e. Returns
    :func:`map_findings`."""
    import numpy as np

    from .plots import pyplot

    plt = pyplot("wilberviz study draws map.png")
    found = map_findings(rows)
    es = sorted({r["eccentricity_mm"] for r in rows})
    amps = sorted({r["displacement_mm"] for r in rows})
    grid = {(r["eccentricity_mm"], r["displacement_mm"]): r for r in rows}

    def field_of(key):
        a = np.full((len(amps), len(es)), np.nan)
        for i, A in enumerate(amps):
            for j, e in enumerate(es):
                r = grid.get((e, A))
                if r and not r.get("error") and r.get(key) is not None:
                    a[i, j] = r[key]
        return np.ma.masked_invalid(a)

    plt.rcParams.update({"font.size": 17})
    fig, axes = plt.subplots(1, 3, figsize=(26, 9), sharey=True, gridspec_kw={"width_ratios": [1, 1, 0.62]})
    panels = (("exchange_fraction", "largest fraction of energy moved into twisting", "viridis", (0.0, 1.0)),
              ("beat_period_s", "beat period [s]", "cividis", (None, None)))
    xe, ya = _edges(es), _edges(amps)
    per = found["per_displacement"]
    e_lin = found["tuning_eccentricity_mm"]
    sw = [(p["swing_tuning_eccentricity_mm"], p["displacement_mm"]) for p in per
          if p["swing_tuning_eccentricity_mm"] is not None]
    best = [(p["best_eccentricity_mm"], p["displacement_mm"]) for p in per if p["best_eccentricity_mm"] is not None]
    touch = [(t["eccentricity_mm"], t["displacement_mm"]) for t in found["coils_touch"]]
    bad = [(r["eccentricity_mm"], r["displacement_mm"]) for r in rows if r.get("error")]

    def lines(ax, light: bool) -> None:
        c = "w" if light else "k"
        if e_lin is not None:
            ax.axvline(e_lin, color=c, ls="--", lw=2.5, label=f"linear tuning at the equilibrium ({e_lin:.2f} mm)")
        if sw:
            ax.plot(*zip(*sw), "-o", color=c, lw=2.5, ms=7, label="linear tuning over the swing (δm/k)")
        if best:
            ax.plot(*zip(*best), "-*", color="#e8112d", lw=2, ms=20, mec="k", label="best eccentricity (FE runs)")

    for ax, (key, label, cmap, (vmin, vmax)) in zip(axes[:2], panels):
        cm = plt.get_cmap(cmap).with_extremes(bad="0.8")
        mesh = ax.pcolormesh(xe, ya, field_of(key), cmap=cm, vmin=vmin, vmax=vmax, shading="flat")
        cb = fig.colorbar(mesh, ax=ax, pad=0.02)
        cb.set_label(label)
        lines(ax, light=True)
        if touch:
            ax.plot(*zip(*touch), "x", color="k", ms=14, mew=3, label="coils closer than the wire diameter")
        if bad:
            ax.plot(*zip(*bad), "s", mfc="none", mec="k", ms=14, mew=2, label="failed run (grey)")
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ya[0], ya[-1])
        ax.set_xlabel("nut eccentricity e [mm]")
        ax.set_title(label[0].upper() + label[1:])
    axes[0].set_ylabel("pull-down from the equilibrium [mm]")
    # the third panel: the same lines, zoomed in on where they lie
    z = axes[2]
    lines(z, light=False)
    xs = [x for x, _ in sw + best] + ([e_lin] if e_lin is not None else [])
    if xs:
        lo, hi = min(xs), max(xs)
        pad = max(0.15, 0.15 * (hi - lo))
        z.set_xlim(lo - pad, hi + pad)
    z.set_ylim(ya[0], ya[-1])
    z.grid(alpha=0.4)
    z.set_xlabel("nut eccentricity e [mm] (zoomed)")
    z.set_title("Where the tuning lies")
    handles, labels = z.get_legend_handles_labels()        # black lines; the heat maps' markers beside them
    for h, lab in zip(*axes[0].get_legend_handles_labels()):
        if lab not in labels:
            handles.append(h)
            labels.append(lab)
    z.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=13, framealpha=0.9)
    note = _settings_note(fixed)
    fig.suptitle(f"Wilberforce pendulum, {len(rows)} nonlinear FE runs ({note})", fontsize=18)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return found


def _map_rows(plan: StudyPlan, table: ResultsTable) -> tuple[list[dict] | None, str]:
    """The table's rows of this grid if it is a map (eccentricity x pull-down, nothing else varying)."""
    varying = set(plan.axes)
    if not {"eccentricity_mm", "displacement_mm"} <= varying or varying - {"eccentricity_mm", "displacement_mm"}:
        return None, ("no map: map.png needs a grid over --eccentricity and --displacement (two or more values "
                      f"each) with nothing else varying; this grid varies {', '.join(sorted(varying)) or 'nothing'}")
    ids = {r.run_id for r in plan.runs}
    rows = [r for r in table.rows if r["run_id"] in ids]
    if not any(not r.get("error") for r in rows):
        return None, "no map: no run of this grid has finished without an error"
    return rows, ""


def _print_findings(found: dict) -> None:
    lines = ["pull-down [mm]  best e (FE) [mm]  exchange  linear tuning over the swing [mm]  beat at best [s]"]
    for p in found["per_displacement"]:
        f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
        lines.append(f"{p['displacement_mm']:14g}  {f(p['best_eccentricity_mm'], '16.2f')}  "
                     f"{f(p['best_exchange_fraction'], '8.3f')}  {f(p['swing_tuning_eccentricity_mm'], '33.2f')}  "
                     f"{f(p['beat_period_at_best_s'], '16.2f')}")
    if found["tuning_eccentricity_mm"] is not None:
        lines.append(f"linear tuning at the equilibrium: e = {found['tuning_eccentricity_mm']:.2f} mm")
    if found["best_eccentricity_shift_mm"] is not None:
        lines.append(f"the best eccentricity moves by {found['best_eccentricity_shift_mm']:+.2f} mm from the smallest "
                     "pull-down to the largest")
    lc = found["least_clearance"]
    if lc:
        lines.append(f"least clearance between coils: {lc['clearance_min_mm']:.3f} mm "
                     f"(wire {lc['wire_diameter_mm']:g} mm) at e = {lc['eccentricity_mm']:g} mm, "
                     f"pull-down {lc['displacement_mm']:g} mm, t = {lc['clearance_t_s']:.2f} s")
    lines.append(f"coils closer than the wire diameter in {len(found['coils_touch'])} of {found['runs']} runs"
                 + (": " + "; ".join(f"e {t['eccentricity_mm']:g}, pull-down {t['displacement_mm']:g} mm "
                                     f"({t['clearance_min_mm']:.3f} mm at {t['clearance_t_s']:.2f} s)"
                                     for t in found["coils_touch"][:12]) if found["coils_touch"] else ""))
    typer.echo("\n".join(lines))


# -- the command ----------------------------------------------------------------------------------

def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def study_command(
    out: Path = typer.Option(..., "--out", help="Directory for results.parquet and map.png (created if need be)."),
    eccentricity: str | None = typer.Option(None, "--eccentricity",
                                            help="Nut eccentricity in mm: a value, a comma list or START:STOP:STEP "
                                                 "(default: the config's, 7.75)."),
    displacement: str | None = typer.Option(None, "--displacement",
                                            help="Pull-down from the equilibrium in mm, as --eccentricity "
                                                 "(default 30; --start equilibrium)."),
    twist: str | None = typer.Option(None, "--twist",
                                     help="Turn from the equilibrium in degrees, as --eccentricity (default 0)."),
    rho_inf: str | None = typer.Option(None, "--rho-inf", help="Spectral radius at infinity, as --eccentricity "
                                                               "(default 0.5)."),
    start: str | None = typer.Option(None, "--start", help="equilibrium (pulled down; default) or unloaded "
                                                           "(the paper's release)."),
    t_end: float | None = typer.Option(None, "--t-end", help="End time of each run in s (default 20)."),
    dt: float | None = typer.Option(None, "--dt", help="Time step in s (default 2.5e-3, the app's live step)."),
    elements: int | None = ElemOpt,
    config: Path | None = ConfigOpt,
    spec: Path | None = typer.Option(None, "--spec", help="TOML grid over any key of the config and the run settings "
                                                          "(see wilberviz.study.load_spec)."),
    scheduler: str | None = SchedulerOpt,
    workers: int | None = WorkersOpt,
    retry_failed: bool = typer.Option(False, "--retry-failed", help="Run again the runs whose row has an error."),
) -> None:
    """A grid of full FE runs on dask.distributed: DIR/results.parquet (resumable) and DIR/map.png."""
    t_cmd = time.perf_counter()
    try:
        check_options(scheduler, workers)
        if out.exists() and not out.is_dir():
            raise StudyError(f"--out {out}: exists and is not a directory")
        the_spec = load_spec(spec) if spec is not None else Spec()
        axes = {k: None if v is None else parse_values(v, opt, unit) for k, v, opt, unit in
                (("eccentricity_mm", eccentricity, "--eccentricity", "mm"),
                 ("displacement_mm", displacement, "--displacement", "mm"),
                 ("twist_deg", twist, "--twist", "deg"), ("rho_inf", rho_inf, "--rho-inf", ""))}
        plan = plan_study(config, the_spec, axes["eccentricity_mm"], axes["displacement_mm"], axes["twist_deg"],
                          axes["rho_inf"], start, t_end, dt, elements)
        table = ResultsTable(out / RESULTS)
        if out.is_dir() and not os.access(out, os.W_OK):
            raise StudyError(f"--out {out}: directory is not writable")
    except (StudyError, SchedulerError) as exc:
        _fail(str(exc))

    def make_out() -> None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            _fail(f"--out {out}: cannot create the directory ({exc.strerror})")
    from .plots import PlotsMissing, pyplot

    try:
        pyplot("wilberviz study draws map.png")
        plots = True
    except PlotsMissing as exc:              # the table is worth having without the map
        plots = False
        typer.echo(f"note: {exc}; writing the table only", err=True)

    done = table.done(retry_failed)
    todo = [r for r in plan.runs if r.run_id not in done]
    total = len(plan.runs)
    intro = (f"study: {_runs(total)} ({', '.join(f'{k} x{len(v)}' for k, v in plan.axes.items()) or 'one point'}); "
             f"{total - len(todo)} already in {out / RESULTS}, {len(todo)} to run")
    interrupted = False
    if todo:
        try:
            with dask_client(scheduler, workers) as client:
                if scheduler is not None:
                    check_workers(client)
                make_out()
                n_workers = len(client.scheduler_info().get("workers", {}))
                typer.echo(intro, err=True)
                typer.echo(where(client, scheduler), err=True)
                bar = StudyProgress(len(todo), workers=n_workers, axes=tuple(plan.axes))
                res = run_study(plan, table, client, retry_failed, bar)
                bar.close()
                typer.echo(f"{_runs(res.finished)} in {_clock(res.elapsed_s)}"
                           + (f", {res.failed} failed (see the error column)" if res.failed else ""), err=True)
        except KeyboardInterrupt:
            interrupted = True
        except SchedulerError as exc:
            _fail(str(exc))
        except EngineError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
    else:
        make_out()
        typer.echo(intro + ": nothing to run", err=True)
    if interrupted:
        typer.echo(f"\ninterrupted: {out / RESULTS} holds the {_runs(len(table.rows))} that finished; the same "
                   "command again runs the rest", err=True)
        raise typer.Exit(130)
    typer.echo(f"wrote {out / RESULTS} ({len(table.rows)} rows)", err=True)
    if plots:
        rows, why = _map_rows(plan, table)
        if rows is None:
            typer.echo(why, err=True)
        else:
            found = write_map(rows, out / MAP, plan.fixed)
            (out / "map.json").write_text(json.dumps(found, indent=2))
            typer.echo(f"wrote {out / MAP} and {out / 'map.json'}", err=True)
            _print_findings(found)
    typer.echo(f"study took {_clock(time.perf_counter() - t_cmd)}", err=True)
