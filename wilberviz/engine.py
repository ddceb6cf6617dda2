"""The engine that runs the CLI's many FE computations: dask.distributed.

``wilberviz study``, ``tune`` and ``sweep`` hand their independent runs to the same engine:

- :func:`dask_client`: by default a ``LocalCluster`` with one single-threaded worker process per core
  (BLAS, OpenMP and numba pinned to one thread; forked from the command's process on Linux, so that
  it starts with what that process has loaded); ``--scheduler tcp://HOST:PORT`` submits to a running
  cluster instead (dask-jobqueue on Slurm, a Kubernetes deployment, ``dask scheduler`` + ``dask
  worker`` by hand), whose workers must have this package installed. On the local cluster a worker
  that dies is replaced by its nanny and its task retried once.
- :class:`DaskMap`: the cluster as the ``run_map`` of :mod:`wilberviz.solver.studies.parallel` (what
  :func:`~wilberviz.solver.studies.tune.tune_nuts` and :func:`~wilberviz.solver.studies.modes.sweep`
  take), so that ``solver/`` knows no engine.
- :func:`engine_map`: both for a command, with its one-line errors and the line saying where the runs go
  (the local cluster started there or, :class:`FirstCallMap`, at the map's first call).
"""

from __future__ import annotations

import importlib.metadata
import logging
import os
import signal
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager

import typer

CONNECT_TIMEOUT_S = 3.0


class SchedulerError(ValueError):
    """A bad ``--scheduler`` or ``--workers``, or nothing answering there: one line, exit code 2."""


class EngineError(RuntimeError):
    """The local cluster did not start: one line, exit code 1."""


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text}"[:500]


def version() -> str:
    try:
        return importlib.metadata.version("wilberviz")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def limit_threads() -> None:
    """One BLAS/OpenMP thread in this worker: the local cluster's thread-count variables reach only a
    spawned worker (not a forked one, :func:`start_method`), and another cluster's workers may not
    have them. numba's own threads are not used by the kernels."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def check_options(scheduler: str | None, workers: int | None) -> None:
    """SchedulerError for ``--workers`` with ``--scheduler``, out of range, or an address that is not one."""
    if workers is not None and scheduler is not None:
        raise SchedulerError("--workers sizes the local cluster: not with --scheduler (the cluster has its own)")
    if workers is not None and not 1 <= workers <= 512:
        raise SchedulerError(f"--workers {workers} is out of range: must lie in [1, 512]")
    if scheduler is not None:
        _check_address(scheduler)


def _check_address(address: str) -> None:
    proto, sep, rest = address.partition("://")
    if not sep:
        rest, proto = address, "tcp"
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls", "ws", "wss", "inproc", "ucx") or not host or not port.isdigit() \
            or not 0 < int(port) <= 65535:
        raise SchedulerError(f"--scheduler {address!r}: expected tcp://HOST:PORT (the port in [1, 65535])")


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None,
                dashboard_address: str | None = "127.0.0.1:8787") -> Iterator:
    """A dask.distributed Client: on ``scheduler`` (SchedulerError within seconds if nothing answers
    there), or on a new LocalCluster of ``workers`` (default: one per core) single-threaded worker
    processes whose task is retried once when its worker dies; closed (the local cluster shut down)
    on leaving."""
    import dask
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    cluster = None
    if scheduler is not None:
        _check_address(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            why = "nothing accepted a connection" if "Timed out" in str(exc) else " ".join(str(exc).split())
            raise SchedulerError(f"--scheduler {scheduler}: no dask scheduler answers there ({why} within "
                                 f"{CONNECT_TIMEOUT_S:g} s)") from None
    else:
        n = local_workers(workers)
        one = "1"
        with dask.config.set({"distributed.scheduler.allowed-failures": 1,     # a dead worker's task: one retry
                              "distributed.worker.multiprocessing-method": start_method(),
                              "distributed.admin.system-monitor.gil.enabled": False,
                              # dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536: glibc then
                              # hands back and faults in again the step's temporaries, 130 000 page faults
                              # and 0.4 s of system time in a 5 s tune run (against 5 000); glibc's own
                              # adaptive threshold instead (a user's variable of that name still wins)
                              "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            dash = dashboard_address if has_dashboard() else None
            try:
                with warnings.catch_warnings():
                    # a dashboard port in use: dask takes another and says so; the line of `where` names it
                    warnings.filterwarnings("ignore", "Port .* is already in use", UserWarning)
                    cluster = LocalCluster(
                        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=dash,
                        # without the dashboard the scheduler still serves its other HTTP routes, at 8787
                        # unless told: anywhere free instead
                        scheduler_kwargs=None if dash else {"dashboard_address": "127.0.0.1:0"},
                        silence_logs=logging.ERROR, preload=["wilberviz.engine"],           # dask_setup
                        env={"OMP_NUM_THREADS": one, "OPENBLAS_NUM_THREADS": one, "MKL_NUM_THREADS": one,
                             "NUMBA_NUM_THREADS": one})
            except (RuntimeError, OSError, TimeoutError) as exc:
                raise EngineError(f"the local cluster of {n} workers did not start ({one_line(exc)})") from None
            client = Client(cluster)
    try:
        yield client
    finally:
        try:
            client.close()
        finally:
            if cluster is not None:
                cluster.close()


def dask_setup(worker) -> None:
    """The local cluster's workers preload this module, and dask calls this as each starts: Ctrl-C
    in a terminal reaches the whole process group, and the command's own process handles it (cancels
    what is left, shuts the cluster down), so the workers ignore it rather than die printing
    tracebacks. Nor do they print the traceback of a heartbeat that found the scheduler gone: it
    lives in the command's process, and is gone when the command ends (an interrupted study printed
    one on a loaded host)."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:                      # not the worker's main thread: leave it
        pass
    logging.getLogger("distributed.worker").addFilter(_not_a_lost_heartbeat)


