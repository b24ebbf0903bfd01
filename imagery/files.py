"""The files imagery reads and writes: regular files only, read with a cap, written atomically.

Every output goes through :func:`atomic_path`: a temporary file next to the target,
flushed and renamed over it, so that a reader (or a killed run) never sees half a
file and a failed write (disk full, ``ulimit -f``) leaves the old file and no
temporary behind.  Before that, :func:`output_target` refuses a target that is not
a regular file: a rename would replace a device, a FIFO or a socket (run as root,
``--out /dev/null`` replaced /dev/null), so the check is on what the name points to
after symbolic links, and a dangling link or a name ending in ``/`` is refused too
rather than guessed at.

Every input (configs, results files, checkpoints) goes through :func:`read_file`:
``os.stat`` of the link's target first (opening a FIFO would wait for a writer
forever, and ``st_size`` is 0 for both a FIFO and ``/dev/zero``), then an
``O_NONBLOCK`` open whose ``fstat`` is checked again (the name may have been
swapped in between), then at most ``cap + 1`` bytes are read.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator

__all__ = ["FileRefused", "WriteFailed", "atomic_bytes", "atomic_path", "is_temporary", "kind", "open_regular", "output_target", "probe_writable", "read_file"]


class FileRefused(OSError):
    """A path imagery will not read or write: not a regular file, too large, or a name that is
    not a file's.  ``str()`` is ``"<path>: <reason>"``; ``reason`` (also ``strerror``) is the reason alone."""

    def __init__(self, path: str | Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = str(path), reason
        self.strerror = reason


class WriteFailed(OSError):
    """Writing ``path`` failed (disk full, ``ulimit -f``, an I/O error): nothing was written there
    (the old file, if any, is untouched, and no temporary file is left), and whatever was being
    saved is unchanged in memory: save it elsewhere.  ``errno`` and ``strerror`` are the cause's."""

    def __init__(self, path: str | Path, cause: OSError):
        super().__init__(cause.errno, cause.strerror or str(cause))
        self.path = str(path)

    def __str__(self) -> str:
        return f"cannot write {self.path} ({self.strerror}); nothing was written there"


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISREG, "a regular file"))


def kind(mode: int) -> str:
    """What an ``st_mode`` is, in words: "a folder", "a FIFO (named pipe)", "a character device", ..."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _not_regular(path: str | Path, mode: int, linked: bool) -> FileRefused:
    via = f"links to {os.path.realpath(path)}, " if linked else ""
    return FileRefused(path, f"{via}{kind(mode)}, not a regular file")


def output_target(path: str | Path) -> Path:
    """The file an output named ``path`` replaces: ``path`` itself, or the target of its symbolic
    links (the link is kept, as writing through ``open()`` would keep it).

    Raises :class:`FileRefused` for a name that ends in ``/`` (it names a folder), an existing
    folder, a device, FIFO or socket (also behind a link: ``/dev/stdout`` too) and a dangling
    link (where it points is not known to be meant).  The folder must exist (else the
    temporary file cannot be created: FileNotFoundError then).
    """
    text = os.fspath(path)
    if text.endswith(("/", os.sep)):
        raise FileRefused(path, "ends with '/', so it names a folder; give a file name")
    linked = os.path.islink(text)
    try:
        info = os.stat(text)
    except (FileNotFoundError, NotADirectoryError):  # nothing there yet (or a file in the way: the folder check says so)
        if linked:
            raise FileRefused(path, f"a symbolic link to {os.readlink(text)}, which does not exist") from None
        return Path(text)
    if stat.S_ISDIR(info.st_mode):
        raise FileRefused(path, f"{'links to ' + os.path.realpath(text) + ', ' if linked else ''}a folder; give a file name")
    if not stat.S_ISREG(info.st_mode):
        raise _not_regular(path, info.st_mode, linked)
    return Path(os.path.realpath(text)) if linked else Path(text)


def probe_writable(folder: str | Path) -> None:
    """Create and remove a file in ``folder``: raises OSError where it cannot be written
    (permissions, a read-only mount), before any work that would write there."""
    fd, probe = tempfile.mkstemp(prefix=".imagery-probe-", dir=folder)
    os.close(fd)
    os.unlink(probe)


#: The name of :func:`atomic_path`'s temporary file for a target named ``name``: ``.<name>.`` and
#: mkstemp's eight characters, ``.tmp`` (what ``--resume`` removes: :func:`is_temporary`).
TEMPORARY = re.compile(r"\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp")
#: :func:`probe_writable`'s file.
PROBE = re.compile(r"\.imagery-probe-[a-z0-9_]{8}")


def is_temporary(path: str | Path, names: re.Pattern[str] | None = None) -> bool:
    """Whether ``path`` is a regular file named as :func:`atomic_path`'s temporary file for a
    target whose name matches ``names`` (any name if None), or as :func:`probe_writable`'s file."""
    name = Path(path).name
    found = TEMPORARY.fullmatch(name)
    if not (PROBE.fullmatch(name) or found and (names is None or names.fullmatch(found["name"]))):
        return False
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def _no_replace(tmp: str, target: Path, path: str | Path) -> None:
    """Rename ``tmp`` to ``target`` unless something (a file, a link) is there: atomically, by a
    hard link where the file system has them."""
    appeared = FileRefused(path, "appeared while it was written; add --force to replace it")
    try:
        os.link(tmp, target, follow_symlinks=False)
    except FileExistsError:
        raise appeared from None
    except OSError:  # no hard links here (FAT, some network file systems): look, then rename
        if os.path.lexists(target):
            raise appeared from None
        os.replace(tmp, target)
        return
    os.unlink(tmp)


