"""The retired readings: config fields and values that earlier versions had and this one has not.

One registry, read in one place: :func:`migrate` runs on every infant-config mapping read
from outside (a checkpoint's ``config``, an experiment config's ``[infant]`` table, the
ablation's overrides), through :func:`imagery.validate.from_dict`.  A retired field that holds
the value the current model has is dropped (the config means the same without it); one that
holds another value asked for a reading this version no longer has, and is refused in one line
that names the version that reads it.  A retired value of a field that stays is refused the same way.

Any retired reading is reproduced by installing the version named
(``pip install icub-imagery==0.4.0``, tag ``v0.4.0``) and setting its switch there.

Nothing here imports the model: the registry is plain data, read by dotted field name.
"""

from __future__ import annotations

import copy
from typing import Any

from .validate import ConfigError, same, show

__all__ = ["ANY", "RETIRED", "RETIRED_VALUES", "migrate"]

#: The kept value of a retired field that changed nothing: every value it held reads as today's model.
ANY = object()

#: Retired field (dotted path within an infant config) -> (the value the current model has, the
#: last version that reads another value).  Kept in the order they were retired.
RETIRED: dict[str, tuple[Any, str]] = {
    # Physics and movement (the earlier readings were artefacts of the simulation).
    "table.table_contact": ("slides", "0.4.0"),
    "table.solid_table": (True, "0.4.0"),
    "table.handle_contact": (True, "0.4.0"),
    "movement_stops": ("after-interaction", "0.4.0"),
    "temporal_scaling": ("duration", "0.4.0"),
    # Which detectors an age enables: pull always (the seed: pulling develops first).
    "detectors": ("pull-first", "0.4.0"),
    # Stage A.
    "development.play_until": ("known", "0.4.0"),
    "development.extra_dmps": (True, "0.4.0"),
    "development.reserve_for_new": (True, "0.4.0"),
    "development.guard_every_skill": (True, "0.4.0"),
    "development.discard_unreached": (True, "0.4.0"),
    "development.forget_discarded": (True, "0.4.0"),
    "development.extra_pulls": (True, "0.4.0"),
    "development.c2_consolidation": ("fitted", "0.4.0"),
    # Stage B.
    "sequencing.imagery_from_practice": (True, "0.4.0"),
    "sequencing.real_reward": ("in-hand", "0.4.0"),
    "sequencing.imagined_reward": ("located", "0.4.0"),
    # The camera's bound on a believed retrieval: no reward reads it since the two above.
    "camera.localisation_error": (ANY, "0.4.0"),
}

#: Field that stays (dotted path) -> (values it no longer takes, the last version that reads them).
RETIRED_VALUES: dict[str, tuple[tuple[Any, ...], str]] = {
    # The hard minimum of the rake's parts' heights: the arm jumped and the rake launched the toy.
    "table.slide_softness": ((0, 0.0), "0.4.0"),
}


def _refuse(where: str, value: Any, now: str, version: str) -> ConfigError:
    return ConfigError(f"{where} = {show(value)} is a retired reading ({now}); it reads with imagery {version}: "
                       f"pip install icub-imagery=={version}")


def _parent(data: dict, path: str) -> tuple[dict | None, str]:
    """The table of ``data`` that holds the field ``path`` (None where there is none), and the field's name."""
    *tables, name = path.split(".")
    parent: Any = data
    for table in tables:
        parent = parent.get(table) if isinstance(parent, dict) else None
    return (parent if isinstance(parent, dict) else None), name


def migrate(data: dict, where: str = "") -> dict:
    """``data`` (an infant config as a mapping) without its retired fields, or :class:`ConfigError`
    naming the first that asks for a retired reading.  ``where`` prefixes the dotted names."""
    prefix = f"{where}." if where else ""
    out = copy.deepcopy(data)  # never change the caller's mapping (a config is a few kB)
    for path, (kept, version) in RETIRED.items():
        parent, name = _parent(out, path)
        if parent is None or name not in parent:
            continue
        if kept is not ANY and not same(parent[name], kept):
            raise _refuse(prefix + path, parent[name], f"this version has only {show(kept)}", version)
        del parent[name]
    for path, (values, version) in RETIRED_VALUES.items():
        parent, name = _parent(out, path)
        if parent is not None and name in parent and any(same(parent[name], v) for v in values):
            raise _refuse(prefix + path, parent[name], "this version no longer takes it", version)
    return out
