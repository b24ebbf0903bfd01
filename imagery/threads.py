"""One torch thread for the model's own tensors, scoped to each call.

The model's tensors are small (a batch of 40 rollouts, 64x64 images): torch's
intra-op threads cost more in start-up and contention than they gain, and on a
busy many-core machine they make a rollout many times slower.  The calls that
compute those tensors (:meth:`~imagery.playground.Playground.perform`,
:meth:`~imagery.vision.Camera.see`) run on one thread and give the caller its own
setting back when they return, so nothing changes ``torch.get_num_threads()``
behind the user's back.  Processes, not threads, run infants in parallel
(:mod:`imagery.experiment`).

``torch.set_num_threads`` is process-wide: a call made from another Python thread
while one of these runs sees one thread too.

A process forked from one that has used torch's OpenMP pool (``gymnasium.vector.AsyncVectorEnv``
with its default ``fork`` context, ``multiprocessing`` on Linux) cannot use that pool: its
threads were not copied, and the first parallel region waits for them forever (libgomp does not
support fork).  Importing this module registers a fork handler that gives the child one torch
thread, so nothing in it enters the pool (:func:`_after_fork`).
"""

from __future__ import annotations

import functools
import os
import threading
from typing import Any, Callable, TypeVar, cast

import torch

__all__ = ["one_thread"]

_depth = threading.local()
F = TypeVar("F", bound=Callable[..., Any])


def one_thread(function: F) -> F:
    """Decorator: run ``function`` with one torch intra-op thread, then restore the caller's."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if getattr(_depth, "inside", False):
            return function(*args, **kwargs)
        previous = torch.get_num_threads()
        _depth.inside = True
        torch.set_num_threads(1)
        try:
            return function(*args, **kwargs)
        finally:
            torch.set_num_threads(previous)
            _depth.inside = False

    return cast(F, wrapper)


def _after_fork() -> None:
    """In a forked child: one torch thread (the parent's OpenMP pool is not in the child)."""
    torch.set_num_threads(1)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)
