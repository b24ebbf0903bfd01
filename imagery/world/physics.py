"""The table's physics: a planar pymunk scene per sample, the rake driven by forward kinematics.

Physics
    Each sample of a batch is its own scene, integrated on its own, from a state
    equal to a new world's (its outcome does not depend on the rest of the batch,
    on the scenes the thread simulated before it, nor on the thread:
    :meth:`_World.reset`); steps
    in which the rake cannot reach the resting toy change nothing and are not
    simulated, and a scene in which it never touches the toy is not built at all.
    The rake is a kinematic body with two colliding parts: the head bar and
    the handle.  Its planar pose comes from forward kinematics of ``rake_head``
    projected on the table; each simulated step places it there and drives it by
    velocity to the next pose (teleporting a kinematic body barely pushes
    anything).  A part touches the
    toy where it is lower than the top of the toy
    (:attr:`TableConfig.contact_height`, from the same forward kinematics): the
    head bar while its lowest end is, the handle along the stretch from the
    head up to where it rises above the toy (a handle passing 2 cm above the
    table where the toy is goes into the toy and pushes it).  Raised parts are
    filtered out of collisions: they pass over the toy.
Solid table
    No part of the rake goes below the surface: a movement stops where the rake
    meets the table (:attr:`TableConfig.solid_table`, the arm holds the last
    configuration above it, as it holds at a joint limit), so pressing the rake
    into the table never sweeps under the toy.
    The toy is a dynamic disc held by top-down Coulomb
    friction (a pivot and a gear joint to the table with bounded force, the
    classic top-down friction of Chipmunk), so it stops soon after the rake stops.
    Sub-steps are chosen per call so that nothing travels more than a fraction
    of the thinnest part per sub-step: the rake cannot tunnel through the toy.
Compiled
    Around chipmunk, the tests of which steps and scenes can touch the toy, setting
    up each scene and the stepping loop are compiled (``_stepping.c``, built by
    ``pip install`` where there is a C compiler); :meth:`Table._simulate_reference`,
    in numpy and Python, is their specification and runs where they were not built
    (:data:`COMPILED`).  A loop that was built but cannot be used (it does not import,
    or declares chipmunk unlike this pymunk) is reported by a :class:`RuntimeWarning`.
Collision callbacks
    The rake-toy contacts are counted by two Python callbacks (pymunk's, called by
    chipmunk during a step; the compiled loop lets go of the GIL and cffi takes it
    again for them).  cffi would print an exception raised in one and carry on, so
    they catch it (a KeyboardInterrupt, a signal handler's exception): the scene
    stops after that control step, and the rollout raises it (:meth:`_World.failed`).
"""

from __future__ import annotations

import functools
import importlib.util
import math
import threading
import warnings
from dataclasses import dataclass, field, fields

import numpy as np
import pymunk
import pymunk._chipmunk_cffi as _chipmunk
import torch

from ..body import RAKE, Arm
from ..environment import NOT_BUILT, physics_choice
from .frames import RakeState, TableConfig, part_distances, table_direction, to_table

try:
    from . import _stepping

    _IMPORT_ERROR = None
except ImportError as error:  # installed without a C compiler (see setup.py), or built for another Python
    _stepping, _IMPORT_ERROR = None, error

__all__ = ["Table", "Rollout", "COMPILED"]

_TOY, _RAKE = 1, 2  # pymunk collision types
_COLLIDES, _PASSES_OVER = pymunk.ShapeFilter(), pymunk.ShapeFilter(mask=0)
_FILTERS = {True: tuple(_COLLIDES), False: tuple(_PASSES_OVER)}  # as (group, categories, mask), for the compiled loop
_WINDOW = 32  # control steps converted to Python numbers at a time while the rake is near
#: Added to the touching distance of a part (m): the travel bound and the rounding of
#: the distances must never let a step that touches the toy be skipped.  Any small
#: positive value gives the same outcomes (a skipped step is one that changes nothing).
_CONTACT_SLACK = 1e-4
_FIRST = 8  # a scene's near steps tested first for whether its rake touches the toy at all
_GRAVITY = 9.81


