"""Action selection: softmax over PMC activation (seed, Figure 7.6: "Select one
active neuron of PMC with softMax"), restricted to the allowed neurons (the
acquired skills); a masked neuron has probability exactly 0.
"""

import torch


def softmax_probabilities(activation: torch.Tensor, temperature: float, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Boltzmann probabilities ``exp(a_i / T) / sum_j exp(a_j / T)`` over the allowed neurons.

    activation: (..., n); temperature: T > 0 (small T -> argmax, large T -> uniform);
    mask: optional bool (..., n) or (n,), True where a neuron may be chosen; each
    row needs at least one allowed neuron. Returns probabilities of shape (..., n).
    """
    if not temperature > 0.0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    activation = torch.as_tensor(activation)
    if activation.dim() < 1 or activation.shape[-1] < 1:
        raise ValueError(f"activation must have shape (..., n) with n >= 1, got {tuple(activation.shape)}")
    logits = activation / temperature
    if mask is not None:
        mask = torch.as_tensor(mask, dtype=torch.bool, device=activation.device)
        if mask.shape[-1:] != activation.shape[-1:]:
            raise ValueError(f"mask must have shape (..., {activation.shape[-1]}), got {tuple(mask.shape)}")
        if not bool(mask.any(dim=-1).all()):
            raise ValueError("mask must allow at least one neuron")
        logits = logits.masked_fill(~mask, float("-inf"))
    return torch.softmax(logits, dim=-1)


def softmax_select(
    activation: torch.Tensor,
    temperature: float,
    mask: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> int:
    """Index of one neuron drawn from :func:`softmax_probabilities` of a (n,) activation.

    Pass a seeded ``generator`` for reproducible choices.
    """
    activation = torch.as_tensor(activation)
    if activation.dim() != 1:
        raise ValueError(f"activation must have shape (n,), got {tuple(activation.shape)}")
    probabilities = softmax_probabilities(activation, temperature, mask)
    return int(torch.multinomial(probabilities, 1, generator=generator))
