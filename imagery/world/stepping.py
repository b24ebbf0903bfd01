"""Stepping a batch's scenes: the reference loop in numpy and Python, and the compiled one.

Stepping
    Each sample of a batch is its own scene, integrated on its own in the thread's
    :class:`~imagery.world.scene.World`, reset to a new world's state at its start.
    A simulated control step places the rake where forward kinematics puts it and
    drives it by velocity to its next pose (teleporting a kinematic body barely
    pushes anything), in the sub-steps :func:`~imagery.world.sweep.substeps` counts;
    steps in which the rake cannot reach the resting toy change nothing and are not
    simulated, and a scene in which it never touches the toy is not built at all
    (:mod:`~imagery.world.sweep`).
Holding
    Where a rollout asks for it (:class:`~imagery.world.frames.Hold`: the playground's stop
    after an interaction event), a scene's rake is held still from the step the rule decides
    on, within the one pass: the scene's later steps become that step's.
Compiled
    Around chipmunk, the tests of which steps and scenes can touch the toy, setting
    up each scene and the stepping loop are compiled (``_stepping.c``, built by
    ``pip install`` where there is a C compiler); :func:`simulate_reference`, in numpy
    and Python, is their specification and runs where they were not built
    (:data:`COMPILED`).  A loop that was built but cannot be used (it does not import,
    or declares chipmunk unlike this pymunk) is reported by a :class:`RuntimeWarning`.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from dataclasses import dataclass, fields
from types import ModuleType
from typing import Any

import numpy as np
import pymunk._chipmunk_cffi as _chipmunk

from ..body import RAKE
from ..environment import NOT_BUILT, physics_choice
from .frames import HOLD_ANGLE_SLACK, HOLD_SLACK, Hold, TableConfig
from .scene import COLLIDES, COLLISION_TYPES, PASSES_OVER, World
from .sweep import CONTACT_SLACK, near, near_steps, substep_bounds, substeps, touch_margins, touches

try:
    from . import _stepping  # type: ignore[attr-defined]  # a C extension, without stubs

    _IMPORT_ERROR = None
except ImportError as error:  # installed without a C compiler (see setup.py), or built for another Python
    _stepping, _IMPORT_ERROR = None, error

__all__ = ["COMPILED", "simulate", "simulate_reference"]

_WINDOW = 32  # control steps converted to Python numbers at a time while the rake is near
_FIRST = 8  # a scene's near steps tested first for whether its rake touches the toy at all


def _compiled_loop() -> ModuleType | None:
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
            **{f"cpCollisionHandler.{f}": ffi.offsetof("cpCollisionHandler", f) for f in ("beginFunc", "separateFunc", "userData")},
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
#: reference in numpy and Python, :func:`simulate_reference` (where the loop was not
#: built, or with ``IMAGERY_PHYSICS=reference`` in the environment).  The same chipmunk calls
#: with the same arithmetic; only the distances that decide which steps can touch the toy may
#: differ in their last bit (the C library's hypot against Python's), and those are compared
#: with margins that hold 0.1 mm of slack.  Bit for bit the same in every comparison made
#: (tests/test_stepping.py; stage A of 58 infants; the default experiment's outputs).
COMPILED = _LOOP is not None


def simulate(
    world: World, config: TableConfig, pose: np.ndarray, low: np.ndarray, reach: np.ndarray, cos: np.ndarray, sin: np.ndarray,
    toy0: np.ndarray, dt: float, toy_out: np.ndarray, contact_out: np.ndarray, simulated_out: np.ndarray,
    hold: Hold | None = None, held_out: np.ndarray | None = None,
) -> None:
    """The physics of a batch in the thread's ``world``: by the compiled loop where it runs
    (:data:`COMPILED`), else by :func:`simulate_reference`, which says what the arguments are."""
    stepper = simulate_reference if _LOOP is None else _simulate_compiled
    if held_out is None:
        held_out = np.full(len(pose), -1, dtype=np.int64)
    stepper(world, config, pose, low, reach, cos, sin, toy0, dt, toy_out, contact_out, simulated_out, hold, held_out)


def simulate_reference(
    world: World, config: TableConfig, pose: np.ndarray, low: np.ndarray, reach: np.ndarray, cos: np.ndarray, sin: np.ndarray,
    toy0: np.ndarray, dt: float, toy_out: np.ndarray, contact_out: np.ndarray, simulated_out: np.ndarray,
    hold: Hold | None = None, held_out: np.ndarray | None = None,
) -> None:
    """The physics of a batch: its scenes' toy paths, contacts and sub-steps into the outputs
    (B, T, ...), which hold the resting toy, no contact and no sub-steps.

    The reference: numpy and Python; the compiled loop does the same.  The arrays are
    those of :meth:`imagery.world.Table.rollout`: the rake's planar pose (B, T, 3), angle
    unwrapped, and its cosine and sine (B, T), where the head bar collides (B, T), the
    handle's low stretch (B, T), the toys' starts ``toy0`` (B, 2); ``dt``: the control step (s).
    ``hold``: where given, a scene's rake is held still from the step :class:`Hold` decides; its
    rows of ``pose``, ``low``, ``reach``, ``cos`` and ``sin`` are overwritten from there on with
    that step's, and ``held_out`` (B,) gets the step (-1 where none).
    """
    counts = substeps(config, pose, reach, dt)
    margins = touch_margins(pose, reach, config.toy_radius)
    # Scenes in which the rake never touches the resting toy need no physics at all: the
    # toy stays where it is.  (Tested at every sub-step pose of the steps it comes near in.)
    close = near_steps(pose[:, :-1], low[:, :-1], reach[:, :-1], toy0[:, None], *margins, (cos[:, :-1], sin[:, :-1]))
    touched = np.zeros(len(pose), dtype=bool)
    order = np.cumsum(close, axis=1) * close  # 1, 2, ... along each scene's near steps
    # A rake that touches mostly does so soon after it comes near: its first few
    # near steps are tested first, the others only in the scenes still undecided.
    for chosen in (order > 0) & (order <= _FIRST), order > _FIRST:
        which, when = (chosen & ~touched[:, None]).nonzero()
        hit = touches(pose[which, when], pose[which, when + 1], low[which, when], reach[which, when], counts[which, when], toy0[which], config.toy_radius)
        touched[which[hit]] = True
    scene = _SceneData(pose, low, reach, counts, *margins, np.diff(pose, axis=1) / dt, cos, sin)
    for b in np.flatnonzero(touched):
        row = scene.row(b)
        world.reset(row.pose[0], toy0[b])
        rule = None if hold is None else _RowHold(hold, config, dt, row)
        _simulate_scene(world, row, close[b], toy0[b], dt, toy_out[b], contact_out[b], simulated_out[b], rule)
        if rule is not None and rule.step >= 0 and held_out is not None:
            held_out[b] = rule.step


#: The addresses of chipmunk's functions the compiled loop calls, by name (pymunk's cffi layer).
_FUNCTIONS = {} if _LOOP is None else {
    f: int(_chipmunk.ffi.cast("uintptr_t", _chipmunk.ffi.addressof(_chipmunk.lib, f))) for f in _LOOP.FUNCTIONS
}


def _loop_arguments(world: World) -> dict[str, Any]:
    """The compiled loop's arguments that describe ``world``, by name (``_stepping.simulate``)."""
    assert _LOOP is not None
    objects = {name: int(_chipmunk.ffi.cast("uintptr_t", world.objects[name])) for name in _LOOP.OBJECTS}
    return {
        "addresses": _FUNCTIONS | objects, "collision_types": COLLISION_TYPES,
        "collides": tuple(COLLIDES), "passes_over": tuple(PASSES_OVER), "contacts": world.contacts,
        "slide_force": world.friction_forces[0], "spin_force": world.friction_forces[1],
        "toy_mass": world.toy_inertia[0], "toy_moment": world.toy_inertia[1],
    }


