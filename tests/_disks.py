"""Real write failures for the disk-full tests: a tiny tmpfs, or a file-size limit.

:func:`tiny_disk_shell` runs a shell command in a private mount namespace
(``unshare --user --map-root-user --mount``, no privileges needed where user
namespaces are allowed) with a tmpfs of a few kB mounted on a folder: writes there
fail with ENOSPC, as on a full disk, while the rest of the file system is as usual.
The mount lives as long as the command; tests list it from inside.
:func:`file_size_limit` is a ``preexec_fn`` that sets ``RLIMIT_FSIZE`` (what
``ulimit -f`` sets) with SIGXFSZ ignored, so that a write past it fails with EFBIG
(instead of killing the process): every file of that process is limited, wherever it is.
"""

from __future__ import annotations

import resource
import shlex
import shutil
import signal
import subprocess

import pytest


def _tmpfs_works() -> bool:
    if shutil.which("unshare") is None:
        return False
    try:
        done = subprocess.run(["unshare", "-r", "-m", "sh", "-c", "mount -t tmpfs -o size=64k none /mnt"],
                              capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


TMPFS = _tmpfs_works()
needs_tmpfs = pytest.mark.skipif(not TMPFS, reason="no unprivileged mount namespace for a tiny tmpfs (unshare -r -m)")


def tiny_disk_shell(mount: str, size_kb: int, script: str, env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``script`` (sh) with a ``size_kb`` tmpfs on the existing, empty folder ``mount``."""
    command = f"mount -t tmpfs -o size={size_kb}k none {shlex.quote(mount)} || exit 99\n{script}"
    return subprocess.run(["unshare", "-r", "-m", "sh", "-c", command], env=env, capture_output=True, text=True, timeout=timeout)


def file_size_limit(limit_bytes: int):
    """A ``preexec_fn``: files of at most ``limit_bytes``; SIGXFSZ ignored, so the write fails (EFBIG)."""
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return limit
