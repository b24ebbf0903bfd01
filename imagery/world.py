"""The table world: a planar pymunk scene per sample, the rake driven by forward kinematics.

Table frame
    The table is a horizontal plane :attr:`TableConfig.surface_height` below the
    chest origin (chest ``y``).  Table coordinates are ``u`` forward (chest ``z``),
    ``v`` to the robot's left (chest ``x``) and ``h`` height above the surface, in
    metres; angles are counter-clockwise from ``+u``.

Physics
    Each sample of a batch is its own scene, integrated on its own (its outcome
    does not depend on the rest of the batch); steps in which the rake cannot
    reach the resting toy are skipped, exactly.
    The rake is a kinematic body whose head bar touches the toy (the handle
    rises from the head to the hand and passes over the toy).  Its planar pose comes from forward kinematics of ``rake_head``
    projected on the table; it is driven by setting its velocity each step
    (teleporting a kinematic body barely pushes anything).  It touches the toy
    only while the lower end of its head is within
    :attr:`TableConfig.contact_height` of the table (otherwise its shapes are
    filtered out of collisions: the raised rake passes over the toy).  The toy is a dynamic disc held by top-down Coulomb
    friction (a pivot and a gear joint to the table with bounded force, the
    classic top-down friction of Chipmunk), so it stops soon after the rake stops.
    Sub-steps are chosen per call so that nothing travels more than a fraction
    of the thinnest part per sub-step: the rake cannot tunnel through the toy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymunk
import torch

from .body import RAKE, Arm

__all__ = ["TableConfig", "Table", "Rollout", "POSTURES", "POSTURE_TARGETS", "place_rake", "solve_postures", "to_table"]

_TOY, _RAKE = 1, 2  # pymunk collision types
_GRAVITY = 9.81


@dataclass(frozen=True)
class TableConfig:
    """The table, the toy and the physics (metres, kilograms, seconds)."""

    surface_height: float = -0.20
    toy_start: tuple[float, float] = (0.43, -0.10)
    toy_radius: float = 0.03
    toy_mass: float = 0.05
    table_friction: float = 0.6
    rake_friction: float = 0.4
    contact_height: float = 0.03
    #: The toy is retrieved once it is within this distance of the right shoulder's
    #: point on the table (:attr:`reach_centre`): the infant can grasp it by hand.
    reach_centre: tuple[float, float] = (0.0, -0.12)
    reach_radius: float = 0.32
    max_substep: float = 1 / 100
    #: Sub-steps keep any point of the rake from moving more than this fraction of
    #: the thinnest part (head bar radius) per physics step.
    max_travel_fraction: float = 0.5

    def __post_init__(self):
        for name in ("toy_radius", "toy_mass", "contact_height", "reach_radius", "max_substep", "max_travel_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TableConfig.{name} must be a positive number, got {value!r}")
        for name in ("table_friction", "rake_friction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TableConfig.{name} must be >= 0, got {value!r}")
        for name in ("toy_start", "reach_centre"):
            value = getattr(self, name)
            if len(value) != 2 or not all(math.isfinite(x) for x in value):
                raise ValueError(f"TableConfig.{name} must be two finite numbers, got {value!r}")


@dataclass
class Rollout:
    """What happened on the table, per sample: tensors with leading shape (B, T)."""

    toy: torch.Tensor  # (B, T, 2) toy centre (u, v)
    rake: torch.Tensor  # (B, T, 3) rake head pose (u, v, angle)
    head_height: torch.Tensor  # (B, T) lowest point of the head above the table
    contact: torch.Tensor  # (B, T) bool: rake and toy touched during the step ending at t
    q: torch.Tensor = field(repr=False)  # (B, T, 7) the joint trajectory that was executed

    @property
    def touched(self) -> torch.Tensor:
        """(B,) bool: the rake touched the toy at some point."""
        return self.contact.any(dim=1)

    @property
    def displacement(self) -> torch.Tensor:
        """(B, 2) the toy's displacement from the first to the last step."""
        return self.toy[:, -1] - self.toy[:, 0]


def to_table(points: torch.Tensor, config: TableConfig) -> torch.Tensor:
    """Chest-frame points (..., 3) -> table coordinates (u, v, h) (..., 3)."""
    return torch.stack([points[..., 2], points[..., 0], points[..., 1] - config.surface_height], dim=-1)


