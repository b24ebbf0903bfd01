"""Config validation: every float option has a finite range (imagery.limits.FLOAT_RANGES), named in the error.

The red team's values (``camera.pc_norm = 1e30``, ``development.weight_std = 1e12``,
``smart_move_std = 1e30``, ``sequencing.temperature = 1e-300``) were accepted and made
the maps NaN or the softmax overflow; each is now refused when the config is read.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

import pytest
import torch

from imagery import limits, sequencing
from imagery.config import ConfigError, InfantConfig, from_dict, to_dict
from imagery.infant import Infant

#: Where each config class sits in an InfantConfig (DeltaRuleConfig twice: C1 and C2).
PLACES = {
    "TableConfig": ["table"], "CameraConfig": ["camera"], "EventConfig": ["events"],
    "DevelopmentConfig": ["development"], "PIBBConfig": ["development", "pibb"],
    "SequencingConfig": ["sequencing"], "DeltaRuleConfig": ["affordance"], "SOMConfig": ["imagery"], "QConfig": ["q"],
}


def _config_classes(cls=InfantConfig, seen=None) -> dict[str, type]:
    """Every dataclass an InfantConfig gathers, by name."""
    seen = {} if seen is None else seen
    for f in dataclasses.fields(cls):
        tp = typing.get_type_hints(cls)[f.name]
        if dataclasses.is_dataclass(tp) and tp.__name__ not in seen:
            seen[tp.__name__] = tp
            _config_classes(tp, seen)
    return seen


def _float_fields(cls) -> list[str]:
    hints = typing.get_type_hints(cls)
    return [f.name for f in dataclasses.fields(cls)
            if hints[f.name] is float or (typing.get_origin(hints[f.name]) is tuple and float in typing.get_args(hints[f.name]))]


def _with(path: list[str], name: str, value) -> dict:
    data = to_dict(InfantConfig())
    inner = data
    for part in path:
        inner = inner[part]
    inner[name] = [value] + list(inner[name][1:]) if isinstance(inner[name], list) else value
    return data


def test_every_float_option_of_every_config_has_a_range():
    classes = _config_classes()
    assert set(classes) == set(PLACES) == set(limits.FLOAT_RANGES)
    for name, cls in classes.items():
        assert set(_float_fields(cls)) == set(limits.FLOAT_RANGES[name]), name
        defaults = cls()
        for field in _float_fields(cls):
            value = getattr(defaults, field)
            assert all(x in limits.FLOAT_RANGES[name][field] for x in (value if isinstance(value, tuple) else (value,))), (name, field)


def test_a_float_option_without_a_range_cannot_be_built():
    @dataclass(frozen=True)
    class Unranged:
        rate: float = 0.5

        def __post_init__(self):
            limits.check_floats(self)

    with pytest.raises(TypeError, match="Unranged.rate is a float option without a range"):
        Unranged()


OUTSIDE = [
    (cls, field, value)
    for cls, fields in limits.FLOAT_RANGES.items()
    for field, r in fields.items()
    for value in (r.high * 10 + 1, r.low - 1 if r.low <= 0 else r.low / 10, float("nan"))
]


@pytest.mark.parametrize("cls, field, value", OUTSIDE, ids=[f"{c}.{f}={v:g}" for c, f, v in OUTSIDE])
def test_a_value_outside_its_range_is_refused_naming_the_field_and_the_limit(cls, field, value):
    with pytest.raises(ConfigError) as error:
        from_dict(InfantConfig, _with(PLACES[cls], field, value), "infant")
    message = str(error.value)
    assert "\n" not in message
    assert f"infant.{'.'.join(PLACES[cls])}" in message
    if value == value:  # not NaN: the range is named
        assert f"{cls}.{field}" in message and "imagery.limits.FLOAT_RANGES" in message, message
        assert str(limits.FLOAT_RANGES[cls][field]) in message


RED_TEAM = [
    ("camera", "pc_norm", 1e30, "CameraConfig.pc_norm must be in [0.01, 10000]"),
    ("development", "weight_std", 1e12, "DevelopmentConfig.weight_std must be in (0, 1000]"),
    ("development", "smart_move_std", 1e30, "DevelopmentConfig.smart_move_std must be in (0, 1.5]"),
    ("sequencing", "temperature", 1e-300, "SequencingConfig.temperature must be in [0.001, 1000]"),
]


@pytest.mark.parametrize("section, field, value, message", RED_TEAM)
def test_the_red_teams_values_are_refused(section, field, value, message):
    with pytest.raises(ConfigError, match=r"imagery\.limits\.FLOAT_RANGES") as error:
        from_dict(InfantConfig, _with([section], field, value))
    assert message in str(error.value)


def test_q_learning_must_not_overshoot_at_the_cameras_norm():
    """One Q update closes q.lr x pc_norm**2 of the TD error: at 2 or more the values diverge."""
    assert InfantConfig(q=from_dict(type(InfantConfig().q), {"lr": 3.9e-4})).q.lr == 3.9e-4  # gain 1.95
    with pytest.raises(ConfigError, match=r"q.lr x camera.pc_norm\*\*2 = 5 must be < 2 \(imagery.limits.MAX_TD_STEP"):
        from_dict(InfantConfig, {"q": {"lr": 1e-3}})
    with pytest.raises(ConfigError, match="MAX_TD_STEP"):
        from_dict(InfantConfig, {"camera": {"pc_norm": 1000.0}})  # q.lr 1e-4 x 1e6


@pytest.mark.parametrize("section, field, end", [
    ("camera", "pc_norm", "high"), ("development", "weight_std", "high"),
    ("development", "smart_move_std", "high"), ("sequencing", "temperature", "low"),
])
def test_at_the_ends_the_red_team_pushed_an_infant_stays_finite(section, field, end):
    """Develop and train a cheap infant at the bound itself: every map finite (what the bounds are for)."""
    cls = {"camera": "CameraConfig", "development": "DevelopmentConfig", "sequencing": "SequencingConfig"}[section]
    bound = getattr(limits.FLOAT_RANGES[cls][field], end)
    data = _with([section], field, bound)
    if field == "pc_norm":
        data["q"]["lr"] = 1.0 / bound**2  # within MAX_TD_STEP
    data["development"].update(exploration_batch=8, max_exploration_batches=3, epochs=1, min_epochs=1, competence_rollouts=2,
                               c1_repeats=2, c2_repeats=2, som_repeats=2, pibb=dict(data["development"]["pibb"], n_samples=2))
    infant = Infant(14, 0, from_dict(InfantConfig, data)).develop()
    if infant.skills:
        sequencing.train(infant, "reactive", 4, 2)
        sequencing.evaluate(infant, "planning", 4, 2)
    assert all(bool(torch.isfinite(t).all()) for t in infant.brain.state_dict().values() if t.is_floating_point())
    assert float(infant.theta.abs().max()) <= limits.MAX_ABS_VALUE
