"""Table frames and the rake's planar geometry: where things are over the table.

Table frame
    The table is a horizontal plane :attr:`TableConfig.surface_height` below the
    chest origin (chest ``y``).  Table coordinates are ``u`` forward (chest ``z``),
    ``v`` to the robot's left (chest ``x``) and ``h`` height above the surface, in
    metres; angles are counter-clockwise from ``+u``.
Rake over the table
    A planar rake pose is the head bar's centre (``u``, ``v``) and the direction of
    the handle projected on the table (from the hand to the head); the head bar lies
    across it (:func:`head_bar`), the handle's low stretch along it towards the hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import torch

from ..body import RAKE
from ..limits import check_floats, show

__all__ = ["Hold", "HOLD_SLACK", "HOLD_ANGLE_SLACK", "TableConfig", "RakeState", "to_table", "table_direction", "to_table_frame", "head_bar", "head_frame", "part_distances", "with_rows"]

@dataclass(frozen=True)
class TableConfig:
    """The table, the toy and the physics (metres, kilograms, seconds)."""

    surface_height: float = -0.20
    toy_start: tuple[float, float] = (0.43, -0.10)
    toy_radius: float = 0.03
    toy_mass: float = 0.05
    #: Coulomb friction of the toy on the table.  High, for the quasi-static pushing of
    #: docs/model.md: the toy moves while the rake pushes it and stops soon after, so that a
    #: sweep can leave it in the rake's pocket (docs/choices.md, "Quasi-static pushing").
    table_friction: float = 3.0
    rake_friction: float = 0.4
    #: The top of the toy above the table: a part of the rake lower than this touches it.
    contact_height: float = 0.03
    #: How far (m) the rake may press into the table before the movement stops: the
    #: compliance of the infant's grip and wrist, within which the rake slides on the
    #: surface (and touches the toy, never passes under it).
    table_tolerance: float = 0.03
    #: Where a sliding rake is kept (m below the surface): where a movement would press the rake
    #: deeper than :attr:`table_tolerance`, the arm gives way upwards by the smallest joint change
    #: that keeps the rake there, and the movement goes on, the rake sliding on the table as an
    #: infant's hand goes on pulling.  Within the tolerance, so that the linearised steps that
    #: find the arm's give (:data:`~imagery.world.table.SLIDE_STEPS`) seldom leave it beyond;
    #: where they do, the movement stops there.
    slide_depth: float = 0.025
    #: How softly (m, > 0) a sliding rake's lowest point is taken (:meth:`Table.slide_height`): the
    #: arm's give follows the gradient of a soft minimum of the rake's parts' heights (the head
    #: bar's ends, the handle at the head and at the hand), which turns smoothly from one part to
    #: the next, so the arm never jumps between parts (docs/choices.md).
    slide_softness: float = 0.03
    #: The toy is retrieved once it is within this distance of the right shoulder's
    #: point on the table (:attr:`reach_centre`): the infant can grasp it by hand.
    #: The toy starts 0.43 m away, one pull event out of reach: a pull event (5 cm within
    #: 30 degrees of the body, :mod:`imagery.events`) brings it at least 4.3 cm nearer, so
    #: the pull an infant acquires from its own event retrieves the toy behind the rake,
    #: as 14-month infants do (docs/model.md; docs/choices.md, "Geometry").
    reach_centre: tuple[float, float] = (0.0, -0.12)
    reach_radius: float = 0.39
    max_substep: float = 1 / 100
    #: Sub-steps keep any point of the rake from moving more than this fraction of
    #: the thinnest part (head bar radius) per physics step.
    max_travel_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in ("toy_start", "reach_centre"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or len(value) != 2:
                raise ValueError(f"TableConfig.{name} must be two numbers (u, v), got {show(value)}")
        if self.slide_softness == 0.0:  # before the range's check: say which release reads it
            raise ValueError(f"TableConfig.slide_softness must be positive, got {show(self.slide_softness)} "
                             "(0, the hard minimum, is a retired reading: imagery 0.4.0 reads it)")
        check_floats(self)
        if not 0.0 <= self.slide_depth <= self.table_tolerance:
            raise ValueError(f"TableConfig.slide_depth must be within [0, table_tolerance = {self.table_tolerance}], got {show(self.slide_depth)}")


#: How near (m) a toy's displacement may come to a :class:`Hold`'s distance, and its direction
#: (rad) to the edge of the carried-through directions, before the physics leaves the decision to
#: the rollout's own test in float32 (:func:`imagery.events.first_event`; the playground then
#: holds the arm by performing it again).  Far above either's rounding, far below any effect.
HOLD_SLACK = 1e-6
HOLD_ANGLE_SLACK = 1e-5


@dataclass(frozen=True)
class Hold:
    """When the physics holds the rake still: from the first step at which, having touched the toy,
    it has moved it at least :attr:`distance` (m) from its start in a direction more than
    :attr:`half_angle` (rad) from :attr:`carry_on` (a move that way is carried through).  Decided
    once per scene, at the first touched step whose displacement comes within :data:`HOLD_SLACK`
    of the distance: a scene near either threshold there is not held."""

    distance: float
    carry_on: float
    half_angle: float

    def decides(self, du: float, dv: float) -> bool:
        """Whether a displacement (m) of a touched toy is where the rule decides."""
        return math.hypot(du, dv) >= self.distance - HOLD_SLACK

    def holds(self, du: float, dv: float) -> bool:
        """Whether the rake is held after a deciding displacement: beyond the distance and outside
        the carried-through directions, each by more than its slack."""
        off = abs(math.remainder(math.atan2(dv, du) - self.carry_on, 2 * math.pi))
        return math.hypot(du, dv) >= self.distance + HOLD_SLACK and off > self.half_angle + HOLD_ANGLE_SLACK


if TYPE_CHECKING:
    from _typeshed import DataclassInstance

_Rows = TypeVar("_Rows", bound="DataclassInstance")


def with_rows(batch: _Rows, rows: torch.Tensor, other: _Rows) -> _Rows:
    """A dataclass of tensors ``batch`` with the entries ``rows`` (indices or a boolean mask of
    their leading dimensions) of every field replaced by ``other``'s, in ``batch``'s dtypes."""
    def merged(mine: torch.Tensor, theirs: torch.Tensor) -> torch.Tensor:
        out = mine.clone()
        out[rows] = theirs.to(mine.dtype)
        return out

    return type(batch)(**{f.name: merged(getattr(batch, f.name), getattr(other, f.name)) for f in fields(batch)})


def to_table(points: torch.Tensor, config: TableConfig) -> torch.Tensor:
    """Chest-frame points (..., 3) -> table coordinates (u, v, h) (..., 3)."""
    return torch.stack([points[..., 2], points[..., 0], points[..., 1] - config.surface_height], dim=-1)


def table_direction(vectors: torch.Tensor) -> torch.Tensor:
    """Chest-frame directions (..., 3) -> table axes (u, v, h) (..., 3): :func:`to_table` without the offset."""
    return torch.stack([vectors[..., 2], vectors[..., 0], vectors[..., 1]], dim=-1)


def to_table_frame(frames: torch.Tensor, config: TableConfig) -> torch.Tensor:
    """Chest-frame poses (..., 4, 4) -> the same poses in table coordinates (..., 4, 4): the
    origin by :func:`to_table`, the axes by :func:`table_direction`."""
    axes = table_direction(frames[..., :3, :3].transpose(-1, -2)).transpose(-1, -2)
    top = torch.cat([axes, to_table(frames[..., :3, 3], config)[..., None]], dim=-1)
    return torch.cat([top, frames[..., 3:, :]], dim=-2)


def head_bar(pose: np.ndarray) -> np.ndarray:
    """The head bar's two ends (..., 2, 2) on the table for planar rake poses (..., 3)."""
    pose = np.asarray(pose, dtype=np.float64)
    across = np.stack([-np.sin(pose[..., 2]), np.cos(pose[..., 2])], axis=-1) * (RAKE.head_width / 2)
    return np.stack([pose[..., :2] - across, pose[..., :2] + across], axis=-2)


