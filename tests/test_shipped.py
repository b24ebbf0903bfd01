"""The shipped checkpoints (``checkpoints/infant-{age}m.safetensors``) load and are reproducible.

What "reproducible" means (:mod:`imagery.provenance`): on the build and kind of CPU
that wrote a file, bit for bit; on any other (another instruction set, another
torch), the same skills, events and competences, with every float tensor equal
within ``provenance.tolerance``.  When a change to the model changes what an
infant learns, ``test_regenerate_reproduces`` fails: regenerate the files with
``python -m imagery.shipped`` and commit them.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from imagery import provenance, shipped
from imagery.config import AGES, InfantConfig
from imagery.infant import Infant

FOLDER = Path(__file__).resolve().parent.parent / "checkpoints"  # the repository's, whatever the install


@pytest.mark.parametrize("age", sorted(AGES))
def test_shipped_checkpoint_loads(age):
    infant = Infant.load(shipped.path(age, FOLDER))
    assert infant.age_months == age
    assert infant.seed == shipped.SEED == 0
    assert infant.config == InfantConfig()
    assert int(infant.enabled.sum()) == len(infant.im_detectors) == AGES[age]
    assert infant.developed and infant.skills and infant.training == []
    assert {s.event for s in infant.skills} <= set(infant.im_detectors)
    assert set(provenance.BUILD_KEYS) <= set(infant.machine)  # the file says what wrote its bits


def test_path():
    assert shipped.path(14, FOLDER) == FOLDER / "infant-14m.safetensors"
    assert shipped.path(22).name == "infant-22m.safetensors"
    assert shipped.path(22).parent == shipped.FOLDER == FOLDER  # from the clone: the repository's checkpoints/
    for bad in (15, "22", 22.0, True):
        with pytest.raises(ValueError, match="age must be one of"):
            shipped.path(bad)


def _assert_reproduces(written: Path, committed_path: Path) -> bool:
    """``written`` is the committed infant: bit for bit where the same build wrote both, else within
    the tolerance; returns whether the comparison was exact."""
    new, committed = load_file(written), load_file(committed_path)
    assert set(new) == set(committed)
    theirs, ours = Infant.load(committed_path), Infant.load(written)
    exact = provenance.same_build(theirs.machine, ours.machine)
    for name, want in committed.items():
        got = new[name]
        assert got.dtype == want.dtype and got.shape == want.shape, name
        if exact or not got.is_floating_point():
            assert torch.equal(got, want), f"{name} differs from the shipped file (run python -m imagery.shipped)"
        else:
            rtol, atol = provenance.tolerance(want)
            torch.testing.assert_close(got, want, rtol=rtol, atol=atol, msg=lambda m: f"{name}: {m}")
    # What it learnt: the same skills from the same DMPs, the same competences and play.
    a, b = theirs.summary(), ours.summary()
    for key in ("im_detectors", "skills", "missing_skills", "rollouts", "rejected_movements", "discarded_skills", "training"):
        assert a[key] == b[key], key
    return exact


def test_regenerate_reproduces_the_14_month_infant(tmp_path):
    (written,) = shipped.regenerate(tmp_path, ages=(14,))
    assert written == tmp_path / "infant-14m.safetensors"
    _assert_reproduces(written, shipped.path(14, FOLDER))


@pytest.mark.slow
def test_another_cpu_kernel_reproduces_within_the_tolerance(tmp_path):
    """torch's portable kernels (``ATEN_CPU_CAPABILITY=default``) stand for another CPU: the same
    infant, within the stated tolerance, and not taken for the same build."""
    env = os.environ | {"ATEN_CPU_CAPABILITY": "default"}
    code = "import sys; from imagery import shipped; shipped.regenerate(sys.argv[1], ages=(14,))"
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env, check=True, timeout=300)
    written = tmp_path / "infant-14m.safetensors"
    assert Infant.load(written).machine["cpu_capability"] == "DEFAULT"
    exact = _assert_reproduces(written, shipped.path(14, FOLDER))
    assert exact == (Infant.load(shipped.path(14, FOLDER)).machine["cpu_capability"] == "DEFAULT")


@pytest.mark.slow
def test_development_is_bit_for_bit_on_one_machine():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a, b = (Infant(14, 3).develop() for _ in range(2))
    finally:
        torch.set_num_threads(threads)
    for (name, x), (_, y) in zip(a.brain.state_dict().items(), b.brain.state_dict().items()):
        assert torch.equal(x, y), name
    assert a.summary() == b.summary()
