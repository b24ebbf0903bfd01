"""C1 / C2 delta-rule maps: teaching signals are reached on PC-scale inputs, locally."""

import math

import pytest
import torch

from imagery.brain import AffordanceMap, DeltaRuleConfig, DeltaRuleMap, GoalMap

PC_NORM = math.sqrt(0.5 / 1e-4)


def situation(generator: torch.Generator, n: int = 128) -> torch.Tensor:
    """A non-negative PC-like vector of norm PC_NORM."""
    x = torch.rand(n, generator=generator) ** 4
    return x / x.norm() * PC_NORM


def test_trained_unit_reaches_its_teaching_signal_and_others_are_unchanged():
    g = torch.Generator().manual_seed(0)
    c1 = AffordanceMap(128)
    x = situation(g)
    c1.learn(x, 3, 0.7, repeats=20)
    y = c1(x)
    assert y[3].item() == pytest.approx(0.7, abs=0.02)
    assert torch.all(y[torch.arange(10) != 3] == 0)
    assert torch.all(c1.weight[torch.arange(10) != 3] == 0)


def test_one_step_closes_lr_of_the_error_whatever_the_input_norm():
    g = torch.Generator().manual_seed(1)
    x = situation(g)
    for scale in (1.0, 1e3):
        c2 = GoalMap(128, config=DeltaRuleConfig(lr=0.2))
        error = c2.learn(x * scale, 2, 1.0)
        assert error.item() == pytest.approx(1.0)
        assert c2(x)[2].item() == pytest.approx(0.2, rel=1e-5)


def test_two_situations_keep_their_own_targets():
    g = torch.Generator().manual_seed(2)
    a, b = situation(g), situation(g)
    c1 = AffordanceMap(128)
    for _ in range(10):  # interleaved, as the postures of stage A are
        c1.learn(a, 0, 0.9, repeats=10)
        c1.learn(b, 0, 0.2, repeats=10)
    assert c1(a)[0].item() == pytest.approx(0.9, abs=0.02)
    assert c1(b)[0].item() == pytest.approx(0.2, abs=0.02)


def alike(generator: torch.Generator, k: int = 4, cosine: float = 0.98) -> torch.Tensor:
    """``k`` PC-like situations, each at about ``cosine`` to a common one (as postures 1 and 2 are)."""
    base = situation(generator)
    rest = torch.stack([situation(generator) for _ in range(k)])
    mixed = cosine * base / base.norm() + (1 - cosine**2) ** 0.5 * rest / rest.norm(dim=1, keepdim=True)
    return mixed / mixed.norm(dim=1, keepdim=True) * PC_NORM


def test_fit_is_the_limit_of_interleaved_rounds():
    """``fit`` gives the weights that many rounds of the delta rule over the inputs reach, which
    100 rounds do not where the inputs are alike."""
    g = torch.Generator().manual_seed(5)
    x, target = alike(g), torch.tensor([0.1, 0.9, 0.0, 0.4])
    fitted, rounds, hundred = GoalMap(128), GoalMap(128), GoalMap(128)
    start = 0.01 * torch.randn(6, 128, generator=g)
    for m in (fitted, rounds, hundred):
        m.weight.copy_(start)
    fitted.fit(x, 2, target)
    for n, m in ((20000, rounds), (100, hundred)):
        for _ in range(n):
            for i in range(len(x)):
                m.learn(x[i], 2, float(target[i]))
    torch.testing.assert_close(fitted(x)[:, 2], target, atol=1e-5, rtol=0)
    torch.testing.assert_close(fitted.weight, rounds.weight, atol=1e-4, rtol=0)
    assert float((hundred(x)[:, 2] - target).abs().max()) > 0.05
    assert torch.equal(fitted.weight[torch.arange(6) != 2], start[torch.arange(6) != 2])


def test_fit_of_one_input_with_two_targets_is_their_mean():
    g = torch.Generator().manual_seed(6)
    x = situation(g)
    c2 = GoalMap(128)
    c2.fit(torch.stack([x, x]), 0, torch.tensor([0.2, 0.6]))
    assert c2(x)[0].item() == pytest.approx(0.4, abs=1e-5)


def test_batched_step_equals_the_rows_updated_together():
    g = torch.Generator().manual_seed(3)
    x = torch.stack([situation(g), situation(g)])
    batched = DeltaRuleMap(128, 6)
    batched.learn(x, torch.tensor([1, 4]), torch.tensor([1.0, 0.5]))
    single = DeltaRuleMap(128, 6)
    single.learn(x[0], 1, 1.0)
    single.learn(x[1], 4, 0.5)
    torch.testing.assert_close(batched.weight, single.weight)
    assert batched(x).shape == (2, 6)


def test_repeats_are_repeated_single_steps_bit_for_bit():
    g = torch.Generator().manual_seed(5)
    single = situation(g)
    batch = torch.stack([situation(g) for _ in range(3)])
    for x, unit, target in ((single, 4, 0.7), (batch, torch.tensor([2, 2, 5]), torch.tensor([1.0, 0.3, 0.6]))):
        learnt, stepped = DeltaRuleMap(128, 6), DeltaRuleMap(128, 6)
        error = learnt.learn(x, unit, target, repeats=7)
        for _ in range(7):
            last = stepped.learn(x, unit, target)
        assert torch.equal(learnt.weight, stepped.weight)
        assert torch.equal(error, last)


def test_zero_input_reads_zero_and_learns_nothing():
    c2 = GoalMap(128)
    c2.learn(torch.zeros(128), 0, 1.0)
    assert torch.all(c2.weight == 0)
    assert torch.all(c2(torch.zeros(128)) == 0)


def test_seed_sizes():
    assert AffordanceMap(128).n_out == 10
    assert GoalMap(128).n_out == 6
    assert GoalMap(128).n_in == 128


@pytest.mark.parametrize(
    "call",
    [
        lambda m: m(torch.zeros(127)),
        lambda m: m.learn(torch.zeros(3, 128), 0, torch.zeros(2)),
        lambda m: m.learn(torch.zeros(128), 10, 1.0),
        lambda m: m.learn(torch.zeros(2, 128), torch.tensor([0, 1, 2]), 1.0),
        lambda m: m.learn(torch.zeros(2, 2, 128), 0, 1.0),
        lambda m: m.learn(torch.zeros(128), 0, 1.0, repeats=0),
        lambda m: m.fit(torch.zeros(2, 128), torch.tensor([0, 1]), torch.zeros(2)),
        lambda m: m.fit(torch.zeros(128), 0, torch.zeros(())),
    ],
)
def test_bad_arguments_raise_value_error(call):
    with pytest.raises(ValueError):
        call(AffordanceMap(128))


@pytest.mark.parametrize("lr", [0.0, -0.1, 1.5])
def test_config_rejects_bad_lr(lr):
    with pytest.raises(ValueError, match="lr"):
        DeltaRuleConfig(lr=lr)
