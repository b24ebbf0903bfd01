"""imagery: a simulated iCub infant that learns, through play, to use a rake.

The model (docs/model.md) in rooms, data flowing one way:
body (arm + rake, forward kinematics) -> world (table physics) -> vision (camera, PC)
-> events (what is interesting) -> motor (DMPs, PI^BB) -> brain (C1..C4)
-> development (stage A) -> sequencing (stage B) -> experiment (simulations 1 and 2);
chain says what one infant's skills do and where its chain to a posture-4 success breaks
(abilities, kept importable, re-exports the former).

The differentiable arm (a skill's DMP parameters to the rake's path, without the
table's physics) is :func:`rake_path`; the Gymnasium task is :mod:`imagery.envs`.
"""

import importlib
from typing import Any

__version__ = "0.4.0"

#: Public name -> the module that defines it.  Imported when first used (PEP 562), so
#: that ``import imagery`` and ``imagery --help`` do not pay for torch.
_EXPORTS = {
    "Arm": "body", "JOINT_NAMES": "body", "RAKE": "body",
    "Table": "world", "TableConfig": "world", "Rollout": "world", "POSTURES": "world",
    "Camera": "vision", "CameraConfig": "vision",
    "EVENTS": "events", "EventConfig": "events",
    "DMP": "motor", "PIBB": "motor", "PIBBConfig": "motor",
    "Playground": "playground", "Outcome": "playground", "shared_playground": "playground",
    "rake_path": "rollout", "RakePath": "rollout",
    "Infant": "infant",
}

#: The public modules, reachable as attributes after ``import imagery`` (``imagery.shipped.path(22)``),
#: imported when first used like the names above.
MODULES = (
    "abilities", "ablation", "bench", "body", "brain", "chain", "checkpoint", "config", "demo", "development",
    "environment", "envs", "events", "experiment", "files", "infant", "limits", "motor", "pictures", "playground",
    "provenance", "retired", "rollout", "sequencing", "shipped", "tasks", "threads", "validate", "vision", "workers", "world",
)

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in MODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS) | set(MODULES))
