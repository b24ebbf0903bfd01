"""C4, PC -> PMC Q-learning weights (seed Eq. 7.1; Watkins & Dayan 1992).

Q(x, a) = W[a] . x is linear in the PC input. The seed's Eq. 7.1 reads

    dw_win,i = eta * ((reward_t - gamma * qMax_t) - qWin_{t-1}) * x_i^{t-1}

which lost a sign: with "- gamma * qMax" a better next state would lower the
value of the action leading to it. We implement the standard temporal-difference
target (as docs/model.md asks), on the input of the previous step:

    delta = reward + gamma * max_a Q(x_next, a) * (not terminal) - Q(x_prev, a_prev)
    W[a_prev] += eta * delta * x_prev

With the PC norm chosen so that eta * ||x||^2 = 0.5, one update closes half of
the TD error on that input.
"""

from dataclasses import dataclass

import torch
from torch import nn

from imagery.brain.hebbian import N_AFFORDANCES
from imagery.limits import check_floats


@dataclass(frozen=True)
class QConfig:
    """Options of a :class:`QMap`.

    lr: eta of Eq. 7.1, seed value 0.0001 (> 0).
    discount: gamma of Eq. 7.1, seed value 0.8, in [0, 1].
    """

    lr: float = 1e-4
    discount: float = 0.8

    def __post_init__(self) -> None:
        check_floats(self)


class QMap(nn.Module):
    """Linear Q-values over PMC actions; learnt state is the buffer ``weight`` (n_actions, n_pc), zeros at init."""

    weight: torch.Tensor

    def __init__(self, n_pc: int, n_actions: int = N_AFFORDANCES, config: QConfig = QConfig()) -> None:
        super().__init__()
        if n_pc < 1:
            raise ValueError(f"n_pc must be >= 1, got {n_pc}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.config = config
        self.register_buffer("weight", torch.zeros(n_actions, n_pc))

    @property
    def n_pc(self) -> int:
        return self.weight.shape[1]

    @property
    def n_actions(self) -> int:
        return self.weight.shape[0]

    def _input(self, x: torch.Tensor, name: str) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=self.weight.dtype, device=self.weight.device)
        if x.dim() < 1 or x.shape[-1] != self.n_pc:
            raise ValueError(f"{name} must have shape (..., {self.n_pc}), got {tuple(x.shape)}")
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values (..., n_actions) for PC inputs (..., n_pc)."""
        return self._input(x, "x") @ self.weight.T

    @torch.no_grad()
    def learn(
        self,
        x_prev: torch.Tensor,
        action: int | torch.Tensor,
        reward: float | torch.Tensor,
        x_next: torch.Tensor,
        terminal: bool | torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One TD(0) Q-learning update (seed Eq. 7.1 with its sign fixed, see module doc).

        x_prev, x_next: (n_pc,) or (B, n_pc); action: int or (B,); reward, terminal:
        scalars or (B,). mask: optional bool (n_actions,) or (B, n_actions), the
        actions that count in max_a Q(x_next, a) (only acquired skills are
        candidates); with no allowed action the future value is 0. A batch is
        computed from the same pre-update weights and the updates are summed.
        Returns the TD error delta, shape () or (B,).
        """
        x_prev = self._input(x_prev, "x_prev")
        x_next = self._input(x_next, "x_next")
        if x_prev.dim() > 2 or x_next.shape != x_prev.shape:
            raise ValueError(
                f"x_prev and x_next must both have shape (n_pc,) or (B, n_pc), got {tuple(x_prev.shape)} and {tuple(x_next.shape)}"
            )
        batch_shape = x_prev.shape[:-1]
        device = self.weight.device
        action = torch.as_tensor(action, dtype=torch.long, device=device)
        if action.shape not in (batch_shape, torch.Size()):
            raise ValueError(f"action must be an int or have shape {tuple(batch_shape)}, got {tuple(action.shape)}")
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= self.n_actions):
            raise ValueError(f"action must be in [0, {self.n_actions}), got {action.tolist()}")
        reward = torch.as_tensor(reward, dtype=self.weight.dtype, device=device)
        if reward.shape not in (batch_shape, torch.Size()):
            raise ValueError(f"reward must be a float or have shape {tuple(batch_shape)}, got {tuple(reward.shape)}")
        terminal = torch.as_tensor(terminal, dtype=torch.bool, device=device)
        if terminal.shape not in (batch_shape, torch.Size()):
            raise ValueError(f"terminal must be a bool or have shape {tuple(batch_shape)}, got {tuple(terminal.shape)}")

        q_next = self.forward(x_next)
        no_future = terminal
        if mask is not None:
            mask = torch.as_tensor(mask, dtype=torch.bool, device=device)
            if mask.shape not in (batch_shape + (self.n_actions,), torch.Size([self.n_actions])):
                raise ValueError(f"mask must have shape ({self.n_actions},) or {tuple(batch_shape) + (self.n_actions,)}, got {tuple(mask.shape)}")
            q_next = q_next.masked_fill(~mask, float("-inf"))
            # With no allowed action nothing more can be done from x_next.
            no_future = no_future | ~mask.any(dim=-1)
        q_max = q_next.max(dim=-1).values
        future = torch.where(no_future, torch.zeros_like(q_max), q_max)

        action = action.expand(batch_shape)
        q_prev = (self.weight[action] * x_prev).sum(-1)
        delta = reward.expand(batch_shape) + self.config.discount * future - q_prev
        self.weight.index_add_(0, action.reshape(-1), (self.config.lr * delta.unsqueeze(-1) * x_prev).reshape(-1, self.n_pc))
        return delta
