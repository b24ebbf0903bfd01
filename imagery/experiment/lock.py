"""A run folder's lock: one run at a time uses a folder.

Without it a second run, or a ``--resume`` of a folder still in use, redoes the
unfinished infants alongside the first.  The lock is the operating system's
(``flock`` on POSIX, ``msvcrt.locking`` on Windows) on ``<folder>/.imagery-lock``:
it goes with the last file descriptor of the process that holds it, so a run that
was killed leaves no lock that blocks the next one (the file may stay; it is taken
over).  The file holds the holder's process id, for the refusal to name.
"""

from __future__ import annotations

import errno
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ..config import ConfigError
from .storage import check_output_folder

__all__ = ["LOCK_NAME", "FolderInUse", "locked"]

#: The lock file in a run folder.
LOCK_NAME = ".imagery-lock"


class FolderInUse(ConfigError):
    """Another run holds the folder's lock."""


try:
    import fcntl
except ImportError:  # Windows
    import msvcrt

    def _try_lock(fd: int) -> None:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined]  # Windows only
else:

    def _try_lock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


#: What a lock held by another process raises (the others are real errors: a read-only folder, ...).
_HELD = {errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES, getattr(errno, "EDEADLOCK", errno.EDEADLK)}


def _acquire(path: Path, flag: str) -> int:
    """Lock ``path`` (created if need be); its file descriptor.  :class:`FolderInUse` if another holds it."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            _try_lock(fd)
        except OSError as error:
            holder = _holder(fd)
            os.close(fd)
            if error.errno not in _HELD:
                raise
            by = f"another imagery run (process {holder})" if holder else "another imagery run"
            raise FolderInUse(f"{flag} {path.parent}: in use by {by}; wait for it to end, or stop it, then --resume") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
            return fd
        os.close(fd)  # the run that held it removed the file as this opened it: take the new one


def _holder(fd: int) -> str:
    try:
        text = os.read(fd, 32).decode("ascii", "replace").strip()
    except OSError:  # Windows: the locked byte cannot be read
        return ""
    return text if text.isdigit() else ""


@contextmanager
def locked(out: Path, flag: str = "--out") -> Iterator[None]:
    """Hold ``out``'s lock while the block runs; ``out`` is created for it if need be (and removed
    again, with any folder above it this made, if the block leaves it empty).  Raises
    :class:`FolderInUse` in one line if another run holds it."""
    out = Path(out)
    check_output_folder(out, flag)
    made = [folder for folder in (out, *out.parents) if not folder.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = _acquire(out / LOCK_NAME, flag)
    except BaseException as error:
        _remove_empty(made)
        if isinstance(error, OSError):
            raise ConfigError(f"{flag} {out}: cannot lock it ({error.strerror or error})") from None
        raise
    try:
        yield
    finally:
        path = out / LOCK_NAME
        if os.name != "nt":
            _unlink(path)  # while still held: no other run can lock a file that is going away
        os.close(fd)
        if os.name == "nt":
            _unlink(path)
        _remove_empty(made)


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders this made that stayed empty (a run refused after the lock), deepest first."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            return
