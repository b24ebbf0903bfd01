"""PI^BB (Eqs. 7.6-7.8): cost weighting, averaging, exploration decay, convergence."""

import math

import pytest
import torch

from imagery.motor import PIBB, PIBBConfig, decay_covariance, sample, update, weights_from_costs


def test_weights_match_formula_on_hand_computed_example():
    # Costs 2, 3, 4 rescale to 0, 0.5, 1.
    expected = torch.tensor([1.0, math.exp(-5.0), math.exp(-10.0)], dtype=torch.float64)
    expected /= expected.sum()
    costs = torch.tensor([2.0, 3.0, 4.0], dtype=torch.float64)
    assert torch.allclose(weights_from_costs(costs, 10.0), expected, rtol=1e-12)
    # Batched over leading dims; rescaling makes the result independent of cost scale.
    batch = torch.stack([costs, 100 * costs - 7])
    assert torch.allclose(weights_from_costs(batch, 10.0), expected.expand(2, 3), rtol=1e-12)


def test_equal_costs_give_equal_weights():
    p = weights_from_costs(torch.full((10,), 0.7), 10.0)
    assert torch.isfinite(p).all()
    assert torch.allclose(p, torch.full((10,), 0.1))


def test_binary_costs_share_weight_among_successes():
    costs = torch.tensor([0.0, 1.0, 0.0, 1.0, 1.0])
    p = weights_from_costs(costs, 10.0)
    assert p[0] == p[2] and p[1] == p[3] == p[4]
    assert p[0] > p[1]
    assert float(p[0] / p[1]) == pytest.approx(math.exp(10.0), rel=1e-4)
    assert float(p.sum()) == pytest.approx(1.0)


def test_update_is_weighted_average():
    samples = torch.tensor([[0.0, 2.0], [4.0, -2.0]])
    assert torch.allclose(update(samples, torch.tensor([0.75, 0.25])), torch.tensor([1.0, 1.0]))
    batched = update(samples.expand(3, 2, 2), torch.tensor([0.75, 0.25]).expand(3, 2))
    assert batched.shape == (3, 2)


def test_converges_on_quadratic_black_box():
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(10, generator=gen) * 2 - 1
    opt = PIBB(torch.zeros(10), PIBBConfig(initial_std=0.3))
    initial = float(((opt.mean - target) ** 2).sum())
    for _ in range(100):
        samples = opt.ask(gen)
        opt.tell(samples, ((samples - target) ** 2).sum(dim=-1))
    assert float(((opt.mean - target) ** 2).sum()) < 0.01 * initial


def _success_rate(mean, cov, target, radius, gen):
    trials = sample(mean, cov, 4000, gen)
    return float(((trials - target).norm(dim=-1) < radius).float().mean())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_binary_success_rate_increases(seed):
    # Binary costs carry no gradient: learning needs some successes from the start, as
    # in the model, where PI^BB starts from parameters that already caused the event.
    gen = torch.Generator().manual_seed(seed)
    target, radius = torch.tensor([0.6, 0.0, 0.0]), 0.5
    opt = PIBB(torch.zeros(3), PIBBConfig(initial_std=0.3))
    before = _success_rate(opt.mean, opt.covariance, target, radius, gen)
    for _ in range(30):
        samples = opt.ask(gen)
        success = (samples - target).norm(dim=-1) < radius
        opt.tell(samples, (~success).float())
    after = _success_rate(opt.mean, opt.covariance, target, radius, gen)
    assert before < 0.25  # measured 0.17-0.19
    assert after > 0.9  # measured 0.97-1.0 over seeds 0-9
    assert float((opt.mean - target).norm()) < radius


def test_same_seed_same_run_and_dtype_followed():
    def run(seed):
        gen = torch.Generator().manual_seed(seed)
        opt = PIBB(torch.zeros(4, dtype=torch.float64))
        for _ in range(5):
            samples = opt.ask(gen)
            assert samples.dtype == torch.float64 and samples.shape == (10, 4)
            opt.tell(samples, samples.sum(dim=-1))
        return opt.mean

    assert torch.equal(run(7), run(7))
    assert not torch.equal(run(7), run(8))


def test_covariance_decays_by_configured_factor():
    config = PIBBConfig(decay=0.8)
    gen = torch.Generator().manual_seed(0)
    diagonal = PIBB(torch.zeros(3), config)
    full_cov = torch.tensor([[0.04, 0.01, 0.0], [0.01, 0.03, 0.0], [0.0, 0.0, 0.02]])
    full = PIBB(torch.zeros(3), config, covariance=full_cov)
    for step in range(1, 4):
        for opt in (diagonal, full):
            samples = opt.ask(gen)
            opt.tell(samples, samples.sum(dim=-1))
        assert torch.allclose(diagonal.covariance, torch.full((3,), 0.05**2 * 0.8**step))
        assert torch.allclose(full.covariance, full_cov * 0.8**step)


def test_min_std_floors_decay():
    diagonal = decay_covariance(torch.tensor([1.0, 0.01]), 0.5, 0.2)
    assert torch.allclose(diagonal, torch.tensor([0.5, 0.04]))
    full = decay_covariance(torch.diag(torch.tensor([1.0, 0.01])), 0.5, 0.2)
    assert torch.allclose(full, torch.diag(torch.tensor([0.5, 0.04])), atol=1e-7)


def test_full_covariance_sampling_matches_covariance():
    cov = torch.tensor([[1.0, 0.6], [0.6, 0.5]], dtype=torch.float64)
    mean = torch.tensor([1.0, -2.0], dtype=torch.float64)
    samples = sample(mean, cov, 20000, torch.Generator().manual_seed(0))
    assert torch.allclose(samples.mean(dim=0), mean, atol=0.03)
    assert torch.allclose(torch.cov(samples.T), cov, atol=0.03)


@pytest.mark.parametrize(
    "options,message",
    [
        ({"n_samples": 0}, "n_samples"),
        ({"eliteness": -1.0}, "eliteness"),
        ({"initial_std": 0.0}, "initial_std"),
        ({"decay": 1.5}, "decay"),
        ({"decay": math.nan}, "decay"),
        ({"min_std": 0.1}, "min_std"),
    ],
)
def test_bad_config_raises_value_error(options, message):
    with pytest.raises(ValueError, match=message):
        PIBBConfig(**options)


def test_bad_inputs_raise_value_error():
    gen = torch.Generator().manual_seed(0)
    opt = PIBB(torch.zeros(3))
    samples = opt.ask(gen)
    with pytest.raises(ValueError, match="costs contains non-finite"):
        opt.tell(samples, torch.tensor([math.nan] + [0.0] * 9))
    with pytest.raises(ValueError, match=r"costs must have shape \(10,\)"):
        opt.tell(samples, torch.zeros(9))
    with pytest.raises(ValueError, match=r"samples must have shape \(K, 3\)"):
        opt.tell(torch.zeros(10, 4), torch.zeros(10))
    with pytest.raises(ValueError, match=r"cov must have shape \(3,\)"):
        PIBB(torch.zeros(3), covariance=torch.ones(2))
    with pytest.raises(ValueError, match="positive definite"):
        sample(torch.zeros(2), -torch.eye(2), 5, gen)
    with pytest.raises(ValueError, match="weights"):
        update(torch.zeros(10, 3), torch.zeros(9))