def _compiled_loop():
    """The compiled stepping loop, if it was built and declares chipmunk's structs and
    functions as pymunk's cffi layer does (it reaches chipmunk through that layer's
    addresses), unless the environment variable ``IMAGERY_PHYSICS`` asks for the
    ``reference``; ``compiled`` requires it (else ValueError)."""
    wanted = physics_choice()
    if wanted == "reference":
        return None
    if _stepping is None:
        if importlib.util.find_spec(f"{__package__}._stepping") is None:  # not built
            if wanted == "compiled":
                raise ValueError(NOT_BUILT)
            return None
        problem = f"does not import ({_IMPORT_ERROR})"
    else:
        ffi, lib = _chipmunk.ffi, _chipmunk.lib
        expected = {
            "cpVect": ffi.sizeof("cpVect"),
            "cpShapeFilter": ffi.sizeof("cpShapeFilter"),
            "cpShapeFilter.categories": ffi.offsetof("cpShapeFilter", "categories"),
            "cpShapeFilter.mask": ffi.offsetof("cpShapeFilter", "mask"),
            "cpBodyType": ffi.sizeof("cpBodyType"),
            "CP_BODY_TYPE_DYNAMIC": lib.CP_BODY_TYPE_DYNAMIC,
            "CP_BODY_TYPE_KINEMATIC": lib.CP_BODY_TYPE_KINEMATIC,
        }
        signatures = tuple(ffi.typeof(getattr(lib, name, None) or ffi.NULL).cname for name in _stepping.FUNCTIONS)
        if _stepping.layout() == expected and signatures == _stepping.SIGNATURES:
            return _stepping
        problem = "declares chipmunk unlike this pymunk's cffi layer"
    if wanted == "compiled":
        raise ValueError(f"IMAGERY_PHYSICS=compiled, but imagery.world._stepping {problem}")
    warnings.warn(
        f"imagery.world._stepping was built but is not used: it {problem}; the reference physics in Python runs "
        "instead (the same results, slower); reinstalling imagery rebuilds it",
        RuntimeWarning, stacklevel=2,
    )
    return None


_LOOP = _compiled_loop()
#: Whether scenes are stepped by the compiled loop (``imagery/world/_stepping.c``) or by the
#: reference in numpy and Python, :meth:`Table._simulate_reference` (where the loop was not
#: built, or with ``IMAGERY_PHYSICS=reference`` in the environment).  The same chipmunk calls
#: with the same arithmetic; only the distances that decide which steps can touch the toy may
#: differ in their last bit (the C library's hypot against Python's), and those are compared
#: with margins that hold 0.1 mm of slack.  Bit for bit the same in every comparison made
#: (tests/test_stepping.py; stage A of 58 infants; the default experiment's outputs).
COMPILED = _LOOP is not None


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
    substeps: torch.Tensor = field(repr=False, default=None)

    @property
    def touched(self) -> torch.Tensor:
        """(B,) bool: the rake touched the toy at some point."""
        return self.contact.any(dim=1)

    @property
    def displacement(self) -> torch.Tensor:
        """(B, 2) the toy's displacement from the first to the last step."""
        return self.toy[:, -1] - self.toy[:, 0]


