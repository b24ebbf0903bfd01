"""Running the experiment: each infant developed and tested in a worker (local processes or
Dask), stored as it finishes; an infant that fails is reported (its error, the command
that reruns it) while the others go on; Ctrl-C or SIGTERM stops the workers at once and
keeps every infant that finished; a run killed outright (SIGKILL) takes its workers along."""

from __future__ import annotations

import os
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Callable, Iterator

from .. import limits
from ..config import ConfigError
from ..limits import show
from ..workers import exit_with_run, worker_context
from .design import ExperimentConfig, Job
from .designs import design_of
from .lock import locked
from .storage import identify, prepare, store

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

#: Stores one finished infant: (its results record, its checkpoint's bytes).
OnDone = Callable[[dict, bytes], None]

__all__ = ["ExperimentInterrupted", "SCHEDULER_TIMEOUT", "STOP_GRACE", "connect", "run", "run_job", "worker_context"]

def run_job(config: ExperimentConfig, job: Job) -> tuple[dict, bytes]:
    """What a worker runs: ``job`` by its config's design (:meth:`~imagery.experiment.designs.Design.run_job`),
    returning (its record, its checkpoint's bytes).

    The worker touches no shared files: the caller writes what it returns, so a
    Dask worker needs no access to the output folder and a killed worker leaves
    nothing half-written.  The pools look this name up when they submit, so a test
    may replace it (``tests/_faulty.py``).
    """
    return design_of(config).run_job(config, job)


class ExperimentInterrupted(Exception):
    """Ctrl-C, SIGTERM or SIGHUP: the run stopped its workers; every finished infant is kept.

    ``signum`` is the signal (``signal.SIGINT``, ``signal.SIGTERM`` or ``signal.SIGHUP``), ``kept`` the
    number of finished infants in the output folder.
    """

    def __init__(self, signum: int = signal.SIGINT, kept: int = 0):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum, self.kept = signum, kept


#: How long ``--scheduler`` may take to answer before the run is refused (seconds).
SCHEDULER_TIMEOUT = 10.0
#: The signals that stop a run (SIGHUP: its terminal was closed), each like Ctrl-C.
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
#: How long stopped workers get to exit on SIGTERM before they are killed (seconds).
STOP_GRACE = 1.0


# -- stopping: signals, workers -------------------------------------------------------------


class _Stop(BaseException):
    """Raised in the main thread by SIGINT / SIGTERM while a run is in progress (a BaseException,
    so that no ``except Exception`` on the way mistakes it for a failing infant)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class _Signals:
    """SIGINT, SIGTERM and SIGHUP (a closed terminal) stop the run; while finished work is being
    written they wait until it is whole."""

    def __init__(self) -> None:
        self.deferring = 0
        self.pending: int | None = None
        self.previous: dict[int, Any] = {}

    def handle(self, signum: int, frame: FrameType | None) -> None:
        if self.deferring:
            self.pending = self.pending or signum
            return
        raise _Stop(signum)

    @contextmanager
    def installed(self) -> Iterator[_Signals]:
        if threading.current_thread() is not threading.main_thread():
            yield self  # signals can only be handled in the main thread: leave them alone
            return
        for signum in STOP_SIGNALS:
            self.previous[signum] = signal.signal(signum, self.handle)
        try:
            yield self
        finally:
            for signum, handler in self.previous.items():
                signal.signal(signum, handler)

    @contextmanager
    def deferred(self) -> Iterator[None]:
        """Signals that arrive inside are raised on the way out, once the block is done."""
        self.deferring += 1
        try:
            yield
        finally:
            self.deferring -= 1
            if not self.deferring and self.pending is not None:
                signum, self.pending = self.pending, None
                raise _Stop(signum)


def _worker_init(environment: dict[str, str], run_alive: Connection, report: Connection) -> None:
    """Worker initializer.  The run's environment, as a spawned worker would have it (a fork
    server keeps the one it started with).  Ctrl-C reaches the whole process group: the parent
    handles it (it stops the workers); a worker that took it would report it as the result of
    its infant and go on to the next one.

    And: end this worker when the run dies (SIGKILL, the OOM killer), which cannot shut its pool
    down (:func:`~imagery.workers.exit_with_run`, ``run_alive``).

    ``report``: the write end of a pipe on which the worker tells the run its process id, so
    that the run can stop it at once (:func:`_stop_workers`)."""
    report.send_bytes(str(os.getpid()).encode())  # one short write: atomic among the workers
    os.environ.clear()
    os.environ.update(environment)
    for signum in STOP_SIGNALS:  # the run stops its workers itself (SIGTERM from it still ends one)
        if signum != signal.SIGTERM:
            signal.signal(signum, signal.SIG_IGN)
    exit_with_run(run_alive)


def _stop_workers(reports: Connection) -> None:
    """Stop a pool's workers now: SIGTERM, then SIGKILL after :data:`STOP_GRACE`.  ``reports`` is the
    read end of the pipe on which each worker told its process id (:func:`_worker_init`); the
    workers are the fork server's children, not the run's, so they are waited for by their id."""
    pids = []
    while reports.poll():
        pids.append(int(reports.recv_bytes()))

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except (ProcessLookupError, PermissionError):
            return False
        return True

    for sig, grace in ((signal.SIGTERM, STOP_GRACE), (signal.SIGKILL, 5.0)):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + grace
        while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.01)
        pids = [pid for pid in pids if alive(pid)]
        if not pids:
            return


def _reason(error: BaseException) -> str:
    """An infant's error as one short line."""
    text = " ".join(str(error).split()) or "(no message)"
    text = text if len(text) <= 300 else text[:297] + "..."
    return f"{type(error).__name__}: {text}"


