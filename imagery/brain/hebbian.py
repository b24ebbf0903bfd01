"""Delta-rule connection maps: C1 (affordance, PC -> PMC) and C2 (distal goal, PC -> HIP).

Seed (Seepanomwan 2016, ch. 7, Figure 7.5): during skill learning the affordance
connection C1 is trained "10 times ... with the teaching signal of number of
success/10" for the current posture, and on every successful competence rollout
the distal-goal connection C2 is trained "10 times ... with the teaching signal
of 1". The seed calls this Hebbian learning without giving the rule; we use the
supervised Hebbian (Widrow-Hoff delta) rule in its normalised form (NLMS):

    y  = W x_hat,            x_hat = x / ||x||
    dW[k] = lr * (t - y_k) * x_hat

so one step closes the fraction ``lr`` of the error on input ``x`` whatever the
norm of the PC vector (about 70 here), teaching signals in [0, 1] are reached
exactly, and a trained activation reads as the probability of success of that
PMC neuron's skill (C1) or as "this goal is known to be reachable from here"
(C2). Only the row of the trained output neuron changes, so the other neurons'
associations are untouched.
"""

from dataclasses import dataclass

import torch
from torch import nn

from imagery.limits import check_floats
from imagery.validate import integer

# Inputs with a smaller norm are treated as "nothing seen": zero output, no update.
_MIN_NORM = 1e-12

N_AFFORDANCES = 10
"""PMC neurons, one per DMP (seed: 10 DMPs, a fixed one-to-one link PMC -> M1)."""

N_GOALS = 6
"""HIP neurons, one per distal goal / intrinsically motivated event (seed: 6)."""


@dataclass(frozen=True)
class DeltaRuleConfig:
    """Options of a :class:`DeltaRuleMap`.

    lr: fraction of the error on the presented input closed by one step, in (0, 1].
        Default 0.2: the seed's block of 10 repetitions closes 1 - 0.8**10 = 89 % of
        the gap to the teaching signal, so one block is a strong but not total
        overwrite and the affordance keeps tracking competence over the epochs of
        skill learning (each epoch trains C1 again with the latest successes/10).
    """

    lr: float = 0.2

    def __post_init__(self) -> None:
        check_floats(self)