def _simulate_compiled(
    world: World, config: TableConfig, pose: np.ndarray, low: np.ndarray, reach: np.ndarray, cos: np.ndarray, sin: np.ndarray,
    toy0: np.ndarray, dt: float, toy_out: np.ndarray, contact_out: np.ndarray, simulated_out: np.ndarray,
    hold: Hold | None = None, held_out: np.ndarray | None = None,
) -> None:
    """:func:`simulate_reference` by the compiled loop (``_stepping.c``; :data:`COMPILED`
    says how the two compare), which calls chipmunk through pymunk's private cffi layer
    (pinned by pymunk>=7,<8; checked by :func:`_compiled_loop` and tests/test_stepping.py)."""
    assert _LOOP is not None
    world.clear()  # the compiled loop builds its scenes in an empty space, and leaves it empty
    unit, by_time = substep_bounds(config, dt)
    rule = (0.0, 0.0, 0.0, 0.0, 0.0) if hold is None else (hold.distance, hold.carry_on, hold.half_angle, HOLD_SLACK, HOLD_ANGLE_SLACK)
    _LOOP.simulate(
        **_loop_arguments(world), half_width=RAKE.head_width / 2, toy_radius=config.toy_radius, head_radius=RAKE.head_radius,
        handle_radius=RAKE.handle_radius, slack=CONTACT_SLACK, travel_unit=unit, by_time=by_time, dt=dt, hold=rule,
        toy0=toy0, pose=pose, low=low, reach=reach, cos=cos, sin=sin, toy_out=toy_out, contact_out=contact_out, simulated_out=simulated_out,
        held_out=np.full(len(pose), -1, dtype=np.int64) if held_out is None else held_out,
    )
    world.raise_failure()