def _store_or_fail(on_done: OnDone, result: tuple[dict, bytes], job: Job, failed: dict) -> None:
    """Store a finished infant; results that cannot be stored (not JSON-able, NaN) fail that infant
    alone.  A disk that cannot be written to (OSError) stops the run."""
    try:
        on_done(*result)
    except (TypeError, ValueError) as error:
        failed[job.name] = f"its results cannot be stored ({_reason(error)})"


def _local(config: ExperimentConfig, todo: list[Job], workers: int, on_done: OnDone, signals: _Signals, retries: int = 1) -> dict[str, str]:
    """Run jobs on local worker processes; a failing infant or a dying worker costs only that infant.

    A job that raises is recorded in ``failed`` and the others go on.  A dead worker
    breaks the whole pool, so every unfinished job comes back broken; those are rerun
    one at a time in a pool of their own, where a death can only be their own
    (retried ``retries`` times, then reported).  On a signal the workers are stopped
    at once and whatever finished is stored.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    context = worker_context()
    failed: dict[str, str] = {}
    run_alive, alive = context.Pipe(duplex=False)  # see _worker_init; closed when the workers are done

    def pool_run(jobs_: list[Job], size: int) -> list[Job]:
        broken: list[Job] = []
        handled = set()
        reports, report = context.Pipe(duplex=False)  # the workers' process ids (_stop_workers)
        pool = ProcessPoolExecutor(max_workers=size, mp_context=context, initializer=_worker_init,
                                   initargs=(dict(os.environ), run_alive, report))
        futures = {}
        try:
            for job in jobs_:
                futures[pool.submit(run_job, config, job)] = job
            for future in as_completed(futures):
                job = futures[future]
                handled.add(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken.append(job)
                    continue
                except Exception as error:  # this infant failed; the others go on
                    failed[job.name] = _reason(error)
                    continue
                _store_or_fail(on_done, result, job, failed)
        except _Stop:
            with signals.deferred():  # a second Ctrl-C waits for this
                _stop_workers(reports)
                for future, job in futures.items():  # finished, but not yet stored: keep them
                    if future not in handled and future.done() and not future.cancelled() and future.exception() is None:
                        on_done(*future.result())
            raise
        except BaseException:
            _stop_workers(reports)
            raise
        finally:
            with signals.deferred():  # a pool shut down half way would leak its semaphores
                pool.shutdown(wait=True, cancel_futures=True)
            reports.close()
            report.close()
        return broken

    try:
        for job in pool_run(todo, min(workers, len(todo))):
            for _ in range(retries + 1):
                if not pool_run([job], 1):  # finished, or failed with an error of its own
                    break
            else:
                failed[job.name] = "its worker process died"
    finally:
        run_alive.close()
        alive.close()
    return failed


def connect(scheduler: str) -> Any:
    """A Dask client for ``scheduler``, or :class:`ConfigError` within :data:`SCHEDULER_TIMEOUT` seconds."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install -e '.[cluster]' in a clone, 'icub-imagery[cluster]' otherwise") from None
    try:
        return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT}s")
    except Exception as error:  # malformed, unreachable, refused, timed out: all one-line refusals
        raise ConfigError(f"--scheduler {show(scheduler)}: cannot connect ({_reason(error)[:200]})") from None


