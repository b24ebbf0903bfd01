"""C3 imagery SOM: learns what actions do to situations, from few samples, and keeps it."""

import math

import pytest
import torch

from imagery.brain import ImagerySOM, SOMConfig

PC_NORM = math.sqrt(0.5 / 1e-4)
N_PC = 128
_RETINA = torch.linspace(0.0, 1.0, N_PC // 2)


def scene(toy: torch.Tensor, rake: torch.Tensor) -> torch.Tensor:
    """PC-like views (..., N_PC): a toy bump and a rake bump, each half of the norm."""
    bump = lambda pos: torch.exp(-((_RETINA - pos.unsqueeze(-1)) ** 2) / (2 * 0.08**2))  # noqa: E731
    halves = [bump(toy), bump(rake)]
    return torch.cat([h / h.norm(dim=-1, keepdim=True) for h in halves], dim=-1) * (PC_NORM / math.sqrt(2))


RAKE_STARTS = torch.tensor([0.1, 0.37, 0.63, 0.9])


def world(g: torch.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """n transitions: rake starts in one of 4 places (jittered), the toy at 0.5; action a
    moves the toy and the rake deterministically, observed with a little noise."""
    rake = RAKE_STARTS[torch.randint(4, (n,), generator=g)] + 0.01 * torch.randn(n, generator=g)
    action = torch.randint(10, (n,), generator=g)
    before = scene(torch.full((n,), 0.5), rake)
    toy_after = 0.5 + 0.08 * (action - 4.5) * (1 - rake) + 0.005 * torch.randn(n, generator=g)
    rake_after = (rake + 0.09 * (action + 1)) % 1 + 0.005 * torch.randn(n, generator=g)
    return before, action, scene(toy_after, rake_after)


def test_imagined_outcome_is_closer_to_truth_than_doing_nothing():
    g = torch.Generator().manual_seed(0)
    som = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(1))
    som.learn(*world(g, 400))
    before, action, after = world(g, 200)
    imagined = som.imagine(before, action)
    assert imagined.shape == after.shape
    imagined_error = (imagined - after).norm(dim=-1).mean()
    no_change_error = (before - after).norm(dim=-1).mean()
    assert imagined_error < 0.6 * no_change_error


def test_stage_a_presentation_keeps_every_trained_outcome():
    """Skills one after the other, each success presented 50 times (seed, Figure 7.5)."""
    g = torch.Generator().manual_seed(2)
    som = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(3))
    postures = scene(torch.full((3,), 0.5), RAKE_STARTS[:3])
    skills = [7, 2]
    outcomes = scene(torch.rand(3, 2, generator=g), torch.rand(3, 2, generator=g))
    for s, dmp in enumerate(skills):
        for _epoch in range(2):
            for p in range(3):
                som.learn(postures[p], dmp, outcomes[p, s], repeats=50)
    for s, dmp in enumerate(skills):
        imagined = som.imagine(postures, torch.full((3,), dmp))
        assert (imagined - outcomes[:, s]).norm(dim=-1).max() < 0.1 * PC_NORM
        # Learning stays in the action's own row of 10 units, whose neighbours share
        # the three situations a little: familiar, well under the planner's 0.6.
        assert som.match_distance(postures, torch.full((3,), dmp)).max() < 0.25
    assert int(som.steps) == 2 * 2 * 3 * 50
    # An action never trained in these situations is unfamiliar: a wrong action costs
    # sqrt(2) * action_weight in the cue.
    assert som.match_distance(postures[0], 0) > 1.0


def test_batched_imagine_and_bmu_match_single_calls():
    g = torch.Generator().manual_seed(4)
    som = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(5))
    som.learn(*world(g, 100))
    before, action, _ = world(g, 5)
    batched = som.imagine(before, action)
    assert som.bmu(before, action).shape == (5,)
    for i in range(5):
        assert torch.equal(som.imagine(before[i], int(action[i])), batched[i])
        assert som.bmu(before[i], action[i]).shape == ()
    # recall: both of a planner's questions from one match
    imagined, distance = som.recall(before, action)
    assert torch.equal(imagined, batched) and torch.equal(distance, som.match_distance(before, action))


def test_batched_learn_equals_successive_calls():
    g = torch.Generator().manual_seed(6)
    before, action, after = world(g, 20)
    batched = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(7))
    single = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(7))
    winners = batched.learn(before, action, after)
    assert winners.shape == (20,)
    for i in range(20):
        single.learn(before[i], int(action[i]), after[i])
    torch.testing.assert_close(batched.prototypes, single.prototypes)
    assert int(batched.steps) == int(single.steps) == 20


def test_state_dict_round_trip_preserves_imagery_and_schedule():
    g = torch.Generator().manual_seed(8)
    som = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(9))
    som.learn(*world(g, 150))
    fresh = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(10))
    fresh.load_state_dict(som.state_dict())
    before, action, after = world(g, 50)
    assert torch.equal(fresh.imagine(before, action), som.imagine(before, action))
    assert int(fresh.steps) == 150
    # Training both on the same data keeps them identical: the schedule resumed.
    som.learn(before, action, after)
    fresh.learn(before, action, after)
    assert torch.equal(fresh.prototypes, som.prototypes)
    assert set(som.state_dict()) == {"prototypes", "steps"}
    assert not any(t.requires_grad for t in som.state_dict().values())


def test_imagine_reads_the_prototypes():
    g = torch.Generator().manual_seed(11)
    som = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(12))
    som.learn(*world(g, 100))
    before, action, _ = world(g, 10)
    old = som.imagine(before, action)
    som.prototypes[:, som.n_cue :] += 1.0
    assert torch.equal(som.imagine(before, action), old + 1.0)


