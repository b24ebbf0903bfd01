"""A thread's world: the toy and the rake as pymunk bodies, the space their scenes run in.

Bodies
    The toy is a dynamic disc held by top-down Coulomb friction (a pivot and a gear
    joint to the table with bounded force, the classic top-down friction of
    Chipmunk), so it stops soon after the rake stops.  The rake is a kinematic body
    with two segments: the head bar and the handle's low stretch (its length is set
    at every step by whoever steps the scene, :mod:`~imagery.world.stepping`); a
    part raised above the toy is filtered out of collisions (:data:`PASSES_OVER`).
A new world per scene
    Each scene starts from a state equal to a new world's (:meth:`World.reset`), so
    its outcome does not depend on the scenes the thread simulated before it.  One
    :class:`World` per thread is reused by every scene: building one costs more than
    most scenes' physics.
Collision callbacks
    The rake-toy contacts are counted by two Python callbacks (pymunk's, called by
    chipmunk during a step of the reference loop; the compiled loop counts them with C
    functions of its own in their place, given back when its batch ends).  cffi would
    print an exception raised in one and carry on, so they catch it (a KeyboardInterrupt,
    a signal handler's exception): the scene stops after that control step, and the
    rollout raises it (:meth:`World.failed`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np
import pymunk
import pymunk._chipmunk_cffi as _chipmunk

from ..body import RAKE
from .frames import TableConfig

__all__ = ["World", "COLLIDES", "COLLISION_TYPES", "PASSES_OVER"]

_TOY, _RAKE = 1, 2  # pymunk collision types
#: The toy's and the rake's collision types, whose handler counts their contacts.
COLLISION_TYPES = (_TOY, _RAKE)
#: The rake's shape filters: a part that collides with the toy, and a part raised above it.
COLLIDES, PASSES_OVER = pymunk.ShapeFilter(), pymunk.ShapeFilter(mask=0)
_GRAVITY = 9.81


def _guarded(callback: Callable[..., None]) -> Callable[..., None]:
    """A collision callback of :class:`World` that keeps what it raises for the rollout to raise
    (:meth:`World.failed`): it runs inside chipmunk's step, where cffi would print the exception
    and go on.  Anything: an asynchronous KeyboardInterrupt or a signal handler's exception can
    come at any line."""

    @functools.wraps(callback)
    def guarded(world: World, *args: Any) -> None:
        try:
            callback(world, *args)
        except BaseException as error:
            world.failed(error)

    return guarded


class World:
    """The toy (a disc held by two friction joints) and the rake (a kinematic body with two
    segments: the head bar and the handle's low stretch), and the space their scenes run in."""

    def __init__(self, config: TableConfig) -> None:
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
        self.joints: tuple[pymunk.Constraint, ...] = ()  # the current scene's friction joints
        #: [open rake-toy contacts, a contact began, a callback failed]: the callbacks fire
        #: only when a contact starts or ends; an array, so that the compiled loop reads it too.
        self.contacts = np.zeros(3, dtype=np.int64)
        #: The exception a collision callback raised, until the rollout raises it (:meth:`raise_failure`).
        self.failure: BaseException | None = None
        normal = c.table_friction * c.toy_mass * _GRAVITY
        #: The friction joints' maximum force (sliding) and torque (spinning).
        self.friction_forces = (normal, normal * c.toy_radius)
        #: This world's chipmunk objects by name (pointers of pymunk's cffi layer), which
        #: the compiled loop is given the addresses of.
        self.objects: dict[str, Any] = {
            "space": self.space._space, "table": self.table._body, "toy": self.toy._body, "disc": self.disc._shape,
            "rake": self.rake._body, "head": self.head._shape, "handle": self.handle._shape,
        }

    def stepper(self) -> tuple[Callable[[Any, float], None], Any]:
        """chipmunk's own step and this world's space: ``step(space, dt)`` advances the scene by
        ``dt`` seconds without pymunk's Python overhead, as the reference loop steps it (and as
        ``imagery bench`` times chipmunk)."""
        return _chipmunk.lib.cpSpaceStep, self.space._space

    @_guarded
    def _begin(self, _arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: Any) -> None:
        self.contacts[0] += 1
        self.contacts[1] = 1

    @_guarded
    def _separate(self, _arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: Any) -> None:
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
        assert error is not None  # set with contacts[2] by failed()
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
        """The space emptied and refilled as a new world at a scene's start: the toy held by
        table friction at ``toy0`` (2,), the rake's head bar and handle at ``pose0`` (3,).
        Nothing of an earlier scene remains, so a scene's outcome does not depend on what the
        thread simulated before (tests/test_stepping.py checks it against new worlds).

        - The bodies are made new where they are, by ``cpBodyInit``, which is what
          ``cpBodyNew`` (so ``pymunk.Body``) does to new memory; then typed and given back
          pymunk's handle, as pymunk does.  Setting their positions and velocities is not
          enough: chipmunk keeps a body's bias velocities (its push out of an overlap,
          applied at the next step), which made a scene that followed one ending in
          contact come out otherwise.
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
        cp.cpShapeSetFilter(self.head._shape, COLLIDES)
        cp.cpShapeSetFilter(self.handle._shape, COLLIDES)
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