def _dask(config: ExperimentConfig, todo: list[Job], client: Any, on_done: OnDone, signals: _Signals, retries: int = 1) -> dict[str, str]:
    from dask.distributed import as_completed

    failed: dict[str, str] = {}
    futures = {client.submit(run_job, config, job, key=f"imagery-{job.name}-{job.seed}", retries=retries, pure=False): job for job in todo}
    handled = set()
    try:
        for future in as_completed(futures):
            job = futures[future]
            handled.add(future.key)
            try:
                result = future.result()
            except Exception as error:  # a worker lost or a task error: only this infant is lost
                failed[job.name] = _reason(error)
                continue
            _store_or_fail(on_done, result, job, failed)
    except _Stop:
        with signals.deferred():
            for future, job in futures.items():
                if future.key not in handled and future.status == "finished":
                    try:
                        on_done(*future.result(timeout=5))
                    except Exception:
                        pass
            client.cancel(list(futures))
        raise
    return failed


def run(config: ExperimentConfig, out: str | Path, workers: int = 1, scheduler: str | None = None,
        resume: bool = False, progress: bool = True, only: list[str] | None = None) -> dict:
    """Run (or resume) the experiment into ``out``; returns {"table", "failed", "done", "skipped"}
    and what its design's :meth:`~imagery.experiment.designs.Design.finish` wrote.

    ``only``: names of the infants to run (the others are neither run nor required;
    those already finished in ``out`` still count in the summary).  Every check
    (config, workers, scheduler, output folder, the finished infants on resume)
    comes before anything is written.  ``out`` is locked for the run
    (:func:`~imagery.experiment.lock.locked`): another run of it, or a ``--resume``
    while this one runs, is refused with :class:`~imagery.experiment.lock.FolderInUse`.
    SIGINT and SIGTERM stop the workers and raise :class:`ExperimentInterrupted` once
    every finished infant is stored (and, at the end, once the design's outputs are whole).
    """
    from tqdm import tqdm

    # The final tables' intervals (experiment.statistics) import scipy.stats: imported before any
    # work, so that a memory limit too low for it fails here, not once every infant is done.
    import scipy.stats  # noqa: F401

    out = Path(out)
    if not isinstance(config, ExperimentConfig):
        raise ConfigError(f"config must be an ExperimentConfig, got {show(config)}")
    if scheduler is None:
        try:
            limits.check_workers(workers)
        except limits.LimitError as error:
            raise ConfigError(str(error)) from None
    design = design_of(config)
    names = {job.name for job in design.jobs(config)}
    for name in only or ():
        if name not in names:
            raise ConfigError(f"--only {show(name)}: not an infant of this experiment (names look like {min(names)})")
    client = connect(scheduler) if scheduler else None  # reachable, before any output
    outputs = None
    try:
        with locked(out):
            every, records = prepare(config, out, resume)
            selected = [job for job in every if only is None or job.name in only]
            todo = sorted((job for job in selected if job.name not in records), key=design.priority)  # longest first
            skipped = len(records)
            bar = tqdm(total=len(selected), initial=len(selected) - len(todo), unit="infant", desc="infants", disable=not progress, dynamic_ncols=True)
            signals = _Signals()

            def on_done(record: dict, data: bytes) -> None:
                record = identify(config, record, data)
                with signals.deferred():  # a signal now waits until both files are whole
                    store(out, record, data)
                    records[record["job"]] = record
                bar.update(1)

            try:
                with signals.installed():
                    try:
                        if not todo:
                            failed = {}
                        elif client is not None:
                            failed = _dask(config, todo, client, on_done, signals)
                        else:
                            failed = _local(config, todo, workers, on_done, signals)
                        if records:  # else nothing finished: no summary to write, say why instead
                            with signals.deferred():
                                outputs = design.finish(config, out, list(records.values()))
                    except _Stop as stop:
                        raise ExperimentInterrupted(stop.signum, len(records)) from None
            finally:
                bar.close()
    finally:
        if client is not None:
            client.close()
    if outputs is None:
        return {"table": [], "failed": failed, "done": 0, "skipped": 0, "records": []}
    return {"table": [], **outputs, "failed": failed, "done": len(records) - skipped, "skipped": skipped, "records": list(records.values())}
