"""glibc's allocator in a long app session: fewer arenas, free pages handed back.

``wilberviz serve`` restarts its run whenever a slider moves; each run fills a timeline of frames that
is freed when the run is replaced. glibc keeps freed pages for reuse (per arena), so without these two
measures the server's memory creeps up over a lecture (docs/performance.md, "Memory of an app session:
the allocator's free pages handed back"). Elsewhere than glibc both do nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import lru_cache

MALLOC_ARENAS = 2            # glibc's malloc arenas at most (see limit_malloc_arenas)


@lru_cache(maxsize=1)
def _libc():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def limit_malloc_arenas(n: int = MALLOC_ARENAS) -> bool:
    """At most ``n`` glibc malloc arenas for the threads started from now on; True if glibc took it.

    glibc gives a new thread an arena of its own (up to eight per core) and keeps in it what is freed
    there. Each restart starts a worker thread that fills its timeline with frames, later freed from
    other threads: arena after arena filled to the size of a run and stayed so (RSS rose by ~75 MB in 6
    minutes of restarts here, with the Python objects traced by tracemalloc flat at 113 MB). Two arenas
    are shared by all threads, so a run reuses what the one before it freed."""
    libc = _libc()
    try:
        return libc is not None and libc.mallopt(-8, n) == 1      # M_ARENA_MAX
    except AttributeError:                 # not glibc
        return False


def trim_malloc() -> None:
    """Hand the heap's free pages back to the system (glibc's malloc_trim, under 1 ms here; nothing
    elsewhere)."""
    libc = _libc()
    try:
        if libc is not None:
            libc.malloc_trim(0)
    except AttributeError:
        pass