@dataclass
class _SceneData:
    """What the stepping loop reads of a batch's scenes (leading shape (B, T) or, for one row, (T,))."""

    pose: np.ndarray  # (B, T, 3) the rake's planar pose, angle unwrapped
    low: np.ndarray  # (B, T) the head bar collides
    reach: np.ndarray  # (B, T) the handle's low stretch
    substeps: np.ndarray  # (B, T-1)
    bar_margin: np.ndarray  # (B, T-1) :func:`~imagery.world.sweep.touch_margins`
    handle_margin: np.ndarray
    velocity: np.ndarray  # (B, T-1, 3) per control step
    cos: np.ndarray  # (B, T) of the pose's angle
    sin: np.ndarray

    def row(self, b: int | np.integer) -> _SceneData:
        """Scene ``b``'s arrays."""
        return _SceneData(*(getattr(self, f.name)[b] for f in fields(self)))


def _numbers(scene: _SceneData, t: int) -> tuple[list, ...]:
    """What the stepping loop reads of steps ``t`` to ``t + _WINDOW`` of a scene, as plain Python
    numbers (numpy scalars cost more than the physics): poses, lows, reaches, sub-steps, the
    two touch margins, places, angles, velocities, spins, cosines and sines."""
    end = t + _WINDOW + 1
    return (scene.pose[t:end].tolist(), scene.low[t:end].tolist(), scene.reach[t:end].tolist(), scene.substeps[t:end].tolist(),
            scene.bar_margin[t:end].tolist(), scene.handle_margin[t:end].tolist(), scene.pose[t:end, :2].tolist(),
            scene.pose[t:end, 2].tolist(), scene.velocity[t:end, :2].tolist(), scene.velocity[t:end, 2].tolist(),
            scene.cos[t:end].tolist(), scene.sin[t:end].tolist())


class _RowHold:
    """A scene's :class:`Hold` as the reference loop applies it: decided once, at the first
    touched step whose displacement comes within :data:`HOLD_SLACK` of the distance."""

    def __init__(self, hold: Hold, config: TableConfig, dt: float, scene: _SceneData) -> None:
        self.hold, self.config, self.dt, self.scene = hold, config, dt, scene
        self.open, self.touched, self.step = True, False, -1

    def after(self, t: int, contact: bool, u: float, v: float, u0: float, v0: float) -> bool:
        """After the control step ending at ``t`` (the toy at ``(u, v)``, from ``(u0, v0)``): whether
        the rake is held from ``t`` on (the scene's arrays then say so from ``t + 1`` on)."""
        self.touched = self.touched or contact
        if not (self.open and self.touched):
            return False
        if not self.hold.decides(u - u0, v - v0):
            return False
        self.open = False
        if not self.hold.holds(u - u0, v - v0):
            return False
        self.step = t
        sc = self.scene
        for array in (sc.pose, sc.low, sc.reach, sc.cos, sc.sin):
            array[t + 1 :] = array[t]
        # What the loop reads of each step, anew from the held poses on.
        counts = substeps(self.config, sc.pose[None], sc.reach[None], self.dt)[0]
        margins = touch_margins(sc.pose[None], sc.reach[None], self.config.toy_radius)
        sc.substeps[t:] = counts[t:]
        sc.bar_margin[t:], sc.handle_margin[t:] = margins[0][0, t:], margins[1][0, t:]
        sc.velocity[t:] = 0.0
        return True


