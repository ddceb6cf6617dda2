"""A disk cache of static solutions, so that a command or a restart does not solve again what an
earlier one solved: the equilibrium under gravity (a load-stepping continuation, about a second) and
the tangent stiffnesses at it (four more static solves).

An entry's key is a hash of what the solution depends on (the caller's key, e.g.
:func:`wilberviz.solver.pendulum.model.statics_key`) and of the source code of the physics package
(all of ``solver/``), so that any change of the physics code makes new entries. The directory is
``$WILBERVIZ_CACHE_DIR``, by default ``~/.cache/wilberviz``; ``WILBERVIZ_CACHE_DIR=off`` disables the
cache. A missing, unreadable or unwritable cache is never an error: the solution is then computed.

>>> import tempfile, numpy as np
>>> c = Cache(tempfile.mkdtemp())
>>> c.load("demo", ("a", 1)) is None
True
>>> c.save("demo", ("a", 1), x=np.arange(3)); c.load("demo", ("a", 1))["x"]
array([0, 1, 2])
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

SOLVER_ROOT = Path(__file__).resolve().parents[1]      # solver/ (imported as wilberviz.solver)


def sources() -> list[Path]:
    """The physics package's Python files, in path order."""
    return sorted(SOLVER_ROOT.rglob("*.py"))


@lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """sha256 of the physics package's Python sources, every folder of it (their paths and contents,
    in path order): a change of the beam's kernels makes new entries as a change here does."""
    h = hashlib.sha256()
    for path in sources():
        h.update(path.relative_to(SOLVER_ROOT).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


class Cache:
    """Arrays stored under (kind, key) as ``.npz`` files in ``directory`` (None: no cache)."""

    def __init__(self, directory: str | os.PathLike | None):
        self.directory = None if directory is None else Path(directory)

    @classmethod
    def default(cls) -> Cache:
        d = os.environ.get("WILBERVIZ_CACHE_DIR", str(Path.home() / ".cache" / "wilberviz"))
        return cls(None if d.strip().lower() in ("off", "none", "") else d)

    def _path(self, kind: str, key) -> Path:
        digest = hashlib.sha256((repr(key) + source_fingerprint()).encode()).hexdigest()[:24]
        return self.directory / f"{kind}-{digest}.npz"

    def load(self, kind: str, key) -> dict | None:
        if self.directory is None:
            return None
        try:
            with np.load(self._path(kind, key)) as f:
                return {k: f[k] for k in f.files}
        except (OSError, ValueError, EOFError):
            return None

    def save(self, kind: str, key, **arrays) -> None:
        if self.directory is None:
            return
        path = self._path(kind, key)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            np.savez(tmp, **arrays)
            os.replace(tmp, path)          # (atomic: a reader sees the whole file or none)
        except OSError:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
