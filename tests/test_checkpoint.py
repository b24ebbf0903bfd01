"""Checkpoints: an infant survives save/load exactly; anything else is refused, naming the file."""

from __future__ import annotations

import json
import os
import pickle
import signal
import stat
import struct
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

import _infants
from imagery import checkpoint, sequencing
from imagery.checkpoint import CheckpointError
from imagery.config import DevelopmentConfig, InfantConfig
from imagery.infant import FORMAT_VERSION, MAX_TRAINING_ENTRIES, Infant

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
    ra, rb = sequencing.evaluate(a, "planning", 4, 3), sequencing.evaluate(b, "planning", 4, 3)
    assert [x.to_dict() for x in ra.attempts] == [x.to_dict() for x in rb.attempts]
    assert_same_behaviour(a, b)


def test_an_infant_developed_in_memory_round_trips_exactly(tmp_path):
    infant = Infant(16, 3, SMALL).develop()
    infant.save(str(tmp_path / "small.safetensors"))  # str paths work too
    loaded = Infant.load(str(tmp_path / "small.safetensors"))
    assert_same_infant(infant, loaded)
    assert_same_behaviour(infant, loaded)


def test_a_copy_is_the_infant_loaded_again_and_independent(saved):
    """What an experiment's conditions start from: a copy trains and tests exactly as the
    infant loaded from its file does, and leaves the original as it was."""
    original = Infant.load(saved)
    before = {k: v.clone() for k, v in original.brain.state_dict().items()}
    for child, posture in (("reactive", 1), ("planning", 4)):
        twin, loaded = original.copy(), Infant.load(saved)
        assert_same_infant(twin, loaded)
        sequencing.train(twin, child, posture, 4)
        sequencing.train(loaded, child, posture, 4)
        assert_same_infant(twin, loaded)
        ra, rb = sequencing.evaluate(twin, child, posture, 3), sequencing.evaluate(loaded, child, posture, 3)
        assert [x.to_dict() for x in ra.attempts] == [x.to_dict() for x in rb.attempts]
    assert_same_infant(original, Infant.load(saved))
    assert all(torch.equal(v, before[k]) for k, v in original.brain.state_dict().items())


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

    def killed(fd):  # the new file is written in full, not yet renamed
        assert any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
        raise KeyboardInterrupt  # a killed run

    monkeypatch.setattr(os, "fsync", killed)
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


# -- hostile files: every value validated, sizes bounded before anything is read ------------
#
# The content hash is an integrity check, not authentication: these files are crafted with a
# recomputed hash (checkpoint.write, or by hand), so only validation can refuse them.


def _meta(saved):
    tensors, meta = checkpoint.read(saved, FORMAT_VERSION)
    return tensors, json.loads(json.dumps(meta))


def _skill0(meta, **change):
    return {"skills": [meta["skills"][0] | change] + meta["skills"][1:]}


def never_reads_tensors(monkeypatch) -> None:
    """From now on, fail the test if any tensor data is read (a refusal must come from the header alone)."""
    def forbidden(*args, **kwargs):
        raise AssertionError("a tensor was read before the header was validated")

    monkeypatch.setattr(checkpoint, "from_bytes", forbidden)


