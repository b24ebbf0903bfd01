"""The six intrinsically motivated events (IMEs): what an infant finds interesting.

The seed does not list its events; docs/model.md fills the gap, and this module is the
one place that defines them.  An event is *the toy moving, pushed by the rake*:
the toy's displacement over a movement, if the rake touched it and the
displacement is at least :attr:`EventConfig.min_displacement`, falls in one of six
60-degree sectors of direction on the table.  Directions are measured
counter-clockwise from "away from the body" (``+u``), ``+v`` being the robot's left:

=====  ===============  ==========================
index  event            sector centre
=====  ===============  ==========================
0      pull              180 deg (towards the body)
1      towards-left      120 deg
2      away-left          60 deg
3      push                0 deg (away from the body)
4      away-right        -60 deg
5      towards-right    -120 deg
=====  ===============  ==========================

An infant has a subset of the six detectors enabled (its age); a detector fires
when its event happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from .limits import check_floats
from .validate import Error, show

if TYPE_CHECKING:
    from .world import Rollout

__all__ = ["EVENTS", "PULL", "SECTOR_CENTRES", "SECTOR_HALF_WIDTH", "EventConfig", "classify", "detect", "event_index", "events_list", "first_event"]

#: The event that brings the toy towards the body: the one that retrieves it, the one that
#: develops first (always enabled, :class:`~imagery.infant.Infant`), the second step of "hook then pull".
PULL = "pull"
EVENTS = (PULL, "towards-left", "away-left", "push", "away-right", "towards-right")
#: Centre of each event's sector, radians counter-clockwise from "away" (+u).
SECTOR_CENTRES = tuple(math.radians(d) for d in (180.0, 120.0, 60.0, 0.0, -60.0, -120.0))
#: Half a sector's width (rad): six sectors share the circle.
SECTOR_HALF_WIDTH = math.pi / len(SECTOR_CENTRES)
NO_EVENT = -1


@dataclass(frozen=True)
class EventConfig:
    #: Smallest displacement of the toy (metres) that counts as an event.
    min_displacement: float = 0.05

    def __post_init__(self) -> None:
        check_floats(self)


def event_index(name: str) -> int:
    """Index of an event by name (``"pull"`` -> 0)."""
    try:
        return EVENTS.index(name)
    except ValueError:
        raise ValueError(f"unknown event {name!r}; events are {', '.join(EVENTS)}") from None


def events_list(value: object, where: str, error: Error = ValueError) -> list[str]:
    """A list of distinct event names (:data:`EVENTS`), as a new list, or ``error(message)`` naming ``where``."""
    if not isinstance(value, list) or len(value) > len(EVENTS):
        raise error(f"{where} must be a list of events, got {show(value)}")
    for i, event in enumerate(value):
        if not isinstance(event, str) or event not in EVENTS:
            raise error(f"{where}[{i}] must be one of {', '.join(EVENTS)}, got {show(event)}")
    if len(set(value)) != len(value):
        raise error(f"{where} lists an event twice: {show(value)}")
    return list(value)


def classify(displacement: torch.Tensor, touched: torch.Tensor, config: EventConfig = EventConfig()) -> torch.Tensor:
    """Event index per sample (-1 for none): ``displacement`` (..., 2) in (u, v), ``touched`` (...) bool."""
    angle = torch.atan2(displacement[..., 1], displacement[..., 0])
    centres = torch.tensor(SECTOR_CENTRES, dtype=angle.dtype, device=angle.device)
    # Angular distance to each sector centre, wrapped to [-pi, pi]: the nearest centre
    # is the sector (sectors are 60 degrees wide and centred on SECTOR_CENTRES).
    gap = torch.remainder(angle[..., None] - centres + math.pi, 2 * math.pi) - math.pi
    sector = gap.abs().argmin(dim=-1)
    moved = displacement.norm(dim=-1) >= config.min_displacement
    return torch.where(moved & touched, sector, torch.full_like(sector, NO_EVENT))


def detect(rollout: Rollout, config: EventConfig = EventConfig()) -> torch.Tensor:
    """Event index of each sample of a :class:`~imagery.world.Rollout` (B,), -1 where none."""
    return classify(rollout.displacement, rollout.touched, config)


def first_event(rollout: Rollout, config: EventConfig = EventConfig()) -> tuple[torch.Tensor, torch.Tensor]:
    """When each sample's first event happened, and which: (step (B,), event (B,)).

    The first step at which the rake, having touched the toy, has displaced it by
    :attr:`EventConfig.min_displacement` from its start, and the event of that displacement;
    (-1, -1) for a sample with no event on the way.  What a detector sees as the movement
    goes on: :func:`detect` judges the whole movement instead."""
    displacement = rollout.toy - rollout.toy[:, :1]
    touched = rollout.contact.cumsum(dim=1) > 0
    hit = (displacement.norm(dim=-1) >= config.min_displacement) & touched
    happened = hit.any(dim=1)
    step = hit.int().argmax(dim=1)  # the first True (0 where none: masked below)
    at = displacement[torch.arange(len(step), device=step.device), step]
    event = classify(at, happened, config)
    return torch.where(happened, step, torch.full_like(step, NO_EVENT)), event
