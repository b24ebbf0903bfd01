"""Every float option at each end of its documented range (:data:`imagery.limits.FLOAT_RANGES`)
runs: a tiny infant develops and both children train it and test it from both test postures,
on the compiled physics and, for the table's options, on the reference too.  A value the
option's class accepts but another default rules out (``slide_depth`` beyond
``table_tolerance``, say) is refused in one line, a :class:`ConfigError`, never a traceback."""

from __future__ import annotations

import dataclasses
import math

import pytest

from imagery import limits, sequencing
from imagery.config import ConfigError, DevelopmentConfig, InfantConfig
from imagery.infant import Infant
from imagery.motor import PIBBConfig
from imagery.world import stepping

#: The smallest infant that still plays, learns, and can be trained and tested.
TINY = InfantConfig(development=DevelopmentConfig(
    exploration_batch=8, max_exploration_batches=3, epochs=2, min_epochs=1, competence_rollouts=2,
    c1_repeats=1, c2_repeats=1, som_repeats=1, pibb=PIBBConfig(n_samples=4)))


def _places(config: object, path: tuple[str, ...] = ()):
    """(class name, path of fields) of every dataclass within ``config``."""
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield type(value).__name__, path + (f.name,)
            yield from _places(value, path + (f.name,))


def _replaced(config, path: tuple[str, ...], **change):
    if not path:
        return dataclasses.replace(config, **change)
    return dataclasses.replace(config, **{path[0]: _replaced(getattr(config, path[0]), path[1:], **change)})


def _ends(r: limits.Range) -> tuple[float, float]:
    return (math.nextafter(r.low, math.inf) if r.open_low else r.low,
            math.nextafter(r.high, -math.inf) if r.open_high else r.high)


PLACES = dict(_places(TINY))
CASES = [pytest.param(owner, field, end, id=f"{owner}.{field}-{side}")
         for owner, fields in limits.FLOAT_RANGES.items() for field, r in fields.items()
         for side, end in zip(("low", "high"), _ends(r))]


def test_every_range_belongs_to_a_config_of_the_infant():
    assert set(limits.FLOAT_RANGES) <= set(PLACES)
    assert len(CASES) >= 80


def _at(owner: str, field: str, end: float) -> list[InfantConfig]:
    """Every way ``owner.field = end`` enters an infant's config (a class may sit in two places)."""
    found = []
    for name, path in _places(TINY):
        if name != owner:
            continue
        current = TINY
        for part in path:
            current = getattr(current, part)
        value = getattr(current, field)
        found.append(_replaced(TINY, path, **{field: tuple(end for _ in value) if isinstance(value, tuple) else end}))
    return found


@pytest.mark.slow
@pytest.mark.parametrize("owner, field, end", CASES)
def test_an_option_at_the_end_of_its_range_runs(owner, field, end, monkeypatch):
    try:
        configs = _at(owner, field, end)
    except (ConfigError, ValueError) as refused:  # ruled out by another default: one line
        assert "\n" not in str(refused)
        return
    assert configs, f"{owner} is in no infant's config"
    physics = [False, True] if owner == "TableConfig" and stepping.COMPILED else [False]
    for config in configs:
        for reference in physics:
            if reference:
                monkeypatch.setattr(stepping, "_LOOP", None)
            infant = Infant(22, 1, config).develop()
            for child in sequencing.CHILDREN:
                if infant.skills:  # (an infant whose play found no event is never trained)
                    # Trained from the tool-far posture, where planning imagines two moves; tested
                    # from both postures.
                    trained = infant.copy()
                    sequencing.train(trained, child, 4, 2)
                    for posture in sequencing.TEST_POSTURES:
                        result = sequencing.evaluate(trained.copy(), child, posture, 2)
                        assert 0 <= result.successes <= 2
