"""C3, mental imagery: a Kohonen self-organising map of (situation before, action, situation after).

Seed (Seepanomwan 2016, ch. 7, Figure 7.5): on every successful competence
rollout the SOM (C3) is trained 50 times; in action sequencing the planning
child "perform[s] movement in mind through the connection C3" and gets its next
visual input from it. MODEL.md: "give it the situation and the action and read
out the predicted situation after".

Each training sample is the concatenation

    v = [before (n_pc), action_weight * ||before|| * one_hot(action) (n_actions), after (n_pc)]

and the map learns by the online Kohonen rule (Kohonen 1982; 2013, Neural
Networks 37:52-65): the best-matching unit c = argmin_u ||v - p_u||, then for
every unit p_u += lr(t) * h(u, c) * (v - p_u) with a Gaussian neighbourhood
h = exp(-d_grid(u, c)^2 / (2 sigma(t)^2)) on the rows x cols grid. Imagining
finds the best-matching unit on the (before, action) part only and returns its
``after`` part.

Scale: prototypes live in input space. The argmin is scale-invariant and every
update is a convex combination of a prototype and a sample, so the PC norm
(about 70) needs no rescaling. The action code is scaled by the norm of the
situation so that its weight relative to the situation does not depend on the
PC norm: with action_weight >= 1 a wrong action costs sqrt(2) * action_weight *
||before||, at least the largest possible distance between two non-negative PC
vectors of the same norm (sqrt(2) * ||before||), so matching never trades the
action for a closer-looking situation.
"""

from dataclasses import dataclass

import torch
from torch import nn

from imagery.brain.hebbian import N_AFFORDANCES


