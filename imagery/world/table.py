"""The table: batched rollouts of joint trajectories, the rake driven by forward kinematics.

Rollouts
    :meth:`Table.rollout` projects the rake's forward kinematics on the table
    (:meth:`Table.rake_state`), stops each movement where the rake meets a solid
    table, and rolls the batch out in planar pymunk scenes, one per sample, each
    from a state equal to a new world's (:mod:`~imagery.world.scene`, stepped by
    :mod:`~imagery.world.stepping`): a sample's outcome does not depend on the rest
    of the batch, on the scenes the thread simulated before it, nor on the thread.
    What happened comes back as a :class:`Rollout`.
Rake over the table
    The rake is a kinematic body with two colliding parts: the head bar and the
    handle.  Its planar pose comes from forward kinematics of ``rake_head``
    projected on the table.  A part touches the toy where it is lower than the top
    of the toy (:attr:`TableConfig.contact_height`, from the same forward
    kinematics): the head bar while its lowest end is, the handle along the stretch
    from the head up to where it rises above the toy (a handle passing 2 cm above
    the table where the toy is goes into the toy and pushes it).  Raised parts are
    filtered out of collisions: they pass over the toy.
Solid table
    No part of the rake goes below the surface by more than the grip's compliance
    (:attr:`TableConfig.table_tolerance`), so pressing the rake into the table never
    sweeps under the toy.  Where a movement would press it deeper, the arm gives way
    upwards and the rake slides on along the table, along a soft minimum of the rake's
    parts' heights (:meth:`Table.slide_height`), whose gradient turns smoothly from one
    part to the next; its gradient is computed in closed form (:meth:`Table._slide_gradient`).
    Where the linearised steps leave it deeper still, the movement stops there (the arm
    holds the last configuration above it, as at a joint limit).
Threads
    A table can roll out batches in several threads at once: each thread has its own
    :class:`~imagery.world.scene.World`, made once and reused by its scenes.
Timing
    A rollout runs in :data:`STAGES`; :attr:`Table.timer`, where set, is called around
    each (what ``imagery bench`` breaks stage A down by).
"""

from __future__ import annotations

import atexit
import gc
import math
import threading
import weakref
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ..body import RAKE, Arm
from . import stepping
from .frames import Hold, RakeState, TableConfig, table_direction, to_table, with_rows
from .scene import World

__all__ = ["Table", "Rollout", "STAGES", "SLIDE_STEPS", "Timer"]

#: The stages of :meth:`Table.rollout` a :attr:`Table.timer` is called around, in order: the
#: rake's forward kinematics, the sliding rake's Gauss-Newton steps and their forward
#: kinematics, and the physics of the batch's scenes (:func:`imagery.world.stepping.simulate`).
STAGES = ("forward kinematics", "slide", "physics")
#: Gauss-Newton steps that find a sliding rake's arm configuration: a numerical choice, not the
#: model's (docs/choices.md); a step still beyond the tolerance after them stops the movement.
SLIDE_STEPS = 2

#: A :attr:`Table.timer`: called with the name of a stage (one of :data:`STAGES`), it gives
#: the context manager the stage runs in.
Timer = Callable[[str], AbstractContextManager[object]]


@dataclass
class Rollout:
    """What happened on the table, per sample: tensors with leading shape (B, T)."""

    toy: torch.Tensor  # (B, T, 2) toy centre (u, v)
    rake: torch.Tensor  # (B, T, 3) rake head pose (u, v, angle)
    head_height: torch.Tensor  # (B, T) lowest point of the head above the table
    handle_reach: torch.Tensor  # (B, T) table length of the handle's low stretch, from the head
    contact: torch.Tensor  # (B, T) bool: rake and toy touched during the step ending at t
    met_table: torch.Tensor  # (B,) bool: the movement stopped where the rake met the table
    q: torch.Tensor = field(repr=False)  # (B, T, 7) the joint trajectory that was executed
    #: (B, T) int: physics sub-steps simulated during the step ending at t (0: skipped,
    #: nothing could touch the resting toy); what the physics cost (:mod:`imagery.bench`).
    substeps: torch.Tensor = field(repr=False)
    #: (B,) int: the step from which the arm was held still (:class:`~imagery.world.frames.Hold`,
    #: :meth:`Table.held`), -1 where it was not.
    held_from: torch.Tensor = field(repr=False)

    @property
    def touched(self) -> torch.Tensor:
        """(B,) bool: the rake touched the toy at some point."""
        return self.contact.any(dim=1)

    @property
    def displacement(self) -> torch.Tensor:
        """(B, 2) the toy's displacement from the first to the last step."""
        return self.toy[:, -1] - self.toy[:, 0]

    def with_rows(self, rows: torch.Tensor, other: Rollout) -> Rollout:
        """This rollout with samples ``rows`` (K,) replaced by ``other``'s (K samples of the same length)."""
        return with_rows(self, rows, other)


