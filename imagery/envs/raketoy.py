"""The rake-and-toy task as a Gymnasium environment (:class:`RakeToyEnv`).

An episode is one trial of stage B (:mod:`imagery.sequencing`) with an agent in
the infant's place: the arm starts in posture 1 (rake behind the toy) or 4 (rake
far from it), the toy at its start; each step performs one movement through the
table's physics (:meth:`imagery.playground.Playground.perform`).

Observation
    the PC layer the infant sees (``Box(0, pc_norm, (n_pc,), float32)``: the
    camera's red and green detection, pooled; :mod:`imagery.vision`).
Action
    ``actions="skills"``: ``Discrete(n)``, the n acquired skills of an infant (in
    the checkpoint's order; ``info["dmp"]`` and ``info["event"]`` say which).
    ``actions="dmp"``: ``Box(-1, 1, (35,), float32)``, a skill's DMP parameters
    divided by their range: 7 goal offsets from the current posture (times
    :data:`GOAL_RANGE` rad), then 4 shape weights per joint (times :data:`WEIGHT_RANGE`).
Reward
    1 when the toy is retrieved (the physics: the toy within the infant's reach,
    :meth:`~imagery.playground.Playground.retrieved`), which ends the episode
    (``terminated``); 0 otherwise. After :attr:`RakeToyEnv.attempts` attempts (the infant's
    ``sequencing.attempts``; :data:`ATTEMPTS_PER_EPISODE` without an infant) the episode is ``truncated``.
Seeding
    ``reset(seed=...)`` seeds ``np_random``, which draws the start posture when
    ``posture`` is None (1 or 4, equally likely); the physics is deterministic and
    movements are performed without execution noise, so a seed fixes the episode.
    ``reset(options={"posture": 4})`` chooses the posture for one episode.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from .. import tasks
from ..limits import show
from ..playground import N_PARAMS, shared_playground
from ..sequencing import TEST_POSTURES, SequencingConfig

if TYPE_CHECKING:
    from ..infant import Infant

__all__ = ["RakeToyEnv", "infant_policy", "ACTIONS", "ATTEMPTS_PER_EPISODE", "GOAL_RANGE", "WEIGHT_RANGE"]

ACTIONS = ("skills", "dmp")
#: Attempts per episode, as a trial of stage B: the default
#: :attr:`~imagery.sequencing.SequencingConfig.attempts` (an infant's environment, ``actions="skills"``,
#: takes its own config's).
ATTEMPTS_PER_EPISODE = SequencingConfig().attempts
#: A Box action of 1 is a goal offset of this many radians...
GOAL_RANGE = 1.0
#: ... and a shape weight of this much (PI^BB explores weights with std 80).
WEIGHT_RANGE = 200.0


def _posture(where: str, posture: object, allow_none: bool) -> int | None:
    """A test posture as a Python int (1 or 4; None where allowed): a bool or a float is not a posture,
    however it compares (``True == 1``, ``4.0 == 4``)."""
    if posture is None and allow_none:
        return None
    if isinstance(posture, (bool, np.bool_)) or not isinstance(posture, (int, np.integer)) or int(posture) not in TEST_POSTURES:
        either = ", or None (either, drawn at reset)" if allow_none else ""
        raise ValueError(f"{where} must be the integer 1 or 4{either}, got {show(posture)}")
    return int(posture)


class RakeToyEnv(gym.Env):
    """Pull the toy within reach with the rake, in at most :attr:`attempts` movements (module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, actions: str = "skills", checkpoint: str | Path | None = None, posture: int | None = None,
                 render_mode: str | None = None) -> None:
        if actions not in ACTIONS:
            raise ValueError(f"actions must be one of {', '.join(ACTIONS)}, got {actions!r}")
        posture = _posture("posture", posture, allow_none=True)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.actions, self.posture, self.render_mode = actions, posture, render_mode
        self.infant: Infant | None = None
        #: Movements per episode before it is truncated.
        self.attempts = ATTEMPTS_PER_EPISODE
        if actions == "skills":
            from .. import shipped
            from ..infant import Infant

            self.infant = Infant.load(shipped.path(22) if checkpoint is None else checkpoint)
            if not self.infant.skills:
                raise ValueError(f"{checkpoint}: this infant has no skills (develop it first)")
            self.playground = self.infant.playground
            self.attempts = self.infant.config.sequencing.attempts
            self.action_space = spaces.Discrete(len(self.infant.skills))
        else:
            if checkpoint is not None:
                raise ValueError("checkpoint is for actions='skills'; actions='dmp' takes raw DMP parameters")
            self.playground = shared_playground(goals="offset")
            self.action_space = spaces.Box(-1.0, 1.0, (N_PARAMS,), np.float32)
        if self.playground.goals != "offset":
            raise ValueError("RakeToyEnv reads goals as offsets (InfantConfig.skill_goals = 'offset')")
        pc_norm = self.playground.camera.config.pc_norm
        self.observation_space: spaces.Box = spaces.Box(0.0, float(pc_norm), (self.playground.n_pc,), np.float32)
        self._scale = torch.cat([torch.full((7,), GOAL_RANGE), torch.full((N_PARAMS - 7,), WEIGHT_RANGE)])
        self._q: Any = None  # the arm, the toy and what is seen (tensors), from reset() on
        self._toy: Any = None
        self._seen: Any = None
        self._attempt = 0
        self._ended = False  # terminated or truncated: step() needs a reset() first

    def _observation(self) -> np.ndarray:
        high = self.observation_space.high
        return np.clip(self._seen[0].numpy().astype(np.float32), 0.0, high)

    def _info(self) -> dict:
        return {"attempt": self._attempt, "posture": self._start, "toy": self._toy[0].tolist()}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options is not None and "posture" in options:
            posture = _posture("options['posture']", options["posture"], allow_none=True)
        else:
            posture = self.posture
        if posture is None:
            posture = int(self.np_random.choice(TEST_POSTURES))
        pg = self.playground
        self._start = posture
        self._q = pg.posture(posture)[None].clone()
        self._toy = pg.toy_start[None].clone()
        self._seen = pg.posture_view(posture)[None].clone()
        self._attempt = 0
        self._ended = False
        return self._observation(), self._info()

    def _theta(self, action: Any) -> tuple[torch.Tensor, dict]:
        if self.actions == "skills":
            assert self.infant is not None and isinstance(self.action_space, spaces.Discrete)  # actions="skills" loaded one
            if not self.action_space.contains(action):
                raise ValueError(f"action must be an int in [0, {self.action_space.n}), got {action!r}")
            skill = self.infant.skills[int(action)]
            return self.infant.theta[skill.dmp][None], {"dmp": skill.dmp, "event": skill.event}
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (N_PARAMS,) or not np.isfinite(a).all():
            raise ValueError(f"action must be {N_PARAMS} finite numbers, got shape {a.shape}")
        return (torch.from_numpy(np.clip(a, -1.0, 1.0)) * self._scale)[None], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._q is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        theta, info = self._theta(action)
        with torch.no_grad():
            outcome = self.playground.perform(theta, self._q, self._toy)
        self._q, self._toy, self._seen = outcome.q_end, outcome.toy_end, outcome.seen_after
        self._attempt += 1
        retrieved = bool(tasks.retrieved(self._toy, self.playground.table.config)[0])
        truncated = not retrieved and self._attempt >= self.attempts
        info = self._info() | info | {"retrieved": retrieved, "rejected": bool(outcome.rejected[0])}
        self._ended = retrieved or truncated
        return self._observation(), 1.0 if retrieved else 0.0, retrieved, truncated, info

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: the camera's image (H, W, 3) uint8 of the table now."""
        if self.render_mode != "rgb_array" or self._q is None:
            return None
        image = self.playground.camera.render(self._q, self._toy)[0]
        return (image.permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8).numpy()


def infant_policy(infant: Infant, generator: np.random.Generator) -> Callable[[object], int]:
    """The reactive child's choice of a developed ``infant`` as a policy for ``RakeToy-v0``.

    Returns ``policy(observation) -> action``: a softmax over the infant's PMC
    activation (C1 affordance + C4 value, :mod:`imagery.sequencing`) among its
    acquired skills, drawn with ``generator``, as the index of the skill in
    ``infant.skills`` (the environment's action).
    """
    from ..sequencing import ReactiveChild

    child = ReactiveChild(infant)
    index = {skill.dmp: i for i, skill in enumerate(infant.skills)}

    def policy(observation: object) -> int:
        x = torch.as_tensor(np.asarray(observation), dtype=torch.float32)[None]
        p = child.probabilities(x)[0].double().numpy()
        dmp = int(generator.choice(len(p), p=p / p.sum()))
        return index[dmp]

    return policy