@dataclass
class RakeState:
    """The rake over the table for a batch of joint configurations (leading shape ``S``)."""

    pose: torch.Tensor  # (*S, 3) head-bar centre (u, v) and handle direction (angle)
    head_height: torch.Tensor  # (*S,) lowest point of the head bar above the table
    #: ``(*S,)`` table length of the handle's stretch from the head that is lower than
    #: the toy's top (what of the handle can touch the toy); 0 without handle contact.
    handle_reach: torch.Tensor
    lowest: torch.Tensor  # (*S,) lowest point of the whole rake above the table

    def holds(self, toy: torch.Tensor, toy_radius: float) -> torch.Tensor:
        """``(*S,)`` bool: the toy at ``toy`` ``(*S, 2)`` is in the rake's pocket, where a pull along
        the handle drags it.

        A pull moves the rake towards the hand, along its handle; what the head bar then
        sweeps is the strip on the hand side of the bar, as wide as the bar, widened by the
        toy's radius (a toy whose centre is beyond the bar's end by less than that is still
        caught).  So, in the head's frame (:func:`head_frame`), the toy is in the pocket when
        it is on the hand side of the bar (``along < 0``) and within ``RAKE.head_width / 2 +
        toy_radius`` of the handle's line.  The rake's height is not looked at
        (:attr:`head_height` says whether it is low enough to touch the toy).
        """
        along, across = head_frame(self.pose, toy)
        return (along < 0) & (across.abs() <= RAKE.head_width / 2 + toy_radius)

    def with_rows(self, rows: torch.Tensor, other: "RakeState") -> "RakeState":
        """This state with the entries ``rows`` (a boolean mask of its leading shape) replaced by
        ``other``'s (one entry per true element, in order)."""
        return with_rows(self, rows, other)

    def at(self, index: torch.Tensor) -> "RakeState":
        """The states at time steps ``index`` (B, T) of a (B, T) batch."""
        return RakeState(
            self.pose.gather(1, index[..., None].expand(-1, -1, 3)),
            *(x.gather(1, index) for x in (self.head_height, self.handle_reach, self.lowest)),
        )