def _release_worlds() -> None:
    """Free every thread's :class:`World` at exit, while pymunk's cffi callbacks still exist: freed
    at interpreter shutdown, after them, a space's finalizer crashed the process (exit 139)."""
    for table in list(_TABLES):
        table._local = threading.local()
    gc.collect()


_TABLES: weakref.WeakSet[Table] = weakref.WeakSet()
atexit.register(_release_worlds)


class Table:
    """Batched rollouts of joint trajectories on the table."""

    #: Called around each of a rollout's :data:`STAGES` (``with timer(stage): ...``) where set on
    #: a table: how ``imagery bench`` times them.  None: nothing is timed.
    timer: Timer | None = None

    def __init__(self, arm: Arm | None = None, config: TableConfig = TableConfig()) -> None:
        self.arm = arm if arm is not None else Arm()
        self.config = config
        self._local = threading.local()
        _TABLES.add(self)

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_local"}  # the parts are per thread

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state, _local=threading.local())
        _TABLES.add(self)

    def _stage(self, name: str) -> AbstractContextManager[object]:
        """The context stage ``name`` of a rollout runs in: :attr:`timer`'s, where set."""
        return nullcontext() if self.timer is None else self.timer(name)

    # -- kinematics -> planar pose -------------------------------------------------
    def _part_heights(self, row: torch.Tensor) -> torch.Tensor:
        """The heights above the table (..., 4) of the rake's lowest candidates, the head bar's two
        ends and the handle at the head and at the hand, from the chest-``y`` row (..., 4) of the
        head's pose: its axes' and origin's heights (chest ``y`` is the table's ``h``)."""
        centre = row[..., 3] - self.config.surface_height
        across, handle = row[..., 2], row[..., 0]  # head frame z: along the head bar; x: along the handle
        half = RAKE.head_width / 2
        # The handle runs from the head centre up to the hand: centre - s * handle, s in [0, L].
        hand = centre - RAKE.handle_length * handle
        return torch.stack([centre + half * across - RAKE.head_radius,
                            centre - half * across - RAKE.head_radius,
                            centre - RAKE.handle_radius,
                            hand - RAKE.handle_radius], dim=-1)

    @staticmethod
    def _part_heights_transposed(weights: torch.Tensor) -> torch.Tensor:
        """The transpose of :meth:`_part_heights`' linear part: for weights (..., 4) on the parts'
        heights, their derivative with respect to the pose row (..., 4) it reads."""
        half = RAKE.head_width / 2
        w0, w1, _, w3 = weights.unbind(-1)
        return torch.stack([-RAKE.handle_length * w3, torch.zeros_like(w0), half * (w0 - w1), weights.sum(-1)], dim=-1)

    def rake_state(self, q: torch.Tensor) -> RakeState:
        """Where the rake is over the table for joints ``q`` (..., 7): pose and heights (:class:`RakeState`)."""
        return self._state(self.arm.forward_kinematics(q, link="rake_head"))

    def _state(self, frame: torch.Tensor) -> RakeState:
        """:meth:`rake_state` from the head's poses ``frame`` (..., 4, 4) in the chest frame."""
        c = self.config
        centre = to_table(frame[..., :3, 3], c)
        handle = table_direction(frame[..., :3, 0])  # head frame x: along the handle, hand -> head
        parts = self._part_heights(frame[..., 1, :])
        angle = torch.atan2(handle[..., 1], handle[..., 0])
        head = torch.minimum(parts[..., 0], parts[..., 1])
        lowest = torch.minimum(head, torch.minimum(parts[..., 2], parts[..., 3]))
        # The handle's stretch from the head that is lower than the toy's top: s < room / rise.
        rise = -handle[..., 2]  # height gained per metre from the head towards the hand
        room = c.contact_height - parts[..., 2]
        whole = torch.where(room > 0, RAKE.handle_length, 0.0).to(room)
        low = torch.where(rise > 0, (room / rise.clamp_min(1e-12)).clamp(0.0, RAKE.handle_length), whole)
        reach = low * torch.hypot(handle[..., 0], handle[..., 1])
        return RakeState(torch.cat([centre[..., :2], angle[..., None]], dim=-1), head, reach, lowest)

    def slide_height(self, q: torch.Tensor) -> torch.Tensor:
        r"""The height (...,) a sliding rake is kept at :attr:`TableConfig.slide_depth` below the
        surface, for joints ``q`` (..., 7): the soft minimum of the rake's parts' heights
        :math:`h_i`, :math:`-\tau \log \sum_i e^{-h_i/\tau}` with :math:`\tau` =
        :attr:`TableConfig.slide_softness`, at most the lowest part's height and within
        :math:`\tau \log 4` of it."""
        parts = self._part_heights(self.arm.forward_kinematics(q, link="rake_head")[..., 1, :])
        return -self.config.slide_softness * torch.logsumexp(-parts / self.config.slide_softness, dim=-1)

    def _slide_gradient(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`slide_height` (N,) of joints ``q`` (N, 7) and its gradient (N, 7), in closed form:
        the heights are linear in one row of the head's pose (:meth:`_part_heights`), whose
        vector-Jacobian product the folded chain gives (:meth:`~imagery.body.FoldedChain.pose_row`),
        and the soft minimum's derivative with respect to the heights is their softmax."""
        row, vjp = self.arm.folded.pose_row(q, "rake_head", 1)
        parts = self._part_heights(row.T).T  # (4, N): the batch last, as the chain computes it
        tau = self.config.slide_softness
        lowest = parts.amin(dim=0)
        shares = torch.exp((lowest - parts) / tau)
        total = shares.sum(dim=0)
        height = lowest - tau * torch.log(total)
        weights = shares / total
        return height, vjp(self._part_heights_transposed(weights.T).T).T

    def rake_pose(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Planar rake pose (..., 3) and the head's lowest height (...,) for joints ``q`` (..., 7).

        The pose's angle is the direction of the handle projected on the table
        (from the hand to the head); the head bar lies across it.
        """
        state = self.rake_state(q)
        return state.pose, state.head_height

    # -- physics --------------------------------------------------------------------
    def _world(self) -> World:
        """This thread's toy and rake, made once and reused by every scene, each of which
        starts them as new (:meth:`World.reset`): building them cost more than most scenes' physics."""
        world = getattr(self._local, "world", None)
        if world is None:
            world = self._local.world = World(self.config)
        return world

    def _slid(self, q: torch.Tensor, frame: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q`` (B, T, 7) where the rake slides on the table, and the head's poses ``frame``
        (B, T, 4, 4) there: each step that would press the rake beyond the tolerance is moved by
        :data:`SLIDE_STEPS` Gauss-Newton steps along the gradient of :meth:`slide_height`
        (the least joint change, to first order) to :attr:`TableConfig.slide_depth`."""
        c = self.config
        below = self._part_heights(frame[..., 1, :]).amin(dim=-1) < -c.table_tolerance
        if not bool(below.any()):
            return q, frame
        # In double precision: rounding back to the trajectory's precision hides how the
        # arithmetic's last bits may depend on the batch (a sample slides the same in any
        # batch, tests/test_playground.py).
        pressed = q[below].double()
        for _ in range(SLIDE_STEPS):
            height, gradient = self._slide_gradient(pressed)
            lift = (-c.slide_depth - height).clamp_min(0.0)
            pressed = self.arm.clamp(pressed + (lift / gradient.pow(2).sum(-1).clamp_min(1e-12))[:, None] * gradient)
        q, frame = q.clone(), frame.clone()
        q[below] = pressed.to(q.dtype)
        frame[below] = self.arm.forward_kinematics(q[below], link="rake_head")  # the other steps' poses are unchanged
        return q, frame

    def rollout(self, q: torch.Tensor, dt: float, toy_start: torch.Tensor | None = None, hold: Hold | None = None) -> Rollout:
        """Execute joint trajectories ``q`` (B, T, 7) sampled every ``dt`` seconds.

        ``toy_start`` (B, 2) places each scene's toy (default: :attr:`TableConfig.toy_start`).
        ``hold``: where given, the arm is held still from the step it decides (the rest of the
        trajectory is not executed; :attr:`Rollout.held_from`).
        The executed trajectory (:attr:`Rollout.q`) is ``q`` within the joint limits,
        slid or stopped where the rake meets a solid table.  Deterministic: the same input
        gives the same output.
        """
        if q.ndim != 3 or q.shape[-1] != 7:
            raise ValueError(f"q must have shape (B, T, 7), got {tuple(q.shape)}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        c = self.config
        q = self.arm.clamp(q)
        n, steps = q.shape[0], q.shape[1]
        with self._stage("forward kinematics"):
            frame = self.arm.forward_kinematics(q, link="rake_head")
        with self._stage("slide"):
            q, frame = self._slid(q, frame)
        state = self._state(frame)
        # The movement stops at the last step before the rake goes into the table: where the
        # slide's linearised steps left it beyond the tolerance.
        below = state.lowest < -c.table_tolerance
        first = torch.where(below.any(dim=1), below.int().argmax(dim=1), steps)
        time = torch.arange(steps)
        index = torch.where(time >= first[:, None], (first - 1).clamp(min=0)[:, None], time)
        q = q.gather(1, index[..., None].expand(-1, -1, 7))
        state = state.at(index)
        met_table = first < steps
        return self._simulated(q, state.pose, state.head_height, state.handle_reach, met_table, dt, toy_start, hold)

    def held(self, rollout: Rollout, rows: torch.Tensor, step: torch.Tensor, dt: float, toy_start: torch.Tensor) -> Rollout:
        """Samples ``rows`` (K,) of ``rollout`` performed again with the arm held still from time
        steps ``step`` (K,) on, toys starting at ``toy_start`` (K, 2): what :meth:`rollout` of
        those held trajectories gives, without their kinematics again.  A held configuration is
        one the rollout executed, so it neither presses into the table nor slides (its movement
        does not meet the table either), and its rake's state is the one the rollout found there."""
        def at(x: torch.Tensor) -> torch.Tensor:
            return _held(x[rows], step)

        met_table = torch.zeros(len(rows), dtype=torch.bool)
        held = self._simulated(at(rollout.q), at(rollout.rake), at(rollout.head_height), at(rollout.handle_reach), met_table, dt, toy_start)
        held.held_from = step.clone()
        return held

    def _simulated(self, q: torch.Tensor, pose_t: torch.Tensor, head_height: torch.Tensor, handle_reach: torch.Tensor,
                   met_table: torch.Tensor, dt: float, toy_start: torch.Tensor | None, hold: Hold | None = None) -> Rollout:
        """The physics of executed trajectories ``q`` (B, T, 7) whose rake is at planar poses ``pose_t``
        (B, T, 3), head bar at ``head_height`` and low handle stretch ``handle_reach`` (B, T): the
        :class:`Rollout`, held by ``hold`` where given."""
        c = self.config
        n, steps = q.shape[0], q.shape[1]
        pose = pose_t.detach().cpu().double().numpy()
        pose[..., 2] = np.unwrap(pose[..., 2], axis=1)
        reach = handle_reach.detach().cpu().double().numpy()
        low = head_height.detach().cpu().numpy() < c.contact_height
        if toy_start is None:
            toy0 = np.tile(np.asarray(c.toy_start, dtype=np.float64), (n, 1))
        else:
            toy0 = toy_start.detach().cpu().double().numpy().reshape(n, 2)
            if not np.isfinite(toy0).all():
                raise ValueError("toy_start holds NaN or infinite positions")
        toy = np.empty((n, steps, 2))
        toy[:] = toy0[:, None]
        contact = np.zeros((n, steps), dtype=bool)
        simulated = np.zeros((n, steps), dtype=np.int64)
        held_from = np.full(n, -1, dtype=np.int64)
        if steps > 1 and n > 0:
            cos, sin = np.cos(pose[..., 2]), np.sin(pose[..., 2])
            with self._stage("physics"):
                stepping.simulate(self._world(), c, pose, low, reach, cos, sin, toy0, dt, toy, contact, simulated, hold, held_from)
        held = torch.from_numpy(held_from)
        if bool((held >= 0).any()):
            # What was executed: the arm held from those steps (the movement did not meet the table after them).
            rows = (held >= 0).nonzero().flatten()

            def executed(x: torch.Tensor) -> torch.Tensor:
                out = x.clone()
                out[rows] = _held(x[rows], held[rows])
                return out

            q, pose_t, head_height, handle_reach = (executed(x) for x in (q, pose_t, head_height, handle_reach))
            met_table = met_table.clone()
            met_table[rows] = False
        return Rollout(
            toy=torch.from_numpy(toy).to(q.dtype),
            rake=pose_t.detach().clone(),
            head_height=head_height.detach().clone(),
            handle_reach=handle_reach.detach().clone(),
            contact=torch.from_numpy(contact),
            met_table=met_table,
            q=q,
            substeps=torch.from_numpy(simulated),
            held_from=held,
        )


def _held(x: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """Per-step tensors ``x`` (K, T, ...) held at their value of time step ``step`` (K,) from there on."""
    index = torch.arange(x.shape[1], device=step.device)[None, :].minimum(step[:, None])
    return x.gather(1, index.view(*index.shape, *(1,) * (x.ndim - 2)).expand_as(x))
