"""How local worker processes start (torch-free, so that the command line can start them first).

Local workers fork from a server that imports torch and the model once (a worker
then starts in a fraction of a second instead of importing them anew, and the
server has started no threads, so forking it is safe); where there is no fork
server (Windows), they are spawned.
"""

from __future__ import annotations

import multiprocessing
from multiprocessing.context import BaseContext

__all__ = ["worker_context", "start_server"]

#: What a worker needs, imported once by the fork server that local workers are forked from.
PRELOAD = ("torch", "pytorch_kinematics", "imagery.infant", "imagery.sequencing", "imagery.abilities")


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
