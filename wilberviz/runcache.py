"""A disk cache of the app's finished runs, so that a scene played once plays at once the next time.

An entry holds the frames of one run from t = 0 (the bob's pose, the spring's control points in
float32, the energies, the coil clearance) and, where the run can go on, the integrator's state at its
last frame, so that the app continues it with the solver from there. Its key is everything that
determines the frames (:func:`run_key`): the parameters, the start (mode, pull-down, twist), the time
step, the damping, the frame rate, the error control, the physics package's source (the fingerprint of
:mod:`wilberviz.solver.pendulum.cache`) and this package's version; not where the run stops, so an
entry of any length serves. Entries live in ``runs/`` under the static cache's directory
(``$WILBERVIZ_CACHE_DIR``, by default ``~/.cache/wilberviz``; ``off`` disables both), bounded in size
(``$WILBERVIZ_RUN_CACHE_SIZE``, default 2G; 0 disables the run cache): the least recently used go
first. A missing, unreadable, corrupt or unwritable entry is never an error: the run is then computed.

>>> import tempfile
>>> parse_size("2G"), parse_size("500M"), parse_size("1.5k"), parse_size("1000")
(2000000000, 500000000, 1500, 1000)
>>> RunCache(tempfile.mkdtemp(), limit=0).enabled
False
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wilberviz.solver.pendulum.cache import Cache, source_fingerprint
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.solvers.generalized_alpha import State
from wilberviz.solver.studies.simulation import RunSettings

FORMAT = 1                         # the layout of an entry; a new layout makes new keys
DEFAULT_LIMIT = 2_000_000_000      # [bytes] 2 GB: about forty runs of 120 s at 128 elements
SIZE_ENV = "WILBERVIZ_RUN_CACHE_SIZE"
SUFFIX = {"": 1, "k": 10**3, "m": 10**6, "g": 10**9, "t": 10**12}
# the arrays of an entry, one row per frame (what wilberviz.live.Timeline keeps)
FRAME_ARRAYS = ("t", "step", "bob", "spring", "energies", "newton", "residual", "clearance")
STATE_ARRAYS = ("q", "u", "a", "udot", "la")


class CacheSizeError(ValueError):
    """A size that is not one; the message is one line naming where it came from."""


def parse_size(text: str, what: str = SIZE_ENV) -> int:
    """Bytes of ``text``: a number with an optional K, M, G or T (powers of 1000), e.g. ``2G``, ``500M``."""
    s = str(text).strip().lower().removesuffix("b")
    unit = s[-1:] if s[-1:] in SUFFIX and s[-1:] else ""
    try:
        value = float(s[:-1] if unit else s)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise CacheSizeError(f"{what} = {text!r} is not a size: give bytes or a number with K, M or G "
                             "(e.g. 2G, 500M; 0 turns the run cache off)")
    return int(round(value * SUFFIX[unit]))


def version() -> str:
    try:
        return importlib.metadata.version("wilberviz")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def run_key(params: Parameters, settings: RunSettings) -> dict:
    """What the frames of a run depend on (JSON-able; floats kept exactly)."""
    s = settings
    return {"format": FORMAT, "solver": source_fingerprint(), "wilberviz": version(),
            "parameters": params.to_dict(),
            "run": {"dt": s.dt, "rho_inf": s.rho_inf, "start": s.start, "displacement": s.displacement,
                    "twist": s.twist, "fps": s.fps, "error_tolerance": s.error_tolerance}}


def digest(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:32]


def _npy_header(f) -> tuple[tuple, np.dtype]:
    """(shape, dtype) of the .npy stream ``f``, read up to its data (C order only)."""
    version = np.lib.format.read_magic(f)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read(f)
    if fortran:
        raise ValueError("a Fortran-ordered array")
    return shape, dtype


@dataclass
class CachedRun:
    """An entry: ``arrays`` (:data:`FRAME_ARRAYS` but the spring, one row per frame, and
    ``energy_keys``), the spring's control points read by :meth:`spring` (straight into the caller's
    array: a 120 s entry is 44 MB), ``meta`` (``seconds`` [s], ``z_eq`` [m], ``alpha_eq`` [rad],
    ``E_eq`` [J], ``error``: the one-line reason where the run failed, else None) and ``state`` and
    ``state_step``: where the solver goes on (None after a failed step)."""

    path: Path
    arrays: dict
    meta: dict
    state: State | None
    state_step: int | None
    spring_shape: tuple = ()

    def spring(self, out: np.ndarray | None = None) -> np.ndarray:
        """The control points (frames, nbasis, 12) float32, into ``out`` if given (ValueError, OSError
        or zipfile.BadZipFile if the file went bad meanwhile)."""
        out = np.empty(self.spring_shape, np.float32) if out is None else out
        if out.shape != self.spring_shape or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise ValueError(f"spring {self.spring_shape} float32 does not fit {out.shape} {out.dtype}")
        with zipfile.ZipFile(self.path) as z, z.open("spring.npy") as f:
            shape, dtype = _npy_header(f)
            if shape != self.spring_shape or dtype != np.float32:
                raise ValueError("the entry changed")
            view, got = memoryview(out).cast("B"), 0
            while got < len(view):
                k = f.readinto(view[got:])
                if not k:
                    raise ValueError("a truncated entry")
                got += k
        return out

    @property
    def seconds(self) -> float:
        return float(self.meta["seconds"])

    @property
    def frames(self) -> int:
        return len(self.arrays["t"])


class RunCache:
    """Finished runs in ``directory`` (None: no cache), at most ``limit`` bytes (0: no cache)."""

    def __init__(self, directory: str | os.PathLike | None, limit: int = DEFAULT_LIMIT):
        self.directory = None if directory is None or limit <= 0 else Path(directory)
        self.limit = int(limit)
        self._lock = threading.Lock()

    @classmethod
    def default(cls, limit: int | None = None) -> RunCache:
        """``runs/`` under the static cache's directory; ``limit`` from ``$WILBERVIZ_RUN_CACHE_SIZE`` unless
        given (a bad value raises :class:`CacheSizeError`)."""
        root = Cache.default().directory
        if limit is None:
            text = os.environ.get(SIZE_ENV)
            limit = DEFAULT_LIMIT if text is None or not text.strip() else parse_size(text)
        return cls(None if root is None else root / "runs", limit)

    @property
    def enabled(self) -> bool:
        return self.directory is not None

    def path(self, params: Parameters, settings: RunSettings) -> Path | None:
        return None if self.directory is None else self.directory / f"run-{digest(run_key(params, settings))}.npz"

    # -- reading -------------------------------------------------------------------------------
    def load(self, params: Parameters, settings: RunSettings) -> CachedRun | None:
        """The entry of this run, or None (also for an unreadable or corrupt one, which is removed).
        A hit counts as a use: the entry becomes the most recently used."""
        path = self.path(params, settings)
        if path is None or not path.is_file():
            return None
        key = run_key(params, settings)
        try:
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["meta"]))
                if meta.get("key") != key:
                    return None                       # (another run under the same digest: none here)
                arrays = {k: f[k] for k in FRAME_ARRAYS if k != "spring"}
                arrays["energy_keys"] = tuple(str(k) for k in f["energy_keys"])
                state = step = None
                if meta.get("state") is not None:
                    st = meta["state"]
                    state = State(float(st["t"]), *(f[f"state_{k}"] for k in STATE_ARRAYS),
                                  int(st["iterations"]), float(st["residual"]))
                    step = int(st["step"])
            with zipfile.ZipFile(path) as z, z.open("spring.npy") as f:
                spring_shape, dtype = _npy_header(f)
            n = len(arrays["t"])
            if n == 0 or any(len(arrays[k]) != n for k in arrays if k != "energy_keys") or len(spring_shape) != 3 \
                    or spring_shape[0] != n or spring_shape[2] != 12 or dtype != np.float32:
                raise ValueError("frame arrays of different lengths")
        except Exception:                             # a truncated or foreign file: computed again
            self._remove(path)
            return None
        try:
            os.utime(path)                            # least recently used goes first
        except OSError:
            pass
        return CachedRun(path, arrays, meta, state, step, tuple(spring_shape))

    # -- writing -------------------------------------------------------------------------------
    def save(self, params: Parameters, settings: RunSettings, arrays: dict, meta: dict,
             state: State | None = None, state_step: int | None = None) -> Path | None:
        """Write an entry (atomically: a reader sees the whole file or none), then drop the least
        recently used entries beyond the limit. None if there is no cache or it cannot be written."""
        path = self.path(params, settings)
        if path is None:
            return None
        meta = {**meta, "key": run_key(params, settings), "created": time.time(),
                "state": None if state is None else {"t": state.t, "iterations": int(state.iterations),
                                                     "residual": float(state.residual), "step": int(state_step)}}
        out = {k: np.asarray(arrays[k]) for k in FRAME_ARRAYS}
        out["energy_keys"] = np.array(list(arrays["energy_keys"]), dtype=str)
        out["meta"] = np.array(json.dumps(meta))
        if state is not None:
            out.update({f"state_{k}": np.asarray(getattr(state, k)) for k in STATE_ARRAYS})
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp.npz")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(tmp, **out)                      # uncompressed: a hit loads in a fraction of a second
            os.replace(tmp, path)
        except OSError:
            self._remove(tmp)
            return None
        self.evict(keep=path)
        return path

    def entries(self) -> list[tuple[Path, int, float]]:
        """(path, bytes, last use) of every entry, least recently used first."""
        if self.directory is None:
            return []
        out = []
        for p in self.directory.glob("run-*.npz"):
            try:
                st = p.stat()
            except OSError:
                continue
            out.append((p, st.st_size, st.st_mtime))
        return sorted(out, key=lambda e: e[2])

    def size(self) -> int:
        return sum(n for _, n, _ in self.entries())

    def evict(self, keep: Path | None = None) -> list[Path]:
        """Remove the least recently used entries until the cache fits its limit (``keep`` last of all)."""
        with self._lock:
            entries = self.entries()
            total = sum(n for _, n, _ in entries)
            order = [e for e in entries if e[0] != keep] + [e for e in entries if e[0] == keep]
            removed = []
            for p, n, _ in order:
                if total <= self.limit:
                    break
                self._remove(p)
                total -= n
                removed.append(p)
            return removed

    @staticmethod
    def _remove(path: Path) -> None:
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass
