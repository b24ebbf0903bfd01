"""How local worker processes start (torch-free, so that the command line can start them first).

Local workers fork from a server that imports torch and the model once (a worker
then starts in a fraction of a second instead of importing them anew, and the
server has started no threads, so forking it is safe); where there is no fork
server (Windows), they are spawned.

Every local worker exits when the process that started it dies, even by SIGKILL
(:func:`exit_with_run`): a pool of :func:`tied_pool` leaves no worker, fork server or
resource tracker behind.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from multiprocessing.connection import Connection
from multiprocessing.context import BaseContext

__all__ = ["worker_context", "start_server", "exit_with_run", "tied_pool"]

#: What a worker needs, imported once by the fork server that local workers are forked from.
PRELOAD = ("torch", "pytorch_kinematics", "imagery.infant", "imagery.sequencing", "imagery.chain")


def worker_context() -> BaseContext:
    """The multiprocessing context local workers start from."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    return context


def start_server() -> None:
    """Start the fork server now, so that its imports overlap the caller's own start-up."""
    if worker_context().get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def exit_with_run(run_alive: Connection) -> None:
    """In a worker: exit once the run dies (SIGKILL, the OOM killer, a SIGTERM it does not handle),
    which cannot shut its pool down.  ``run_alive`` is the read end of a pipe whose write end only
    the run holds: it reads end-of-file once the run is gone, zombie or not.  (The worker's parent
    is the fork server, not the run; and the fork server and multiprocessing's resource tracker
    exit only once every worker has closed its end of their pipes, so this takes them along too.)"""

    def watch() -> None:
        try:
            run_alive.recv_bytes()  # nothing is ever sent: this returns at the run's death
        except (EOFError, OSError):
            pass
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="imagery-exit-with-run").start()


@contextmanager
def tied_pool(max_workers: int) -> Iterator[ProcessPoolExecutor]:
    """A process pool of local workers (:func:`worker_context`) that exit when this process dies."""
    context = worker_context()
    run_alive, alive = context.Pipe(duplex=False)
    try:
        with ProcessPoolExecutor(max_workers=max_workers, mp_context=context, initializer=exit_with_run,
                                 initargs=(run_alive,)) as pool:
            yield pool
    finally:
        run_alive.close()
        alive.close()
