"""A run folder's lock: one run at a time uses a folder.

Without it a second run, or a ``--resume`` of a folder still in use, redoes the
unfinished infants alongside the first.  The lock is the operating system's
(``flock`` on POSIX, ``msvcrt.locking`` on Windows) on ``<folder>/.imagery-lock`` and,
on POSIX, on the folder itself: it goes with the last file descriptor of the process
that holds it, so a run that was killed leaves no lock that blocks the next one (the
file may stay; it is taken over).  The file holds the holder's process id, for the
refusal to name.

The lock file is never followed or trusted: it is opened with ``O_NOFOLLOW``, and one that
is not a regular file of its own (a symbolic link, a FIFO, a device, a hard link to another
name) is refused in one line, untouched.  The folder's own lock means that a lock file deleted
or replaced under a live run does not let a second run in.  A folder inside one that a run
holds (an ablation's row folders) is refused to any other process.
"""

from __future__ import annotations

import errno
import os
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ..config import ConfigError
from .storage import check_output_folder

__all__ = ["LOCK_NAME", "FolderInUse", "locked", "check_free"]

#: The lock file in a run folder.
LOCK_NAME = ".imagery-lock"

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)  # a FIFO planted there is not waited on
_DIRECTORY = getattr(os, "O_DIRECTORY", 0)


class FolderInUse(ConfigError):
    """Another run holds the folder's lock."""


try:
    import fcntl
except ImportError:  # Windows
    import msvcrt

    _FOLDERS = False  # a folder cannot be opened to lock it

    def _try_lock(fd: int, shared: bool = False) -> None:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined]  # Windows only
else:
    _FOLDERS = True

    def _try_lock(fd: int, shared: bool = False) -> None:
        fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)


#: What a lock held by another process raises (the others are real errors: a read-only folder, ...).
_HELD = {errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES, getattr(errno, "EDEADLOCK", errno.EDEADLK)}

#: (st_dev, st_ino) of the folders this process holds: a run inside one of them (an ablation's
#: row) is its own, not another's.
_HELD_HERE: set[tuple[int, int]] = set()


def _in_use(path: Path, flag: str, holder: str, inside: Path | None = None) -> FolderInUse:
    by = f"another imagery run (process {holder})" if holder else "another imagery run"
    if inside is not None:
        return FolderInUse(f"{flag} {inside}: inside {path}, which is in use by {by} (an ablation's row is its own); "
                           "choose another folder, or wait for that run to end")
    return FolderInUse(f"{flag} {path}: in use by {by}; wait for it to end, or stop it, then --resume")


def _open_lock_file(path: Path, flag: str, create: bool) -> int | None:
    """``path`` opened without following a link; refused unless it is a regular file of its own.
    None if it does not exist and ``create`` is false."""
    flags = (os.O_RDWR | os.O_CREAT if create else os.O_RDONLY) | _NOFOLLOW | _CLOEXEC | _NONBLOCK
    try:
        info = os.lstat(path)  # refused before it is opened: opening a device may act on it
    except FileNotFoundError:
        pass
    else:
        _check_own(path, flag, info)
    try:
        fd = os.open(path, flags, 0o644)
    except FileNotFoundError:
        if create:
            raise
        return None
    except OSError as error:
        if error.errno == errno.ELOOP or (path.is_symlink()):
            raise ConfigError(f"{flag} {path.parent}: {path.name} is a symbolic link; remove it (imagery never follows it)") from None
        raise
    try:
        _check_own(path, flag, os.fstat(fd))  # again: it may have been replaced since
    except BaseException:
        os.close(fd)
        raise
    return fd


def _check_own(path: Path, flag: str, info: os.stat_result) -> None:
    if stat.S_ISLNK(info.st_mode):
        raise ConfigError(f"{flag} {path.parent}: {path.name} is a symbolic link; remove it (imagery never follows it)")
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(f"{flag} {path.parent}: {path.name} is not a regular file; remove it (imagery leaves it untouched)")
    if info.st_nlink > 1:
        raise ConfigError(f"{flag} {path.parent}: {path.name} has another name (a hard link); remove it (imagery leaves it untouched)")