class DeltaRuleMap(nn.Module):
    """A PC -> output connection matrix trained by the normalised delta rule (NLMS).

    The learnt state is the buffer ``weight`` of shape (n_out, n_in), zeros at
    init (nothing is associated before learning); there is no bias, the map is a
    pure connection matrix. Move it with ``.to(device, dtype)``; inputs follow it.
    """

    weight: torch.Tensor

    def __init__(self, n_in: int, n_out: int, config: DeltaRuleConfig = DeltaRuleConfig()) -> None:
        super().__init__()
        if n_in < 1:
            raise ValueError(f"n_in must be >= 1, got {n_in}")
        if n_out < 1:
            raise ValueError(f"n_out must be >= 1, got {n_out}")
        self.config = config
        self.register_buffer("weight", torch.zeros(n_out, n_in))

    @property
    def n_in(self) -> int:
        return self.weight.shape[1]

    @property
    def n_out(self) -> int:
        return self.weight.shape[0]

    def _input(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=self.weight.dtype, device=self.weight.device)
        if x.dim() < 1 or x.shape[-1] != self.n_in:
            raise ValueError(f"x must have shape (..., {self.n_in}), got {tuple(x.shape)}")
        return x

    @staticmethod
    def _unit_normalise(x: torch.Tensor) -> torch.Tensor:
        norm = x.norm(dim=-1, keepdim=True)
        return torch.where(norm > _MIN_NORM, x / norm.clamp_min(_MIN_NORM), torch.zeros_like(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Activation ``W (x / ||x||)`` of shape (..., n_out) for inputs (..., n_in)."""
        return self._unit_normalise(self._input(x)) @ self.weight.T

    def _prepared(self, x: torch.Tensor, unit: int | torch.Tensor, target: float | torch.Tensor) -> tuple[torch.Tensor, ...]:
        """:meth:`learn`'s arguments checked and shaped for :meth:`_step`: (x_hat, unit, target)."""
        x = self._input(x)
        if x.dim() > 2:
            raise ValueError(f"x must have shape (n_in,) or (B, n_in), got {tuple(x.shape)}")
        batch_shape = x.shape[:-1]
        unit = torch.as_tensor(unit, dtype=torch.long, device=self.weight.device)
        if unit.shape not in (batch_shape, torch.Size()):
            raise ValueError(f"unit must be an int or have shape {tuple(batch_shape)}, got {tuple(unit.shape)}")
        if unit.numel() and (int(unit.min()) < 0 or int(unit.max()) >= self.n_out):
            raise ValueError(f"unit must be in [0, {self.n_out}), got {unit.tolist()}")
        target = torch.as_tensor(target, dtype=self.weight.dtype, device=self.weight.device)
        if target.shape not in (batch_shape, torch.Size()):
            raise ValueError(f"target must be a float or have shape {tuple(batch_shape)}, got {tuple(target.shape)}")
        return self._unit_normalise(x), unit.expand(batch_shape), target.expand(batch_shape)

    def _step(self, x_hat: torch.Tensor, unit: torch.Tensor, target: torch.Tensor, row: torch.Tensor | None = None) -> torch.Tensor:
        """One NLMS step on :meth:`_prepared` arguments; returns the error before the update.
        ``row``: the one row learnt, as a view of the weights (updated in place: no gather, no scatter)."""
        error = target - ((self.weight[unit] if row is None else row) * x_hat).sum(-1)
        delta = self.config.lr * error.unsqueeze(-1) * x_hat
        if row is None:
            self.weight.index_add_(0, unit.reshape(-1), delta.reshape(-1, self.n_in))
        else:
            row.add_(delta)
        return error

    @torch.no_grad()
    def learn(self, x: torch.Tensor, unit: int | torch.Tensor, target: float | torch.Tensor, repeats: int = 1) -> torch.Tensor:
        """``repeats`` NLMS steps moving output neuron(s) ``unit`` towards ``target`` on ``x``
        (the seed trains C1 and C2 "10 times": ``repeats=10``).

        x: (n_in,) or (B, n_in); unit: int or (B,) indices; target: float or (B,)
        teaching signal(s). A batch is computed from the same pre-update weights
        and the row updates are summed (rows hit twice get both corrections).
        The arguments are checked and ``x`` normalised once, not once per step: the
        same arithmetic as ``repeats`` calls with ``repeats=1`` (bit for bit).  Not a
        closed form: ``(1 - lr)**repeats`` of the error is what a step-by-step run
        leaves only up to rounding, and a batch that trains one row twice couples its steps.
        Named ``learn``, not ``train``, so that ``nn.Module.train``/``eval`` keep working.
        Returns the error ``target - y`` of the last step, before its update, shape () or (B,).
        """
        integer(repeats, "repeats", 1)
        x_hat, units, targets = self._prepared(x, unit, target)
        rows = self.weight[int(units)] if units.dim() == 0 else None  # one row: a view to work on in place
        for _ in range(repeats):
            error = self._step(x_hat, units, targets, rows)
        return error

    @torch.no_grad()
    def fit(self, x: torch.Tensor, unit: int, target: torch.Tensor) -> None:
        """Output neuron ``unit`` made to hold ``target`` (K,) on the inputs ``x`` (K, n_in): the
        limit of :meth:`learn` repeated over them in turn, in closed form.

        One NLMS step is a (relaxed) Kaczmarz projection, so interleaved rounds converge to the
        weights nearest the present ones that give every target: the present row plus
        ``pinv(x_hat) (target - x_hat w)``.  Rounds converge slowly where inputs are alike
        (two postures' views at cosine 0.98 keep about 40 % of the difference of their errors
        after 100 rounds at lr 0.2); targets that no row can hold (one input, two targets) get
        the least-squares compromise.  Solved in double precision.
        """
        x_hat, units, targets = self._prepared(x, unit, target)
        if x_hat.dim() != 2 or units.dim() != 1 or bool((units != units[0]).any()):
            raise ValueError(f"fit takes (K, n_in) inputs and one unit, got x {tuple(x.shape)}")
        row = self.weight[int(units[0])]
        x64 = x_hat.double()
        residual = targets.double() - x64 @ row.double()
        row += (torch.linalg.pinv(x64) @ residual).to(row.dtype)


class AffordanceMap(DeltaRuleMap):
    """C1, PC -> PMC: activation of PMC neuron k = expected success of DMP k here.

    Teaching signal (seed, Figure 7.5): successes / 10 of the current DMP's PI^BB
    samples from the current posture, trained 10 times per posture and epoch.
    """

    def __init__(self, n_pc: int, n_dmps: int = N_AFFORDANCES, config: DeltaRuleConfig = DeltaRuleConfig()) -> None:
        super().__init__(n_pc, n_dmps, config)


class GoalMap(DeltaRuleMap):
    """C2, PC -> HIP: activation of HIP neuron g = goal g is known to be reachable here.

    Teaching signal (seed, Figure 7.5): 1 on every successful competence rollout,
    trained 10 times. Stops the infant from learning the same goal twice.
    """

    def __init__(self, n_pc: int, n_goals: int = N_GOALS, config: DeltaRuleConfig = DeltaRuleConfig()) -> None:
        super().__init__(n_pc, n_goals, config)
