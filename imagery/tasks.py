"""What is rewarded, in one room (the split of dmpbbo: a *task* judges, the playground moves).

:class:`~imagery.playground.Playground` only executes movements and renders what
the infant sees; whether a movement was good is decided here, once, and every
stage reads it from here:

:class:`EventTask`
    Stage A's cost (docs/model.md, "PI^BB"): a rollout costs 0 when the skill's target
    event (:mod:`imagery.events`) happened, 1 otherwise (binary).
:func:`retrieved`
    Physical retrieval: the toy really within the infant's reach (the reach zone
    of :class:`~imagery.world.TableConfig`, the one definition of "within reach").
    It scores a stage-B trial and guards stage A's extra DMPs.
:func:`seen_retrieved`
    Seen retrieval: the toy *looks* within reach in a PC situation, seen or
    imagined: wherever the camera's view leaves it may be, it is within reach, so
    a toy seen retrieved is retrieved (tests/test_belief.py).  No reward of the
    model reads it (imagery 0.4.0's ``real_reward`` and ``imagined_reward = "seen"`` did).
:func:`located_retrieved`
    The toy's located centre within reach in a PC situation: the criterion of
    :func:`retrieved` read off a picture, with no certainty claimed.  It rewards an
    imagined move of stage B, which has no physics behind it (docs/model.md,
    "Stage B").

To reward something else (a new event definition, another reach zone), change it
here: the playground and the stages need not know.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from .events import EventConfig, detect
from .world import Rollout, TableConfig

if TYPE_CHECKING:
    from .vision import Camera

__all__ = ["EventTask", "reach_gap", "retrieved", "seen_retrieved", "located_retrieved"]


@dataclass(frozen=True)
class EventTask:
    """Make event ``event`` (an index into :data:`~imagery.events.EVENTS`) happen."""

    event: int
    events: EventConfig = EventConfig()

    def achieved(self, rollout: Rollout) -> torch.Tensor:
        """(B,) bool: the target event happened in each sample of ``rollout``."""
        return detect(rollout, self.events) == self.event

    def cost(self, rollout: Rollout) -> torch.Tensor:
        """(B,) float: 0 where the target event happened, 1 elsewhere (docs/model.md's binary cost)."""
        return (~self.achieved(rollout)).float()


def reach_gap(toy: torch.Tensor, table: TableConfig) -> torch.Tensor:
    """(...,) how far (m) the toy at ``toy`` (..., 2) is outside the infant's reach (negative: within it)."""
    return _from_reach_centre(toy, table) - table.reach_radius


def retrieved(toy: torch.Tensor, table: TableConfig) -> torch.Tensor:
    """(...,) bool: the toy at ``toy`` (..., 2) is within the infant's reach."""
    return reach_gap(toy, table) < 0


def seen_retrieved(x: torch.Tensor, camera: Camera, table: TableConfig, error: float | None = None) -> torch.Tensor:
    """(B,) bool: the toy looks within reach in situations ``x`` (B, n_pc), seen or imagined
    (``camera`` is the :class:`~imagery.vision.Camera` that made them): every place where the
    toy may be, given what the camera shows (:meth:`~imagery.vision.Camera.toy_region`, within
    ``error`` m, default :data:`~imagery.vision.LOCALISATION_ERROR`, of the rectangle it
    returns), is within reach.  False where no toy is seen."""
    from .vision import LOCALISATION_ERROR

    error = LOCALISATION_ERROR if error is None else error
    low, high = camera.toy_region(x, error)
    # The farthest point of the rectangle from the reach centre is one of its corners.
    corners = torch.stack([torch.stack([u, v], -1) for u in (low[:, 0], high[:, 0]) for v in (low[:, 1], high[:, 1])], 1)
    farthest = _from_reach_centre(corners, table).amax(-1) + error
    return farthest < table.reach_radius  # NaN (no toy seen) compares False


def located_retrieved(x: torch.Tensor, camera: Camera, table: TableConfig) -> torch.Tensor:
    """(B,) bool: the toy's centre where ``camera`` locates it in situations ``x`` (B, n_pc)
    (:meth:`~imagery.vision.Camera.locate_toy`) is within reach, as :func:`retrieved` reads
    the real toy; False where no toy is seen.  Unlike :func:`seen_retrieved` it claims no
    certainty: a toy within reach by less than the camera's error may be located just
    outside it, and one just outside located within."""
    return retrieved(camera.locate_toy(x), table)  # NaN (no toy seen) compares False


def _from_reach_centre(points: torch.Tensor, table: TableConfig) -> torch.Tensor:
    """Distances (...) of table points ``points`` (..., 2) from the reach zone's centre."""
    return (points - torch.tensor(table.reach_centre, dtype=points.dtype, device=points.device)).norm(dim=-1)
