"""C3, mental imagery: a Kohonen self-organising map of (situation before, action, situation after).

Seed (Seepanomwan 2016, ch. 7, Figure 7.5): on every successful competence
rollout the SOM (C3) is trained 50 times; in action sequencing the planning
child "perform[s] movement in mind through the connection C3" and gets its next
visual input from it. docs/model.md, "The maps": "give it the situation and the action and read
out the predicted situation after".

Each training sample is the concatenation of a cue and an outcome,

    v = [before / ||before|| (n_pc), action_weight * one_hot(action) (n_actions), after (n_pc)]

and the map learns by the online Kohonen rule (Kohonen 1982; 2013, Neural
Networks 37:52-65): best-matching unit c, then for every unit
p_u += lr(t) * h(u, c) * (v - p_u), with a Gaussian neighbourhood
h = exp(-d_grid(u, c)^2 / (2 sigma(t)^2)) on the rows x cols grid and lr, sigma
decaying with the number of training steps. Imagining finds the best-matching
unit of the cue and returns its ``after`` part.

Choices the seed leaves open:

- The best-matching unit is found on the cue (before, action) only, in training
  as in imagining, so a unit's ``after`` part becomes the running average of the
  outcomes seen for its cue: the expected situation after, which is what
  imagining reads out. That holds when a cue's outcomes are interleaved
  (:meth:`ImagerySOM.learn_outcomes`, what stage A uses); presented in blocks of
  50 (:meth:`ImagerySOM.learn`), the last block wins (0.9^50 = 0.5 % is left of
  the earlier ones at the final rate 0.1).
- The situation in the cue is unit-normalised (the PC population vector has a
  fixed norm anyway, about 70), so the cue lives on a known scale; ``after`` is
  stored as seen (updates are convex combinations, no rescaling needed) and
  imagined situations are on the PC scale. With action_weight >= 1 a wrong
  action costs sqrt(2) * action_weight, at least the largest distance between two
  non-negative unit situations (sqrt(2)), so matching never trades the action
  for a closer-looking situation.
- Initialisation: the action part tiles the grid in contiguous bands, one per
  action (rows of the default 10 x 10 grid), the situation part is small noise
  around zero and the ``after`` part is zero. Skills are acquired one after the
  other and each success is presented 50 times in a row, so every skill should
  own units from the start rather than take over units in use by an earlier
  one. With a narrow final neighbourhood, random initial codes lose trained
  outcomes that bands keep (docs/notes/0.4.0.md has the measurement).
- Learning stays in the band of the sample's action: the neighbourhood of the
  winner is cut at the band's edge. Without it each success, presented 50
  times, dragged the neighbouring rows (other skills) half-way onto itself, and
  an infant's first skills were forgotten by the time it had learnt its last.
"""

from dataclasses import dataclass

import torch
from torch import nn

from imagery.brain.hebbian import N_AFFORDANCES
from imagery.limits import check_floats
from imagery.validate import ConfigError, integer

# A situation with a smaller norm is "nothing seen": its cue has a zero situation part.
_MIN_NORM = 1e-12