def _not_a_lost_heartbeat(record: logging.LogRecord) -> bool:
    return not record.getMessage().startswith("Failed to communicate with scheduler during heartbeat")


def local_workers(workers: int | None) -> int:
    """The local cluster's size: ``--workers``, by default one per core."""
    return workers or os.cpu_count() or 1


_COMMAND_PROCESS = False


def command_process() -> None:
    """Mark this process as a command's own (the CLI's entry point calls this): its local cluster may
    fork its workers (:func:`start_method`). A process that merely imports the engine - a test
    runner's, a notebook's - spawns them."""
    global _COMMAND_PROCESS
    _COMMAND_PROCESS = True


def start_method() -> str:
    """How the local cluster starts its workers: ``fork`` on Linux in a command's process
    (:func:`command_process`) that runs no thread besides its main one, where the dask configuration
    keeps its default (``spawn``); else the configured method. A forked worker starts in 0.2 s
    instead of 0.8-0.9 s and inherits what the command's process has imported and loaded (numpy,
    scipy, the solver, numba's compiled kernels: 1-2 s off each worker's first run); the thread-count
    variables come too late for it, so each task limits BLAS to one thread itself
    (:func:`limit_threads`). A fork copies only the thread that forks: whatever the others held stays
    held in the child, and what only their frames referenced is freed there (in the test suite a PyAV
    decoder's thread pool, freed so, hung a forked worker for good; the test runner's threads were
    started below ``threading``, which does not count them). So only a process whose state the
    command knows forks: a command's, whose only other threads are then the cluster's own (dask
    supports that). macOS's system libraries do not survive a fork: spawn there."""
    import threading

    import dask

    method = dask.config.get("distributed.worker.multiprocessing-method", "spawn")   # distributed's default
    known = _COMMAND_PROCESS and threading.active_count() == 1
    return "fork" if method == "spawn" and known and sys.platform.startswith("linux") else method


def has_dashboard() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def check_workers(client) -> dict:
    """{worker address: wilberviz version} of the cluster's workers (SchedulerError where a worker
    cannot import wilberviz: the runs need it there)."""
    try:
        found = client.run(importlib.metadata.version, "wilberviz")
    except importlib.metadata.PackageNotFoundError:
        raise SchedulerError("the cluster's workers cannot import wilberviz: install it there "
                             f"(pip install wilberviz=={version()})") from None
    return found


def worker_count(client) -> int:
    """The threads the cluster's workers run tasks on (one per worker on the local cluster)."""
    return max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()))