HOSTILE_METADATA = {
    # name: (change to the metadata, words the message must hold)
    "huge-camera": (lambda m: {"config": m["config"] | {"camera": m["config"]["camera"] | {"resolution": 65536}}}, "resolution"),
    "zero-grid": (lambda m: {"config": m["config"] | {"camera": m["config"]["camera"] | {"grid": 0}}}, "grid"),
    "huge-batch": (lambda m: {"config": m["config"] | {"development": m["config"]["development"] | {"exploration_batch": 10**8}}}, "exploration_batch"),
    "huge-som": (lambda m: {"config": m["config"] | {"imagery": m["config"]["imagery"] | {"rows": 10**4, "cols": 10**4}}}, "imagery"),
    "config-not-a-table": (lambda m: {"config": "str"}, "config"),
    "dmp-a-string": (lambda m: _skill0(m, dmp="x"), "skills[0].dmp"),
    "dmp-a-bool": (lambda m: _skill0(m, dmp=True), "skills[0].dmp"),
    "competence-above-1": (lambda m: _skill0(m, competence=1.5), "skills[0].competence"),
    "competence-negative": (lambda m: _skill0(m, competence=-0.1), "skills[0].competence"),
    "one-element-by-posture": (lambda m: _skill0(m, by_posture=[1.0]), "skills[0].by_posture"),
    "by-posture-above-1": (lambda m: _skill0(m, by_posture=[0.0, 2.0, 0.0, 0.0]), "skills[0].by_posture"),
    "skill-unknown-field": (lambda m: _skill0(m, colour="red"), "skills[0].colour"),
    "skill-not-an-object": (lambda m: {"skills": ["pull"]}, "skills[0]"),
    "negative-epochs": (lambda m: _skill0(m, epochs=-1), "skills[0].epochs"),
    "too-many-epochs": (lambda m: _skill0(m, epochs=10**6), "skills[0].epochs"),
    "duplicate-skills": (lambda m: {"skills": [m["skills"][0], m["skills"][0]]}, "two skills"),
    "too-many-skills": (lambda m: {"skills": m["skills"] * 11}, "skills"),
    "training-a-string": (lambda m: {"training": "str"}, "training"),
    "training-bad-child": (lambda m: {"training": [{"child": "smart child", "posture": 4, "trials": 2}]}, "training[0].child"),
    "training-float-posture": (lambda m: {"training": [{"child": "reactive", "posture": 1.0, "trials": 2}]}, "training[0].posture"),
    "training-huge": (lambda m: {"training": [{"child": "reactive", "posture": 4, "trials": 10**9}]}, "training[0].trials"),
    "training-nested": (lambda m: {"training": [[[[[["deep"]]]]]]}, "training[0]"),
    "developed-a-string": (lambda m: {"developed": "yes"}, "developed"),
    "rollouts-negative": (lambda m: {"rollouts": -1}, "rollouts"),
    "rejected-above-rollouts": (lambda m: {"rejected": m["rollouts"] + 1}, "rejected"),
    "missing-unknown-event": (lambda m: {"missing": ["fly"]}, "missing[0]"),
    "missing-and-learnt": (lambda m: {"missing": [m["skills"][0]["event"]]}, "missing"),
    "unknown-field": (lambda m: {"extra": 1}, "unknown"),
    "seed-negative": (lambda m: {"seed": -1}, "seed"),
    "age-a-float": (lambda m: {"age_months": 22.0}, "age"),
    # history entries and skills are read by their dataclasses (imagery.validate.from_dict)
    "history-bool-rollouts": (lambda m: {"history": [m["history"][0] | {"rollouts": True}]}, "history[0].rollouts"),
    "history-unknown-field": (lambda m: {"history": [m["history"][0] | {"notes": 1}]}, "history[0].notes"),
    "history-missing-field": (lambda m: {"history": [{k: v for k, v in m["history"][0].items() if k != "missing"}]}, "history[0] lacks missing"),
    "history-detectors-twice": (lambda m: {"history": [m["history"][0] | {"detectors": ["pull"] * len(m["history"][0]["detectors"])}]}, "history[0].detectors lists an event twice"),
    "learnt-at-no-posture": (lambda m: _skill0(m, learnt_at=[9]), "skills[0].learnt_at[0]"),
    # a 22-month infant's six detectors, claimed by a 14-month one
    "six-detectors-at-14-months": (lambda m: {"age_months": 14}, "6 IM detectors"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_METADATA))
def test_hostile_metadata_is_refused_naming_the_field(saved, tmp_path, name):
    tensors, meta = _meta(saved)
    change, words = HOSTILE_METADATA[name]
    path = checkpoint.write(tmp_path / f"{name}.safetensors", tensors, meta | change(meta), FORMAT_VERSION)  # a valid hash
    checkpoint.read(path, FORMAT_VERSION)  # the file itself is whole...
    error = refused(path)  # ...the infant in it is not
    assert words in str(error), str(error)
    assert len(str(error)) < 600 and "\n" not in str(error)


def test_an_absurd_size_is_refused_before_anything_is_allocated(saved, tmp_path, monkeypatch):
    """camera.resolution = 65536 used to render 34 GB of posture views while loading."""
    import time

    tensors, meta = _meta(saved)
    meta["config"]["camera"]["resolution"] = 65536
    path = tmp_path / "huge.safetensors"
    save_file(tensors, str(path), metadata={"imagery": json.dumps(
        {"format": checkpoint.FORMAT, "version": FORMAT_VERSION, "metadata": meta, "sha256": checkpoint._digest(tensors, meta)})})
    never_reads_tensors(monkeypatch)
    start = time.perf_counter()
    refused(path, "resolution")
    assert time.perf_counter() - start < 2.0


