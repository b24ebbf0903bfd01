"""Gymnasium environments of the rake-and-toy task (the extra ``gym``).

Install Gymnasium with the package: ``pip install -e ".[gym]"`` in a clone,
``pip install "icub-imagery[gym]"`` otherwise.

Importing this package registers them:

``imagery/RakeToy-v0``
    actions are an infant's skills (``Discrete``, one per acquired skill of a
    checkpoint; default: the shipped 22-month infant).
``imagery/RakeToyDMP-v0``
    actions are a skill's 35 DMP parameters (``Box`` in [-1, 1], scaled by
    :data:`~imagery.envs.raketoy.GOAL_RANGE` and :data:`~imagery.envs.raketoy.WEIGHT_RANGE`).

Both are :class:`~imagery.envs.raketoy.RakeToyEnv` (``actions="skills"`` or
``"dmp"``): the observation is the PC layer (the camera's colour detection), the
reward 1 when the toy is retrieved, at most 5 attempts an episode.

>>> import gymnasium as gym
>>> import imagery.envs
>>> env = gym.make("imagery/RakeToy-v0", posture=4)
>>> obs, info = env.reset(seed=0)
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .raketoy import ACTIONS, ATTEMPTS_PER_EPISODE, GOAL_RANGE, WEIGHT_RANGE, RakeToyEnv, infant_policy

__all__ = ["RakeToyEnv", "infant_policy", "ACTIONS", "ATTEMPTS_PER_EPISODE", "GOAL_RANGE", "WEIGHT_RANGE", "IDS"]

#: The registered ids and the ``actions`` each one fixes.
IDS = {"imagery/RakeToy-v0": "skills", "imagery/RakeToyDMP-v0": "dmp"}

for _id, _actions in IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="imagery.envs.raketoy:RakeToyEnv", kwargs={"actions": _actions})
