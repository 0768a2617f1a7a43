"""`NavigationEnvBatch`: N navigation worlds stepped together in one process.

The Python bindings' `mj_step` holds the GIL (a thread pool over `mj_step` gains nothing,
measured), so with `num_threads > 1` the physics of all worlds runs in one call of MuJoCo's
own thread pool, `mujoco.batch.Batch` (persistent, one model per world; bit-identical
to stepping each world alone). Each world's `MjData` is then refreshed from the batch
(a few microseconds) and the rewards and costs are computed per world (a few Python
floats each); the action clip, the non-finite check and the lidar (`LidarBatch`) run once
over all worlds, into an observation array whose rows are the worlds' own observation
buffers. Every number is bit for bit what each world's own `step` gives (tested).
`benchmarks/nav_throughput.py` measures the gain against a single env,
`benchmarks/physics_ratio.py` the rollout against the bare physics.

>>> import numpy as np
>>> from torchrl_safe.envs.navigation.batch import NavigationEnvBatch
>>> batch = NavigationEnvBatch(3, "Point", "Goal", 1)
>>> batch.reset(np.arange(3), [0, 1, 2]).shape
(3, 60)
>>> obs, reward, cost, terminated, truncated = batch.step(np.zeros((3, 2)))
>>> cost.shape
(3, 1)
>>> batch.close()
"""

from __future__ import annotations

import os
from typing import Sequence

import mujoco
import numpy as np

from ..action_check import checked_action
from ..batch import EnvBatch
from .env import SafetyNavigationEnv
from .geometry import LidarBatch

__all__ = ["NavigationEnvBatch", "make_navigation_batch"]


