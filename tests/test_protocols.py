"""Maps of one's own: the shipped maps follow their roles' protocols (imagery.brain.protocols),
and an infant whose four maps are written against the protocols alone (no shipped map
subclassed) develops, trains, plans, saves and loads back."""

from __future__ import annotations

import inspect

import pytest
import torch
from torch import nn

from conftest import SMALL
from imagery import sequencing
from imagery.brain import (
    AffordanceMap, AffordanceModel, DeltaRuleConfig, ForwardModel, GoalMap, GoalModel, ImageryModel, ImagerySOM, QConfig,
    QMap, QModel, SOMConfig,
)
from imagery.brain import MAPS, register_map
from imagery.infant import Infant

SHIPPED = [("c1", AffordanceMap, AffordanceModel), ("c2", GoalMap, GoalModel), ("c3", ImagerySOM, ImageryModel), ("c4", QMap, QModel)]


def _members(protocol: type) -> list[str]:
    return [name for name in dir(protocol) if not name.startswith("_")]


def _accepts(protocol: type, cls: type, name: str) -> None:
    """``cls.name`` can be called as the protocol declares it: every parameter of the protocol's,
    in the same order and by the same name (the constructor's are passed by position, so there
    only the order counts), optional where the protocol's is; anything more is optional."""
    wanted = list(inspect.signature(getattr(protocol, name)).parameters.values())[1:]  # without self
    got = list(inspect.signature(getattr(cls, name)).parameters.values())[1:]
    assert len(got) >= len(wanted), (cls, name, got)
    if name != "__init__":
        assert [p.name for p in got[: len(wanted)]] == [p.name for p in wanted], (cls, name)
    for w, g in zip(wanted, got):
        assert g.kind in (g.POSITIONAL_OR_KEYWORD, g.POSITIONAL_ONLY) or g.kind == w.kind, (cls, name, g)
        if w.default is not w.empty:
            assert g.default is not g.empty, (cls, name, g)
    assert all(g.default is not g.empty or g.kind in (g.VAR_POSITIONAL, g.VAR_KEYWORD) for g in got[len(wanted):]), (cls, name, got)


@pytest.mark.parametrize("role, cls, protocol", SHIPPED, ids=[r for r, _, _ in SHIPPED])
def test_the_shipped_maps_follow_their_protocols(role, cls, protocol):
    infant = Infant(14, 0)
    built = getattr(infant.brain, role)
    assert MAPS[role][1:] == (cls, protocol)
    assert type(built) is cls and isinstance(built, protocol)
    for name in [*_members(protocol), "__init__"]:
        _accepts(protocol, cls, name)
    assert isinstance(built, ForwardModel) == (role == "c3")  # the planner's interface: C3's only


class OnlyForward(nn.Module):
    def __init__(self, *arguments: object) -> None:
        super().__init__()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x


class OnlyLearn(OnlyForward):
    forward = nn.Module.forward  # nn.Module's own, which only raises

    def learn(self, *arguments: object) -> torch.Tensor:
        return torch.zeros(())


def test_the_protocols_tell_the_roles_apart():
    """A map of one role is not taken for another, and an infant refuses, when it is built, a map
    without its role's methods, naming them (rather than failing in the middle of stage A)."""
    infant = Infant(14, 0)
    assert not isinstance(infant.q, ImageryModel) and not isinstance(infant.affordance, ImageryModel)
    assert not isinstance(OnlyForward(), QModel)
    with pytest.raises(TypeError, match=r"^maps\['c3'\]: OnlyForward lacks imagine, learn_outcomes, match_distance, recall of imagery.brain.ImageryModel$"):
        Infant(14, 0, maps={"c3": OnlyForward})
    with pytest.raises(TypeError, match=r"^maps\['c4'\]: OnlyForward lacks learn of imagery.brain.QModel$"):
        Infant(14, 0, maps={"c4": OnlyForward})
    with pytest.raises(TypeError, match=r"^maps\['c1'\]: OnlyLearn lacks forward of imagery.brain.AffordanceModel$"):
        Infant(14, 0, maps={"c1": OnlyLearn})


# -- four maps written against the protocols, none of them a shipped map -------------------------


class _Linear(nn.Module):
    """PC -> n_out, a linear map on the unit-normalised situation learnt by a plain delta rule."""

    def __init__(self, n_pc: int, n_out: int, config: DeltaRuleConfig | QConfig) -> None:
        super().__init__()
        self.lr = config.lr
        self.register_buffer("w", torch.zeros(n_out, n_pc))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(x, dim=-1) @ self.w.T


@register_map("c1")
class OwnAffordance(_Linear):
    @torch.no_grad()
    def learn(self, x: torch.Tensor, unit: int | torch.Tensor, target: float | torch.Tensor, repeats: int = 1) -> torch.Tensor:
        x = nn.functional.normalize(torch.as_tensor(x), dim=-1)
        for _ in range(repeats):
            error = torch.as_tensor(target) - (self.w[unit] * x).sum(-1)
            self.w[unit] += self.lr * error.unsqueeze(-1) * x
        return error


@register_map("c2")
class OwnGoals(OwnAffordance):
    @torch.no_grad()
    def fit(self, x: torch.Tensor, unit: int, target: torch.Tensor) -> None:
        # The smallest row that holds the targets (rather than the one closest to the present row).
        self.w[unit] = torch.linalg.pinv(nn.functional.normalize(x, dim=-1)) @ target