@dataclass(frozen=True)
class SOMConfig:
    """Options of an :class:`ImagerySOM`.

    rows, cols: grid size (default 10 x 10 = 100 units, far more than the at most
        4 postures x 10 skills pairs plus imagined situations it must keep apart).
    lr_start, lr_end: learning rate at step 0 and from ``decay_steps`` on.
    sigma_start, sigma_end: neighbourhood radius in grid units, same schedule.
    decay_steps: training steps over which lr and sigma go geometrically from their
        start to their end values; they stay at the end values afterwards.
    action_weight: length of the action code relative to ||before|| (see module doc).
    init_scale: standard deviation of the random initial prototypes, around zero.
    """

    rows: int = 10
    cols: int = 10
    lr_start: float = 0.5
    lr_end: float = 0.05
    sigma_start: float = 3.0
    sigma_end: float = 0.5
    decay_steps: int = 1000
    action_weight: float = 2.0
    init_scale: float = 0.01
    banded: bool = True
    cue_bmu: bool = True

    def __post_init__(self) -> None:
        for name in ("rows", "cols", "decay_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr_start", "lr_end"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")
        for name in ("sigma_start", "sigma_end", "action_weight"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.init_scale >= 0.0:
            raise ValueError(f"init_scale must be >= 0, got {self.init_scale}")


class ImagerySOM(nn.Module):
    """C3: forward model of (situation, action) -> situation after, as a Kohonen map.

    Learnt state (buffers): ``prototypes`` (rows * cols, 2 * n_pc + n_actions) and
    ``steps``, the number of training steps so far, so that the lr / sigma schedule
    resumes where it was after ``load_state_dict``.
    """

    prototypes: torch.Tensor
    steps: torch.Tensor
    grid: torch.Tensor

    def __init__(
        self,
        n_pc: int,
        n_actions: int = N_AFFORDANCES,
        config: SOMConfig = SOMConfig(),
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if n_pc < 1:
            raise ValueError(f"n_pc must be >= 1, got {n_pc}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.config = config
        self.n_pc = n_pc
        self.n_actions = n_actions
        n_units = config.rows * config.cols
        protos = config.init_scale * torch.randn(n_units, 2 * n_pc + n_actions, generator=generator)
        protos[:, 2*n_pc:] = 0 if False else protos[:, 2*n_pc:]
        if config.banded:
            band = torch.arange(n_units) * n_actions // n_units
            protos[:, n_pc:n_pc+n_actions] = config.action_weight * nn.functional.one_hot(band, n_actions).float()
        protos[:, n_pc+n_actions:] = 0
        self.register_buffer("prototypes", protos)
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))
        rows, cols = torch.meshgrid(torch.arange(config.rows), torch.arange(config.cols), indexing="ij")
        # Unit coordinates are fixed by the config, not learnt: kept out of the state_dict.
        self.register_buffer("grid", torch.stack([rows, cols], dim=-1).reshape(n_units, 2).float(), persistent=False)

    def schedule(self, step: int) -> tuple[float, float]:
        """(lr, sigma) at training step ``step``: geometric from start to end over decay_steps."""
        c = self.config
        frac = min(step / c.decay_steps, 1.0)
        return c.lr_start * (c.lr_end / c.lr_start) ** frac, c.sigma_start * (c.sigma_end / c.sigma_start) ** frac

    def _situation(self, x: torch.Tensor, name: str) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=self.prototypes.dtype, device=self.prototypes.device)
        if x.dim() < 1 or x.shape[-1] != self.n_pc:
            raise ValueError(f"{name} must have shape (..., {self.n_pc}), got {tuple(x.shape)}")
        return x

    def _cue(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """The (before, action code) part of a sample, shape (..., n_pc + n_actions)."""
        before = self._situation(before, "before")
        action = torch.as_tensor(action, dtype=torch.long, device=self.prototypes.device)
        if action.shape != before.shape[:-1]:
            raise ValueError(f"action must have shape {tuple(before.shape[:-1])}, got {tuple(action.shape)}")
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= self.n_actions):
            raise ValueError(f"action must be in [0, {self.n_actions}), got {action.tolist()}")
        code = nn.functional.one_hot(action, self.n_actions).to(before.dtype)
        code = code * self.config.action_weight
        return torch.cat([before / before.norm(dim=-1, keepdim=True), code], dim=-1)

    def bmu(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """Index (...,) of the unit whose (before, action) part best matches the cue."""
        cue = self._cue(before, action)
        return torch.cdist(cue.reshape(-1, cue.shape[-1]), self.prototypes[:, : cue.shape[-1]]).argmin(-1).reshape(cue.shape[:-1])

    def imagine(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """Predicted situation after doing ``action`` in ``before`` (..., n_pc): the BMU's after part."""
        return self.prototypes[self.bmu(before, action), self.n_pc + self.n_actions :]

    @torch.no_grad()
    def train_step(self, before: torch.Tensor, action: int | torch.Tensor, after: torch.Tensor) -> torch.Tensor:
        """Online Kohonen update(s) on (before, action, after) samples.

        before, after: (n_pc,) or (B, n_pc); action: int or (B,). A batch is learnt
        one sample after the other, in order (the map is an online learner),
        exactly as successive calls would. Returns the training BMU index(es),
        found on the whole sample, shape () or (B,).
        """
        after = self._situation(after, "after")
        sample = torch.cat([self._cue(before, action), after], dim=-1)
        if sample.dim() > 2 or after.shape[:-1] != sample.shape[:-1]:
            raise ValueError("before, action and after must describe the same () or (B,) batch")
        flat = sample.reshape(-1, sample.shape[-1])
        winners = torch.empty(flat.shape[0], dtype=torch.long, device=flat.device)
        for i, v in enumerate(flat):
            lr, sigma = self.schedule(int(self.steps))
            m = self.n_pc + self.n_actions if self.config.cue_bmu else v.shape[-1]
            winner = (self.prototypes[:, :m] - v[:m]).square().sum(-1).argmin()
            h = torch.exp(-(self.grid - self.grid[winner]).square().sum(-1) / (2.0 * sigma**2))
            self.prototypes += (lr * h).unsqueeze(-1) * (v - self.prototypes)
            self.steps += 1
            winners[i] = winner
        return winners.reshape(sample.shape[:-1])

    def learn(self, before: torch.Tensor, action: int | torch.Tensor, after: torch.Tensor, repeats: int = 50) -> torch.Tensor:
        """``repeats`` successive :meth:`train_step` calls (the seed trains C3 "50 times" per success).

        Named ``learn``, not ``train``, so that ``nn.Module.train``/``eval`` keep working.
        Returns the training BMU(s) of the last step.
        """
        if repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {repeats}")
        for _ in range(repeats):
            winners = self.train_step(before, action, after)
        return winners
