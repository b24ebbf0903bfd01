"""The four tool-use situations: where each initial posture puts the rake, and the inverse
kinematics that finds its joint configuration."""

from __future__ import annotations

import torch

from ..body import RAKE, Arm
from .frames import TableConfig, table_direction, to_table

__all__ = ["POSTURES", "POSTURE_TARGETS", "POSTURE_HEAD_HEIGHT", "place_rake", "solve_postures"]

#: Where each initial posture puts the centre of the rake head (u, v) on the table, with
#: the toy at its start (0.43, -0.10), radius 0.03, and the head bar 0.20 wide, lying
#: across the forward direction just above the table.  The handle lies low for its
#: first 10-13 cm from the head and collides, so no posture puts it through the toy:
#:
#: - 1 tool behind toy: the head beyond the toy, the handle 1.2 cm to the toy's right:
#:   the toy sits in the pocket between handle and head (pulling drags it in);
#: - 2 tool behind toy, the handle 6 cm further right (the toy near the head's left end);
#: - 3 tool behind toy, the handle on the toy's left (the toy in the other pocket);
#: - 4 tool far from toy: the IK gets the head's centre to (0.454, -0.358), its left end
#:   12 cm to the right of the toy, as far right as the arm reaches; pulling misses, and
#:   the gap is wide enough that no single movement solves it (docs/choices.md, "Postures").
POSTURE_TARGETS = {
    1: (0.48, -0.15),
    2: (0.48, -0.20),
    3: (0.48, -0.05),
    4: (0.48, -0.38),
}
POSTURE_HEAD_HEIGHT = 0.012
_POSTURE_CLEARANCE = 0.002

#: Joint configurations (radians, JOINT_NAMES order) solved by :func:`solve_postures`
#: from the official kinematics; a test checks they still put the head on its target.
POSTURES: dict[int, tuple[float, ...]] = {
    1: (-0.44803, 0.52741, 0.86949, 0.70884, 0.71271, -0.36082, -0.08877),
    2: (-0.44677, 0.64332, 0.82091, 0.66733, 0.639, -0.30717, -0.20786),
    3: (-0.52842, 0.26942, 0.93308, 0.70086, 0.87878, -0.32495, 0.10125),
    4: (-0.61679, 0.8774, 0.82745, 0.4369, 0.5825, -0.04597, -0.27506),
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
    Minimises the head-centre error while keeping the head bar level, clear of
    the table and across the forward direction, the handle pointing forward and
    the hand above the table, with a weak pull towards ``anchor`` (N, 7) when given; gradient descent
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
        handle = table_direction(frame[..., :3, 0])
        across = table_direction(frame[..., :3, 2])
        hand = to_table(arm.forward_kinematics(q, link="r_hand")[..., :3, 3], config)
        bar_lowest = centre[..., 2] - RAKE.head_width / 2 * across[..., 2].abs() - RAKE.head_radius
        error = (
            (centre[..., :2] - goal).pow(2).sum(-1)
            + (centre[..., 2] - height).pow(2)
            + 0.01 * (across[..., 0].pow(2) + across[..., 2].pow(2))
            + 0.002 * handle[..., 1].pow(2)
            + torch.relu(0.04 - hand[..., 2]).pow(2)
            # Both ends of the bar clear the solid table (2 mm), whatever the arm's twist.
            + 10.0 * torch.relu(_POSTURE_CLEARANCE - bar_lowest).pow(2)
        )
        if anchor is not None:
            error = error + anchor_weight * (q - anchor.double()[:, None, :]).pow(2).sum(-1)
        optimiser.zero_grad()
        error.sum().backward()
        optimiser.step()
    best = error.argmin(dim=1)
    return q.detach()[torch.arange(q.shape[0]), best]


def solve_postures(arm: Arm | None = None, config: TableConfig = TableConfig(), seed: int = 0, anchor_weight: float = 1e-3) -> dict[int, tuple[float, ...]]:
    """The joint configurations of :data:`POSTURES`, from :data:`POSTURE_TARGETS` by :func:`place_rake`.

    Posture 1 from 64 random starts; 2, 3 and 4 from posture 1 and 63 random
    starts each, with a weak pull towards posture 1.  Regenerate with
    ``python -c "from imagery.world import solve_postures; print(solve_postures())"``.
    """
    arm = arm if arm is not None else Arm()
    generator = torch.Generator().manual_seed(seed)
    targets = torch.tensor([POSTURE_TARGETS[k] for k in sorted(POSTURE_TARGETS)], dtype=torch.float64)
    q1 = place_rake(targets[:1], arm.random_configurations(64, generator)[None], arm, config)
    starts = torch.cat([q1[:, None].expand(3, 1, 7), arm.random_configurations(3 * 63, generator).view(3, 63, 7)], dim=1)
    rest = place_rake(targets[1:], starts, arm, config, anchor=q1.expand(3, 7), anchor_weight=anchor_weight)
    solutions = torch.cat([q1, rest])
    return {k: tuple(round(float(x), 5) for x in solutions[k - 1]) for k in sorted(POSTURE_TARGETS)}