@register_map("c3")
class OwnImagery(nn.Module):
    """Remembers, per action, the mean outcome and the situation it came from: imagines that outcome
    where the situation is near, and says how far it is."""

    def __init__(self, n_pc: int, n_out: int, config: SOMConfig, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.register_buffer("before", torch.zeros(n_out, n_pc))
        self.register_buffer("after", torch.zeros(n_out, n_pc))

    def recall(self, before: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cue = nn.functional.normalize(before, dim=-1)
        return self.after[action], (cue - self.before[action]).norm(dim=-1)

    def imagine(self, before: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.recall(before, action)[0]

    def match_distance(self, before: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.recall(before, action)[1]

    @torch.no_grad()
    def learn_outcomes(self, before: torch.Tensor, action: int, afters: torch.Tensor, repeats: int = 1) -> torch.Tensor:
        self.before[action] = nn.functional.normalize(before, dim=-1)
        self.after[action] = afters.mean(0)
        return torch.tensor(action)


@register_map("c4")
class OwnQ(_Linear):
    """Q-learning on the normalised situation; counts its updates (saved with it)."""

    def __init__(self, n_pc: int, n_out: int, config: QConfig) -> None:
        super().__init__(n_pc, n_out, config)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def learn(self, x_prev: torch.Tensor, action: int | torch.Tensor, reward: float | torch.Tensor, x_next: torch.Tensor,
              terminal: bool | torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        future = self(x_next).masked_fill(~mask, float("-inf")).max(-1).values if mask is not None else self(x_next).max(-1).values
        future = torch.where(torch.as_tensor(terminal) | ~future.isfinite(), torch.zeros_like(future), future)
        delta = torch.as_tensor(reward) + 0.8 * future - self(x_prev).gather(-1, torch.as_tensor(action).reshape(-1, 1)).squeeze(-1)
        self.w.index_add_(0, torch.as_tensor(action).reshape(-1), self.lr * delta.unsqueeze(-1) * nn.functional.normalize(x_prev, dim=-1))
        self.updates += 1
        return delta


@register_map("c4")
class BrokenQ(OwnQ):
    """A registered map whose ``__init__`` fails: it reads a field its config lacks."""

    def __init__(self, n_pc: int, n_out: int, config: QConfig) -> None:
        super().__init__(n_pc, n_out, config)
        self.scale = config.scale  # type: ignore[attr-defined]  # no such field


OWN = {"c1": OwnAffordance, "c2": OwnGoals, "c3": OwnImagery, "c4": OwnQ}


def test_maps_written_against_the_protocols_develop_train_save_and_load(tmp_path):
    infant = Infant(22, 5, SMALL, maps=OWN)
    for role, cls in OWN.items():
        assert isinstance(getattr(infant.brain, role), MAPS[role][2]) and not issubclass(cls, MAPS[role][1])
    infant.develop()
    assert infant.skills, "stage A learnt nothing with the maps of one's own"
    assert bool(infant.imagery.after.any()) and bool(infant.affordance.w.any()) and bool(infant.goals.w.any())
    # Imagined transitions (C3's recall, C4's learn), and real ones where C3 cannot imagine, which
    # teach C3 through its learn_outcomes (stage B's practice teaches C3).
    practised = sequencing.train(infant, "planning", 4, 2)
    acted = sequencing.train(infant, "reactive", 4, 2)
    assert {a.performed for a in practised.attempts} <= {"imagined", "real"}
    assert int(infant.q.updates) == len(practised.attempts) + len(acted.attempts)  # C4 learnt on every attempt
    tested = sequencing.evaluate(infant, "planning", 4, 3)
    assert tested.trials == 3 and all(a.imagined for a in tested.attempts)

    loaded = Infant.load(infant.save(tmp_path / "own.safetensors"))
    assert {role: type(getattr(loaded.brain, role)) for role in OWN} == OWN
    assert loaded.brain.state_dict().keys() == infant.brain.state_dict().keys()
    for name, tensor in infant.brain.state_dict().items():
        assert torch.equal(loaded.brain.state_dict()[name], tensor), name
    assert loaded.training == infant.training and [s.event for s in loaded.skills] == [s.event for s in infant.skills]
    again = sequencing.evaluate(loaded, "planning", 4, 3)  # the loaded infant plans as the one saved
    twin = sequencing.evaluate(infant, "planning", 4, 3)
    assert [a.dmp for a in again.attempts] == [a.dmp for a in twin.attempts]


def test_a_registered_map_whose_init_fails_is_a_checkpoint_error(tmp_path):
    """A registered map whose ``__init__`` raises (here an AttributeError, reading what its
    config lacks) made loading raise that traceback instead of refusing the file in one line."""
    from imagery.checkpoint import CheckpointError

    path = Infant(14, 1, SMALL, maps={"c4": OwnQ}).save(tmp_path / "own.safetensors")
    # The file names OwnQ; load it as one naming BrokenQ, as a later version of one's code might.
    from imagery import checkpoint
    from imagery.infant import FORMAT_VERSION

    tensors, meta = checkpoint.read(path, FORMAT_VERSION)
    meta["maps"]["c4"] = f"{BrokenQ.__module__}:{BrokenQ.__qualname__}"
    broken = checkpoint.write(tmp_path / "broken.safetensors", tensors, meta, FORMAT_VERSION)
    with pytest.raises(CheckpointError, match=r"its maps \(.*c4 BrokenQ\) could not be built: AttributeError") as refused:
        Infant.load(broken)
    assert "\n" not in str(refused.value)