def head_frame(pose: torch.Tensor, point: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Table points ``point`` (..., 2) in the rake head's frame, for planar poses ``pose`` (..., 3):
    (``along`` the handle, from the hand to the head; ``across`` it, along the bar, to the left)."""
    ru, rv = point[..., 0] - pose[..., 0], point[..., 1] - pose[..., 1]
    c, s = torch.cos(pose[..., 2]), torch.sin(pose[..., 2])
    return c * ru + s * rv, -s * ru + c * rv


def part_distances(pose: np.ndarray, reach: np.ndarray, point: np.ndarray, cos_sin: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distances (...,) from ``point`` (..., 2) to the head bar's and to the low handle's centre lines
    (``cos_sin``: the cosine and sine of the pose's angle, where already known)."""
    half = RAKE.head_width / 2
    c, s = (np.cos(pose[..., 2]), np.sin(pose[..., 2])) if cos_sin is None else cos_sin
    ru, rv = point[..., 0] - pose[..., 0], point[..., 1] - pose[..., 1]
    across = np.clip(-s * ru + c * rv, -half, half)  # along the bar (body y)
    bar = np.hypot(ru + across * s, rv - across * c)
    along = np.clip(c * ru + s * rv, -reach, 0.0)  # along the handle (body -x)
    stick = np.hypot(ru - along * c, rv - along * s)
    return bar, stick

