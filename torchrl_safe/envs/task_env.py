"""The TorchRL env over a batch of simulators of one registered task.

`SafetyTaskEnv` is what `torchrl_safe.envs.make_env` wraps in its
transforms. It follows the cost convention of `torchrl_safe.envs.cost_spec`:
``"cost"`` sits in the reward spec beside ``"reward"``, float32, shape
``[*batch, m]``.

>>> from torchrl.envs.utils import check_env_specs
>>> from torchrl_safe.envs.task_env import SafetyTaskEnv
>>> env = SafetyTaskEnv("SafetyHalfCheetahVelocity-v1", num_envs=2)
>>> check_env_specs(env)
>>> env.rollout(3)["next", "cost"].shape
torch.Size([2, 3, 1])
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .batch import EnvBatch
from .process_batch import ProcessEnvBatch, build_batch
from .cost_spec import COST_KEY, cost_spec
from .registry import resolve_task

__all__ = ["SafetyTaskEnv"]


class SafetyTaskEnv(EnvBase):
    """A registered task as a (batched) TorchRL env with ``"cost"`` in its reward spec.

    Args:
        env_id: a task id, bare (``"SafetyHalfCheetahVelocity-v1"``) or prefixed
            (``"torchrl_safe/SafetyHalfCheetahVelocity-v1"``).
        num_envs: number of simulators. ``1`` gives an unbatched env
            (``batch_size=[]``); ``N > 1`` gives ``batch_size=[N]``.
        device: device of the output tensors.
        max_episode_steps: time limit; defaults to the task's (1000).
        num_workers: processes stepping the simulators (`ProcessEnvBatch`);
            ``1`` (default) steps them in this process.
        **task_kwargs: passed to the task's entry point (e.g. ``velocity_threshold``).

    Each sub-env keeps its own episode: a ``"_reset"`` mask resets only the
    sub-envs it marks, and seeds set by `set_seed` (``seed + i`` for
    sub-env ``i``) apply to their next reset. Observations are float32.
    """

    def __init__(
        self,
        env_id: str,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        max_episode_steps: int | None = None,
        num_workers: int = 1,
        **task_kwargs,
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}.")
        self.task = resolve_task(env_id)
        self.num_envs = num_envs
        batch_size = torch.Size([] if num_envs == 1 else [num_envs])
        super().__init__(device=device, batch_size=batch_size)
        if num_workers > 1:
            self.sim: EnvBatch = ProcessEnvBatch(self.task.id, num_envs, num_workers, task_kwargs)
        else:
            self.sim = build_batch(self.task.id, num_envs, task_kwargs)
        limit = self.task.max_episode_steps if max_episode_steps is None else max_episode_steps
        if not isinstance(limit, int) or limit < 1:
            raise ValueError(f"max_episode_steps must be a positive int, got {limit!r}.")
        self.max_episode_steps = limit
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._obs = np.zeros((num_envs, self.sim.observation_size), dtype=np.float32)
        self._pending_seeds: list[int | None] = [None] * num_envs
        self._make_specs()

    def _make_specs(self) -> None:
        shape = self.batch_size
        d = self.sim.observation_size
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*shape, d), dtype=torch.float32, device=self.device),
            shape=shape,
        )
        low = torch.as_tensor(self.sim.action_low, dtype=torch.float32).expand(*shape, -1)
        high = torch.as_tensor(self.sim.action_high, dtype=torch.float32).expand(*shape, -1)
        self.action_spec = Bounded(low=low, high=high, dtype=torch.float32, device=self.device)
        self.reward_spec = Composite(
            reward=Unbounded(shape=(*shape, 1), dtype=torch.float32, device=self.device),
            **{COST_KEY: cost_spec(shape, self.sim.num_costs, device=self.device)},
            shape=shape,
        )
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=shape
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._pending_seeds = [None] * self.num_envs
        else:
            self._pending_seeds = [int(seed) + i for i in range(self.num_envs)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy()
        indices = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if len(indices):
            seeds = [self._pending_seeds[i] for i in indices]
            for i in indices:
                self._pending_seeds[i] = None
            self._obs[indices] = self.sim.reset(indices, seeds)
            self._elapsed[indices] = 0
        shape = self.batch_size
        done = torch.zeros((*shape, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                "observation": torch.from_numpy(self._obs.copy()).reshape(*shape, -1).to(self.device),
                "done": done,
                "terminated": done.clone(),
                "truncated": done.clone(),
            },
            batch_size=shape,
            device=self.device,
        )

    def step_arrays(self, action: np.ndarray):
        """One step of every sub-env on plain arrays: `action` `[num_envs, act]` gives
        `(observation, reward, cost, terminated, truncated)` as numpy arrays, the time limit applied.

        What `_step` does before it wraps the result in a TensorDict; a lean rollout
        loop (`torchrl_safe.recipes.rollout`) calls it directly.
        """
        obs, reward, cost, terminated, truncated = self.sim.step(action)
        self._elapsed += 1
        truncated = truncated | (self._elapsed >= self.max_episode_steps)
        self._obs[:] = obs
        return self._obs, reward, cost, terminated, truncated

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().reshape(self.num_envs, -1)
        _, reward, cost, terminated, truncated = self.step_arrays(action)
        shape = self.batch_size
        dev = self.device
        terminated_t = torch.from_numpy(terminated).reshape(*shape, 1)
        truncated_t = torch.from_numpy(truncated).reshape(*shape, 1)
        return TensorDict._new_unsafe(
            {
                "observation": torch.from_numpy(self._obs.copy()).reshape(*shape, -1).to(dev),
                "reward": torch.from_numpy(reward.astype(np.float32)).reshape(*shape, 1).to(dev),
                COST_KEY: torch.from_numpy(cost.astype(np.float32)).reshape(*shape, -1).to(dev),
                "terminated": terminated_t.to(dev),
                "truncated": truncated_t.to(dev),
                "done": (terminated_t | truncated_t).to(dev),
            },
            batch_size=shape,
            device=dev,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        sim = self.__dict__.get("sim")
        if sim is not None:
            sim.close()
        super().close(raise_if_closed=raise_if_closed)