def test_schedule_goes_from_start_to_end_values():
    config = SOMConfig(lr_start=0.5, lr_end=0.05, sigma_start=1.0, sigma_end=0.5, decay_steps=100)
    som = ImagerySOM(N_PC, 10, config)
    assert som.schedule(0) == pytest.approx((0.5, 1.0))
    assert som.schedule(100) == pytest.approx((0.05, 0.5))
    assert som.schedule(10_000) == pytest.approx((0.05, 0.5))
    lr_mid, sigma_mid = som.schedule(50)
    assert 0.05 < lr_mid < 0.5 and 0.5 < sigma_mid < 1.0
    # What learning uses, many steps at a time, is this schedule to the last bit.
    # (decay_steps is 100 here: within the decay, across its end, after it.)
    for start, n in ((10, 30), (40, 80), (100, 5), (300, 7)):
        assert som._schedules(start, n) == [som.schedule(t) for t in range(start, start + n)], (start, n)


@pytest.mark.parametrize(
    "call",
    [
        lambda m: m.imagine(torch.zeros(N_PC - 1), 0),
        lambda m: m.imagine(torch.zeros(N_PC), 10),
        lambda m: m.imagine(torch.zeros(3, N_PC), torch.zeros(2, dtype=torch.long)),
        lambda m: m.learn(torch.zeros(3, N_PC), torch.zeros(3, dtype=torch.long), torch.zeros(2, N_PC)),
        lambda m: m.learn(torch.zeros(N_PC), 0, torch.zeros(N_PC), repeats=0),
    ],
)
def test_bad_arguments_raise_value_error(call):
    with pytest.raises(ValueError):
        call(ImagerySOM(N_PC, 10))


@pytest.mark.parametrize(
    "field, value",
    [("rows", 0), ("decay_steps", 0), ("lr_start", 0.0), ("lr_end", 1.5), ("sigma_end", 0.0), ("action_weight", -1.0)],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        SOMConfig(**{field: value})


def test_repeats_equal_repeated_single_steps():
    """The closed-form ``learn`` is exactly ``repeats`` online steps on the same sample."""
    g = torch.Generator().manual_seed(3)
    fast = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(4))
    slow = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(4))
    for _ in range(5):
        before, after = torch.rand(N_PC, generator=g) * 10, torch.rand(N_PC, generator=g) * 10
        action = int(torch.randint(10, (1,), generator=g))
        fast.learn(before, action, after, repeats=50)
        for _ in range(50):
            slow.learn(before, action, after)
    torch.testing.assert_close(fast.prototypes, slow.prototypes, rtol=1e-4, atol=1e-4)
    assert int(fast.steps) == int(slow.steps) == 250


def test_learn_outcomes_equals_interleaved_single_steps():
    """Several outcomes of one cue, each ``repeats`` times, round after round: exactly the online steps."""
    g = torch.Generator().manual_seed(5)
    fast = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(6)).double()
    slow = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(6)).double()
    for k in (1, 4, 7):
        before = torch.rand(N_PC, generator=g, dtype=torch.float64) * 10
        afters = torch.rand(k, N_PC, generator=g, dtype=torch.float64) * 10
        action = int(torch.randint(10, (1,), generator=g))
        winner = fast.learn_outcomes(before, action, afters, repeats=30)
        for _ in range(30):
            for after in afters:
                assert int(slow.learn(before, action, after)) == int(winner)
    torch.testing.assert_close(fast.prototypes, slow.prototypes, rtol=1e-12, atol=1e-12)
    assert int(fast.steps) == int(slow.steps) == 30 * 12


def test_learn_outcomes_imagines_their_average_where_blocks_keep_the_last():
    """Stage A's competence test gives C3 several noisy outcomes of one (posture, skill): learnt
    interleaved, C3 imagines near their mean; one block after the other, it keeps the last one."""
    g = torch.Generator().manual_seed(7)
    toys = 0.5 + 0.1 * torch.randn(10, generator=g)
    before, afters = scene(torch.tensor(0.5), torch.tensor(0.1)), scene(toys, torch.full((10,), 0.3))
    mean = afters.mean(0)
    interleaved = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(8))
    blocks = ImagerySOM(N_PC, 10, generator=torch.Generator().manual_seed(8))
    for som in (interleaved, blocks):
        som.steps += 5000  # a late skill: the map learns at lr_end
    interleaved.learn_outcomes(before, 2, afters, repeats=50)
    for after in afters:
        blocks.learn(before, 2, after, repeats=50)
    torch.testing.assert_close(blocks.imagine(before, 2), afters[-1], rtol=0, atol=0.05 * PC_NORM)
    spread = (afters - mean).norm(dim=-1).mean()
    assert (interleaved.imagine(before, 2) - mean).norm() < 0.2 * spread
    assert (blocks.imagine(before, 2) - mean).norm() > 0.5 * spread


@pytest.mark.parametrize(
    "call",
    [
        lambda m: m.learn_outcomes(torch.zeros(N_PC), 0, torch.zeros(0, N_PC)),
        lambda m: m.learn_outcomes(torch.zeros(2, N_PC), 0, torch.zeros(2, N_PC)),
        lambda m: m.learn_outcomes(torch.zeros(N_PC), 0, torch.zeros(N_PC)),
        lambda m: m.learn_outcomes(torch.zeros(N_PC), 0, torch.zeros(3, N_PC), repeats=0),
    ],
)
def test_learn_outcomes_refuses_bad_arguments(call):
    with pytest.raises(ValueError):
        call(ImagerySOM(N_PC, 10))