class Table:
    """Batched rollouts of joint trajectories on the table."""

    def __init__(self, arm: Arm | None = None, config: TableConfig = TableConfig()):
        self.arm = arm if arm is not None else Arm()
        self.config = config

    # -- kinematics -> planar pose -------------------------------------------------
    def rake_pose(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Planar rake pose (..., 3) and the head's lowest height (...,) for joints ``q`` (..., 7).

        The pose's angle is the direction of the handle projected on the table
        (from the hand to the head); the head bar lies across it.
        """
        frame = self.arm.forward_kinematics(q, link="rake_head")
        centre = to_table(frame[..., :3, 3], self.config)
        handle = to_table(frame[..., :3, 0], self.config)  # head frame x: along the handle
        across = to_table(frame[..., :3, 2], self.config)  # head frame z: along the head bar
        angle = torch.atan2(handle[..., 1], handle[..., 0])
        half = RAKE.head_width / 2
        lowest = torch.minimum(centre[..., 2] + half * across[..., 2], centre[..., 2] - half * across[..., 2])
        return torch.cat([centre[..., :2], angle[..., None]], dim=-1), lowest - RAKE.head_radius

    # -- physics --------------------------------------------------------------------
    def _substeps(self, pose: np.ndarray, dt: float) -> np.ndarray:
        """Physics sub-steps per scene and control step (B, T-1): no point of the rake jumps over the toy."""
        delta = np.diff(pose, axis=1)
        turn = np.abs(np.angle(np.exp(1j * delta[..., 2])))
        # The pose is the head bar's centre and only the bar collides: its ends move most.
        travel = np.hypot(delta[..., 0], delta[..., 1]) + turn * RAKE.head_width / 2
        by_travel = np.ceil(travel / (self.config.max_travel_fraction * RAKE.head_radius))
        by_time = math.ceil(dt / self.config.max_substep - 1e-9)
        return np.maximum(by_travel, by_time).astype(np.int64)

    def _scene(self, pose0: np.ndarray, toy0: np.ndarray):
        """One scene's space: the toy held by table friction, the rake's head bar."""
        c = self.config
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 0.0005  # metres: chipmunk's default (0.1) assumes pixels
        space.iterations = 20
        toy = pymunk.Body(c.toy_mass, pymunk.moment_for_circle(c.toy_mass, 0, c.toy_radius))
        toy.position = tuple(toy0)
        disc = pymunk.Circle(toy, c.toy_radius)
        disc.friction = c.rake_friction
        disc.collision_type = _TOY
        normal = c.table_friction * c.toy_mass * _GRAVITY
        slide = pymunk.PivotJoint(space.static_body, toy, (0, 0), (0, 0))
        slide.max_bias, slide.max_force = 0.0, normal
        spin = pymunk.GearJoint(space.static_body, toy, 0.0, 1.0)
        spin.max_bias, spin.max_force = 0.0, normal * c.toy_radius
        rake = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        rake.position = tuple(pose0[:2])
        rake.angle = float(pose0[2])
        # Body x runs along the handle towards the head; the head bar lies along y.
        # Only the head touches the toy: the handle rises from it to the hand.
        half = RAKE.head_width / 2
        head = pymunk.Segment(rake, (0, -half), (0, half), RAKE.head_radius)
        head.friction = c.rake_friction
        head.collision_type = _RAKE
        space.add(toy, disc, slide, spin, rake, head)
        return space, rake, toy, head

    def _bar_distance(self, pose: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Distance (...,) from ``point`` (2,) to the head bar's centre line at poses (..., 3)."""
        half = RAKE.head_width / 2
        axis = np.stack([-np.sin(pose[..., 2]), np.cos(pose[..., 2])], -1)
        rel = point - pose[..., :2]
        along = np.clip((rel * axis).sum(-1), -half, half)
        return np.linalg.norm(rel - along[..., None] * axis, axis=-1)

    def rollout(self, q: torch.Tensor, dt: float, toy_start: torch.Tensor | None = None) -> Rollout:
        """Execute joint trajectories ``q`` (B, T, 7) sampled every ``dt`` seconds.

        ``toy_start`` (B, 2) places each scene's toy (default: :attr:`TableConfig.toy_start`).
        Deterministic: the same input gives the same output.
        """
        if q.ndim != 3 or q.shape[-1] != 7:
            raise ValueError(f"q must have shape (B, T, 7), got {tuple(q.shape)}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        q = self.arm.clamp(q)
        n, steps = q.shape[0], q.shape[1]
        pose_t, height_t = self.rake_pose(q)
        pose = pose_t.detach().cpu().double().numpy()
        pose[..., 2] = np.unwrap(pose[..., 2], axis=1)
        low = (height_t.detach().cpu().numpy() < self.config.contact_height)
        if toy_start is None:
            toy0 = np.tile(np.asarray(self.config.toy_start, dtype=np.float64), (n, 1))
        else:
            toy0 = toy_start.detach().cpu().double().numpy().reshape(n, 2)
            if not np.isfinite(toy0).all():
                raise ValueError("toy_start holds NaN or infinite positions")
        toy = np.empty((n, steps, 2))
        toy[:, 0] = toy0
        contact = np.zeros((n, steps), dtype=bool)
        if steps > 1 and n > 0:
            self._simulate(pose, low, toy0, dt, toy, contact)
        return Rollout(
            toy=torch.from_numpy(toy).to(q.dtype),
            rake=pose_t.detach().clone(),
            head_height=height_t.detach().clone(),
            contact=torch.from_numpy(contact),
            q=q,
        )

    def _simulate(self, pose, low, toy0, dt, toy_out, contact_out):
        substeps = self._substeps(pose, dt)
        for b in range(pose.shape[0]):
            self._simulate_scene(pose[b], low[b], toy0[b], dt, substeps[b], toy_out[b], contact_out[b])

    def _simulate_scene(self, pose, low, toy0, dt, substeps, toy_out, contact_out):
        """One scene, stepped only where something can happen.

        While the toy rests, a step can change nothing unless the head bar comes
        within reach of the toy during it (its travel plus both radii); those steps
        are found in one vectorised test and skipped, exactly.  Every scene is
        integrated on its own, so a sample's outcome does not depend on its batch.
        """
        c = self.config
        steps = pose.shape[0]
        space, rake, toy, head = self._scene(pose[0], toy0)
        touching = [0]  # open rake-toy contacts

        # Callbacks fire only when a contact starts or ends, not every step.
        def begin(_arbiter, _space, _data):
            touching[0] += 1

        def separate(_arbiter, _space, _data):
            touching[0] -= 1

        space.on_collision(_TOY, _RAKE, begin=begin, separate=separate)
        passes_over, collides = pymunk.ShapeFilter(mask=0), pymunk.ShapeFilter()
        # How far any point of the bar moves in a step, and so how near the toy a
        # step must start to possibly touch it.
        reach = RAKE.head_width / 2
        travel = np.hypot(*np.diff(pose[:, :2], axis=0).T) + np.abs(np.diff(pose[:, 2])) * reach
        margin = travel + c.toy_radius + RAKE.head_radius + 0.005
        velocity = np.diff(pose, axis=0) / dt
        here = np.asarray(toy0, dtype=np.float64)
        t = 0
        while t < steps - 1:
            near = (self._bar_distance(pose[t:-1], here) < margin[t:]) & low[t:-1]
            ahead = np.flatnonzero(near)
            skip = steps - 1 - t if len(ahead) == 0 else int(ahead[0])
            toy_out[t + 1 : t + 1 + skip] = here
            t += skip
            if t >= steps - 1:
                break
            # The rake comes near: place it where it is now, then drive it by velocity
            # until the toy rests again with the rake out of reach.
            rake.position, rake.angle = tuple(pose[t, :2]), float(pose[t, 2])
            space.reindex_shapes_for_body(rake)
            while t < steps - 1:
                head.filter = collides if low[t] else passes_over
                vu, vv, w = velocity[t]
                rake.velocity, rake.angular_velocity = (vu, vv), w
                seen = touching[0] > 0
                h = dt / substeps[t]
                for _ in range(substeps[t]):
                    space.step(h)
                    seen |= touching[0] > 0
                contact_out[t + 1] = seen
                here = np.array(toy.position)
                toy_out[t + 1] = here
                t += 1
                resting = toy.velocity.length < 1e-6 and abs(toy.angular_velocity) < 1e-4
                if resting and touching[0] == 0 and (t >= steps - 1 or not (low[t] and _point_to_bar(pose[t], here) < margin[t])):
                    break
        # Tearing the space down separates every contact: no one is listening any more.
        space.on_collision(_TOY, _RAKE)


def _point_to_bar(pose, point) -> float:
    """:meth:`Table._bar_distance` for one pose, in plain floats (it runs once per active step)."""
    half = RAKE.head_width / 2
    au, av = -math.sin(pose[2]), math.cos(pose[2])
    ru, rv = point[0] - pose[0], point[1] - pose[1]
    along = min(max(ru * au + rv * av, -half), half)
    return math.hypot(ru - along * au, rv - along * av)


# -- the four tool-use situations -------------------------------------------------------

#: Where each initial posture puts the centre of the rake head (u, v) on the table, with
#: the toy at its start (0.43, -0.10), radius 0.03, and the head bar 0.20 wide, lying
#: across the forward direction just above the table:
#: 1 tool behind toy (head beyond the toy, centred: pulling drags it in);
#: 2 tool behind toy, off-centre by 7 cm (the toy sits near the head's left end);
#: 3 tool behind toy, off-centre by 7 cm the other way (the toy near the head's right end);
#: 4 tool far from toy (23 cm to the toy's right: a lateral gap of 10 cm, pulling misses).
POSTURE_TARGETS = {
    1: (0.48, -0.10),
    2: (0.48, -0.17),
    3: (0.48, -0.03),
    4: (0.46, -0.33),
}
POSTURE_HEAD_HEIGHT = 0.012

#: Joint configurations (radians, JOINT_NAMES order) solved by :func:`solve_postures`
#: from the official kinematics; a test checks they still put the head on its target.
POSTURES: dict[int, tuple[float, ...]] = {
    1: (-0.58857, 0.27892, 1.14026, 0.44804, 0.88196, -0.49313, 0.18842),
    2: (-0.55167, 0.44889, 1.08009, 0.44455, 0.80152, -0.51116, 0.04124),
    3: (-0.66809, 0.10232, 1.18208, 0.44345, 0.91139, -0.36151, 0.29425),
    4: (-0.55282, 0.82254, 0.97649, 0.41467, 0.64617, -0.25504, -0.26857),
}


def place_rake(
    targets: torch.Tensor,
    starts: torch.Tensor,
    arm: Arm | None = None,
    config: TableConfig = TableConfig(),
    anchor: torch.Tensor | None = None,
    height: float = POSTURE_HEAD_HEIGHT,
    iterations: int = 500,
    anchor_weight: float = 1e-5,
) -> torch.Tensor:
    """Inverse kinematics: joint configurations that put the rake head's centre on ``targets``.

    ``targets`` (N, 2) table points; ``starts`` (N, S, 7) initial guesses (S per
    target, within the limits); returns (N, 7), the best of each target's starts.
    Minimises the head-centre error while keeping the head bar level and across
    the forward direction, the handle pointing forward and the hand above the
    table, with a weak pull towards ``anchor`` (N, 7) when given; gradient descent
    through the differentiable forward kinematics, the limits enforced by a
    sigmoid change of variables.
    """
    arm = arm if arm is not None else Arm()
    lower, upper = arm.limits
    span = upper - lower
    fraction = ((starts.double() - lower) / span).clamp(1e-4, 1 - 1e-4)
    z = torch.logit(fraction).requires_grad_()
    optimiser = torch.optim.Adam([z], lr=0.05)
    goal = targets.double()[:, None, :]
    for _ in range(iterations):
        q = lower + span * torch.sigmoid(z)
        frame = arm.forward_kinematics(q, link="rake_head")
        centre = to_table(frame[..., :3, 3], config)
        handle = to_table(frame[..., :3, 0], config)
        across = to_table(frame[..., :3, 2], config)
        hand = to_table(arm.forward_kinematics(q, link="r_hand")[..., :3, 3], config)
        error = (
            (centre[..., :2] - goal).pow(2).sum(-1)
            + (centre[..., 2] - height).pow(2)
            + 0.01 * (across[..., 0].pow(2) + across[..., 2].pow(2))
            + 0.002 * handle[..., 1].pow(2)
            + torch.relu(0.04 - hand[..., 2]).pow(2)
        )
        if anchor is not None:
            error = error + anchor_weight * (q - anchor.double()[:, None, :]).pow(2).sum(-1)
        optimiser.zero_grad()
        error.sum().backward()
        optimiser.step()
    best = error.argmin(dim=1)
    return q.detach()[torch.arange(q.shape[0]), best]


def solve_postures(arm: Arm | None = None, config: TableConfig = TableConfig(), seed: int = 0, anchor_weight: float = 1e-3) -> dict:
    """The joint configurations of :data:`POSTURES`, from :data:`POSTURE_TARGETS` by :func:`place_rake`.

    Posture 1 from 64 random starts; 2, 3 and 4 from posture 1 and 63 random
    starts each, with a weak pull towards posture 1.  Regenerate with
    ``python -c "from imagery.world import solve_postures; print(solve_postures())"``.
    """
    arm = arm if arm is not None else Arm()
    generator = torch.Generator().manual_seed(seed)
    targets = torch.tensor([POSTURE_TARGETS[k] for k in (1, 2, 3, 4)], dtype=torch.float64)
    q1 = place_rake(targets[:1], arm.random_configurations(64, generator)[None], arm, config)
    starts = torch.cat([q1[:, None].expand(3, 1, 7), arm.random_configurations(3 * 63, generator).view(3, 63, 7)], dim=1)
    rest = place_rake(targets[1:], starts, arm, config, anchor=q1.expand(3, 7), anchor_weight=anchor_weight)
    solutions = torch.cat([q1, rest])
    return {k: tuple(round(float(x), 5) for x in solutions[k - 1]) for k in (1, 2, 3, 4)}