def _simulate_scene(
    world: World, scene: _SceneData, near_now: np.ndarray, toy0: np.ndarray, dt: float,
    toy_out: np.ndarray, contact_out: np.ndarray, simulated_out: np.ndarray, hold: _RowHold | None = None,
) -> None:
    """One scene in ``world``, reset to its start, stepped only where something can happen
    (``near_now`` (T-1,): the steps in which the rake can touch the toy resting at ``toy0``).

    A simulated control step places the rake where forward kinematics puts it
    and drives it by velocity to its next pose (the reference for the compiled loop,
    ``_stepping.c``: :data:`COMPILED`).  While the toy rests, a step in
    which no colliding part of the rake can touch it (:func:`~imagery.world.sweep.touch_margins`)
    changes nothing and is not simulated: the vectorised test finds the next
    step that can.  (The near steps before the first contact are simulated too:
    chipmunk pairs the shapes as their bounding boxes meet, and the order of the
    pairs, so of simultaneous contacts, depends on when that was.)  Every scene
    is integrated on its own, from a new world's state (:meth:`World.reset`), so a
    sample's outcome does not depend on its batch, nor on what the thread simulated before.
    ``hold``: where the rake is held still from (the scene's arrays are rewritten from there).
    """
    pose, low, reach, substeps = scene.pose, scene.low, scene.reach, scene.substeps
    steps = pose.shape[0]
    contacts = world.contacts  # [open rake-toy contacts, a contact began, a callback failed]
    # The stepping loop calls chipmunk through pymunk's cffi layer (``pymunk._chipmunk_cffi.lib``,
    # private, pinned by pymunk>=7,<8, tested by tests/test_world.py::test_skipped_steps_and_chipmunk_layer_change_nothing):
    # the same calls pymunk's setters and ``Space.step`` make, without their Python
    # overhead, which cost more than the physics.  The rake's parts are updated only
    # when what they are given changes (chipmunk's setters are idempotent).
    cp = _chipmunk.lib
    step, space_p = world.stepper()
    rake_p, toy_p, head_p, handle_p = world.rake._body, world.toy._body, world.head._shape, world.handle._shape
    set_position, set_angle = cp.cpBodySetPosition, cp.cpBodySetAngle
    set_velocity, set_spin = cp.cpBodySetVelocity, cp.cpBodySetAngularVelocity
    toy_position, toy_spin = cp.cpBodyGetPosition, cp.cpBodyGetAngularVelocity
    head_low = handle_low = None
    handle_reach = 0.0  # the handle is built with no length
    here = near_for = np.asarray(toy0, dtype=np.float64)
    here_start = (float(here[0]), float(here[1]))
    # ``near_now`` holds from step ``since`` on for the toy resting at ``near_for``; toy_out already
    # holds the resting toy up to the first step simulated.
    t = first = int(near_now.argmax())
    since, last = 0, steps - 1
    while t < last:
        if t > first:  # after a simulated stretch: where can the rake touch the toy next?
            if not np.array_equal(here, near_for):  # it moved: the near steps anew
                near_now = near_steps(pose[t:-1], low[t:-1], reach[t:-1], here, scene.bar_margin[t:], scene.handle_margin[t:], (scene.cos[t:-1], scene.sin[t:-1]))
                since, near_for = t, here
            ahead = np.flatnonzero(near_now[t - since :])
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
                poses, lows, reaches, counts, bars, handles, places, angles, moves, spins, cos, sin = _numbers(scene, t)
            if lows[i] != head_low:
                head_low = lows[i]
                cp.cpShapeSetFilter(head_p, COLLIDES if head_low else PASSES_OVER)
            if reaches[i] != handle_reach:
                handle_reach = reaches[i]
                cp.cpSegmentShapeSetEndpoints(handle_p, (-handle_reach, 0.0), (0.0, 0.0))
            if (handle_reach > 0) != handle_low:
                handle_low = handle_reach > 0
                cp.cpShapeSetFilter(handle_p, COLLIDES if handle_low else PASSES_OVER)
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
            if hold is not None and hold.after(t, touched[-1], u, v, here_start[0], here_start[1]):
                # Held from step t on: the window read anew from the step before (i + 1 is step t).
                window, i = t - 1, 0
                poses, lows, reaches, counts, bars, handles, places, angles, moves, spins, cos, sin = _numbers(scene, window)
            if contacts[0] == 0 and abs(toy_spin(toy_p)) < 1e-4:
                speed = cp.cpBodyGetVelocity(toy_p)
                if math.sqrt(speed.x**2 + speed.y**2) < 1e-6 and (
                    t >= last or not near(poses[i + 1], cos[i + 1], sin[i + 1], lows[i + 1], reaches[i + 1], u, v, bars[i + 1], handles[i + 1])
                ):
                    break
        toy_out[start + 1 : t + 1] = path
        contact_out[start + 1 : t + 1] = touched
        simulated_out[start + 1 : t + 1] = substeps[start:t]
        here = np.array(path[-1])
