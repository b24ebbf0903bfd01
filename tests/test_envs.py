"""imagery.envs: the Gymnasium task (registered ids, check_env, a random and an infant's policy)."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import imagery.envs  # noqa: E402  (registers the ids)
from gymnasium.utils.env_checker import check_env  # noqa: E402
from imagery.chain import abilities  # noqa: E402
from imagery.envs import ATTEMPTS_PER_EPISODE, IDS, RakeToyEnv, infant_policy  # noqa: E402


@pytest.fixture(scope="module")
def skills_env():
    return gym.make("imagery/RakeToy-v0")


def test_registered():
    assert set(IDS) == {"imagery/RakeToy-v0", "imagery/RakeToyDMP-v0"}
    for name in IDS:
        assert name in gym.registry


@pytest.mark.parametrize("name", sorted(IDS))
def test_check_env(name):
    env = gym.make(name, render_mode="rgb_array")
    check_env(env.unwrapped)
    frame = env.unwrapped.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_spaces(skills_env):
    env = skills_env.unwrapped
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == len(env.infant.skills)
    assert env.observation_space.shape == (env.playground.n_pc,)
    box = gym.make("imagery/RakeToyDMP-v0").unwrapped
    assert isinstance(box.action_space, gym.spaces.Box) and box.action_space.shape == (35,)
    assert RakeToyEnv(actions="dmp").action_space == box.action_space  # the option, as the second id


def episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    rewards, steps = [], 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        assert env.observation_space.contains(obs)
        rewards.append(reward)
        steps += 1
        if terminated or truncated:
            return rewards, steps, terminated, info


def test_random_policy_and_seeding(skills_env):
    skills_env.action_space.seed(0)
    for seed in range(3):
        rewards, steps, terminated, info = episode(skills_env, lambda _: skills_env.action_space.sample(), seed)
        assert 1 <= steps <= ATTEMPTS_PER_EPISODE
        assert set(rewards) <= {0.0, 1.0} and sum(rewards) == (1.0 if terminated else 0.0)
        assert terminated == info["retrieved"] and (terminated or steps == ATTEMPTS_PER_EPISODE)
    # reset(seed=...) fixes the start posture; options choose it
    first = [skills_env.reset(seed=s)[1]["posture"] for s in range(6)]
    assert first == [skills_env.reset(seed=s)[1]["posture"] for s in range(6)]
    assert set(first) <= {1, 4}
    assert skills_env.reset(seed=0, options={"posture": 4})[1]["posture"] == 4


def test_a_developed_infants_policy(skills_env):
    """The shipped 22-month infant's own choice: its pull skill retrieves from posture 1 in one move,
    and the infant's softmax policy (untrained: C1 affords its two left sweeps at posture 1 as much
    as its pull, so it retrieves rarely, in 1 of these 20 episodes) plays whole episodes."""
    env = skills_env.unwrapped
    infant = env.infant
    can = abilities(infant)
    pulls = [i for i, s in enumerate(can.skills) if s.at(1).retrieved]
    assert pulls, "the shipped infant has a skill that retrieves from posture 1"
    env.reset(seed=0, options={"posture": 1})
    _, reward, terminated, _, info = env.step(pulls[0])
    assert reward == 1.0 and terminated and info["dmp"] == infant.skills[pulls[0]].dmp
    policy = infant_policy(infant, np.random.default_rng(0))
    results = [episode(env, policy, seed) for seed in range(20)]
    assert all(1 <= r[1] <= ATTEMPTS_PER_EPISODE for r in results)
    assert any(r[2] for r in results), "the infant's policy never retrieved the toy in 20 episodes"


def test_bad_input():
    with pytest.raises(ValueError, match="actions must be"):
        RakeToyEnv(actions="joints")
    with pytest.raises(ValueError, match="posture"):
        RakeToyEnv(actions="dmp", posture=2)
    # A bool or a float compares equal to a posture (True == 1, 4.0 == 4) and used to fail inside torch at reset().
    for bad in (True, 4.0, np.float64(1.0), "4"):
        with pytest.raises(ValueError, match=r"^posture must be the integer 1 or 4, or None"):
            RakeToyEnv(actions="dmp", posture=bad)
    assert RakeToyEnv(actions="dmp", posture=np.int64(4)).reset(seed=0)[1]["posture"] == 4
    env = RakeToyEnv(actions="dmp")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(35, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="35 finite"):
        env.step(np.full(35, np.nan, np.float32))


def test_options_posture_must_be_an_integer():
    env = RakeToyEnv(actions="dmp")
    for bad in (1.0, True, np.bool_(True), [4]):
        with pytest.raises(ValueError, match=r"^options\['posture'\] must be the integer 1 or 4"):
            env.reset(seed=0, options={"posture": bad})
    assert env.reset(seed=0, options={"posture": None})[1]["posture"] in (1, 4)  # drawn


def test_step_after_the_episode_ended_raises(skills_env):
    """Gymnasium's convention: after terminated or truncated, reset() before step().  A terminated
    episode used to pay reward 1.0 again on every further step."""
    env = skills_env.unwrapped
    pull = max((i for i, s in enumerate(env.infant.skills) if s.event == "pull"), key=lambda i: env.infant.skills[i].by_posture[0])
    env.reset(seed=0, options={"posture": 1})
    _, reward, terminated, truncated, _ = env.step(pull)  # the shipped 22-month infant's best pull from posture 1 retrieves
    assert (reward, terminated, truncated) == (1.0, True, False)
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(pull)
    box = RakeToyEnv(actions="dmp")
    box.reset(seed=0, options={"posture": 4})
    still = np.zeros(35, np.float32)
    ends = [box.step(still)[3] for _ in range(ATTEMPTS_PER_EPISODE)]
    assert ends == [False] * (ATTEMPTS_PER_EPISODE - 1) + [True]  # truncated
    with pytest.raises(RuntimeError, match="the episode has ended"):
        box.step(still)
    box.reset(seed=1)
    box.step(still)  # a new episode steps again


def test_an_infants_episode_has_as_many_attempts_as_its_stage_b_trials(tmp_path):
    """An episode is a trial of stage B: an infant whose config gives a trial 2 attempts is truncated after 2."""
    from dataclasses import replace

    from imagery import shipped
    from imagery.infant import Infant

    infant = Infant.load(shipped.path(22))
    infant.config = replace(infant.config, sequencing=replace(infant.config.sequencing, attempts=2))
    env = RakeToyEnv(checkpoint=infant.save(tmp_path / "two-attempts.safetensors"))
    assert env.attempts == 2 and RakeToyEnv(actions="dmp").attempts == ATTEMPTS_PER_EPISODE == 5
    for seed in range(3):
        _, steps, terminated, _ = episode(env, lambda _: seed % env.action_space.n, seed)
        assert steps <= 2 and (terminated or steps == 2)
