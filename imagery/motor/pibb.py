"""PI^BB, policy improvement with black-box optimisation (Stulp & Sigaud 2012).

One update, as in the seed:

    theta_k = M_i + eps_k,  eps_k ~ N(0, Sigma_i),  k = 1..K                 (Eq. 7.6)
    p_k = exp(-h Jn_k) / sum_l exp(-h Jn_l),  Jn = (J - min J) / (max J - min J)  (Eq. 7.7)
    M_{i+1} = sum_k p_k theta_k                                              (Eq. 7.8)
    Sigma_{i+1} = decay * Sigma_i  (every std shrinks by sqrt(decay)), floored at min_std

The seed writes Eq. 7.7 with 1/tau for the eliteness h; costs are rescaled to [0, 1]
first (Stulp & Sigaud), so h alone sets how greedy the average is, whatever the cost
scale. With binary costs (0 = target event happened) the successful samples share the
weight, each exp(h) times a failed one.

Parameters are flat vectors (..., D); the functional core is the free functions and
`PIBB` is one optimiser holding a mean and a diagonal (D,) or full (D, D) covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from imagery.limits import check_floats
from imagery.validate import ConfigError, integer, number


@dataclass(frozen=True)
class PIBBConfig:
    """Options of PI^BB, with the defaults used by the model.

    - n_samples: K, samples per update (10, as in the seed).
    - eliteness: h of Eq. 7.7 (10, Stulp & Sigaud's usual value; 0 = plain average).
    - initial_std: isotropic exploration std used when no covariance is given; 0.05 is
      about 3 degrees on joint goals in radians. Parameters on other scales (DMP
      shape weights) should be given their own diagonal covariance instead.
    - decay: factor multiplying the covariance (the variance, not the std) after each
      update, in (0, 1]; 0.9 leaves 0.9^40 ~ 1.5 % of the variance after the 40
      updates of a full learning phase (10 epochs x 4 postures).
    - min_std: floor on every principal standard deviation after decay (0 = none).
    """

    n_samples: int = 10
    eliteness: float = 10.0
    initial_std: float = 0.05
    decay: float = 0.9
    min_std: float = 0.0

    def __post_init__(self) -> None:
        integer(self.n_samples, "n_samples", 1, error=ConfigError)
        check_floats(self)
        if not self.min_std <= self.initial_std:
            raise ConfigError(
                f"min_std must be in [0, initial_std = {self.initial_std}], got {self.min_std}"
            )


def _check_finite(name: str, value: Tensor) -> None:
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def _check_covariance(cov: Tensor, d: int) -> None:
    if cov.shape not in ((d,), (d, d)):
        raise ValueError(
            f"cov must have shape ({d},) (diagonal) or ({d}, {d}) (full), got {tuple(cov.shape)}"
        )
    _check_finite("cov", cov)
    if cov.dim() == 1 and bool((cov < 0).any()):
        raise ValueError("diagonal cov must be non-negative")


def sample(mean: Tensor, cov: Tensor, n: int, generator: torch.Generator) -> Tensor:
    """n Gaussian samples around mean, Eq. 7.6: mean (D,), cov (D,) or (D, D) -> (n, D).

    A diagonal cov scales standard normals by its square root; a full one uses its
    Cholesky factor (it must be positive definite).
    """
    if mean.dim() != 1:
        raise ValueError(f"mean must have shape (D,), got {tuple(mean.shape)}")
    _check_covariance(cov, mean.shape[0])
    integer(n, "n", 1)
    z = torch.randn(n, mean.shape[0], generator=generator, dtype=mean.dtype, device=mean.device)
    if cov.dim() == 1:
        return mean + z * cov.sqrt()
    chol, info = torch.linalg.cholesky_ex(cov)
    if int(info) != 0:
        raise ValueError("full cov must be symmetric positive definite")
    return mean + z @ chol.T


def weights_from_costs(costs: Tensor, eliteness: float) -> Tensor:
    """Eq. 7.7 on costs rescaled to [0, 1]: (..., K) -> (..., K), summing to 1 over K.

    Equal costs (max == min) give uniform weights rather than 0 / 0.
    """
    if not isinstance(costs, Tensor) or not costs.is_floating_point() or costs.dim() < 1:
        raise ValueError("costs must be a floating-point torch.Tensor of shape (..., K)")
    _check_finite("costs", costs)
    number(eliteness, "eliteness")
    if eliteness < 0:
        raise ValueError(f"eliteness must be >= 0, got {eliteness}")
    low = costs.min(dim=-1, keepdim=True).values
    span = costs.max(dim=-1, keepdim=True).values - low
    flat = span == 0
    normalised = torch.where(flat, torch.zeros_like(costs), (costs - low) / torch.where(flat, 1.0, span))
    return torch.softmax(-eliteness * normalised, dim=-1)


def update(samples: Tensor, weights: Tensor) -> Tensor:
    """New mean, Eq. 7.8: samples (..., K, D), weights (..., K) -> (..., D)."""
    if samples.dim() < 2 or weights.shape != samples.shape[:-1]:
        raise ValueError(
            f"samples (..., K, D) and weights (..., K) disagree: "
            f"{tuple(samples.shape)}, {tuple(weights.shape)}"
        )
    return (weights[..., None] * samples).sum(dim=-2)


def decay_covariance(cov: Tensor, decay: float, min_std: float) -> Tensor:
    """Sigma * decay, with every principal std floored at min_std.

    Diagonal (D,) covariances are floored elementwise; full (D, D) ones through their
    eigenvalues, and only when min_std > 0 so that plain decay stays an exact product.
    """
    cov = cov * decay
    floor = min_std**2
    if cov.dim() == 1:
        return cov.clamp(min=floor)
    if floor == 0:
        return cov
    eigval, eigvec = torch.linalg.eigh(cov)
    return (eigvec * eigval.clamp(min=floor)) @ eigvec.T


class PIBB:
    """One PI^BB optimiser: ask for K samples, roll them out, tell their costs.

    mean (D,) initial parameters (the float dtype and device of everything after;
    non-float input becomes float32). covariance (D,) diagonal or (D, D) full; None
    gives initial_std^2 on the diagonal.
    """

    def __init__(
        self, mean: Tensor, config: PIBBConfig = PIBBConfig(), covariance: Tensor | None = None
    ) -> None:
        mean = torch.as_tensor(mean)
        if not mean.is_floating_point():
            mean = mean.to(torch.float32)
        if mean.dim() != 1:
            raise ValueError(f"mean must have shape (D,), got {tuple(mean.shape)}")
        _check_finite("mean", mean)
        if covariance is None:
            covariance = torch.full_like(mean, config.initial_std**2)
        covariance = torch.as_tensor(covariance).to(dtype=mean.dtype, device=mean.device)
        _check_covariance(covariance, mean.shape[0])
        self.config = config
        # Detached copies: the optimiser state is not part of any autograd graph.
        self._mean = mean.detach().clone()
        self._cov = covariance.detach().clone()

    @property
    def mean(self) -> Tensor:
        return self._mean

    @property
    def covariance(self) -> Tensor:
        return self._cov

    def ask(self, generator: torch.Generator) -> Tensor:
        """K = config.n_samples samples around the current mean (Eq. 7.6): (K, D)."""
        return sample(self._mean, self._cov, self.config.n_samples, generator)

    def tell(self, samples: Tensor, costs: Tensor) -> Tensor:
        """Move the mean to the cost-weighted average (Eqs. 7.7-7.8), decay the covariance.

        samples (K, D), costs (K,) (lower is better; binary 0/1 or bool is fine). Returns the new mean (D,).
        """
        d = self._mean.shape[0]
        if samples.dim() != 2 or samples.shape[1] != d:
            raise ValueError(f"samples must have shape (K, {d}), got {tuple(samples.shape)}")
        costs = torch.as_tensor(costs, dtype=self._mean.dtype, device=self._mean.device)
        if costs.shape != samples.shape[:1]:
            raise ValueError(f"costs must have shape ({samples.shape[0]},), got {tuple(costs.shape)}")
        _check_finite("samples", samples)
        p = weights_from_costs(costs, self.config.eliteness)
        self._mean = update(samples.to(self._mean), p).detach()
        self._cov = decay_covariance(self._cov, self.config.decay, self.config.min_std)
        return self._mean
