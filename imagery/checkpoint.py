"""Checkpoint files: safetensors only, written atomically, validated on load.

A checkpoint is a safetensors file: named tensors plus a string-to-string header.
The header holds one entry, ``imagery``, a JSON object with the format version,
the metadata of whoever wrote it, and a SHA-256 content hash over the tensors
(names, dtypes, shapes, bytes) and the metadata.  Nothing in a checkpoint is ever
executed: safetensors has no code path for it, and a file that is not a
safetensors file (a pickle, a truncated file, anything else) is refused before a
tensor is read.

Writing goes to a temporary file in the target folder, is flushed to disk, then
renamed over the target: a reader (or a killed run) never sees half a file.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import tempfile
from contextlib import contextmanager
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

__all__ = ["CheckpointError", "atomic_path", "write", "read", "FORMAT"]

FORMAT = "imagery-checkpoint"
_HEADER_LIMIT = 100 * 1024 * 1024  # safetensors' own bound on the JSON header


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, of the wrong kind or inconsistent; the message names the file."""


@contextmanager
def atomic_path(path: str | Path):
    """A temporary path next to ``path`` to write into; on success it is flushed to
    disk and renamed over ``path`` (readers never see half a file), on failure removed."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600: give the file the usual mode
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _digest(tensors: dict[str, torch.Tensor], metadata: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).numpy().tobytes())
    h.update(json.dumps(metadata, sort_keys=True).encode())
    return h.hexdigest()


def write(path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict, version: int) -> Path:
    """Atomically write ``tensors`` and JSON-able ``metadata`` to ``path``."""
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    header = {"format": FORMAT, "version": version, "metadata": metadata, "sha256": _digest(tensors, metadata)}
    with atomic_path(path) as tmp:
        save_file(tensors, tmp, metadata={"imagery": json.dumps(header, sort_keys=True)})
    return path


def _header(path: Path) -> dict:
    """The safetensors header, parsed by hand first so that no other kind of file gets further."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            prefix = f.read(8)
            if len(prefix) < 8:
                raise CheckpointError(f"{path}: not a safetensors checkpoint (file too short)")
            (length,) = struct.unpack("<Q", prefix)
            if length > min(_HEADER_LIMIT, size - 8):
                raise CheckpointError(f"{path}: not a safetensors checkpoint (bad header length; a pickle or truncated file?)")
            raw = f.read(length)
    except OSError as error:
        raise CheckpointError(f"{path}: cannot read checkpoint ({error.strerror or error})") from None
    try:
        header = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CheckpointError(f"{path}: not a safetensors checkpoint (its header is not JSON)") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: not a safetensors checkpoint (malformed header)")
    return header


def read(path: str | Path, version: int) -> tuple[dict[str, torch.Tensor], dict]:
    """Load and validate a checkpoint: (tensors, metadata).  Raises :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    header = _header(path)
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: corrupt safetensors file ({error})") from None
    raw = (header.get("__metadata__") or {}).get("imagery")
    if raw is None:
        raise CheckpointError(f"{path}: a safetensors file, but not an imagery checkpoint (no 'imagery' metadata)")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError:
        raise CheckpointError(f"{path}: its imagery metadata is not valid JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an imagery checkpoint (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("version") != version:
        raise CheckpointError(f"{path}: checkpoint format version {meta.get('version')!r}, this imagery reads version {version}")
    metadata = meta.get("metadata")
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{path}: checkpoint metadata is missing")
    if meta.get("sha256") != _digest(tensors, metadata):
        raise CheckpointError(f"{path}: content hash mismatch (the file was modified or damaged)")
    return tensors, metadata
