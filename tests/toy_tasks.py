"""A tiny constrained task for the learning tests: seconds, not minutes.

Two action dimensions: ``a0`` earns reward and costs, ``a1`` earns reward for free.
Per step ``reward = clip(a0) + clip(a1)`` and ``cost = max(clip(a0), 0)``, 10 steps an
episode. Unconstrained, the optimum is ``a0 = 1``: episode cost 10. Under a limit d
the optimum keeps ``a0`` near ``d / 10`` while ``a1`` goes to 1.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from torchrl_safe.envs.registry import TaskSpec, register_task, task_ids

TOY_ID = "ToyRiskyReward-v0"
EPISODE_LENGTH = 10


class ToyRiskyRewardEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def _obs(self):
        return np.array([self._t / EPISODE_LENGTH, 1.0])

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._t += 1
        cost = float(max(a[0], 0.0))
        return self._obs(), float(a.sum()), False, False, {"cost": cost}


def register_toy_task() -> str:
    if TOY_ID not in task_ids():
        register_task(TaskSpec(TOY_ID, ToyRiskyRewardEnv, family="toy", max_episode_steps=EPISODE_LENGTH,
                               description="two-action toy: a0 pays reward and cost"))
    return TOY_ID


NAN_ID = "ToyNaNAfter-v0"


class ToyNaNAfterEnv(ToyRiskyRewardEnv):
    """The toy task, whose observations turn NaN after `nan_after` steps of the process (a simulator blowing up)."""

    steps = 0
    nan_after = 500

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        type(self).steps += 1
        if type(self).steps > self.nan_after:
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info


def register_nan_task() -> str:
    if NAN_ID not in task_ids():
        register_task(TaskSpec(NAN_ID, ToyNaNAfterEnv, family="toy", max_episode_steps=EPISODE_LENGTH,
                               description="the toy task, NaN observations after 500 steps"))
    return NAN_ID
