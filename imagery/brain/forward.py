"""The forward model a planner imagines with (docs/model.md, "C3": performing a movement in mind).

:class:`ForwardModel` is the interface the planning child
(:class:`~imagery.sequencing.PlanningChild`) needs; C3's
:class:`~imagery.brain.som.ImagerySOM` implements it, and any other module with
these two methods (an MLP, a physics oracle) can stand in for it.  A model may also
have ``recall(before, action) -> (imagined, distance)``, both from one computation:
the planner then calls it instead of the two (C3 has it).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class ForwardModel(Protocol):
    def imagine(self, before: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The situation (B, n_pc) predicted after doing ``action`` (B,) in ``before`` (B, n_pc)."""

    def match_distance(self, before: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(B,) how far the cue (before, action) is from what the model learnt from: near 0 for a
        known pair, large for an unfamiliar one (whose imagined outcome is then not to be trusted)."""