class NavigationEnvBatch(EnvBatch):
    """N `SafetyNavigationEnv` of one task, stepped in one process.

    Args:
        num_envs: number of worlds N.
        robot: `"Point"`, `"Car"`, `"Doggo"`, `"Racecar"` or `"Ant"` (see
            `SafetyNavigationEnv`).
        task: `"Goal"`, `"Button"` or `"Push"`.
        level: 0, 1 or 2.
        num_threads: threads of MuJoCo's batch, a positive int (more than N are N); `None`
            uses `min(N, os.cpu_count())`; 1 steps the worlds one after the other with plain
            `mj_step`.
        **env_kwargs: passed to each `SafetyNavigationEnv` (e.g. `faithful_ccd`).

    `step` does not reset finished worlds: the caller resets them (TorchRL's `"_reset"`
    mask does). `cost` is the indicator, shape `[N, 1]`.
    """

    num_costs = 1

    def __init__(
        self,
        num_envs: int,
        robot: str = "Point",
        task: str = "Goal",
        level: int = 1,
        num_threads: int | None = None,
        **env_kwargs,
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}.")
        if num_threads is not None and (not isinstance(num_threads, (int, np.integer))
                                        or isinstance(num_threads, (bool, np.bool_)) or num_threads < 1):
            raise ValueError(f"num_threads must be None or a positive int, got {num_threads!r}.")
        self.envs = [SafetyNavigationEnv(robot, task, level, **env_kwargs) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.observation_size = int(self.envs[0].observation_space.shape[0])
        space = self.envs[0].action_space
        self.action_low = np.asarray(space.low, dtype=np.float64)
        self.action_high = np.asarray(space.high, dtype=np.float64)
        n, d = num_envs, self.observation_size
        self._obs = np.zeros((n, d))
        for i, env in enumerate(self.envs):  # each world writes its observation into its row
            env._obs = self._obs[i]
        counts = [g.count for g in self.envs[0].config.groups]
        self._lidar = LidarBatch(counts, n, max_dist=self.envs[0].config.lidar_max_dist) if sum(counts) > 1 else None
        if self._lidar is not None:  # each world's lidar positions live in the batch's array
            for i, env in enumerate(self.envs):
                env._share_lidar_positions(self._lidar.positions[i])
        self._sensor_size = self.envs[0].config.robot.sensor_size
        self._agent_pos = np.zeros((n, 3))
        self._agent_mat = np.zeros((n, 9))
        self._reward = np.zeros(n)
        self._cost = np.zeros((n, 1))
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)
        if num_threads is None:
            num_threads = min(num_envs, os.cpu_count() or 1)
        self.num_threads = min(int(num_threads), num_envs)
        self._mb = None
        if self.num_threads > 1:
            from mujoco import batch as mjbatch

            env0 = self.envs[0]
            self._mb = mjbatch.Batch(env0.model, nsim=num_envs, nthread=self.num_threads, persistent=True)
            self._mb.set_models([e.model for e in self.envs])
            self._spec = mujoco.mjtState.mjSTATE_INTEGRATION
            self._b_ctrl = self._mb.bind("ctrl")
            self._b_xpos, self._b_xmat = self._mb.bind("xpos"), self._mb.bind("xmat")
            self._gremlins = env0._gremlin_mocap
            if self._gremlins is not None:
                self._b_time = self._mb.bind("time")
                self._b_mocap = self._mb.bind("mocap_pos")
                self._travel, self._gz = env0._travel, env0._gremlin_z
            for i in range(num_envs):
                self._push(i)

    def _push(self, i: int) -> None:
        """Copy world i's state (after a reset) into the batch."""
        env = self.envs[i]
        mujoco.mj_getState(env.model, env.data, self._mb.state[i], self._spec)

    def reset(self, indices: np.ndarray, seeds: Sequence[int | None],
              options: Sequence[dict | None] | None = None) -> np.ndarray:
        out = np.empty((len(indices), self.observation_size))
        options = [None] * len(indices) if options is None else options
        for k, (i, seed, opt) in enumerate(zip(indices, seeds, options)):
            out[k] = self.envs[i].reset(seed=None if seed is None else int(seed), options=opt)[0]
        if self._mb is not None and len(indices):
            self._mb.set_models([e.model for e in self.envs])  # reset edits the models
            for i in indices:
                self._push(int(i))
        return out

    def _clipped(self, actions: np.ndarray) -> np.ndarray:
        """The actions `[N, nu]` clipped to the bounds, after the checks each world's step makes."""
        envs = self.envs
        if not all(env._episode_ready for env in envs):
            raise RuntimeError("Call reset() before step().")
        if actions.shape[1] != len(self.action_low):  # the message of the world's own check
            checked_action(actions[0], self.action_low.shape, envs[0].config)
        ctrl = np.clip(actions, self.action_low, self.action_high)
        if np.isnan(ctrl).any():  # an infinite entry is clipped; NaN survives the clip
            bad = int(np.flatnonzero(np.isnan(ctrl).any(axis=1))[0])
            raise ValueError(f"the action must be finite, got {actions[bad].tolist()}.")
        return ctrl

    def _write_obs(self) -> None:
        """Every world's observation (its row of `_obs`): sensors, the lidar of all at once, the task's touch."""
        envs, s = self.envs, self._sensor_size
        for env in envs:
            env._write_sensor_obs()
        lidar = self._lidar
        if lidar is None:  # one object (plain floats) or none
            for env in envs:
                env._lidar(env._agent_pos, env._agent_mat, env._obs[s:])
        elif self._mb is not None:  # the agents' poses of all worlds, as the batch left them
            agent = envs[0]._agent
            lidar(self._b_xpos[:, agent], self._b_xmat[:, agent], self._obs[:, s:])
        else:
            for i, env in enumerate(envs):
                self._agent_pos[i], self._agent_mat[i] = env._agent_pos, env._agent_mat
            lidar(self._agent_pos, self._agent_mat, self._obs[:, s:])
        for env in envs:
            env._rules.observe(env._obs)

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        ctrl = self._clipped(actions)
        envs = self.envs
        if self._mb is None:
            for i, env in enumerate(envs):
                env._dctrl[:] = ctrl[i]
                env._physics()
        else:
            mb = self._mb
            self._b_ctrl[:] = ctrl
            acc = mujoco.mjtStage.mjSTAGE_ACC
            if self._gremlins is None:
                mb.step(nstep=10, stage=acc)
            else:
                g, tr, z = self._gremlins, self._travel, self._gz
                for k in range(10):
                    t = self._b_time
                    self._b_mocap[:, g, 0] = (np.sin(t) * tr)[:, None]
                    self._b_mocap[:, g, 1] = (np.cos(t) * tr)[:, None]
                    self._b_mocap[:, g, 2] = z
                    mb.step(nstep=1, stage=acc if k == 9 else mujoco.mjtStage.mjSTAGE_NONE)
            for i, env in enumerate(envs):
                mb.get_data(i, env.data)
        reward, cost, terminated, truncated = self._reward, self._cost, self._terminated, self._truncated
        for i, env in enumerate(envs):
            reward[i], terminated[i], truncated[i], _ = env._update_after_physics()
            cost[i, 0] = env._cost
        self._write_obs()
        return (
            self._obs.copy(),
            self._reward.copy(),
            self._cost.copy(),
            self._terminated.copy(),
            self._truncated.copy(),
        )

    def close(self) -> None:
        self._mb = None
        for env in self.envs:
            env.close()


def make_navigation_batch(num_envs: int, **kwargs) -> NavigationEnvBatch:
    """`TaskSpec.batch_entry_point` of the navigation tasks."""
    return NavigationEnvBatch(num_envs, **kwargs)
