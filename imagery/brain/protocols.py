"""What an infant asks of each of its maps: one :class:`~typing.Protocol` per role (docs/extending.md).

A map of one's own replaces C1-C4 (``Infant(22, 0, maps={"c4": MyQ})``) when it is an
``nn.Module`` (its learnt state is saved through ``state_dict``) with the methods of its
role's protocol.  The infant builds it as ``cls(n_pc, n_out, config)`` (C3 with the
infant's generator too): ``n_pc`` is the size of the PC layer, ``n_out`` the role's number
of output neurons and ``config`` the role's options from the infant's
:class:`~imagery.config.InfantConfig`:

- ``c1``, :class:`AffordanceModel`: ``cls(n_pc, 10, config.affordance)``; stage A teaches it, stage B reads it.
- ``c2``, :class:`GoalModel`: ``cls(n_pc, 6, config.goals)``; stage A teaches and reads it.
- ``c3``, :class:`ImageryModel`: ``cls(n_pc, 10, config.imagery, generator)``; stage A teaches it,
  the planning child imagines with it.
- ``c4``, :class:`QModel`: ``cls(n_pc, 10, config.q)``; stage B teaches and reads it.

Each protocol is a :class:`MapModule` (``state_dict``, ``load_state_dict``, from ``nn.Module``:
what the checkpoint keeps of the map).  The protocols are :func:`~typing.runtime_checkable`:
the infant refuses, when it is built, a map that lacks one of its role's methods.  They check
the methods' presence, not their signatures; a type checker (mypy) checks those.  Shapes: ``x``
is (n_pc,) or (B, n_pc), a ``unit``/``action`` an int or (B,) indices.  Maps learn by local
rules, not backprop: ``learn`` runs under ``torch.no_grad()`` in the shipped maps.
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol, runtime_checkable

import torch

from imagery.brain.forward import ForwardModel
from imagery.brain.hebbian import DeltaRuleConfig
from imagery.brain.qlearning import QConfig
from imagery.brain.som import SOMConfig

__all__ = ["MapModule", "DeltaRuleModel", "AffordanceModel", "GoalModel", "ImageryModel", "QModel"]


@runtime_checkable
class MapModule(Protocol):
    """What every map has from ``nn.Module``: its learnt state, saved and loaded with the infant
    (the tensors of ``state_dict`` are the checkpoint's ``c1.*`` to ``c4.*``)."""

    def state_dict(self) -> dict[str, Any]:
        """Its learnt state by name (buffers and parameters)."""

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True) -> Any:
        """Take back a ``state_dict``."""


@runtime_checkable
class DeltaRuleModel(MapModule, Protocol):
    """A map read and taught as C1 and C2 are: activations (..., n_out) of situations (..., n_pc),
    each output moved towards a target on a situation (shipped: :class:`~imagery.brain.hebbian.DeltaRuleMap`)."""

    def __init__(self, n_pc: int, n_out: int, config: DeltaRuleConfig) -> None:
        """``n_out`` outputs; ``config`` the role's (``InfantConfig.affordance`` or ``.goals``)."""

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` (``nn.Module`` provides it)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Activations (..., n_out) for situations (..., n_pc)."""

    def learn(self, x: torch.Tensor, unit: int | torch.Tensor, target: float | torch.Tensor, repeats: int = 1) -> torch.Tensor:
        """Move output ``unit`` towards ``target`` on ``x``, ``repeats`` times; returns the error
        before the last step."""


@runtime_checkable
class AffordanceModel(DeltaRuleModel, Protocol):
    """C1, PC -> PMC: ``n_out`` = 10, one per DMP; activation k is the expected success of DMP k
    from the situation seen, taught towards its success rate in [0, 1] (``config`` =
    ``InfantConfig.affordance``); stage B adds the activations to C4's Q-values (shipped:
    :class:`~imagery.brain.hebbian.AffordanceMap`)."""


@runtime_checkable
class GoalModel(DeltaRuleModel, Protocol):
    """C2, PC -> HIP: ``n_out`` = 6, one per event (:data:`imagery.events.EVENTS`); activation g
    says event g is known to be achievable from the situation seen, taught towards 1 on a
    success (``config`` = ``InfantConfig.goals``); stage A compares it with
    ``DevelopmentConfig.hip_threshold`` and stops learning an event known from everywhere
    (shipped: :class:`~imagery.brain.hebbian.GoalMap`)."""

    def fit(self, x: torch.Tensor, unit: int, target: torch.Tensor) -> None:
        """Make output ``unit`` hold ``target`` (K,) on the situations ``x`` (K, n_pc): how a
        skill's learning ends (with ``DevelopmentConfig.c2_learns = "outcomes"``, the four
        postures' views and the best rate its goal's skills reach from each)."""


@runtime_checkable
class ImageryModel(ForwardModel, MapModule, Protocol):
    """C3, the forward model of mental imagery: (situation before, action) -> situation after
    (shipped: :class:`~imagery.brain.som.ImagerySOM`).  It is a :class:`ForwardModel`
    (``imagine``, ``match_distance``) with ``recall`` and the rule stage A teaches it by.

    No ``forward``: C3 is read through :meth:`recall` (or ``imagine``); nor ``learn``: the
    infant teaches it only through :meth:`learn_outcomes` (the SOM's ``learn`` is its own)."""

    def __init__(self, n_pc: int, n_out: int, config: SOMConfig, generator: torch.Generator | None = None) -> None:
        """``n_out`` = 10 actions (DMPs); ``config`` = ``InfantConfig.imagery``; ``generator``: the
        infant's, for any random initial state (so that the same seed gives the same infant)."""

    def recall(self, before: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(imagine(before, action), match_distance(before, action))`` from one computation:
        the planning child calls it for each candidate it imagines."""

    def learn_outcomes(self, before: torch.Tensor, action: int, afters: torch.Tensor, repeats: int = 1) -> torch.Tensor:
        """Stage A's competence test: the outcomes ``afters`` (k, n_pc) that DMP ``action`` had from
        ``before`` (n_pc,) when its event happened, each presented ``repeats`` times; returns
        anything (the shipped SOM: its winning unit)."""


@runtime_checkable
class QModel(MapModule, Protocol):
    """C4, PC -> PMC Q-values, learnt in stage B (shipped: :class:`~imagery.brain.qlearning.QMap`)."""

    def __init__(self, n_pc: int, n_out: int, config: QConfig) -> None:
        """``n_out`` = 10 actions (DMPs); ``config`` = ``InfantConfig.q``."""

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` (``nn.Module`` provides it)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values (..., n_out) for situations (..., n_pc); added to C1's activations."""

    def learn(self, x_prev: torch.Tensor, action: int | torch.Tensor, reward: float | torch.Tensor, x_next: torch.Tensor,
              terminal: bool | torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """One transition (x_prev, action, reward, x_next); ``terminal``: no future value after it;
        ``mask`` (n_out,) or (B, n_out): the actions (acquired skills) that count in the future
        value.  Returns the TD error."""