HOSTILE_TENSORS = {
    "bad-generator-state": (lambda t: {"generator": torch.zeros_like(t["generator"])}, "generator"),
    "taken-not-its-skills": (lambda t: {"taken": torch.zeros_like(t["taken"])}, "taken"),
    "bool-bytes": (lambda t: {"taken": t["taken"].view(torch.uint8).clone().fill_(2).view(torch.bool)}, "not booleans"),
    "negative-steps": (lambda t: {"c3.steps": torch.tensor(-5)}, "c3.steps"),
    "huge-weights": (lambda t: {"c4.weight": torch.full_like(t["c4.weight"], 1e20)}, "c4.weight"),
    "wrong-detectors": (lambda t: {"enabled": torch.zeros_like(t["enabled"])}, "enabled"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_TENSORS))
def test_hostile_tensor_values_are_refused(saved, tmp_path, name):
    tensors, meta = _meta(saved)
    change, words = HOSTILE_TENSORS[name]
    path = checkpoint.write(tmp_path / f"{name}.safetensors", tensors | change(tensors), meta, FORMAT_VERSION)
    assert words in str(refused(path))


def _raw_checkpoint(path: Path, header: dict, data: bytes) -> Path:
    raw = json.dumps(header).encode()
    raw += b" " * (-len(raw) % 8)
    path.write_bytes(struct.pack("<Q", len(raw)) + raw + data)
    return path


