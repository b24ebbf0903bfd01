"""Checkpoints: an infant survives save/load exactly; anything else is refused, naming the file."""

from __future__ import annotations

import json
import pickle
import struct
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

import _infants
from imagery import checkpoint, sequencing
from imagery.checkpoint import CheckpointError
from imagery.config import DevelopmentConfig, InfantConfig
from imagery.infant import FORMAT_VERSION, Infant

SMALL = InfantConfig(
    development=DevelopmentConfig(
        exploration_batch=8, max_exploration_batches=3, epochs=2, min_epochs=1,
        competence_rollouts=2, c1_repeats=2, c2_repeats=2, som_repeats=2,
    )
)
MODULES = ("affordance", "goals", "imagery", "q")


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> Path:
    """A developed, stage-B-trained infant saved once (tests read it, never write it)."""
    infant = _infants.fresh()
    sequencing.train(infant, "reactive", 1, 10)  # posture 1: its pull retrieves, so C4 learns
    return infant.save(tmp_path_factory.mktemp("saved") / "infant.safetensors")


def assert_same_infant(a: Infant, b: Infant) -> None:
    assert (a.age_months, a.seed, a.config) == (b.age_months, b.seed, b.config)
    assert (a.skills, a.missing, a.rollouts, a.developed, a.training) == (b.skills, b.missing, b.rollouts, b.developed, b.training)
    assert a.discarded == b.discarded
    assert a.im_detectors == b.im_detectors
    for name in ("theta", "taken", "enabled"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and torch.equal(x, y), name
    for name in MODULES:
        sa, sb = getattr(a, name).state_dict(), getattr(b, name).state_dict()
        assert sa.keys() == sb.keys(), name
        for key in sa:
            assert sa[key].dtype == sb[key].dtype and torch.equal(sa[key], sb[key]), f"{name}.{key}"
    assert torch.equal(a.generator.get_state(), b.generator.get_state())


def assert_same_behaviour(a: Infant, b: Infant) -> None:
    views = a.playground.posture_view(torch.arange(1, 5))
    actions = torch.tensor([s.dmp for s in a.skills] or [0])
    with torch.no_grad():
        assert torch.equal(a.affordance(views), b.affordance(views))
        assert torch.equal(a.goals(views), b.goals(views))
        assert torch.equal(a.q(views), b.q(views))
        for p in range(4):
            x = views[p].expand(len(actions), -1)
            assert torch.equal(a.imagery.imagine(x, actions), b.imagery.imagine(x, actions))
    # Same generator state: the same next random numbers.
    assert torch.equal(torch.randn(5, generator=a.generator), torch.randn(5, generator=b.generator))


def test_a_developed_infant_round_trips_exactly(saved, tmp_path):
    a = Infant.load(saved)
    assert a.developed and a.skills and a.training == [{"child": "reactive", "posture": 1, "trials": 10}]
    assert bool(a.q.weight.ne(0).any())
    b = Infant.load(a.save(tmp_path / "again.safetensors"))
    assert_same_infant(a, b)
    # Its choices in stage B too (they draw on the restored generator).
    ra, rb = sequencing.test(a, "planning", 4, 3), sequencing.test(b, "planning", 4, 3)
    assert [x.to_dict() for x in ra.attempts] == [x.to_dict() for x in rb.attempts]
    assert_same_behaviour(a, b)


def test_an_infant_developed_in_memory_round_trips_exactly(tmp_path):
    infant = Infant(16, 3, SMALL).develop()
    infant.save(str(tmp_path / "small.safetensors"))  # str paths work too
    loaded = Infant.load(str(tmp_path / "small.safetensors"))
    assert_same_infant(infant, loaded)
    assert_same_behaviour(infant, loaded)


def test_an_undeveloped_infant_round_trips(tmp_path):
    infant = Infant(14, 9)
    loaded = Infant.load(infant.save(tmp_path / "baby.safetensors"))
    assert_same_infant(infant, loaded)
    assert not loaded.developed


def test_saving_is_atomic_and_replaces(saved, tmp_path):
    a, b = Infant.load(saved), Infant(18, 1)
    target = tmp_path / "infant.safetensors"
    a.save(target)
    assert [p.name for p in tmp_path.iterdir()] == [target.name]
    b.save(target)
    assert [p.name for p in tmp_path.iterdir()] == [target.name]
    assert_same_infant(Infant.load(target), b)


def test_a_failed_save_leaves_the_old_file_and_no_temporary(saved, tmp_path, monkeypatch):
    target = tmp_path / "infant.safetensors"
    Infant(18, 1).save(target)
    before = target.read_bytes()

    def dies_half_way(tensors, filename, metadata=None):
        Path(filename).write_bytes(b"half a file")
        raise KeyboardInterrupt  # a killed run

    monkeypatch.setattr(checkpoint, "save_file", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        Infant.load(saved).save(target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [target.name]


# -- refusals -----------------------------------------------------------------------------


def refused(path, match: str | None = None) -> CheckpointError:
    with pytest.raises(CheckpointError, match=match) as error:
        Infant.load(path)
    assert str(path) in str(error.value), "the message must name the file"
    return error.value


class _Payload:
    """Unpickling this object creates ``marker``: proof that code in a file ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_missing_file(tmp_path):
    refused(tmp_path / "nope.safetensors", "no such checkpoint")


def test_a_folder_is_not_a_checkpoint(tmp_path):
    refused(tmp_path)


def test_a_pickle_is_refused_without_running_it(tmp_path):
    # The payload works: unpickling it does create its marker.
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps({"theta": _Payload(probe)}))
    assert probe.exists()
    marker = tmp_path / "ran"
    path = tmp_path / "evil.safetensors"
    path.write_bytes(pickle.dumps({"theta": _Payload(marker), "seed": 0}))
    refused(path, "not a safetensors checkpoint")
    assert not marker.exists(), "code in the pickle ran"


def test_a_torch_save_file_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "torch.safetensors"
    torch.save({"theta": torch.zeros(10, 35), "evil": _Payload(marker)}, path)
    refused(path, "not a safetensors checkpoint")
    assert not marker.exists()


def test_a_truncated_checkpoint_is_refused(saved, tmp_path):
    data = saved.read_bytes()
    for name, cut in (("half", len(data) // 2), ("last byte", len(data) - 1), ("header only", 8)):
        path = tmp_path / f"cut-{len(data) - cut}.safetensors"
        path.write_bytes(data[:cut])
        refused(path)


def test_random_bytes_and_empty_files_are_refused(tmp_path):
    g = torch.Generator().manual_seed(0)
    noise = tmp_path / "noise.safetensors"
    noise.write_bytes(bytes(torch.randint(0, 256, (4096,), generator=g, dtype=torch.uint8).tolist()))
    refused(noise, "not a safetensors checkpoint")
    empty = tmp_path / "empty.safetensors"
    empty.write_bytes(b"")
    refused(empty, "too short")
    # A plausible header length followed by something that is not JSON.
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(struct.pack("<Q", 16) + b"\xff" * 16 + b"\x00" * 64)
    refused(junk, "not JSON")


def test_someone_elses_safetensors_file_is_refused(tmp_path):
    path = tmp_path / "other.safetensors"
    save_file({"weight": torch.randn(3, 4)}, str(path))
    refused(path, "not an imagery checkpoint")
    path2 = tmp_path / "other-meta.safetensors"
    save_file({"weight": torch.randn(3, 4)}, str(path2), metadata={"imagery": json.dumps({"format": "something else"})})
    refused(path2, "not an imagery checkpoint")


def _data_start_and_offsets(data: bytes) -> tuple[int, dict]:
    (length,) = struct.unpack("<Q", data[:8])
    return 8 + length, json.loads(data[8 : 8 + length])


def test_modified_tensor_bytes_are_refused(saved, tmp_path):
    data = bytearray(saved.read_bytes())
    start, header = _data_start_and_offsets(bytes(data))
    lo, hi = header["theta"]["data_offsets"]
    theta = bytearray(data)
    theta[start + (lo + hi) // 2 // 4 * 4] ^= 0x01  # lowest mantissa bit of one float: finite, tiny
    path = tmp_path / "theta.safetensors"
    path.write_bytes(bytes(theta))
    refused(path, "hash mismatch")
    last = bytearray(data)
    last[-1] ^= 0x01
    path = tmp_path / "last.safetensors"
    path.write_bytes(bytes(last))
    refused(path)


def test_modified_metadata_is_refused(saved, tmp_path):
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    # Rewrite the header by hand with one competence changed but the old hash kept.
    data = saved.read_bytes()
    start, header = _data_start_and_offsets(data)
    inner = json.loads(header["__metadata__"]["imagery"])
    inner["metadata"]["skills"][0]["competence"] = 1.0
    header["__metadata__"]["imagery"] = json.dumps(inner, sort_keys=True)
    raw = json.dumps(header).encode()
    raw += b" " * (-len(raw) % 8)
    path = tmp_path / "meta.safetensors"
    path.write_bytes(struct.pack("<Q", len(raw)) + raw + data[start:])
    refused(path, "hash mismatch")


def test_another_format_version_is_refused(saved, tmp_path):
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    path = checkpoint.write(tmp_path / "v99.safetensors", tensors, meta, 99)
    refused(path, "version 99")


def test_nan_in_theta_is_refused(saved, tmp_path):
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    tensors["theta"] = tensors["theta"].clone()
    tensors["theta"][3, 4] = float("nan")
    path = checkpoint.write(tmp_path / "nan.safetensors", tensors, meta, FORMAT_VERSION)  # a valid hash
    checkpoint.read(path, FORMAT_VERSION)  # the file itself is fine...
    refused(path, "theta holds NaN")  # ...the infant in it is not
    tensors["theta"][3, 4] = float("inf")
    refused(checkpoint.write(path, tensors, meta, FORMAT_VERSION), "theta holds NaN or infinite")


def test_missing_extra_or_misshapen_tensors_are_refused(saved, tmp_path):
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    missing = {k: v for k, v in tensors.items() if k != "c3.prototypes"}
    refused(checkpoint.write(tmp_path / "missing.safetensors", missing, meta, FORMAT_VERSION), r"missing \['c3.prototypes'\]")
    extra = tensors | {"c5.weight": torch.zeros(3)}
    refused(checkpoint.write(tmp_path / "extra.safetensors", extra, meta, FORMAT_VERSION), "c5.weight")
    shaped = tensors | {"theta": tensors["theta"][:5]}
    refused(checkpoint.write(tmp_path / "shape.safetensors", shaped, meta, FORMAT_VERSION), "tensor theta")


def test_invalid_metadata_is_refused(saved, tmp_path):
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    for name, change in (
        ("age", {"age_months": 13}),
        ("no-config", {"config": None}),
        ("bad-skill", {"skills": [{"dmp": 0}]}),
        ("unknown-event", {"skills": [meta["skills"][0] | {"event": "fly"}]}),
        ("dmp-range", {"skills": [meta["skills"][0] | {"dmp": 12}]}),
    ):
        bad = json.loads(json.dumps(meta)) | change
        refused(checkpoint.write(tmp_path / f"{name}.safetensors", tensors, bad, FORMAT_VERSION))
    without = {k: v for k, v in meta.items() if k != "seed"}
    refused(checkpoint.write(tmp_path / "no-seed.safetensors", tensors, without, FORMAT_VERSION), "invalid infant metadata")