@contextmanager
def atomic_path(path: str | Path, replace: bool = True) -> Iterator[str]:
    """A temporary path next to ``path`` to write into; on success it is flushed to disk, given
    the usual mode (0666 less the umask) and renamed over ``path`` (readers never see half a
    file); on any failure it is removed and the old ``path`` is untouched, and an OSError of the
    writer or of the flush (disk full, ``ulimit -f``) is raised as :class:`WriteFailed`.  A
    signal that stops the process (SIGTERM, SIGHUP) removes it too where the command line
    handles it (:mod:`imagery.cli` raises it as an exception).

    The target is checked by :func:`output_target` before the temporary file is made and again
    just before the rename (it may have been replaced meanwhile).  ``replace`` False: nothing
    that is there at the rename is replaced (a file or link that appeared while this wrote is
    :class:`FileRefused`, "add --force").
    """
    target = output_target(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent if str(target.parent) else ".")
    except OSError as error:  # no such folder, not writable, no inode left
        raise WriteFailed(path, error) from error
    os.close(fd)
    try:
        yield tmp
        mask = os.umask(0)
        os.umask(mask)
        # After the writer: mkstemp makes 0600, and some writers replace the file.
        os.chmod(tmp, 0o666 & ~mask)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        if not replace:
            _no_replace(tmp, target, path)
        else:
            if output_target(path) != target:
                raise FileRefused(path, "was replaced by a symbolic link while it was written")
            os.replace(tmp, target)
    except BaseException as error:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(error, OSError) and not isinstance(error, (FileRefused, WriteFailed)):
            raise WriteFailed(path, error) from error
        raise


def atomic_bytes(path: str | Path, data: bytes, replace: bool = True) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path`: never half a file; returns ``path``."""
    with atomic_path(path, replace) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return Path(path)


def open_regular(path: str | Path) -> BinaryIO:
    """``path`` (after links) opened for reading, if it is a regular file.

    FileNotFoundError if there is nothing there; :class:`FileRefused` naming what it is for a
    dangling link, a folder, FIFO, device or socket (found by ``os.stat`` before opening, and
    by ``fstat`` of what was opened); other OSErrors (permissions) as they come.
    """
    linked = os.path.islink(path)
    try:
        info = os.stat(path)  # before opening: opening a FIFO waits for a writer, opening a device may act
    except FileNotFoundError:
        if linked:
            raise FileRefused(path, f"a symbolic link to {os.readlink(path)}, which does not exist") from None
        raise
    if not stat.S_ISREG(info.st_mode):
        raise _not_regular(path, info.st_mode, linked)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    f = os.fdopen(fd, "rb")
    mode = os.fstat(fd).st_mode  # what was opened, whatever the name points to now
    if not stat.S_ISREG(mode):
        f.close()
        raise _not_regular(path, mode, linked)
    return f


def read_file(path: str | Path, cap: int, what: str = "file") -> bytes:
    """The bytes of the regular file ``path`` (:func:`open_regular`), at most ``cap`` of them:
    :class:`FileRefused` for more ("more than any <what>")."""
    with open_regular(path) as f:
        size = os.fstat(f.fileno()).st_size
        if size > cap:
            raise FileRefused(path, f"{size} bytes, more than any {what} (at most {cap})")
        data = f.read(cap + 1)
        if len(data) > cap:  # it grew while being read
            raise FileRefused(path, f"over {cap} bytes, more than any {what} (at most {cap})")
        return data
