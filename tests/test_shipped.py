"""The shipped checkpoints (``imagery/checkpoints/infant-{age}m.safetensors``) load and are reproducible.

When a change to the model changes what an infant learns, ``test_regenerate_reproduces``
fails: regenerate the files with ``python -m imagery.shipped`` and commit them.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from imagery import shipped
from imagery.config import AGES, InfantConfig
from imagery.infant import Infant

FOLDER = Path(__file__).resolve().parent.parent / "imagery" / "checkpoints"  # the repository's, whatever the install


@pytest.mark.parametrize("age", sorted(AGES))
def test_shipped_checkpoint_loads(age):
    infant = Infant.load(shipped.path(age, FOLDER))
    assert infant.age_months == age
    assert infant.seed == shipped.SEED == 0
    assert infant.config == InfantConfig()
    assert int(infant.enabled.sum()) == len(infant.im_detectors) == AGES[age]
    assert infant.developed and infant.skills and infant.training == []
    assert {s.event for s in infant.skills} <= set(infant.im_detectors)


def test_path():
    assert shipped.path(14, FOLDER) == FOLDER / "infant-14m.safetensors"
    assert shipped.path(22).name == "infant-22m.safetensors"
    assert shipped.path(22).parent == Path(shipped.__file__).resolve().parent / "checkpoints"
    for bad in (15, "22", 22.0, True):
        with pytest.raises(ValueError, match="age must be one of"):
            shipped.path(bad)


def test_regenerate_reproduces_the_14_month_infant(tmp_path):
    (written,) = shipped.regenerate(tmp_path, ages=(14,))
    assert written == tmp_path / "infant-14m.safetensors"
    new, committed = load_file(written), load_file(shipped.path(14, FOLDER))
    assert set(new) == set(committed)
    different = [name for name in committed if not torch.equal(new[name], committed[name])]
    assert not different, f"regenerated tensors differ from the shipped file: {different} (run python -m imagery.shipped)"
    assert repr(Infant.load(written)) == repr(Infant.load(shipped.path(14, FOLDER)))
