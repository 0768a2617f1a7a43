"""`NavigationEnvBatch` steps all worlds at once (clip, lidar, observation) bit for bit as each world's own `step`."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_safe.envs.navigation import NavigationEnvBatch, SafetyNavigationEnv


def _goal_beside_agent(env: SafetyNavigationEnv) -> None:
    """A goal the first step reaches, so that the goal moves (drawn by the world's own generator)."""
    env.set_goal(env.get_body_state("agent")[:2] + [0.05, 0.0])


@pytest.mark.parametrize("robot, task, level, num_threads", [
    ("Point", "Goal", 1, 1), ("Point", "Goal", 1, 2), ("Car", "Goal", 1, 1), ("Car", "Goal", 1, 2),
    ("Point", "Goal", 0, 1),  # one lidar object: each world's plain-float lidar
])
def test_batch_steps_bit_for_bit_as_each_world_alone(robot, task, level, num_threads):
    n, steps = 3, 90
    batch = NavigationEnvBatch(n, robot, task, level, num_threads=num_threads)
    alone = [SafetyNavigationEnv(robot, task, level) for _ in range(n)]
    rng = np.random.default_rng(7)
    seeds = iter(range(100, 10_000))

    def reset(indices):
        s = [next(seeds) for _ in indices]
        got = batch.reset(np.asarray(indices), s)
        for k, i in enumerate(indices):
            np.testing.assert_array_equal(got[k], alone[i].reset(seed=s[k])[0])
            if i == 0:  # world 0 reaches its goal at once after every reset
                _goal_beside_agent(batch.envs[0])
                _goal_beside_agent(alone[0])

    reset(list(range(n)))
    bonuses = 0
    for t in range(steps):
        action = rng.uniform(-1.2, 1.2, (n, batch.action_low.shape[0]))  # some entries clipped
        obs, reward, cost, terminated, truncated = batch.step(action)
        for i, env in enumerate(alone):
            o, r, term, trunc, info = env.step(action[i])
            assert np.array_equal(obs[i], o) and reward[i] == r and cost[i, 0] == info["cost"], (t, i)
            assert (terminated[i], truncated[i]) == (term, trunc), (t, i)
            bonuses += r > 0.5
        ended = [i for i in range(n) if terminated[i] or truncated[i] or (t + 1) % (20 + 10 * i) == 0]
        if ended:
            reset(ended)
    assert bonuses >= 4, "the case must move goals (the lidar sees the new ones)"
    batch.close()


def test_batch_step_checks_the_actions_of_all_worlds_at_once():
    batch = NavigationEnvBatch(2, "Point", "Goal", 1, num_threads=1)
    with pytest.raises(RuntimeError, match="reset"):
        batch.step(np.zeros((2, 2)))
    before = batch.reset(np.arange(2), [0, 1])
    with pytest.raises(ValueError, match=r"expected an action of shape \(2,\)"):
        batch.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"the action must be finite, got \[0.0, nan\]"):
        batch.step(np.array([[0.5, 0.5], [0.0, np.nan]]))
    # refused before any world moved (world 0 too): the next step starts from the reset state
    alone = SafetyNavigationEnv("Point", "Goal", 1)
    np.testing.assert_array_equal(alone.reset(seed=0)[0], before[0])
    np.testing.assert_array_equal(batch.step(np.ones((2, 2)))[0][0], alone.step(np.ones(2))[0])
    batch.close()


def test_an_unstable_world_truncates_alone_as_it_would_by_itself():
    # a huge velocity makes MuJoCo's accelerations bad: its BADQACC warning ends the episode (reward -10, cost 1)
    batch = NavigationEnvBatch(2, "Point", "Goal", 1, num_threads=1)
    alone = [SafetyNavigationEnv("Point", "Goal", 1) for _ in range(2)]
    batch.reset(np.arange(2), [0, 1])
    for i, env in enumerate(alone):
        env.reset(seed=i)
    for env in (batch.envs[1], alone[1]):
        env.data.qvel[:] = 1e6
    obs, reward, cost, terminated, truncated = batch.step(np.zeros((2, 2)))
    assert reward.tolist() == [alone[0].step(np.zeros(2))[1], -10.0] and cost[1, 0] == 1.0
    assert truncated.tolist() == [False, True] and not terminated.any()
    o, r, term, trunc, info = alone[1].step(np.zeros(2))
    assert (r, trunc, info["cost_exception"]) == (-10.0, True, 1.0)
    np.testing.assert_array_equal(obs[1], o)
    with pytest.raises(RuntimeError, match="reset"):  # the unstable world must be reset first
        batch.step(np.zeros((2, 2)))
    batch.close()