def test_a_declared_giant_tensor_is_never_read(saved, tmp_path, monkeypatch):
    """An extra 4 GB tensor in a sparse file: refused from the header, nothing read (it used to be
    read in full before the key check: MemoryError under a memory limit)."""
    data = saved.read_bytes()
    start, header = _data_start_and_offsets(data)
    end = len(data) - start
    giant = 4 * 2**30
    header["evil"] = {"dtype": "F32", "shape": [giant // 4], "data_offsets": [end, end + giant]}
    path = _raw_checkpoint(tmp_path / "giant.safetensors", header, data[start:])
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size + giant)  # sparse: no disk, no memory
    never_reads_tensors(monkeypatch)
    refused(path, "MAX_TENSOR_BYTES")  # far more than any infant, whatever the names
    # Declared beyond the end of the file: refused as well, whatever the reader expects.
    short = _raw_checkpoint(tmp_path / "short.safetensors", header, data[start:])
    refused(short, "outside the file")
    with pytest.raises(CheckpointError, match="outside the file"):
        checkpoint.read(short, FORMAT_VERSION)


def test_a_misdeclared_tensor_is_refused_before_reading(saved, tmp_path, monkeypatch):
    tensors, meta = _meta(saved)
    never_reads_tensors(monkeypatch)  # writing never reads
    for name, change, words in (
        ("f64", {"theta": tensors["theta"].double()}, "tensor theta is F64[10, 35], expected F32[10, 35]"),
        ("shape", {"c4.weight": torch.zeros(10, 3)}, "tensor c4.weight"),
        ("extra", {"c9.weight": torch.zeros(1)}, "unknown ['c9.weight']"),
    ):
        path = checkpoint.write(tmp_path / f"{name}.safetensors", tensors | change, meta, FORMAT_VERSION)
        assert words in str(refused(path)), name


def test_deeply_nested_json_is_refused(saved, tmp_path):
    """A deeply nested header used to raise RecursionError."""
    deep = "[" * 100_000 + "]" * 100_000
    raw = deep.encode()
    path = tmp_path / "deep-header.safetensors"
    path.write_bytes(struct.pack("<Q", len(raw)) + raw)
    refused(path, "nested")
    tensors, meta = _meta(saved)
    inner = tmp_path / "deep-metadata.safetensors"
    save_file(tensors, str(inner), metadata={"imagery": deep})
    refused(inner, "nested")


def test_nan_and_oversized_headers_are_refused(saved, tmp_path):
    tensors, meta = _meta(saved)
    meta["skills"][0]["competence"] = float("nan")
    text = json.dumps({"format": checkpoint.FORMAT, "version": FORMAT_VERSION, "metadata": meta, "sha256": "0" * 64})
    assert "NaN" in text  # the premise: Python writes it, JSON does not allow it
    path = tmp_path / "nan.safetensors"
    save_file(tensors, str(path), metadata={"imagery": text})
    refused(path, "NaN")
    data = saved.read_bytes()
    start, header = _data_start_and_offsets(data)
    header["__metadata__"]["padding"] = " " * (2 << 20)  # a 2 MB header (ours: about 10 kB)
    refused(_raw_checkpoint(tmp_path / "big-header.safetensors", header, data[start:]), "at most")


def test_saving_gives_the_usual_mode_and_follows_a_symlink(tmp_path):
    """Infant.save wrote 0600 (safetensors replaces the temporary) and replaced a symlink by a file."""
    infant = Infant(14, 9)
    mask = os.umask(0o022)
    try:
        path = infant.save(tmp_path / "mode.safetensors")
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644
    target = tmp_path / "real.safetensors"
    target.write_bytes(b"old")
    link = tmp_path / "link.safetensors"
    link.symlink_to(target)
    infant.save(link)
    assert link.is_symlink() and Infant.load(target).seed == 9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.safetensors", "mode.safetensors", "real.safetensors"]


def test_a_metadata_field_without_a_validator_of_its_own_is_checked_by_type(tmp_path):
    """A newer Infant may save more fields (say, a list of discarded skills): they round-trip,
    checked against the type of their initial value; they are never dropped silently."""

    class Newer(Infant):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.notes: list = []

        def _metadata(self):
            return super()._metadata() | {"notes": list(self.notes)}

    infant = Newer(14, 3)
    infant.notes = [{"event": "pull", "learnt_at": [1, 4]}]
    loaded = Newer.load(infant.save(tmp_path / "newer.safetensors"))
    assert loaded.notes == infant.notes
    tensors, meta = _meta(tmp_path / "newer.safetensors")
    for bad, words in (("str", "notes must be a list"), ([0] * 20_000, "more than")):
        path = checkpoint.write(tmp_path / "bad-notes.safetensors", tensors, meta | {"notes": bad}, FORMAT_VERSION)
        with pytest.raises(CheckpointError, match=words):
            Newer.load(path)


# -- only regular files, read with a cap; a save that fails keeps the infant (issue 23) ----------


@contextmanager
def _within(seconds: int):
    """Fail instead of hanging (a FIFO opened for reading waits for a writer forever)."""
    def late(signum, frame):
        raise AssertionError(f"still blocked after {seconds} s")

    previous = signal.signal(signal.SIGALRM, late)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _specials(folder: Path) -> dict[str, Path]:
    """A FIFO, links to /dev/null and /dev/zero, a dangling link and a folder, in ``folder``."""
    os.mkfifo(folder / "fifo")
    (folder / "null-link").symlink_to("/dev/null")
    (folder / "zero-link").symlink_to("/dev/zero")
    (folder / "dangling").symlink_to(folder / "missing")
    (folder / "adir").mkdir()
    return {name: folder / name for name in ("fifo", "null-link", "zero-link", "dangling", "adir")}


def test_a_checkpoint_that_is_not_a_regular_file_is_named_as_what_it_is(tmp_path):
    """A folder, FIFO or /dev/zero used to be "no such checkpoint file" (and the FIFO, once past
    that check, blocked; /dev/zero filled memory)."""
    paths = _specials(tmp_path)
    with _within(20):
        for path, words in ((paths["adir"], "a folder"), (paths["fifo"], "a FIFO"), (Path("/dev/zero"), "a character device"),
                            (paths["zero-link"], "links to /dev/zero, a character device"),
                            (paths["dangling"], "a symbolic link to"), (tmp_path / "nope", "no such checkpoint file")):
            error = refused(path, words)
            assert "\n" not in str(error)
            with pytest.raises(CheckpointError, match=words):
                checkpoint.read_header(path, FORMAT_VERSION)


def test_saving_replaces_only_a_regular_file(tmp_path):
    """The rename used to replace whatever was there: as root, Infant.save("/dev/null") replaced /dev/null."""
    from imagery.files import FileRefused

    infant = Infant(14, 9)
    paths = _specials(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    for path, words in (("/dev/null", "a character device"), (paths["null-link"], "links to /dev/null, a character device"),
                        (paths["fifo"], "a FIFO"), (paths["dangling"], "which does not exist"), (paths["adir"], "a folder"),
                        (f"{tmp_path}/new/", "names a folder")):
        with pytest.raises(FileRefused, match=words) as error:
            infant.save(path)
        assert str(path).rstrip("/") in str(error.value)
    assert os.path.exists("/dev/null") and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert stat.S_ISFIFO(os.stat(paths["fifo"]).st_mode) and paths["null-link"].is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing created, no temporary left
    assert list(paths["adir"].iterdir()) == []


FULL_DISK = """
import json, os, resource, signal, sys
import torch
from imagery.infant import Infant
from imagery.files import WriteFailed
source, target, limit = sys.argv[1], sys.argv[2], int(sys.argv[3])
infant = Infant.load(source)
state = {k: v.clone() for k, v in infant.brain.state_dict().items()}
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # so that a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
try:
    infant.save(target)
    report = {"raised": None}
except WriteFailed as error:
    report = {"raised": str(error), "errno": error.errno, "is_oserror": isinstance(error, OSError)}
report["left"] = sorted(os.listdir(os.path.dirname(target)))
report["old"] = open(target, "rb").read().decode()
resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
report["intact"] = all(torch.equal(v, state[k]) for k, v in infant.brain.state_dict().items())
infant.save(target + ".again")  # the same infant, saved once there is room
print(json.dumps(report))
"""


def test_a_save_that_fails_keeps_the_infant(saved, tmp_path):
    """Disk full (here a real file-size limit, ``ulimit -f``) used to be a SafetensorError traceback:
    now a WriteFailed naming the file, the old file untouched, no temporary, the infant intact."""
    import errno
    import subprocess
    import sys

    target = tmp_path / "out" / "infant.safetensors"
    target.parent.mkdir()
    target.write_text("the old file")
    done = subprocess.run([sys.executable, "-c", FULL_DISK, str(saved), str(target), str(16 << 10)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.splitlines()[-1])
    assert report["raised"] and report["is_oserror"] and report["errno"] == errno.EFBIG
    assert str(target) in report["raised"] and "File too large" in report["raised"] and "nothing was written" in report["raised"]
    assert report["left"] == ["infant.safetensors"] and report["old"] == "the old file"
    assert report["intact"]
    assert_same_infant(Infant.load(str(target) + ".again"), Infant.load(saved))


def test_discarded_skills_are_validated_entry_by_entry(tmp_path):
    """A checkpoint's ``discarded`` entries ([1], [{}], a reason with a terminal's escape
    sequence) loaded, then ``inspect`` and ``copy()`` raised tracebacks or wrote it raw."""
    from imagery import shipped

    tensors, meta = _meta(shipped.path(14))
    entry = {"event": "pull", "dmp": 3, "learnt_at": [1, 4], "reason": "never reaches its goal"}
    good = checkpoint.write(tmp_path / "good.safetensors", tensors, meta | {"discarded": [entry]}, FORMAT_VERSION)
    infant = Infant.load(good)
    assert infant.discarded == [entry] and infant.copy().discarded == [entry]
    for bad, words in (([1], r"discarded\[0\]"), ([{}], r"discarded\[0\]"),
                       ([entry | {"reason": "\x1b[2Jgone"}], r"discarded\[0\]\.reason"),
                       ([entry | {"dmp": 10}], r"discarded\[0\]\.dmp"), ([entry | {"learnt_at": [5]}], "learnt_at"),
                       ([entry | {"event": "fly"}], r"discarded\[0\]\.event"), ([entry] * (MAX_TRAINING_ENTRIES + 1), "discarded must be a list")):
        path = checkpoint.write(tmp_path / "bad.safetensors", tensors, meta | {"discarded": bad}, FORMAT_VERSION)
        with pytest.raises(CheckpointError, match=words) as refused:
            Infant.load(path)
        assert "\n" not in str(refused.value) and "\x1b" not in str(refused.value)


def test_a_config_missing_a_field_is_refused_not_given_todays_default(tmp_path):
    """A checkpoint's config is written whole: one that lacks a field (here the table's
    slide_depth) loaded with today's default, so an old skill moved under a new reading."""
    from imagery import shipped

    tensors, meta = _meta(shipped.path(14))
    config = json.loads(json.dumps(meta["config"]))
    del config["table"]["slide_depth"]
    path = checkpoint.write(tmp_path / "short.safetensors", tensors, meta | {"config": config}, FORMAT_VERSION)
    with pytest.raises(CheckpointError, match=r"invalid infant metadata: config\.table lacks slide_depth") as refused:
        Infant.load(path)
    assert "\n" not in str(refused.value)
