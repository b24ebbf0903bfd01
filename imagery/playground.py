"""The playground: what moves (a skill's DMP, the arm, the table) and what is seen (the camera).

A *skill* is a DMP whose 35 parameters are, per joint, a goal (7) and 4 shape
weights (28).  The goal is read one of two ways (:data:`SKILL_GOALS`):

``"absolute"`` (the seed: "goal parameters (joints' angle)")
    the joint angles the movement ends at, from whatever posture it starts: a
    skill is a place to go, so a pull ends near the body from anywhere, and an
    interaction that ends behind the toy does so from posture 4 as well.
``"offset"`` (the infants' reading, :data:`DEFAULT_SKILL_GOALS`)
    an offset from the start configuration ``y0``: the goal is ``y0 + offset``
    and the skill has the same joint-space shape from every posture.

A playground reads goals as the infants do unless told otherwise, so a skill taken
from an infant does here what it does in ``infant.playground``.  A movement stops once it
has caused an interaction event (the seed's "stop moving" when an event happens, read for
every movement; a pull goes on bringing the toy in), and its spring-damper is timed to span
the movement's 2 s (Ijspeert et al. 2013's temporal scaling, :class:`~imagery.motor.DMP`'s
``tau``; the seed's Eq. 7.2 in plain seconds reached its goal in about 0.3 s).

:meth:`Playground.perform` executes a batch of skills from a batch of start
states (arm configuration and toy position) in one rollout and returns what
happened and what the infant sees before and after.  It is a pure solver: what
is *rewarded* (an event, the retrieved toy) is decided in :mod:`imagery.tasks`.
Its physics is not differentiable; :mod:`imagery.rollout` is the differentiable
path of the arm and rake (DMP, then forward kinematics), without the table.
"""

from __future__ import annotations

import math
import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import torch

from . import limits
from .body import JOINT_NAMES, Arm
from .events import EVENTS, PULL, SECTOR_CENTRES, SECTOR_HALF_WIDTH, EventConfig, first_event
from .motor import DMP, unpack_parameters
from .threads import one_thread
from .vision import Camera, CameraConfig
from .world import POSTURES, Hold, Rollout, Table, TableConfig

__all__ = [
    "Playground", "Outcome", "N_PARAMS", "SKILL_GOALS", "DEFAULT_SKILL_GOALS",
    "shared_playground", "check_tensor",
]

SKILL_GOALS = ("absolute", "offset")
#: How an infant reads its skills' goals unless configured otherwise (:attr:`imagery.config.InfantConfig.skill_goals`,
#: whose docstring says why), and so how a playground reads them by default.
DEFAULT_SKILL_GOALS = "offset"

#: The movement's make, a constant of the body like :data:`~imagery.body.RAKE`, not a config
#: option (a checkpoint's DMP parameters mean nothing with another): 7 joints of 4 basis
#: functions each, timed as :class:`~imagery.motor.DMP`'s defaults (2 s at 0.01 s steps).
#: Everything else reads the timing from ``Playground.dmp`` (``dt``, ``n_steps``).
N_JOINTS, N_BASIS = len(JOINT_NAMES), 4
#: A trajectory asking for more than this beyond a joint limit (rad) is rejected.
_MAX_BEYOND_LIMITS = math.pi
N_PARAMS = N_JOINTS * (1 + N_BASIS)
#: End states :meth:`Playground.end_states` keeps (least recently used dropped first):
#: an infant's stage B makes a few dozen distinct movements; each costs about 0.6 kB.
END_STATES_KEPT = 4096


def check_tensor(where: str, name: str, value: object, width: int, batch: int | None = None, single: bool = False) -> torch.Tensor:
    """``value`` unchanged if it is a real float32 or float64 tensor of shape (B, ``width``) (also
    (``width``,) with ``single``), with B = ``batch`` if given, holding no NaN or infinity; otherwise a
    one-line TypeError (not a tensor) or ValueError naming ``where`` and ``name``.  A complex tensor is
    refused, never silently made real."""
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{where}: {name} must be a torch tensor, got {type(value).__name__}")
    if value.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"{where}: {name} must be float32 or float64, got {value.dtype}")
    shapes = f"(B, {width})" + (f" or ({width},)" if single else "")
    if value.shape[-1:] != (width,) or value.ndim > 2 or (value.ndim == 1 and not single):
        raise ValueError(f"{where}: {name} must have shape {shapes}, got {tuple(value.shape)}")
    if batch is not None and value.ndim == 2 and value.shape[0] != batch:
        raise ValueError(f"{where}: {name} must have shape ({batch}, {width}) (one row per skill), got {tuple(value.shape)}")
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"{where}: {name} holds NaN or infinite values")
    return value


