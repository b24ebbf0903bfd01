"""The retired readings (imagery.retired): what imagery 0.4.0 wrote still loads, migrated, and a
retired reading is refused in one line that names the version that reads it.

``tests/fixtures/`` holds two checkpoints written by imagery 0.4.0 (format 4): the shipped
14-month infant of seed 0 (the default config), and a small 14-month infant developed with
``development.play_until = "acquired"`` (a retired reading) and two exploration batches.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from imagery import checkpoint, retired
from imagery.checkpoint import CheckpointError
from imagery.config import ConfigError, InfantConfig, from_dict, to_dict
from imagery.experiment import ExperimentConfig, load_config
from imagery.infant import FORMAT_VERSION, Infant

FIXTURES = Path(__file__).with_name("fixtures")
DEFAULT_040 = FIXTURES / "infant-14m-0.4.0.safetensors"
RETIRED_040 = FIXTURES / "infant-14m-play-until-acquired-0.4.0.safetensors"


def test_an_infant_written_by_0_4_0_loads_with_its_skills_detectors_and_maps():
    tensors, meta = checkpoint.read(DEFAULT_040, FORMAT_VERSION)
    assert "play_until" in meta["config"]["development"]  # written with the retired fields
    infant = Infant.load(DEFAULT_040)
    assert infant.config == InfantConfig()
    assert [s.to_dict() for s in infant.skills] == meta["skills"]
    assert infant.im_detectors == ["pull", "towards-right"]  # what 0.4.0 enabled (the tensors below)
    assert infant.missing == meta["missing"] and infant.discarded == meta["discarded"]
    mine = infant._tensors()
    assert set(mine) == set(tensors)
    for name, tensor in tensors.items():
        assert torch.equal(mine[name], tensor), name


def test_an_infant_of_a_retired_reading_is_refused_naming_the_version_that_reads_it():
    with pytest.raises(CheckpointError) as error:
        Infant.load(RETIRED_040)
    text = str(error.value)
    assert "\n" not in text and str(RETIRED_040) in text
    assert "config.development.play_until = 'acquired' is a retired reading" in text
    assert text.endswith("it reads with imagery 0.4.0: pip install icub-imagery==0.4.0")


def _toml(path: Path, lines: str) -> Path:
    path.write_text("infants = 2\n" + lines)
    return path


def test_an_experiment_config_is_migrated_or_refused(tmp_path):
    kept = _toml(tmp_path / "kept.toml", '[infant]\nmovement_stops = "after-interaction"\n'
                                          '[infant.development]\nextra_dmps = true\nplay_until = "known"\n'
                                          '[infant.camera]\nlocalisation_error = 0.0\n')
    assert load_config(kept) == dataclasses.replace(ExperimentConfig(), infants=2)
    refused = _toml(tmp_path / "refused.toml", "[infant.sequencing]\nreal_reward = \"seen\"\n")
    with pytest.raises(ConfigError) as error:
        load_config(refused)
    assert str(error.value) == (f"{refused}: infant.sequencing.real_reward = 'seen' is a retired reading (this version has "
                                "only 'in-hand'); it reads with imagery 0.4.0: pip install icub-imagery==0.4.0")
    hard = _toml(tmp_path / "hard.toml", "[infant.table]\nslide_softness = 0.0\n")
    with pytest.raises(ConfigError, match=r"infant.table.slide_softness = 0.0 is a retired reading .* imagery 0.4.0"):
        load_config(hard)


def test_every_retired_field_is_gone_or_holds_its_kept_value_by_default():
    """A retired field holding its kept value migrates to the defaults; the field itself is gone
    (the physics fields leave with the physics rewrite: until then their default is the kept value)."""
    default = to_dict(InfantConfig())
    for path, (kept, version) in retired.RETIRED.items():
        assert version == "0.4.0"
        *tables, name = path.split(".")
        table = default
        for t in tables:
            table = table[t]
        if kept is not retired.ANY:
            assert table.get(name, kept) == kept, path
            data: dict = {}
            place = data
            for t in tables:
                place = place.setdefault(t, {})
            place[name] = kept
            assert from_dict(InfantConfig, data) == InfantConfig(), path
        else:
            assert name not in table, path


def test_migration_leaves_the_callers_mapping_alone():
    data = {"development": {"play_until": "known", "epochs": 3}}
    assert retired.migrate(data) == {"development": {"epochs": 3}}
    assert data == {"development": {"play_until": "known", "epochs": 3}}
