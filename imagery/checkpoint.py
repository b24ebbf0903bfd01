"""Checkpoint files: safetensors only, written atomically, validated on load.

A checkpoint is a safetensors file: named tensors plus a string-to-string header.
The header holds one entry, ``imagery``, a JSON object with the format version,
the metadata of whoever wrote it, and a SHA-256 content hash over the tensors
(names, dtypes, shapes, bytes) and the metadata.  Nothing in a checkpoint is ever
executed: safetensors has no code path for it, and a file that is not a
safetensors file (a pickle, a truncated file, anything else) is refused before a
tensor is read.

Writing goes to a temporary file in the target folder, is flushed to disk, then
renamed over the target (:func:`imagery.files.atomic_path`): a reader (or a killed
run) never sees half a file, a failed write (disk full) leaves nothing behind and
raises :class:`~imagery.files.WriteFailed`, and only a regular file is ever
replaced.  Reading opens only a regular file (a FIFO, a device or a folder is
refused, naming what it is) and reads at most :data:`MAX_FILE_BYTES` of it, all
through one open file.

The content hash is an integrity check, not authentication: anyone can recompute
it.  So reading treats every byte as hostile: the header's size, nesting, tensor
names, dtypes, shapes and offsets are validated against the file (and, given
``expect``, against the tensors the reader expects) before a single tensor is
read, only the expected tensors are ever read, and every problem is a
:class:`CheckpointError` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import struct
from pathlib import Path
from typing import Any, BinaryIO, Callable, NoReturn

import torch
from safetensors import SafetensorError
from safetensors.torch import load as from_bytes
from safetensors.torch import save as to_bytes

from .files import FileRefused, atomic_bytes, atomic_path, open_regular
from .limits import MAX_HEADER_BYTES, MAX_JSON_DEPTH, show
from .validate import is_integer, same

__all__ = ["CheckpointError", "atomic_path", "write", "read", "read_header", "FORMAT", "MAX_TENSOR_BYTES", "MAX_FILE_BYTES", "parse_json"]

FORMAT = "imagery-checkpoint"
#: All tensors of one checkpoint together (an infant's are about 200 kB): a file
#: declaring more is refused before anything is read.
MAX_TENSOR_BYTES = 256 << 20
#: The largest file a checkpoint can be (its length prefix, header and tensors): anything that
#: reads a checkpoint's bytes reads at most this many.
MAX_FILE_BYTES = 8 + MAX_HEADER_BYTES + MAX_TENSOR_BYTES
_MAX_DIMS = 8
#: safetensors dtype names -> (torch dtype, bytes per element).
_DTYPES = {
    "F64": (torch.float64, 8), "F32": (torch.float32, 4), "F16": (torch.float16, 2), "BF16": (torch.bfloat16, 2),
    "I64": (torch.int64, 8), "I32": (torch.int32, 4), "I16": (torch.int16, 2), "I8": (torch.int8, 1),
    "U8": (torch.uint8, 1), "BOOL": (torch.bool, 1),
}
_NAMES = {dtype: name for name, (dtype, _) in _DTYPES.items()}

#: What a reader expects: tensor name -> (dtype, shape).
Expected = dict[str, tuple[torch.dtype, tuple[int, ...]]]


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, of the wrong kind or inconsistent; the message names the file."""