@dataclass
class Outcome:
    """A batch of performed movements (B = batch size)."""

    rollout: Rollout
    q_end: torch.Tensor  # (B, 7) where the arm ends
    toy_end: torch.Tensor  # (B, 2) where the toy ends
    #: (B,) bool: samples whose trajectory was not finite or went more than pi rad
    #: beyond a joint limit (absurd shape weights): rejected, executed as holding
    #: still, and counted by the caller.
    rejected: torch.Tensor
    camera: Camera = field(repr=False)

    @cached_property
    def seen_after(self) -> torch.Tensor:
        """(B, n_pc) the PC input after the movement, rendered when first read (most
        batches of stage A are judged by their events alone)."""
        return self.camera.see(self.q_end, self.toy_end)


class Playground:
    """The infant's body, table and eyes, shared by every stage of development."""

    def __init__(
        self,
        table: TableConfig = TableConfig(),
        camera: CameraConfig = CameraConfig(),
        dmp: DMP | None = None,
        arm: Arm | None = None,
        goals: str = DEFAULT_SKILL_GOALS,
        events: EventConfig = EventConfig(),
    ):
        if goals not in SKILL_GOALS:
            raise ValueError(f"goals must be one of {', '.join(SKILL_GOALS)}, got {goals!r}")
        self.goals = goals
        self.events = events
        self.arm = arm if arm is not None else Arm()
        self.table = Table(self.arm, table)
        self.camera = Camera(self.arm, camera, table)
        self.dmp = dmp if dmp is not None else DMP(n_joints=N_JOINTS, n_basis=N_BASIS, tau=DMP.duration)
        #: When the physics holds a movement still: its first interaction event (a pull is carried through).
        self._hold = Hold(events.min_displacement, SECTOR_CENTRES[EVENTS.index(PULL)], SECTOR_HALF_WIDTH)
        self.postures = torch.tensor([POSTURES[k] for k in sorted(POSTURES)], dtype=torch.float32)
        self.toy_start = torch.tensor(table.toy_start, dtype=torch.float32)
        self._posture_views = self.camera.see(self.postures, self.toy_start.expand(len(POSTURES), 2))
        self._end_states: OrderedDict[bytes, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = OrderedDict()
        self._end_states_lock = threading.Lock()

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_end_states", "_end_states_lock")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _end_states=OrderedDict(), _end_states_lock=threading.Lock())

    @property
    def n_pc(self) -> int:
        return self.camera.config.n_pc

    def posture(self, index: int | torch.Tensor) -> torch.Tensor:
        """Joint configuration(s) of posture(s) numbered 1..4."""
        return self.postures[torch.as_tensor(index) - 1]

    def posture_view(self, index: int | torch.Tensor) -> torch.Tensor:
        """The PC input of posture(s) 1..4 with the toy at its start (rendered once)."""
        return self._posture_views[torch.as_tensor(index) - 1]

    def trajectories(self, theta: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        """Joint trajectories (B, T, 7) of skills ``theta`` (B, 35) started at ``start`` (B, 7)."""
        goal, weights = unpack_parameters(theta, N_JOINTS, N_BASIS)
        return self.dmp.rollout(start, goal if self.goals == "absolute" else start + goal, weights)

    @one_thread
    def perform(self, theta: torch.Tensor, start: torch.Tensor, toy: torch.Tensor | None = None) -> Outcome:
        """Execute skills ``theta`` (B, 35) from arm configurations ``start`` (B, 7), toy at ``toy`` (B, 2).

        The physics (pymunk) is not differentiable: the outcome holds no autograd
        graph back to ``theta`` (``toy_end.requires_grad`` is False), and parameters
        that require grad get a :class:`UserWarning` saying so. The rake's path
        without the physics is differentiable end to end: :func:`imagery.rollout.rake_path`.
        """
        where = "Playground.perform"
        check_tensor(where, "theta (skill parameters)", theta, N_PARAMS)
        batch = theta.shape[0]
        # Refused, not chunked: the outcome itself (every step of every rollout) grows with the
        # batch, and the model's own batches are bounded by its config (imagery.limits.check_infant).
        limits.check_batch(where, batch, self.camera.config.resolution)
        check_tensor(where, "start", start, N_JOINTS, batch)
        if start.dtype != theta.dtype:
            raise ValueError(f"{where}: start ({start.dtype}) and theta ({theta.dtype}) must share one dtype")
        if toy is not None:
            check_tensor(where, "toy", toy, 2, batch)
        if theta.requires_grad or start.requires_grad:
            warnings.warn(
                "Playground.perform: the table's physics (pymunk) is not differentiable, so the outcome "
                "has no gradient; for a differentiable rake path use imagery.rollout.rake_path",
                stacklevel=2,
            )
        toy = self.toy_start.expand(batch, 2) if toy is None else toy
        q = self.trajectories(theta, start)
        # Finite parameters can still overflow float32 in the integration, or ask for
        # a trajectory far beyond the joints' range (absurd shape weights): such a
        # sample is caught here, where it arises, rather than failing the batch or
        # being clamped into jumps between the limits.
        beyond = (q - self.arm.clamp(q)).abs().flatten(1).amax(dim=1)
        rejected = ~(beyond <= _MAX_BEYOND_LIMITS)  # NaN compares False: rejected too
        if bool(rejected.any()):
            q = torch.where(rejected[:, None, None], start[:, None, :].expand_as(q), q)
        # The arm stops at its joint limits, and is held once the movement has caused an interaction event.
        rollout = self._stopped_after_interaction(self.table.rollout(q, self.dmp.dt, toy, hold=self._hold), toy)
        q_end = rollout.q[:, -1].float()
        toy_end = rollout.toy[:, -1].float()
        return Outcome(rollout, q_end, toy_end, rejected, self.camera)

    def _stopped_after_interaction(self, rollout: Rollout, toy: torch.Tensor) -> Rollout:
        """``rollout``, in which the physics held the arm still from the step of each sample's first
        interaction event (not a pull), with the samples it left undecided (their displacement or
        direction within a rounding's slack of the event's thresholds, :class:`~imagery.world.Hold`)
        performed again holding the arm from that step if :func:`~imagery.events.first_event` says
        so (:meth:`Table.held`: only the physics again).  The physics is deterministic, so up to
        that step the second rollout is the first, and either way the outcome is the same."""
        step, event = first_event(rollout, self.events)
        rows = ((event >= 0) & (event != EVENTS.index(PULL)) & (rollout.held_from < 0)).nonzero().flatten()
        if len(rows) == 0:
            return rollout
        return rollout.with_rows(rows, self.table.held(rollout, rows, step[rows], self.dmp.dt, toy[rows]))

    def end_states(self, theta: torch.Tensor, start: torch.Tensor, toy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Where skills ``theta`` (B, 35) performed from ``start`` (B, 7) with the toy at ``toy``
        (B, 2) leave the arm, the toy and the eyes: :meth:`perform`'s ``q_end``, ``toy_end``
        and ``seen_after``, each movement remembered once made.

        Exact: the physics and the camera are deterministic and a sample's outcome does
        not depend on the rest of its batch (tests/test_playground.py) nor on what the
        thread simulated before (tests/test_stepping.py), so a movement
        already made from the same state (the same bits) is not simulated again, and
        those that are new are performed as one batch.  Stage B repeats a few movements
        from a few states hundreds of times.  Keeps :data:`END_STATES_KEPT` end states.
        """
        keys = [b"|".join(parts) for parts in zip(*(_row_bytes(t) for t in (theta, start, toy)))]
        with self._end_states_lock:
            known = [self._end_states.get(k) for k in keys]
            for k, found in zip(keys, known):
                if found is not None:
                    self._end_states.move_to_end(k)
        new = [b for b, found in enumerate(known) if found is None]
        if new:
            rows = torch.tensor(new)
            outcome = self.perform(theta[rows], start[rows], toy[rows])
            with self._end_states_lock:
                for b, *end in zip(new, outcome.q_end, outcome.toy_end, outcome.seen_after):
                    known[b] = self._end_states[keys[b]] = tuple(x.clone() for x in end)
                while len(self._end_states) > END_STATES_KEPT:
                    self._end_states.popitem(last=False)
        q_end, toy_end, seen = (torch.stack(parts) for parts in zip(*known))
        return q_end, toy_end, seen

    def forget_end_states(self) -> None:
        """Forget the movements :meth:`end_states` remembers: the next ones are performed afresh
        (what an infant's first conditions cost, :mod:`imagery.bench`)."""
        with self._end_states_lock:
            self._end_states.clear()


def _row_bytes(t: torch.Tensor) -> list[bytes]:
    """Each row of ``t`` (B, ...) as its dtype's name and its bytes: what makes two inputs the same."""
    rows = t.detach().cpu().contiguous().reshape(t.shape[0], -1)
    name = str(rows.dtype).encode()
    return [name + r.view(torch.uint8).numpy().tobytes() for r in rows]


@lru_cache(maxsize=4)
def shared_playground(table: TableConfig = TableConfig(), camera: CameraConfig = CameraConfig(), goals: str = DEFAULT_SKILL_GOALS,
                      events: EventConfig = EventConfig()) -> Playground:
    """One playground per configuration and process: building the arm and the posture views costs ~1 s."""
    return Playground(table, camera, goals=goals, events=events)
