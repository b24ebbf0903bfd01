"""C4 Q-learning (seed Eq. 7.1, sign fixed) and softmax action selection over PMC."""

import math

import pytest
import torch

from imagery.brain import QConfig, QMap, softmax_probabilities, softmax_select

PC_NORM = math.sqrt(0.5 / 1e-4)  # lr * ||x||^2 = 0.5: one update closes half the TD error


def situation(generator: torch.Generator, n: int = 128) -> torch.Tensor:
    """PC-like: a shared half (the toy, where it starts) and a half of its own (the rake)."""
    toy = torch.zeros(n // 2)
    toy[10:14] = 1.0
    rake = torch.rand(n // 2, generator=generator) ** 4
    x = torch.cat([toy / toy.norm(), rake / rake.norm()])
    return x / x.norm() * PC_NORM


def test_two_step_chain_learns_discounted_values():
    """A --action 3--> B --action 5--> reward 1, terminal; any other action ends the trial with 0.

    The infant has acquired skills 3, 5 and 8; it picks one at random with
    probability 0.3, else by softmax over Q (ties at the start are broken at random).
    """
    g = torch.Generator().manual_seed(0)
    a, b = situation(g), situation(g)
    skills = torch.zeros(10, dtype=torch.bool)
    skills[[3, 5, 8]] = True
    q = QMap(128)
    for _episode in range(100):
        x, done = a, False
        while not done:
            temperature = 1e3 if torch.rand(1, generator=g) < 0.3 else 0.05
            action = softmax_select(q(x), temperature, skills, g)
            if x is a and action == 3:
                q.learn(a, 3, 0.0, b, terminal=False, mask=skills)
                x = b
            else:
                reward = 1.0 if (x is b and action == 5) else 0.0
                q.learn(x, action, reward, x, terminal=True, mask=skills)
                done = True
    assert q(a)[3].item() == pytest.approx(0.8, abs=0.05)
    assert q(b)[5].item() == pytest.approx(1.0, abs=0.05)
    assert q(a).argmax() == 3 and q(b).argmax() == 5


def test_positive_reward_raises_only_the_chosen_action():
    x = situation(torch.Generator().manual_seed(1))
    q = QMap(128)
    delta = q.learn(x, 4, 1.0, x, terminal=True)
    assert delta.item() == pytest.approx(1.0)
    values = q(x)
    assert values[4].item() == pytest.approx(0.5, rel=1e-4)  # half the TD error closed
    assert torch.all(values[torch.arange(10) != 4] == 0)


def test_negative_td_error_lowers_the_value():
    x = situation(torch.Generator().manual_seed(2))
    q = QMap(128)
    q.learn(x, 2, 1.0, x, terminal=True)
    before = q(x)[2].item()
    assert q.learn(x, 2, 0.0, x, terminal=True).item() == pytest.approx(-before)
    assert q(x)[2].item() < before


def test_target_bootstraps_on_the_best_allowed_next_action():
    g = torch.Generator().manual_seed(3)
    x_prev, x_next = situation(g), situation(g)
    q = QMap(128, config=QConfig(lr=1e-4, discount=0.8))
    q.weight[7] = 2.0 * x_next / PC_NORM**2  # Q(x_next, 7) = 2, not an acquired skill
    q.weight[1] = 1.0 * x_next / PC_NORM**2  # Q(x_next, 1) = 1
    mask = torch.zeros(10, dtype=torch.bool)
    mask[[0, 1]] = True
    fresh = QMap(128)
    fresh.load_state_dict(q.state_dict())
    assert q.learn(x_prev, 0, 0.0, x_next, terminal=False, mask=mask).item() == pytest.approx(0.8)
    assert fresh.learn(x_prev, 0, 0.0, x_next, terminal=False).item() == pytest.approx(1.6)
    nothing_allowed = QMap(128)
    assert nothing_allowed.learn(x_prev, 0, 0.5, x_next, terminal=False, mask=torch.zeros(10, dtype=torch.bool)).item() == 0.5


def test_terminal_transition_ignores_the_next_situation():
    g = torch.Generator().manual_seed(4)
    x_prev, x_next = situation(g), situation(g)
    q = QMap(128)
    q.weight[:] = x_next / PC_NORM**2  # Q(x_next, .) = 1
    q_prev = q(x_prev)[6].item()
    assert q.learn(x_prev, 6, 0.25, x_next, terminal=True).item() == pytest.approx(0.25 - q_prev, rel=1e-4)


def test_batched_update_equals_summed_single_updates():
    g = torch.Generator().manual_seed(5)
    xs = torch.stack([situation(g) for _ in range(3)])
    batched = QMap(128)
    deltas = batched.learn(xs, torch.tensor([1, 1, 8]), torch.tensor([1.0, 0.0, 0.5]), xs.flip(0), torch.tensor([True, False, True]))
    assert deltas.shape == (3,)
    # Every row of a batch is computed from the same weights (here zeros), then summed.
    reference = torch.zeros_like(batched.weight)
    for i, (action, reward, terminal) in enumerate([(1, 1.0, True), (1, 0.0, False), (8, 0.5, True)]):
        step = QMap(128)
        step.learn(xs[i], action, reward, xs.flip(0)[i], terminal)
        reference += step.weight
    torch.testing.assert_close(batched.weight, reference)


def test_state_dict_round_trip():
    g = torch.Generator().manual_seed(6)
    x = situation(g)
    q = QMap(128)
    q.learn(x, 3, 1.0, x, terminal=True)
    fresh = QMap(128)
    fresh.load_state_dict(q.state_dict())
    assert torch.equal(fresh(x), q(x))
    assert not any(t.requires_grad for t in q.state_dict().values())


@pytest.mark.parametrize(
    "call",
    [
        lambda q: q(torch.zeros(127)),
        lambda q: q.learn(torch.zeros(128), 10, 1.0, torch.zeros(128), True),
        lambda q: q.learn(torch.zeros(128), 0, 1.0, torch.zeros(2, 128), True),
        lambda q: q.learn(torch.zeros(2, 128), torch.tensor([0, 1, 2]), 1.0, torch.zeros(2, 128), True),
        lambda q: q.learn(torch.zeros(128), 0, 1.0, torch.zeros(128), True, mask=torch.ones(9, dtype=torch.bool)),
    ],
)
def test_bad_arguments_raise_value_error(call):
    with pytest.raises(ValueError):
        call(QMap(128))


@pytest.mark.parametrize("field, value", [("lr", 0.0), ("discount", 1.5), ("discount", -0.1)])
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        QConfig(**{field: value})


# --- softmax action selection -------------------------------------------------

ACTIVATION = torch.tensor([0.1, 0.9, 0.3, 0.8, 0.0, 0.5, 0.2, 0.7, 0.4, 0.6])


def test_masked_actions_are_never_chosen():
    mask = torch.zeros(10, dtype=torch.bool)
    mask[[0, 2, 4]] = True  # the acquired skills; the most active neurons are not among them
    g = torch.Generator().manual_seed(7)
    choices = {softmax_select(ACTIVATION, 0.5, mask, g) for _ in range(1000)}
    assert choices == {0, 2, 4}
    p = softmax_probabilities(ACTIVATION, 0.5, mask)
    assert torch.all(p[~mask] == 0)
    assert p.sum().item() == pytest.approx(1.0)


def test_small_temperature_picks_the_argmax_and_large_is_uniform():
    g = torch.Generator().manual_seed(8)
    assert all(softmax_select(ACTIVATION, 1e-4, generator=g) == 1 for _ in range(100))
    torch.testing.assert_close(softmax_probabilities(ACTIVATION, 1e6), torch.full((10,), 0.1))


def test_same_seed_same_choices():
    def draws(seed):
        g = torch.Generator().manual_seed(seed)
        return [softmax_select(ACTIVATION, 0.3, generator=g) for _ in range(50)]

    assert draws(9) == draws(9)
    assert draws(9) != draws(10)


def test_batched_probabilities():
    p = softmax_probabilities(torch.stack([ACTIVATION, -ACTIVATION]), 0.2)
    assert p.shape == (2, 10)
    assert p[0].argmax() == 1 and p[1].argmax() == 4


@pytest.mark.parametrize(
    "call",
    [
        lambda: softmax_probabilities(ACTIVATION, 0.0),
        lambda: softmax_probabilities(ACTIVATION, -1.0),
        lambda: softmax_probabilities(ACTIVATION, 1.0, torch.zeros(10, dtype=torch.bool)),
        lambda: softmax_probabilities(ACTIVATION, 1.0, torch.ones(9, dtype=torch.bool)),
        lambda: softmax_select(torch.stack([ACTIVATION, ACTIVATION]), 1.0),
    ],
)
def test_selection_rejects_bad_arguments(call):
    with pytest.raises(ValueError):
        call()
