"""Which class plays each map's role in an infant's brain, and the brain that holds them.

:data:`MAPS` names the four maps (C1-C4) by their ``state_dict`` name with their role, their
default class and the protocol a map of one's own follows (:mod:`imagery.brain.protocols`).
A checkpoint names each map's class by import path; loading accepts a role's own class, its
subclasses and the classes :func:`register_map` declared for the role, and refuses any other
before its ``__init__`` runs.  :class:`Brain` is an infant's learnt state as one ``nn.Module``.
"""

from __future__ import annotations

import sys
from typing import Callable, Mapping, TypeVar

import torch
from torch import nn

from ..validate import show
from .hebbian import AffordanceMap, GoalMap
from .protocols import AffordanceModel, GoalModel, ImageryModel, QModel
from .qlearning import QMap
from .som import ImagerySOM

__all__ = ["MAPS", "Brain", "register_map", "may_be", "why_not", "class_path", "resolve_class"]

C = TypeVar("C", bound=type)

#: The maps of the brain, by their state_dict name: (docs/model.md's role, default class,
#: the protocol a map of one's own follows).
MAPS = {
    "c1": ("affordance", AffordanceMap, AffordanceModel),
    "c2": ("goals", GoalMap, GoalModel),
    "c3": ("imagery", ImagerySOM, ImageryModel),
    "c4": ("q", QMap, QModel),
}



#: Classes :func:`register_map` declared as maps, by role: a checkpoint may name them
#: although they are not subclasses of the role's own map.
_REGISTERED: dict[str, set[type]] = {name: set() for name in MAPS}


def register_map(role: str) -> Callable[[C], C]:
    """Declare a class of one's own (not a subclass of the role's map, e.g. an MLP with C4's
    methods) as a map for ``role`` ("c1" to "c4"), so that a checkpoint naming it may load::

        @register_map("c4")
        class MLPQ(nn.Module): ...

    Loading lets a file choose only among the role's map and its subclasses and the classes
    registered for the role: any other class is refused before its ``__init__`` runs.
    """
    if role not in MAPS:
        raise ValueError(f"register_map: role must be one of {', '.join(MAPS)}, got {show(role)}")

    def register(cls: C) -> C:
        if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
            raise TypeError(f"register_map({role!r}): a map must be an nn.Module subclass, got {show(cls)}")
        _REGISTERED[role].add(cls)
        return cls

    return register


def may_be(role: str, cls: type) -> bool:
    """Whether a checkpoint may name ``cls`` as map ``role``: a subclass of the role's map, or registered for it."""
    return issubclass(cls, MAPS[role][1]) or cls in _REGISTERED[role]


def why_not(role: str, cls: type) -> str:
    return (f"{cls.__module__}.{cls.__qualname__} is neither a subclass of {MAPS[role][1].__name__} nor registered "
            f"as a {role} map (imagery.brain.register_map)")


def class_path(cls: type, role: str) -> str:
    """``module:qualname`` of map ``role``'s class, or ValueError where loading could not find or accept it again."""
    path = f"{cls.__module__}:{cls.__qualname__}"
    if cls.__module__ == "__main__":
        where = "is defined in __main__ (a script or a notebook), which loading in another process cannot import"
    elif "<locals>" in cls.__qualname__:
        where = "is defined inside a function"
    elif resolve_class(path) is not cls:
        where = f"is not what {path} names (a module not imported by that name, or a class redefined since)"
    else:
        where = None
    if where is not None:
        raise ValueError(f"{role} cannot be saved: its class {cls.__qualname__} {where}; a map's class must be defined at the top "
                         f"level of an importable module (a .py file on the Python path), imported before saving and loading")
    if not may_be(role, cls):
        raise ValueError(f"{role} cannot be saved, loading would refuse its class: {why_not(role, cls)}")
    return path


def resolve_class(path: str) -> type | None:
    """The ``nn.Module`` subclass named ``module:qualname`` in an already imported module, else None (nothing is imported)."""
    module, _, name = path.partition(":")
    found = sys.modules.get(module)
    for part in name.split(".") if name else ():
        found = getattr(found, part, None) if found is not None and part.isidentifier() else None
    return found if isinstance(found, type) and issubclass(found, nn.Module) else None


def _map_classes(maps: Mapping[str, type] | None) -> dict[str, type]:
    maps = {} if maps is None else dict(maps)
    unknown = sorted(map(str, set(maps) - set(MAPS)))
    if unknown:
        raise ValueError(f"maps may replace {', '.join(MAPS)}, got {', '.join(unknown)}")
    for name, cls in maps.items():
        if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
            raise TypeError(f"maps[{name!r}] must be an nn.Module subclass, got {show(cls)}")
    return {name: maps.get(name, default) for name, (_, default, _) in MAPS.items()}


def _built(name: str, module: nn.Module) -> nn.Module:
    """Map ``name`` as built, refused (TypeError) if it lacks a method of its role's protocol
    (``nn.Module``'s own ``forward``, which only raises, does not count)."""
    protocol = MAPS[name][2]
    missing = [m for m in dir(protocol) if not m.startswith("_") and not callable(getattr(module, m, None))]
    if "forward" in dir(protocol) and type(module).forward is nn.Module.forward:
        missing.append("forward")
    if missing:
        raise TypeError(f"maps[{name!r}]: {type(module).__qualname__} lacks {', '.join(missing)} of imagery.brain.{protocol.__name__}")
    return module


class Brain(nn.Module):
    """An infant's learnt state: the DMPs' parameters (``theta``), which DMPs carry a
    skill (``taken``), the enabled IM detectors (``enabled``) and the maps C1-C4 (``c1``-``c4``)."""

    theta: torch.Tensor
    taken: torch.Tensor
    enabled: torch.Tensor

    def __init__(self, theta: torch.Tensor, enabled: torch.Tensor, c1: nn.Module, c2: nn.Module, c3: nn.Module, c4: nn.Module) -> None:
        super().__init__()
        self.register_buffer("theta", theta)
        self.register_buffer("taken", torch.zeros(theta.shape[0], dtype=torch.bool, device=theta.device))
        self.register_buffer("enabled", enabled)
        self.c1, self.c2, self.c3, self.c4 = c1, c2, c3, c4

    def map_classes(self) -> dict[str, str]:
        """Each map's class by import path (:func:`class_path`; ValueError for one that cannot be saved)."""
        return {name: class_path(type(getattr(self, name)), name) for name in MAPS}
