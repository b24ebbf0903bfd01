"""The rake's sweep over each control step: how finely it is stepped, and where it can touch the toy.

Sub-steps
    Chosen per control step so that no point of the rake travels more than
    :attr:`TableConfig.max_travel_fraction` of the thinnest colliding part per
    sub-step (:func:`substeps`): the rake cannot tunnel through the toy.
Which steps can touch the resting toy
    A step in which no colliding part of the rake can reach the resting toy changes
    nothing and is not simulated, and a scene in which the rake never touches it is
    not built at all.  :func:`touch_margins` bounds how near a part must start a step
    to possibly touch the toy during it, :func:`near_steps` (and :func:`near`, for one
    step in plain floats) applies that bound, and :func:`touches` tests the step's
    sub-step poses exactly as chipmunk will meet them.  These are the specification of
    the same tests in the compiled loop (``_stepping.c``).
"""

from __future__ import annotations

import math

import numpy as np

from ..body import RAKE
from .frames import TableConfig, part_distances

__all__ = ["CONTACT_SLACK", "substeps", "substep_bounds", "touch_margins", "touches", "near_steps", "near"]

#: Added to the touching distance of a part (m): the travel bound and the rounding of
#: the distances must never let a step that touches the toy be skipped.  Any small
#: positive value gives the same outcomes (a skipped step is one that changes nothing).
CONTACT_SLACK = 1e-4


def _longest_arm(reach: np.ndarray) -> np.ndarray:
    """The longest arm of the rake about its pose in each step (B, T) -> (B, T-1): the head
    bar's half or the handle's low stretch (the pose is the head bar's centre)."""
    return np.maximum(RAKE.head_width / 2, np.maximum(reach[:, 1:], reach[:, :-1]))


def substep_bounds(config: TableConfig, dt: float) -> tuple[float, int]:
    """The most a point of the rake may travel in a sub-step (m), and the fewest sub-steps of a control step of ``dt`` s."""
    thinnest = min(RAKE.head_radius, RAKE.handle_radius)
    return config.max_travel_fraction * thinnest, math.ceil(dt / config.max_substep - 1e-9)


def substeps(config: TableConfig, pose: np.ndarray, reach: np.ndarray, dt: float) -> np.ndarray:
    """Physics sub-steps per scene and control step (B, T-1) of planar poses ``pose`` (B, T, 3), angle
    unwrapped, with the handle's low stretch ``reach`` (B, T): no point of the rake jumps over the toy."""
    delta = np.diff(pose, axis=1)
    turn = np.abs(delta[..., 2])  # the angle is unwrapped: no step turns by more than pi
    # The pose is the head bar's centre: the bar's ends and the handle's low end move most.
    travel = np.hypot(delta[..., 0], delta[..., 1]) + turn * _longest_arm(reach) + np.abs(np.diff(reach, axis=1))
    unit, by_time = substep_bounds(config, dt)
    return np.maximum(np.ceil(travel / unit), by_time).astype(np.int64)


def touch_margins(pose: np.ndarray, reach: np.ndarray, toy_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """How near the toy's centre the head bar's and the low handle's centre lines must
    start each step (B, T) -> (B, T-1) to possibly touch the toy during it: the most
    any point of the part moves in the step, plus both radii."""
    travel = np.hypot(pose[:, 1:, 0] - pose[:, :-1, 0], pose[:, 1:, 1] - pose[:, :-1, 1])
    travel = travel + np.abs(np.diff(pose[..., 2], axis=1)) * _longest_arm(reach) + np.abs(np.diff(reach, axis=1)) + toy_radius + CONTACT_SLACK
    return travel + RAKE.head_radius, travel + RAKE.handle_radius


def touches(
    start: np.ndarray, end: np.ndarray, low: np.ndarray, reach: np.ndarray, substeps: np.ndarray, point: np.ndarray, toy_radius: float
) -> np.ndarray:
    """Whether a colliding part of the rake touches the toy resting at ``point`` (m, 2) in each
    of m control steps: the rake from pose ``start`` to ``end`` (m, 3), the head bar colliding
    where ``low``, the handle's low stretch ``reach`` long, in ``substeps`` (m,) sub-steps.
    Chipmunk looks for contacts at each sub-step's pose (the kinematic rake moves linearly
    from one control pose to the next), and a contact starts where a part's centre line is
    nearer the toy's centre than the two radii; :data:`CONTACT_SLACK` keeps the test on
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
    hit = (bar < toy_radius + RAKE.head_radius + CONTACT_SLACK) & low[row]
    hit |= (stick < toy_radius + RAKE.handle_radius + CONTACT_SLACK) & (reach[row] > 0)
    return np.logical_or.reduceat(hit, first)


def near_steps(
    pose: np.ndarray, low: np.ndarray, reach: np.ndarray, point: np.ndarray, bar_margin: np.ndarray, handle_margin: np.ndarray,
    cos_sin: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Whether a colliding part of the rake at ``pose`` (..., 3) is within its margin
    (:func:`touch_margins`) of ``point`` (``cos_sin``: of the pose's angle, where known)."""
    bar, stick = part_distances(pose, reach, point, cos_sin)
    return ((bar < bar_margin) & low) | ((stick < handle_margin) & (reach > 0))


def near(
    pose: list[float], cos: float, sin: float, low: bool, reach: float, u: float, v: float, bar_margin: float, handle_margin: float
) -> bool:
    """:func:`near_steps` for one step in plain floats, ``cos`` and ``sin`` of the pose's angle given."""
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