def _holder_of(path: Path) -> str:
    """The process id the lock file names, read without following a link ("" if none)."""
    try:
        fd = _open_lock_file(path, "", create=False)
    except (OSError, ConfigError):
        return ""
    if fd is None:
        return ""
    try:
        return _holder(fd)
    finally:
        os.close(fd)


def _lock_folder(folder: Path, flag: str) -> int | None:
    """The folder's own lock (POSIX; None where folders cannot be locked)."""
    if not _FOLDERS:
        return None
    try:
        fd = os.open(folder, os.O_RDONLY | _DIRECTORY | _CLOEXEC)
    except OSError:
        return None
    try:
        _try_lock(fd)
    except OSError as error:
        os.close(fd)
        if error.errno in _HELD:
            raise _in_use(folder, flag, _holder_of(folder / LOCK_NAME)) from None
        return None  # a file system without locks on folders (NFS): the file's lock alone
    return fd


def check_free(folder: Path, flag: str = "--out", inside: Path | None = None) -> None:
    """:class:`FolderInUse` if another process holds ``folder``'s lock (nothing is created or taken);
    ``inside``: the folder below it that the caller means to use, for the message."""
    folder = Path(folder)
    if not _FOLDERS or not (folder / LOCK_NAME).exists() and not (folder / LOCK_NAME).is_symlink():
        return
    try:
        fd = os.open(folder, os.O_RDONLY | _DIRECTORY | _CLOEXEC)
    except OSError:
        return
    try:
        info = os.fstat(fd)
        if (info.st_dev, info.st_ino) in _HELD_HERE:
            return
        try:
            _try_lock(fd, shared=True)
        except OSError as error:
            if error.errno in _HELD:
                raise _in_use(folder, flag, _holder_of(folder / LOCK_NAME), inside) from None
    finally:
        os.close(fd)  # a shared lock taken to look goes with it


def _acquire(path: Path, flag: str) -> tuple[int, int | None]:
    """Lock ``path``'s folder and ``path`` (created if need be); their file descriptors.
    :class:`FolderInUse` if another holds them."""
    folder_fd = _lock_folder(path.parent, flag)
    try:
        while True:
            fd = _open_lock_file(path, flag, create=True)
            assert fd is not None
            try:
                _try_lock(fd)
            except OSError as error:
                holder = _holder(fd)
                os.close(fd)
                if error.errno not in _HELD:
                    raise
                raise _in_use(path.parent, flag, holder) from None
            try:
                same = os.path.samestat(os.fstat(fd), os.lstat(path))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)  # its own regular file, locked: nothing else is truncated
                os.write(fd, str(os.getpid()).encode())
                return fd, folder_fd
            os.close(fd)  # the run that held it removed the file as this opened it: take the new one
    except BaseException:
        if folder_fd is not None:
            os.close(folder_fd)
        raise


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
    :class:`FolderInUse` in one line if another run holds it, or the folder above it."""
    out = Path(out)
    check_output_folder(out, flag)
    check_free(out.parent, flag, inside=out)
    made = [folder for folder in (out, *out.parents) if not folder.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, folder_fd = _acquire(out / LOCK_NAME, flag)
    except BaseException as error:
        _remove_empty(made)
        if isinstance(error, OSError):
            raise ConfigError(f"{flag} {out}: cannot lock it ({error.strerror or error})") from None
        raise
    mine = os.fstat(fd)
    here = None
    if folder_fd is not None:
        info = os.fstat(folder_fd)
        here = (info.st_dev, info.st_ino)
        _HELD_HERE.add(here)
    try:
        yield
    finally:
        path = out / LOCK_NAME
        if os.name != "nt":
            _unlink_own(path, mine)  # while still held: no other run can lock a file that is going away
        os.close(fd)
        if os.name == "nt":
            _unlink_own(path, mine)
        if folder_fd is not None:
            _HELD_HERE.discard(here)
            os.close(folder_fd)
        _remove_empty(made)


def _unlink_own(path: Path, mine: os.stat_result) -> None:
    """Remove the lock file if it is still the one this run locked (never one put in its place)."""
    try:
        if os.path.samestat(os.lstat(path), mine):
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