class Table:
    """Batched rollouts of joint trajectories on the table."""

    def __init__(self, arm: Arm | None = None, config: TableConfig = TableConfig()):
        self.arm = arm if arm is not None else Arm()
        self.config = config
        self._local = threading.local()

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_local"}  # the parts are per thread

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _local=threading.local())

    # -- kinematics -> planar pose -------------------------------------------------
    def rake_state(self, q: torch.Tensor) -> "RakeState":
        """Where the rake is over the table for joints ``q`` (..., 7): pose and heights (:class:`RakeState`)."""
        c = self.config
        frame = self.arm.forward_kinematics(q, link="rake_head")
        centre = to_table(frame[..., :3, 3], c)
        handle = table_direction(frame[..., :3, 0])  # head frame x: along the handle, hand -> head
        across = table_direction(frame[..., :3, 2])  # head frame z: along the head bar
        angle = torch.atan2(handle[..., 1], handle[..., 0])
        half = RAKE.head_width / 2
        head = torch.minimum(centre[..., 2] + half * across[..., 2], centre[..., 2] - half * across[..., 2]) - RAKE.head_radius
        # The handle runs from the head centre up to the hand: centre - s * handle, s in [0, L].
        hand = centre[..., 2] - RAKE.handle_length * handle[..., 2]
        lowest = torch.minimum(head, torch.minimum(centre[..., 2], hand) - RAKE.handle_radius)
        if c.handle_contact:
            # Its stretch from the head that is lower than the toy's top: s < room / rise.
            rise = -handle[..., 2]  # height gained per metre from the head towards the hand
            room = c.contact_height - (centre[..., 2] - RAKE.handle_radius)
            whole = torch.where(room > 0, RAKE.handle_length, 0.0).to(room)
            low = torch.where(rise > 0, (room / rise.clamp_min(1e-12)).clamp(0.0, RAKE.handle_length), whole)
            reach = low * torch.hypot(handle[..., 0], handle[..., 1])
        else:
            reach = torch.zeros_like(head)
        return RakeState(torch.cat([centre[..., :2], angle[..., None]], dim=-1), head, reach, lowest)

    def rake_pose(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Planar rake pose (..., 3) and the head's lowest height (...,) for joints ``q`` (..., 7).

        The pose's angle is the direction of the handle projected on the table
        (from the hand to the head); the head bar lies across it.
        """
        state = self.rake_state(q)
        return state.pose, state.head_height

    # -- physics --------------------------------------------------------------------
    def _substeps(self, pose: np.ndarray, reach: np.ndarray, dt: float) -> np.ndarray:
        """Physics sub-steps per scene and control step (B, T-1): no point of the rake jumps over the toy."""
        delta = np.diff(pose, axis=1)
        turn = np.abs(delta[..., 2])  # the angle is unwrapped: no step turns by more than pi
        # The pose is the head bar's centre: the bar's ends and the handle's low end move most.
        arm = np.maximum(RAKE.head_width / 2, np.maximum(reach[:, 1:], reach[:, :-1]))
        travel = np.hypot(delta[..., 0], delta[..., 1]) + turn * arm + np.abs(np.diff(reach, axis=1))
        unit, by_time = self._substep_bounds(dt)
        return np.maximum(np.ceil(travel / unit), by_time).astype(np.int64)

    def _substep_bounds(self, dt: float) -> tuple[float, int]:
        """The most a point of the rake may travel in a sub-step (m), and the fewest sub-steps of a control step."""
        thinnest = min(RAKE.head_radius, RAKE.handle_radius) if self.config.handle_contact else RAKE.head_radius
        return self.config.max_travel_fraction * thinnest, math.ceil(dt / self.config.max_substep - 1e-9)

    def _world(self) -> "_World":
        """This thread's toy and rake, made once and reused by every scene, each of which
        starts them as new (:meth:`_World.reset`): building them cost more than most scenes' physics."""
        world = getattr(self._local, "world", None)
        if world is None:
            world = self._local.world = _World(self.config)
        return world

    def _scene(self, pose0: np.ndarray, toy0: np.ndarray) -> "_World":
        """One scene: the toy held by table friction at ``toy0``, the rake's head bar and handle at ``pose0``.

        The thread's space, emptied and refilled with its bodies made new, placed at the
        scene's start, and new friction joints: nothing of an earlier scene remains
        (:meth:`_World.reset`).
        """
        world = self._world()
        world.reset(pose0, toy0)
        return world

    def rollout(self, q: torch.Tensor, dt: float, toy_start: torch.Tensor | None = None) -> Rollout:
        """Execute joint trajectories ``q`` (B, T, 7) sampled every ``dt`` seconds.

        ``toy_start`` (B, 2) places each scene's toy (default: :attr:`TableConfig.toy_start`).
        The executed trajectory (:attr:`Rollout.q`) is ``q`` within the joint limits,
        stopped where the rake meets a solid table.  Deterministic: the same input
        gives the same output.
        """
        if q.ndim != 3 or q.shape[-1] != 7:
            raise ValueError(f"q must have shape (B, T, 7), got {tuple(q.shape)}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        c = self.config
        q = self.arm.clamp(q)
        n, steps = q.shape[0], q.shape[1]
        state = self.rake_state(q)
        if c.solid_table:
            # The movement stops at the last step before the rake goes into the table.
            below = state.lowest < -c.table_tolerance
            first = torch.where(below.any(dim=1), below.int().argmax(dim=1), steps)
            time = torch.arange(steps)
            index = torch.where(time >= first[:, None], (first - 1).clamp(min=0)[:, None], time)
            q = q.gather(1, index[..., None].expand(-1, -1, 7))
            state = state.at(index)
            met_table = first < steps
        else:
            met_table = torch.zeros(n, dtype=torch.bool)
        pose = state.pose.detach().cpu().double().numpy()
        pose[..., 2] = np.unwrap(pose[..., 2], axis=1)
        reach = state.handle_reach.detach().cpu().double().numpy()
        low = state.head_height.detach().cpu().numpy() < c.contact_height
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
        if steps > 1 and n > 0:
            cos, sin = np.cos(pose[..., 2]), np.sin(pose[..., 2])
            simulate = self._simulate_reference if _LOOP is None else self._simulate_compiled
            simulate(pose, low, reach, cos, sin, toy0, dt, toy, contact, simulated)
        return Rollout(
            toy=torch.from_numpy(toy).to(q.dtype),
            rake=state.pose.detach().clone(),
            head_height=state.head_height.detach().clone(),
            handle_reach=state.handle_reach.detach().clone(),
            contact=torch.from_numpy(contact),
            met_table=met_table,
            q=q,
            substeps=torch.from_numpy(simulated),
        )

    def _simulate_reference(self, pose, low, reach, cos, sin, toy0, dt, toy_out, contact_out, simulated_out) -> None:
        """The physics of a batch: its scenes' toy paths, contacts and sub-steps into the outputs
        (B, T, ...), which hold the resting toy, no contact and no sub-steps.

        The reference: numpy and Python; :meth:`_simulate_compiled` does the same.  The
        arrays are those of :meth:`rollout`: the rake's planar pose (B, T, 3), angle
        unwrapped, and its cosine and sine (B, T), where the head bar collides (B, T),
        the handle's low stretch (B, T).
        """
        c = self.config
        substeps = self._substeps(pose, reach, dt)
        margins = _touch_margins(pose, reach, c.toy_radius)
        # Scenes in which the rake never touches the resting toy need no physics at all: the
        # toy stays where it is.  (Tested at every sub-step pose of the steps it comes near in.)
        near = _near_steps(pose[:, :-1], low[:, :-1], reach[:, :-1], toy0[:, None], *margins, (cos[:, :-1], sin[:, :-1]))
        touched = np.zeros(len(pose), dtype=bool)
        order = np.cumsum(near, axis=1) * near  # 1, 2, ... along each scene's near steps
        # A rake that touches mostly does so soon after it comes near: its first few
        # near steps are tested first, the others only in the scenes still undecided.
        for chosen in (order > 0) & (order <= _FIRST), order > _FIRST:
            which, when = (chosen & ~touched[:, None]).nonzero()
            hit = _touches(pose[which, when], pose[which, when + 1], low[which, when], reach[which, when], substeps[which, when], toy0[which], c.toy_radius)
            touched[which[hit]] = True
        scene = _SceneData(pose, low, reach, substeps, *margins, np.diff(pose, axis=1) / dt, cos, sin)
        for b in np.flatnonzero(touched):
            row = scene.row(b)
            self._simulate_scene(self._scene(row.pose[0], toy0[b]), row, near[b], toy0[b], dt, toy_out[b], contact_out[b], simulated_out[b])

    def _simulate_compiled(self, pose, low, reach, cos, sin, toy0, dt, toy_out, contact_out, simulated_out) -> None:
        """:meth:`_simulate_reference` by the compiled loop (``_stepping.c``; :data:`COMPILED`
        says how the two compare), which calls chipmunk through pymunk's private cffi layer
        (pinned by pymunk>=7,<8; checked by :func:`_compiled_loop` and tests/test_stepping.py)."""
        world = self._world()
        world.clear()  # the compiled loop builds its scenes in an empty space, and leaves it empty
        unit, by_time = self._substep_bounds(dt)
        _LOOP.simulate(
            **world.loop_arguments, half_width=RAKE.head_width / 2, toy_radius=self.config.toy_radius, head_radius=RAKE.head_radius,
            handle_radius=RAKE.handle_radius, slack=_CONTACT_SLACK, travel_unit=unit, by_time=by_time, dt=dt,
            toy0=toy0, pose=pose, low=low, reach=reach, cos=cos, sin=sin, toy_out=toy_out, contact_out=contact_out, simulated_out=simulated_out,
        )
        world.raise_failure()

    def _simulate_scene(self, world: "_World", scene: "_SceneData", near: np.ndarray, toy0, dt, toy_out, contact_out, simulated_out):
        """One scene in ``world``, stepped only where something can happen (``near`` (T-1,): the steps
        in which the rake can touch the toy resting at ``toy0``).

        A simulated control step places the rake where forward kinematics puts it
        and drives it by velocity to its next pose (the reference for the compiled loop,
        ``_stepping.c``: :data:`COMPILED`).  While the toy rests, a step in
        which no colliding part of the rake can touch it (:func:`_touch_margins`)
        changes nothing and is not simulated: the vectorised test finds the next
        step that can.  (The near steps before the first contact are simulated too:
        chipmunk pairs the shapes as their bounding boxes meet, and the order of the
        pairs, so of simultaneous contacts, depends on when that was.)  Every scene
        is integrated on its own, from a new world's state (:meth:`_World.reset`), so a
        sample's outcome does not depend on its batch, nor on what the thread simulated before.
        """
        pose, low, reach, substeps = scene.pose, scene.low, scene.reach, scene.substeps
        steps = pose.shape[0]
        contacts = world.contacts  # [open rake-toy contacts, a contact began, a callback failed]
        # The stepping loop calls chipmunk through pymunk's cffi layer (``pymunk._chipmunk_cffi.lib``,
        # private, pinned by pymunk>=7,<8, tested by tests/test_world.py::test_skipped_steps_and_chipmunk_layer_change_nothing):
        # the same calls pymunk's setters and ``Space.step`` make, without their Python
        # overhead, which cost more than the physics.  The rake's parts are updated only
        # when what they are given changes (chipmunk's setters are idempotent).
        cp, space_p = _chipmunk.lib, world.space._space
        rake_p, toy_p, head_p, handle_p = world.rake._body, world.toy._body, world.head._shape, world.handle._shape
        step, set_position, set_angle = cp.cpSpaceStep, cp.cpBodySetPosition, cp.cpBodySetAngle
        set_velocity, set_spin = cp.cpBodySetVelocity, cp.cpBodySetAngularVelocity
        toy_position, toy_spin = cp.cpBodyGetPosition, cp.cpBodyGetAngularVelocity
        head_low = handle_low = None
        handle_reach = 0.0  # the handle is built with no length
        here = near_for = np.asarray(toy0, dtype=np.float64)
        # ``near`` holds from step ``since`` on for the toy resting at ``near_for``; toy_out already
        # holds the resting toy up to the first step simulated.
        t = first = int(near.argmax())
        since, last = 0, steps - 1
        while t < last:
            if t > first:  # after a simulated stretch: where can the rake touch the toy next?
                if not np.array_equal(here, near_for):  # it moved: the near steps anew
                    near, since, near_for = _near_steps(pose[t:-1], low[t:-1], reach[t:-1], here, scene.bar_margin[t:], scene.handle_margin[t:], (scene.cos[t:-1], scene.sin[t:-1])), t, here
                ahead = np.flatnonzero(near[t - since :])
                if len(ahead) == 0:
                    toy_out[t + 1 :] = here
                    break
                skip = int(ahead[0])
                toy_out[t + 1 : t + 1 + skip] = here
                t += skip
            # Simulate until the toy rests again with no part of the rake able to touch
            # it.  Plain Python numbers from here on: numpy scalars cost more than the physics.
            start = window = t  # the steps [window, window + _WINDOW] as plain numbers
            path, touched = [], []
            while t < last:
                i = t - window
                if i >= _WINDOW:
                    window, i = t, 0
                if i == 0:
                    end = t + _WINDOW + 1
                    poses, lows, reaches, counts = (x[t:end].tolist() for x in (pose, low, reach, substeps))
                    bars, handles = scene.bar_margin[t:end].tolist(), scene.handle_margin[t:end].tolist()
                    places, angles = scene.pose[t:end, :2].tolist(), scene.pose[t:end, 2].tolist()
                    moves, spins = scene.velocity[t:end, :2].tolist(), scene.velocity[t:end, 2].tolist()
                    cos, sin = scene.cos[t:end].tolist(), scene.sin[t:end].tolist()
                if lows[i] != head_low:
                    head_low = lows[i]
                    cp.cpShapeSetFilter(head_p, _COLLIDES if head_low else _PASSES_OVER)
                if reaches[i] != handle_reach:
                    handle_reach = reaches[i]
                    cp.cpSegmentShapeSetEndpoints(handle_p, (-handle_reach, 0.0), (0.0, 0.0))
                if (handle_reach > 0) != handle_low:
                    handle_low = handle_reach > 0
                    cp.cpShapeSetFilter(handle_p, _COLLIDES if handle_low else _PASSES_OVER)
                set_position(rake_p, places[i])
                set_angle(rake_p, angles[i])
                set_velocity(rake_p, moves[i])
                set_spin(rake_p, spins[i])
                # In contact during the step: at its start, or a contact began in one of its
                # sub-steps (one that begins does not end in the same sub-step).
                contacts[1] = contacts[0] > 0
                k = counts[i]
                h = dt / k
                for _ in range(k):
                    step(space_p, h)
                if contacts[2]:  # a collision callback failed
                    world.raise_failure()
                touched.append(bool(contacts[1]))
                p = toy_position(toy_p)
                u, v = p.x, p.y
                path.append((u, v))
                t += 1
                if contacts[0] == 0 and abs(toy_spin(toy_p)) < 1e-4:
                    speed = cp.cpBodyGetVelocity(toy_p)
                    if math.sqrt(speed.x**2 + speed.y**2) < 1e-6 and (
                        t >= last or not _near(poses[i + 1], cos[i + 1], sin[i + 1], lows[i + 1], reaches[i + 1], u, v, bars[i + 1], handles[i + 1])
                    ):
                        break
            toy_out[start + 1 : t + 1] = path
            contact_out[start + 1 : t + 1] = touched
            simulated_out[start + 1 : t + 1] = substeps[start:t]
            here = np.array(path[-1])


@dataclass
class _SceneData:
    """What the stepping loop reads of a batch's scenes (leading shape (B, T) or, for one row, (T,))."""

    pose: np.ndarray  # (B, T, 3) the rake's planar pose, angle unwrapped
    low: np.ndarray  # (B, T) the head bar collides
    reach: np.ndarray  # (B, T) the handle's low stretch
    substeps: np.ndarray  # (B, T-1)
    bar_margin: np.ndarray  # (B, T-1) :func:`_touch_margins`
    handle_margin: np.ndarray
    velocity: np.ndarray  # (B, T-1, 3) per control step
    cos: np.ndarray  # (B, T) of the pose's angle
    sin: np.ndarray

    def row(self, b: int) -> "_SceneData":
        return _SceneData(*(getattr(self, f.name)[b] for f in fields(self)))


def _guarded(callback):
    """A collision callback of :class:`_World` that keeps what it raises for the rollout to raise
    (:meth:`_World.failed`): it runs inside chipmunk's step, where cffi would print the exception
    and go on.  Anything: an asynchronous KeyboardInterrupt or a signal handler's exception can
    come at any line."""

    @functools.wraps(callback)
    def guarded(world: "_World", *args) -> None:
        try:
            callback(world, *args)
        except BaseException as error:
            world.failed(error)

    return guarded


class _World:
    """The toy (a disc held by two friction joints) and the rake (a kinematic body with two
    segments: the head bar and the handle's low stretch), and the space their scenes run in."""

    def __init__(self, config: TableConfig):
        c = self.config = config
        #: The toy's mass and moment, which :meth:`reset` gives its body anew.
        self.toy_inertia = (c.toy_mass, pymunk.moment_for_circle(c.toy_mass, 0, c.toy_radius))
        self.toy = pymunk.Body(*self.toy_inertia)
        self.disc = pymunk.Circle(self.toy, c.toy_radius)
        self.disc.friction = c.rake_friction
        self.disc.collision_type = _TOY
        self.rake = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        # Body x runs along the handle towards the head; the head bar lies along y, the
        # handle's low stretch along -x from the head (its length is set every step).
        half = RAKE.head_width / 2
        self.head = pymunk.Segment(self.rake, (0, -half), (0, half), RAKE.head_radius)
        self.handle = pymunk.Segment(self.rake, (0, 0), (0, 0), RAKE.handle_radius)
        for part in (self.head, self.handle):
            part.friction = c.rake_friction
            part.collision_type = _RAKE
        #: What the toy's friction joints hold on to: a static body like a space's own
        #: (at the origin, unrotated), made once rather than with every space.
        self.table = pymunk.Body(body_type=pymunk.Body.STATIC)
        #: One space for the thread's scenes, emptied and renumbered between them (:meth:`reset`).
        self.space = pymunk.Space()  # gravity (0, 0) by default: the table is horizontal
        _chipmunk.lib.cpSpaceSetCollisionSlop(self.space._space, 0.0005)  # metres: chipmunk's default (0.1) assumes pixels
        _chipmunk.lib.cpSpaceSetIterations(self.space._space, 20)
        self.space.on_collision(_TOY, _RAKE, begin=self._begin, separate=self._separate)
        self.joints: tuple = ()  # the current scene's friction joints
        #: [open rake-toy contacts, a contact began, a callback failed]: the callbacks fire
        #: only when a contact starts or ends; an array, so that the compiled loop reads it too.
        self.contacts = np.zeros(3, dtype=np.int64)
        #: The exception a collision callback raised, until the rollout raises it (:meth:`raise_failure`).
        self.failure: BaseException | None = None
        normal = c.table_friction * c.toy_mass * _GRAVITY
        #: The friction joints' maximum force (sliding) and torque (spinning).
        self.friction_forces = (normal, normal * c.toy_radius)
        if _LOOP is not None:  # chipmunk's functions (pymunk's cffi layer) and this world's objects, for the compiled loop
            ffi, lib = _chipmunk.ffi, _chipmunk.lib
            objects = {
                "space": self.space._space, "table": self.table._body, "toy": self.toy._body, "disc": self.disc._shape,
                "rake": self.rake._body, "head": self.head._shape, "handle": self.handle._shape,
            }
            parts = {f: ffi.addressof(lib, f) for f in _LOOP.FUNCTIONS} | {name: objects[name] for name in _LOOP.OBJECTS}
            #: The compiled loop's arguments that describe this world, by name (``_stepping.simulate``).
            self.loop_arguments = {
                "addresses": {name: int(ffi.cast("uintptr_t", x)) for name, x in parts.items()},
                "collides": _FILTERS[True], "passes_over": _FILTERS[False], "contacts": self.contacts,
                "slide_force": self.friction_forces[0], "spin_force": self.friction_forces[1],
                "toy_mass": self.toy_inertia[0], "toy_moment": self.toy_inertia[1],
            }

    @_guarded
    def _begin(self, _arbiter, _space, _data) -> None:
        self.contacts[0] += 1
        self.contacts[1] = 1

    @_guarded
    def _separate(self, _arbiter, _space, _data) -> None:
        self.contacts[0] -= 1

    def failed(self, error: BaseException) -> None:
        """A collision callback raised ``error``: the scene stops after this control step (both
        loops read ``contacts[2]``) and the rollout raises the first such error."""
        if self.failure is None:
            self.failure = error
        self.contacts[2] = 1

    def raise_failure(self) -> None:
        """Raise what a collision callback raised, if one did (the world is then ready for new scenes)."""
        if not self.contacts[2]:
            return
        error, self.failure = self.failure, None
        self.contacts[2] = 0
        self.clear()
        raise error

    def clear(self) -> None:
        """The current scene taken out of the space, which is then empty.  Through chipmunk's
        own calls (pymunk's add and remove cost more than the rest of a scene's set-up);
        pymunk's finalizers take a part out of its space before freeing it."""
        if not self.joints:
            return
        cp, space = _chipmunk.lib, self.space._space
        for shape in (self.disc, self.head, self.handle):
            cp.cpSpaceRemoveShape(space, shape._shape)
        for joint in self.joints:
            cp.cpSpaceRemoveConstraint(space, joint._constraint)
        cp.cpSpaceRemoveBody(space, self.toy._body)
        cp.cpSpaceRemoveBody(space, self.rake._body)
        self.joints = ()

    def reset(self, pose0: np.ndarray, toy0: np.ndarray) -> None:
        """The space emptied and refilled as a new world at a scene's start: nothing of an
        earlier scene remains, so a scene's outcome does not depend on what the thread
        simulated before (tests/test_stepping.py checks it against new worlds).

        - The bodies are made new where they are, by ``cpBodyInit``, which is what
          ``cpBodyNew`` (so ``pymunk.Body``) does to new memory; then typed and given back
          pymunk's handle, as pymunk does.  Setting their positions and velocities is not
          enough: chipmunk keeps a body's bias velocities (its push out of an overlap,
          applied at the next step), which made a scene that followed one ending in
          contact come out otherwise (23 of 182 pairs of random play; 54 of 152 pairs,
          by up to 0.93 mm, in issue 23).
        - Removing the shapes removes their contacts (and accumulated impulses); their own
          state (bounding box, transformed ends) is recomputed as they are added, the
          handle's ends and the filters are set, and the joints are new.  The shapes are
          numbered from 0 again, as in a new space (chipmunk files shapes in hash sets by
          number), and the space forgets the last time step (which scales the impulses it
          carries over, all new ones here).
        A new space per scene cost more than most scenes' physics."""
        cp, space = _chipmunk.lib, self.space._space
        self.clear()
        cp.cpSpaceSetShapeIDCounter(space, 0)
        cp.cpSpaceSetCurrentTimeStep(space, 0.0)
        toy, rake = self.toy._body, self.rake._body
        handle = cp.cpBodyGetUserData(toy)
        cp.cpBodyInit(toy, *self.toy_inertia)
        cp.cpBodySetUserData(toy, handle)
        handle = cp.cpBodyGetUserData(rake)
        cp.cpBodySetType(rake, cp.CP_BODY_TYPE_DYNAMIC)  # cpBodyInit sets a mass: chipmunk refuses that on a kinematic body
        cp.cpBodyInit(rake, 0.0, 0.0)  # as cpBodyNewKinematic does
        cp.cpBodySetType(rake, cp.CP_BODY_TYPE_KINEMATIC)
        cp.cpBodySetUserData(rake, handle)
        cp.cpBodySetPosition(toy, tuple(toy0.tolist()))
        cp.cpBodySetAngle(toy, 0.0)
        cp.cpBodySetVelocity(toy, (0.0, 0.0))
        cp.cpBodySetAngularVelocity(toy, 0.0)
        cp.cpBodySetPosition(rake, tuple(pose0[:2].tolist()))
        cp.cpBodySetAngle(rake, float(pose0[2]))
        cp.cpBodySetVelocity(rake, (0.0, 0.0))
        cp.cpBodySetAngularVelocity(rake, 0.0)
        cp.cpSegmentShapeSetEndpoints(self.handle._shape, (0.0, 0.0), (0.0, 0.0))
        cp.cpShapeSetFilter(self.head._shape, _COLLIDES)
        cp.cpShapeSetFilter(self.handle._shape, _COLLIDES)
        slide = pymunk.PivotJoint(self.table, self.toy, (0, 0), (0, 0))
        spin = pymunk.GearJoint(self.table, self.toy, 0.0, 1.0)
        for joint, force in zip((slide, spin), self.friction_forces):
            cp.cpConstraintSetMaxBias(joint._constraint, 0.0)
            cp.cpConstraintSetMaxForce(joint._constraint, force)
        self.joints = (slide, spin)  # the scene's own parts; the bodies and shapes are the thread's
        cp.cpSpaceAddBody(space, toy)
        cp.cpSpaceAddBody(space, rake)
        cp.cpSpaceAddShape(space, self.disc._shape)  # shapes numbered 0, 1, 2, as in a new space
        cp.cpSpaceAddConstraint(space, slide._constraint)
        cp.cpSpaceAddConstraint(space, spin._constraint)
        cp.cpSpaceAddShape(space, self.head._shape)
        cp.cpSpaceAddShape(space, self.handle._shape)
        self.contacts[0] = 0


def _touch_margins(pose: np.ndarray, reach: np.ndarray, toy_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """How near the toy's centre the head bar's and the low handle's centre lines must
    start each step (B, T) -> (B, T-1) to possibly touch the toy during it: the most
    any point of the part moves in the step, plus both radii."""
    arm = np.maximum(RAKE.head_width / 2, np.maximum(reach[:, 1:], reach[:, :-1]))
    travel = np.hypot(pose[:, 1:, 0] - pose[:, :-1, 0], pose[:, 1:, 1] - pose[:, :-1, 1])
    travel = travel + np.abs(np.diff(pose[..., 2], axis=1)) * arm + np.abs(np.diff(reach, axis=1)) + toy_radius + _CONTACT_SLACK
    return travel + RAKE.head_radius, travel + RAKE.handle_radius


def _touches(start, end, low, reach, substeps, point, toy_radius: float) -> np.ndarray:
    """Whether a colliding part of the rake touches the toy resting at ``point`` (m, 2) in each
    of m control steps: the rake from pose ``start`` to ``end`` (m, 3), the head bar colliding
    where ``low``, the handle's low stretch ``reach`` long, in ``substeps`` (m,) sub-steps.
    Chipmunk looks for contacts at each sub-step's pose (the kinematic rake moves linearly
    from one control pose to the next), and a contact starts where a part's centre line is
    nearer the toy's centre than the two radii; :data:`_CONTACT_SLACK` keeps the test on
    the safe side of rounding."""
    if len(start) == 0:
        return np.zeros(0, dtype=bool)
    # Every sub-step pose of every step in one flat block: step r's k_r + 1 poses in a row.
    counts = substeps.astype(np.int64) + 1
    row = np.repeat(np.arange(len(start)), counts)
    first = np.cumsum(counts) - counts
    fraction = (np.arange(len(row)) - first[row]) / substeps[row]  # 0, 1/k, ..., 1
    a = start[row]
    poses = a + (end[row] - a) * fraction[:, None]
    bar, stick = part_distances(poses, reach[row], point[row])
    hit = (bar < toy_radius + RAKE.head_radius + _CONTACT_SLACK) & low[row]
    hit |= (stick < toy_radius + RAKE.handle_radius + _CONTACT_SLACK) & (reach[row] > 0)
    return np.logical_or.reduceat(hit, first)


def _near_steps(pose, low, reach, point, bar_margin, handle_margin, cos_sin=None) -> np.ndarray:
    """Whether a colliding part of the rake at ``pose`` (..., 3) is within its margin of ``point``."""
    bar, stick = part_distances(pose, reach, point, cos_sin)
    return ((bar < bar_margin) & low) | ((stick < handle_margin) & (reach > 0))


def _near(pose, cos, sin, low, reach, u, v, bar_margin, handle_margin) -> bool:
    """:func:`_near_steps` for one step in plain floats, ``cos`` and ``sin`` of the pose's angle given."""
    half = RAKE.head_width / 2
    ru, rv = u - pose[0], v - pose[1]
    if low:
        across = min(max(-sin * ru + cos * rv, -half), half)
        if math.hypot(ru + across * sin, rv - across * cos) < bar_margin:
            return True
    if reach > 0:
        along = min(max(cos * ru + sin * rv, -reach), 0.0)
        return math.hypot(ru - along * cos, rv - along * sin) < handle_margin
    return False