def where(client, scheduler: str | None, dashboard: bool = True) -> str:
    """'running on ...; dashboard: ...': the line a command prints before its runs (a local cluster
    started without its dashboard: 'running on ...' alone)."""
    n = len(client.scheduler_info().get("workers", {}))
    place = scheduler or f"a local cluster of {n} single-threaded worker{'' if n == 1 else 's'}"
    if not (dashboard or scheduler):
        return f"running on {place}"
    dash = client.dashboard_link if (scheduler or has_dashboard()) else "(none: pip install bokeh)"
    return f"running on {place}; dashboard: {dash}"


def _call(fn: Callable, item):
    """``fn(item)`` on a worker, with one BLAS thread."""
    limit_threads()
    return fn(item)


class DaskMap:
    """A Dask client as a ``run_map``: ``map(fn, items)`` runs one task per item on the cluster and
    returns the results in order (a task's exception is raised here; Ctrl-C cancels the tasks). ``fn``
    goes to every worker once (scattered), however much data it holds, not once per task."""

    def __init__(self, client):
        self.client = client
        self.workers = worker_count(client)

    def __call__(self, fn: Callable, items: Sequence) -> list:
        from distributed import as_completed

        items = list(items)
        [shared] = self.client.scatter([fn], broadcast=True, hash=False)
        futures = self.client.map(_call, [shared] * len(items), items, pure=False)
        order = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(futures)
        try:
            # as they finish (a gather stopped by Ctrl-C leaves tasks that print tracebacks at the exit)
            for done in as_completed(futures):
                out[order[done.key]] = done.result()
            return out
        except BaseException:
            self.client.cancel(futures)
            raise
        finally:
            shared.release()


class FirstCallMap:
    """The run map of a local cluster that starts at the map's first call, so that its workers fork
    from a process that has built the model and loaded its kernels (:func:`start_method`); prints
    ``announce(client)`` then. Its clients close with ``stack``."""

    def __init__(self, stack: ExitStack, workers: int | None, announce: Callable, **options):
        self.workers = local_workers(workers)
        self._stack, self._announce, self._options = stack, announce, options
        self._map: DaskMap | None = None

    @property
    def forks_at_first_call(self) -> bool:
        """Whether the workers yet to start will fork from this process (:func:`start_method`)."""
        return self._map is None and start_method() == "fork"

    def __call__(self, fn: Callable, items: Sequence) -> list:
        if self._map is None:
            client = self._stack.enter_context(dask_client(None, self.workers, **self._options))
            self._announce(client)
            self._map = DaskMap(client)
        return self._map(fn, items)


@contextmanager
def engine_map(scheduler: str | None, workers: int | None, dashboard: bool = True,
               at_first_call: bool = False) -> Iterator[DaskMap | FirstCallMap]:
    """The run map of a command's ``--scheduler``/``--workers``: a one-line error and exit code 2 for
    bad options or an unreachable scheduler, exit code 1 if the local cluster does not start or a
    run's worker dies twice, 130 after Ctrl-C (the runs left cancelled); prints where the runs go.
    ``dashboard=False`` starts a local cluster without its dashboard (0.18 s instead of 0.7 s: for a
    command of seconds); ``at_first_call`` starts it at the map's first call (:class:`FirstCallMap`:
    for a command that prepares before its runs, with no thread of its own running then)."""
    from distributed import KilledWorker

    options = {} if dashboard else {"dashboard_address": None}
    try:
        check_options(scheduler, workers)
        with ExitStack() as stack:
            if scheduler is None and at_first_call:
                yield FirstCallMap(stack, workers, lambda c: typer.echo(where(c, None, dashboard), err=True),
                                   **options)
                return
            client = stack.enter_context(dask_client(scheduler, workers, **options))
            if scheduler is not None:
                check_workers(client)
            typer.echo(where(client, scheduler, dashboard), err=True)
            yield DaskMap(client)
    except KeyboardInterrupt:
        typer.echo("interrupted: the runs not finished were cancelled", err=True)
        raise typer.Exit(130) from None
    except KilledWorker as exc:
        typer.echo(f"error: a run's worker died twice (it was retried once): {one_line(exc)}", err=True)
        raise typer.Exit(1) from None
    except SchedulerError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except EngineError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