def _digest(tensors: dict[str, torch.Tensor], metadata: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    h.update(json.dumps(metadata, sort_keys=True, allow_nan=False).encode())
    return h.hexdigest()


#: Format version -> the last release that wrote it (what a refusal of such a file says to install).
RELEASES = {3: "0.3.0"}


def write(path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict, version: int, replace: bool = True) -> Path:
    """Atomically write ``tensors`` and JSON-able ``metadata`` to ``path``.

    Serialised in memory first, so that a write that fails (disk full, ``ulimit -f``) is a
    :class:`~imagery.files.WriteFailed` naming ``path`` with nothing left there, and the
    caller's objects are untouched; a target that is not a regular file is
    :class:`~imagery.files.FileRefused` (so is, with ``replace`` False, anything there at the rename).
    """
    tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    header = {"format": FORMAT, "version": version, "metadata": metadata, "sha256": _digest(tensors, metadata)}
    return atomic_bytes(path, to_bytes(tensors, metadata={"imagery": json.dumps(header, sort_keys=True, allow_nan=False)}), replace)


_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKETS = re.compile(r"[\[\]{}]")


def _no_constant(name: str) -> NoReturn:
    raise ValueError(f"{name} is not a number JSON allows")


def parse_json(raw: bytes | str, what: str) -> Any:
    """Parse JSON that may be hostile: no NaN or Infinity, nesting at most :data:`MAX_JSON_DEPTH`.

    Raises ValueError with a short reason (the caller names the file).
    """
    text = raw.decode("utf-8") if isinstance(raw, bytes) else raw
    # Count the brackets outside strings first: a deeply nested document is refused before the parser recurses.
    level = 0
    for match in _BRACKETS.finditer(_STRINGS.sub("", text)):
        level += 1 if match.group() in "[{" else -1
        if level > MAX_JSON_DEPTH:
            raise ValueError(f"{what} is nested more than {MAX_JSON_DEPTH} deep")
    try:
        return json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise ValueError(f"{what} is nested too deep") from None
    except ValueError as error:
        raise ValueError(f"{what} is not valid JSON ({str(error)[:80]})") from None


def _open(path: Path) -> BinaryIO:
    """``path`` opened, if it is a regular file: a folder, FIFO or device is named as such."""
    try:
        return open_regular(path)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    except FileRefused as error:
        raise CheckpointError(str(error)) from None
    except OSError as error:
        raise CheckpointError(f"{path}: cannot read checkpoint ({error.strerror or error})") from None


def _header(f: BinaryIO, path: Path) -> tuple[dict, int]:
    """The safetensors header, parsed by hand first so that no other kind of file gets further:
    (header, data bytes).  ``f`` is left at the start of the tensor data."""
    try:
        size = os.fstat(f.fileno()).st_size
        prefix = f.read(8)
        if len(prefix) < 8:
            raise CheckpointError(f"{path}: not a safetensors checkpoint (file too short)")
        (length,) = struct.unpack("<Q", prefix)
        if length > size - 8:
            raise CheckpointError(f"{path}: not a safetensors checkpoint (bad header length; a pickle or truncated file?)")
        if length > MAX_HEADER_BYTES:
            raise CheckpointError(f"{path}: header of {length} bytes, at most {MAX_HEADER_BYTES} (imagery.limits.MAX_HEADER_BYTES)")
        raw = f.read(length)
    except OSError as error:
        raise CheckpointError(f"{path}: cannot read checkpoint ({error.strerror or error})") from None
    if len(raw) < length:
        raise CheckpointError(f"{path}: not a safetensors checkpoint (truncated while read)")
    try:
        header = parse_json(raw, "its header")
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: not a safetensors checkpoint (its header is not JSON)") from None
    except ValueError as error:
        raise CheckpointError(f"{path}: not a safetensors checkpoint ({error})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: not a safetensors checkpoint (malformed header)")
    return header, size - 8 - length


def _specs(path: Path, header: dict, data_bytes: int) -> dict[str, tuple[torch.dtype, tuple[int, ...], int, int]]:
    """Every declared tensor, checked against the file before anything is read: name -> (dtype, shape, start, end)."""
    specs = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        where = f"{path}: tensor {show(name)}"
        if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data_offsets"}:
            raise CheckpointError(f"{where}: malformed entry in the header")
        dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
        if not isinstance(dtype, str) or dtype not in _DTYPES:
            raise CheckpointError(f"{where}: unknown dtype {show(dtype)}")
        ints = lambda xs: isinstance(xs, list) and all(is_integer(x, 0) for x in xs)
        if not ints(shape) or len(shape) > _MAX_DIMS:
            raise CheckpointError(f"{where}: bad shape {show(shape)}")
        if not ints(offsets) or len(offsets) != 2 or not offsets[0] <= offsets[1] <= data_bytes:
            raise CheckpointError(f"{where}: data offsets {show(offsets)} outside the file's {data_bytes} data bytes")
        count = math.prod(shape)
        if count * _DTYPES[dtype][1] != offsets[1] - offsets[0]:
            raise CheckpointError(f"{where}: shape {shape} does not match its {offsets[1] - offsets[0]} bytes")
        specs[name] = (_DTYPES[dtype][0], tuple(shape), offsets[0], offsets[1])
    # The tensors tile the data exactly (as safetensors requires): no gap, no overlap, nothing after.
    end = 0
    for _, _, lo, hi in sorted(specs.values(), key=lambda s: (s[2], s[3])):
        if lo != end:
            raise CheckpointError(f"{path}: tensor data overlaps or leaves gaps (corrupt safetensors file)")
        end = hi
    if end != data_bytes:
        raise CheckpointError(f"{path}: {data_bytes - end} bytes after the last tensor (corrupt or truncated safetensors file)")
    if end > MAX_TENSOR_BYTES:
        raise CheckpointError(f"{path}: {end} bytes of tensors, at most {MAX_TENSOR_BYTES} (imagery.checkpoint.MAX_TENSOR_BYTES)")
    return specs


def read_header(path: str | Path, version: int) -> tuple[dict[str, tuple[torch.dtype, tuple[int, ...]]], dict]:
    """The declared tensors and the metadata of a checkpoint, without reading any tensor:
    ({name: (dtype, shape)}, metadata).  The hash is *not* checked (it needs the tensors): see :func:`read`."""
    path = Path(path)
    with _open(path) as f:
        specs, metadata, _ = _read_header(f, path, version)
    return {name: spec[:2] for name, spec in specs.items()}, metadata


def _read_header(f: BinaryIO, path: Path, version: int) -> tuple[dict[str, tuple[torch.dtype, tuple[int, ...], int, int]], dict, str]:
    header, data_bytes = _header(f, path)
    specs = _specs(path, header, data_bytes)
    extra = header.get("__metadata__")
    if extra is not None and not (isinstance(extra, dict) and all(isinstance(v, str) for v in extra.values())):
        raise CheckpointError(f"{path}: not a safetensors checkpoint (malformed __metadata__)")
    raw = (extra or {}).get("imagery")
    if raw is None:
        raise CheckpointError(f"{path}: a safetensors file, but not an imagery checkpoint (no 'imagery' metadata)")
    try:
        meta = parse_json(raw, "its imagery metadata")
    except ValueError as error:
        raise CheckpointError(f"{path}: {error}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an imagery checkpoint (format {show(meta.get('format')) if isinstance(meta, dict) else None})")
    if not same(meta.get("version"), version):
        found = meta.get("version")
        older = RELEASES.get(found) if isinstance(found, int) else None
        hint = (f": it was written by imagery {older} or earlier, whose skills would move differently here; open it with "
                f"that version (pip install icub-imagery=={older}), or develop a new infant (imagery infant --age AGE --seed N --out FILE)"
                if older else "")
        raise CheckpointError(f"{path}: checkpoint format version {show(meta.get('version'))}, this imagery reads version {version}{hint}")
    metadata = meta.get("metadata")
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{path}: checkpoint metadata is missing")
    if not isinstance(meta.get("sha256"), str):
        raise CheckpointError(f"{path}: checkpoint content hash is missing")
    return specs, metadata, meta["sha256"]


def read(path: str | Path, version: int, expect: Callable[[dict], Expected] | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    """Load and validate a checkpoint: (tensors, metadata).  Raises :class:`CheckpointError`.

    ``expect(metadata)``, when given, validates the metadata (raising
    :class:`CheckpointError`) and returns the tensors the reader expects; the
    declared tensors must be exactly those, with those dtypes and shapes, before
    any tensor is read.  Without it, every declared tensor is read (their total
    size is bounded by :data:`MAX_TENSOR_BYTES` and by the file itself).
    """
    path = Path(path)
    with _open(path) as f:
        tensors, metadata, digest = _read_tensors(f, path, version, expect)
    try:
        same = digest == _digest(tensors, metadata)
    except (TypeError, ValueError, RecursionError):
        same = False
    if not same:
        raise CheckpointError(f"{path}: content hash mismatch (the file was modified or damaged)")
    return tensors, metadata


def _read_tensors(f: BinaryIO, path: Path, version: int, expect: Callable[[dict], Expected] | None) -> tuple[dict[str, torch.Tensor], dict, str]:
    """The header validated (and ``expect``'s check passed), then the whole file, from the same
    open file ``f`` (no second open that a swapped name could redirect): (tensors, metadata, digest)."""
    specs, metadata, digest = _read_header(f, path, version)
    if expect is not None:
        expected = expect(metadata)
        if set(specs) != set(expected):
            missing = sorted(set(expected) - set(specs))
            extra = [show(name) for name in sorted(set(specs) - set(expected))][:5]
            raise CheckpointError(f"{path}: unexpected tensors (missing {missing}, unknown [{', '.join(extra)}])")
        for name, (dtype, shape) in expected.items():
            got_dtype, got_shape = specs[name][:2]
            if (got_dtype, got_shape) != (dtype, tuple(shape)):
                raise CheckpointError(f"{path}: tensor {name} is {_NAMES.get(got_dtype, got_dtype)}{list(got_shape)}, expected {_NAMES.get(dtype, dtype)}{list(shape)}")
    # The header's length and the tensors it declares (validated, at most MAX_FILE_BYTES in all).
    size = f.tell() + max((end for *_, end in specs.values()), default=0)
    try:
        f.seek(0)
        data = f.read(size)
    except OSError as error:
        raise CheckpointError(f"{path}: cannot read checkpoint ({error.strerror or error})") from None
    if len(data) != size:
        raise CheckpointError(f"{path}: the file changed while it was read")
    try:
        tensors = from_bytes(data)
    except (SafetensorError, ValueError, RuntimeError) as error:
        raise CheckpointError(f"{path}: corrupt safetensors file ({str(error)[:120]})") from None
    if set(tensors) != set(specs):
        raise CheckpointError(f"{path}: the file changed while it was read")
    return tensors, metadata, digest
