"""An oracle for the tests: the head bar's distance to a point, written apart from the model's
own geometry (``imagery.world.frames``), so that a test of the physics does not measure its
result with the code it checks."""

from __future__ import annotations

import torch

from imagery.body import RAKE


def bar_distance(pose: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """Distance from ``point`` (2,) to the head bar's axis segment, per planar pose (..., 3)."""
    pose, point = pose.double(), point.double()
    angle = pose[..., 2]
    across = torch.stack([-torch.sin(angle), torch.cos(angle)], -1)  # the bar lies across the handle
    rel = point - pose[..., :2]
    s = (rel * across).sum(-1).clamp(-RAKE.head_width / 2, RAKE.head_width / 2)
    return (rel - s[..., None] * across).norm(dim=-1)