@dataclass(frozen=True)
class SOMConfig:
    """Options of an :class:`ImagerySOM`.

    - rows, cols: grid size; default 10 x 10 = 100 units, 10 per action, more than
      the 4 postures plus imagined situations each skill has to keep apart.
    - lr_start, lr_end: learning rate at step 0 and from ``decay_steps`` on, in (0, 1].
    - sigma_start, sigma_end: neighbourhood radius in grid units, same schedule.
    - decay_steps: training steps over which lr and sigma go geometrically from their
      start to their end values; constant afterwards. Defaults lr 0.5 -> 0.1,
      sigma 1 -> 0.5 over 1000 steps (20 successes at 50 presentations each): a
      plastic map for the first successes, then a nearly winner-take-all one
      that keeps the outcomes of different postures and skills apart (a
      neighbour one cell away still gets exp(-2) = 13.5 % of the update, so
      neighbours become blends that the next new situation recruits instead of
      overwriting a unit in use). The measurements behind them are in
      docs/notes/0.4.0.md ("Measurements behind the defaults").
    - action_weight: length of the action code in the cue, relative to the
      unit-normalised situation; default 2 (see the module doc: >= 1 keeps
      actions apart).
    - init_scale: standard deviation of the initial situation part, around zero.
    """

    rows: int = 10
    cols: int = 10
    lr_start: float = 0.5
    lr_end: float = 0.1
    sigma_start: float = 1.0
    sigma_end: float = 0.5
    decay_steps: int = 1000
    action_weight: float = 2.0
    init_scale: float = 0.01

    def __post_init__(self) -> None:
        for name in ("rows", "cols", "decay_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        check_floats(self)


class ImagerySOM(nn.Module):
    """C3: forward model (situation, action) -> situation after, as a Kohonen map.

    Learnt state (buffers): ``prototypes`` (rows * cols, 2 * n_pc + n_actions),
    laid out as [situation cue, action code, after], and ``steps``, the number of
    training steps so far, so that the lr / sigma schedule resumes where it was
    after ``load_state_dict``. Move it with ``.to(device, dtype)``; inputs follow it.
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
        n_units = config.rows * config.cols
        if n_units < n_actions:
            raise ValueError(f"rows * cols must be >= n_actions ({n_actions}), got {n_units}")
        self.config = config
        self.n_pc = n_pc
        self.n_actions = n_actions
        situation = config.init_scale * torch.randn(n_units, n_pc, generator=generator)
        band = torch.arange(n_units) * n_actions // n_units
        code = config.action_weight * nn.functional.one_hot(band, n_actions).float()
        # Which action owns each unit; fixed by the config, so not part of the state_dict.
        self.register_buffer("band", band, persistent=False)
        self.register_buffer("prototypes", torch.cat([situation, code, torch.zeros(n_units, n_pc)], dim=1))
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))
        rows, cols = torch.meshgrid(torch.arange(config.rows), torch.arange(config.cols), indexing="ij")
        # Unit coordinates follow from the config, they are not learnt: kept out of the state_dict.
        self.register_buffer("grid", torch.stack([rows, cols], dim=-1).reshape(n_units, 2).float(), persistent=False)

    @property
    def n_cue(self) -> int:
        return self.n_pc + self.n_actions

    def schedule(self, step: int) -> tuple[float, float]:
        """(lr, sigma) at training step ``step``: geometric from start to end over decay_steps."""
        c = self.config
        frac = min(step / c.decay_steps, 1.0)
        return c.lr_start * (c.lr_end / c.lr_start) ** frac, c.sigma_start * (c.sigma_end / c.sigma_start) ** frac

    def _schedules(self, start: int, n: int) -> list[tuple[float, float]]:
        """:meth:`schedule` of steps ``start`` ... ``start + n - 1``, the same arithmetic in one pass."""
        c = self.config
        lr_ratio, sigma_ratio, decay = c.lr_end / c.lr_start, c.sigma_end / c.sigma_start, c.decay_steps
        decaying = range(start, max(start, min(start + n, decay)))  # from decay_steps on, frac is 1.0: one value
        values = [(c.lr_start * lr_ratio**frac, c.sigma_start * sigma_ratio**frac) for frac in (min(t / decay, 1.0) for t in decaying)]
        return values + [(c.lr_start * lr_ratio**1.0, c.sigma_start * sigma_ratio**1.0)] * (n - len(values))

    def _situation(self, x: torch.Tensor, name: str) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=self.prototypes.dtype, device=self.prototypes.device)
        if x.dim() < 1 or x.shape[-1] != self.n_pc:
            raise ValueError(f"{name} must have shape (..., {self.n_pc}), got {tuple(x.shape)}")
        return x

    def cue(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """The cue [before / ||before||, action_weight * one_hot(action)], shape (..., n_pc + n_actions)."""
        before = self._situation(before, "before")
        action = torch.as_tensor(action, dtype=torch.long, device=self.prototypes.device)
        if action.dim() == 0:  # one action for every situation of the batch
            action = action.expand(before.shape[:-1])
        if action.shape != before.shape[:-1]:
            raise ValueError(f"action must have shape {tuple(before.shape[:-1])}, got {tuple(action.shape)}")
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= self.n_actions):
            raise ValueError(f"action must be in [0, {self.n_actions}), got {action.tolist()}")
        norm = before.norm(dim=-1, keepdim=True)
        situation = torch.where(norm > _MIN_NORM, before / norm.clamp_min(_MIN_NORM), torch.zeros_like(before))
        code = self.config.action_weight * nn.functional.one_hot(action, self.n_actions).to(before.dtype)
        return torch.cat([situation, code], dim=-1)

    def _match(self, before: torch.Tensor, action: int | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cue = self.cue(before, action)
        distance = torch.cdist(cue.reshape(-1, self.n_cue), self.prototypes[:, : self.n_cue])
        best = distance.min(dim=-1)
        return best.indices.reshape(cue.shape[:-1]), best.values.reshape(cue.shape[:-1])

    def bmu(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """Index (...,) of the unit whose cue part is nearest to the cue of (before, action)."""
        return self._match(before, action)[0]

    def match_distance(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """Distance (...,) from the cue to its best-matching unit's cue part.

        Near 0 for a (situation, action) pair the map was trained on; large for an
        unfamiliar one, whose imagined outcome is the nearest known experience.
        """
        return self._match(before, action)[1]

    def imagine(self, before: torch.Tensor, action: int | torch.Tensor) -> torch.Tensor:
        """Predicted situation after doing ``action`` in ``before``, shape (..., n_pc): the BMU's after part."""
        return self.prototypes[self.bmu(before, action), self.n_cue :]

    def recall(self, before: torch.Tensor, action: int | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`imagine` and :meth:`match_distance` from one match: (situation (..., n_pc), distance (...,))."""
        unit, distance = self._match(before, action)
        return self.prototypes[unit, self.n_cue :], distance

    @torch.no_grad()
    def learn(self, before: torch.Tensor, action: int | torch.Tensor, after: torch.Tensor, repeats: int = 1) -> torch.Tensor:
        """Online Kohonen update(s) on (before, action, after) samples, each presented
        ``repeats`` times in a row (the seed trains C3 "50 times" per success: ``repeats=50``).

        before, after: (n_pc,) or (B, n_pc); action: int or (B,). A batch is learnt
        one sample after the other, in order (the map is an online learner),
        exactly as successive calls with ``repeats=1`` would; the repeats are
        computed in closed form (see :meth:`_present`).
        Named ``learn``, not ``train``, so that ``nn.Module.train``/``eval`` keep working.
        Returns the BMU(s), shape () or (B,).
        """
        integer(repeats, "repeats", 1)
        after = self._situation(after, "after")
        cue = self.cue(before, action)
        if cue.dim() > 2 or after.shape[:-1] != cue.shape[:-1]:
            raise ValueError(
                f"before, action and after must describe one () or (B,) batch, got {tuple(cue.shape[:-1])} and {tuple(after.shape[:-1])}"
            )
        cues, afters = cue.reshape(-1, self.n_cue), after.reshape(-1, self.n_pc)
        actions = torch.as_tensor(action, dtype=torch.long, device=cues.device).reshape(-1).expand(cues.shape[0])
        winners = [self._present(c, int(a), x[None], repeats) for c, a, x in zip(cues, actions, afters)]
        return torch.stack(winners).reshape(cue.shape[:-1]) if winners else torch.empty(cue.shape[:-1], dtype=torch.long, device=cues.device)

    @torch.no_grad()
    def learn_outcomes(self, before: torch.Tensor, action: int, afters: torch.Tensor, repeats: int = 1) -> torch.Tensor:
        """Several outcomes (k, n_pc) of one cue (``before`` (n_pc,), ``action``), each presented
        ``repeats`` times, interleaved: round after round, the k outcomes in order.

        This is how stage A's competence test teaches C3 (the seed's "train the SOM 50
        times" on each success): the successes from one posture share their cue, and
        presented one after the other in blocks the winner would keep only the last
        noisy outcome; interleaved, its ``after`` part becomes their average (weights
        lr (1 - lr)^j over the last presentations), the expected situation after.

        Equal to ``repeats`` rounds of :meth:`learn` (``repeats=1``) over ``afters``, in closed
        form (see :meth:`_present`). Returns the winner, shape ().
        """
        integer(repeats, "repeats", 1)
        afters = self._situation(afters, "afters")
        cue = self.cue(before, action)
        if cue.dim() != 1 or afters.dim() != 2 or len(afters) < 1:
            raise ValueError(f"learn_outcomes takes one cue and (k >= 1, {self.n_pc}) outcomes, got {tuple(cue.shape)} and {tuple(afters.shape)}")
        return self._present(cue, int(action), afters, repeats)

    def _present(self, cue: torch.Tensor, action: int, afters: torch.Tensor, repeats: int) -> torch.Tensor:
        """``repeats`` rounds of online steps over samples [cue, afters[j]] (one cue, k outcomes).

        Closed form: the cue is the same at every step, so every step moves each
        unit's cue part straight towards it, p_u <- v + (1 - lr_t h_t(u)) (p_u - v);
        all distances to the cue shrink by factors that are largest for the winner,
        which therefore stays the winner, and the steps compose into one product.
        Each unit's ``after`` part follows the same linear recurrence with the
        outcome of its step as target. Only the action's own band learns: a new
        skill's experience never overwrites the units that hold another skill's
        outcomes. Returns the winner, shape ().
        """
        k = len(afters)
        start = int(self.steps)
        schedule = torch.tensor(self._schedules(start, repeats * k), dtype=self.prototypes.dtype, device=self.prototypes.device)
        lr, sigma = schedule[:, 0, None], schedule[:, 1, None]  # (T, 1)
        winner = (self.prototypes[:, : self.n_cue] - cue).square().sum(-1).argmin()
        own = self.band == action
        d2 = (self.grid[own] - self.grid[winner]).square().sum(-1)
        keep = 1.0 - lr * torch.exp(-d2 / (2.0 * sigma**2))  # (T, band units): p <- v_t + keep_t (p - v_t)
        # after_T = prod_t keep_t * after_0 + sum_t (1 - keep_t) prod_{s > t} keep_s * v_t
        later = torch.cat([torch.flip(torch.cumprod(torch.flip(keep[1:], [0]), 0), [0]), torch.ones_like(keep[:1])])
        weights = ((1.0 - keep) * later).reshape(repeats, k, -1).sum(0)  # (k, band units): per outcome
        total = torch.prod(keep, dim=0)[:, None]  # (band units, 1)
        units = self.prototypes[own]
        units[:, : self.n_cue] = cue + total * (units[:, : self.n_cue] - cue)
        units[:, self.n_cue :] = total * units[:, self.n_cue :] + weights.T @ afters
        self.prototypes[own] = units
        self.steps += repeats * k
        return winner

