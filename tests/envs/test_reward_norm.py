"""`RunningRewardNorm`: OmniSafe's reward / cost normalisation, against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, RewardSum, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_safe.envs.transforms import RunningRewardNorm


class TableEnv(EnvBase):
    """Step t (0-based, counted over the env's life) gives reward ``rewards[t]`` (``[B]``) and cost ``costs[t]``
    (``[B, m]``); episodes never end."""

    def __init__(self, rewards, costs=None, bounded_reward=False):
        self.rewards = torch.as_tensor(rewards, dtype=torch.float32)
        T, B = self.rewards.shape
        self.costs = torch.zeros(T, B, 1) if costs is None else torch.as_tensor(costs, dtype=torch.float32)
        super().__init__(batch_size=torch.Size([B]))
        self.observation_spec = Composite(observation=Unbounded((B, 1)), shape=(B,))
        self.action_spec = Unbounded((B, 1))
        reward = Bounded(-10.0, 10.0, shape=(B, 1)) if bounded_reward else Unbounded((B, 1))
        self.reward_spec = Composite(reward=reward, cost=Unbounded((B, self.costs.shape[-1])), shape=(B,))
        flag = Categorical(2, shape=(B, 1), dtype=torch.bool)
        self.full_done_spec = Composite(done=flag.clone(), terminated=flag.clone(), shape=(B,))
        self.t = 0

    def _reset(self, tensordict=None, **kwargs):
        done = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        return TensorDict(observation=torch.zeros(self.batch_size[0], 1), done=done, terminated=done.clone(),
                          batch_size=self.batch_size)

    def _step(self, tensordict):
        t, self.t = self.t, (self.t + 1) % len(self.rewards)
        done = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        return TensorDict(observation=torch.zeros(self.batch_size[0], 1), reward=self.rewards[t].unsqueeze(-1),
                          cost=self.costs[t].clone(), done=done, terminated=done.clone(), batch_size=self.batch_size)

    def _set_seed(self, seed):
        return seed


def seen(env, key="reward", steps=None):
    td = env.rollout(steps or len(env.base_env.rewards), break_when_any_done=False)
    return td["next", key]


def test_two_sub_envs_share_one_statistic_updated_before_normalising():
    env = TransformedEnv(TableEnv([[1.0, 3.0], [2.0, 6.0]]), RunningRewardNorm("reward"))
    out = seen(env).squeeze(-1)  # [B, T]
    # step 1: {1, 3}: mean 2, sample std sqrt(2); step 2: {1, 3, 2, 6}: mean 3, std sqrt(14 / 3)
    expected = torch.tensor([[-1 / math.sqrt(2), (2 - 3) / math.sqrt(14 / 3)],
                             [1 / math.sqrt(2), (6 - 3) / math.sqrt(14 / 3)]])
    torch.testing.assert_close(out, expected)


def test_one_env_passes_its_first_value_raw():
    env = TransformedEnv(TableEnv([[4.0], [8.0]]), RunningRewardNorm("reward"))
    # step 1: one value seen, raw; step 2: {4, 8}: mean 6, std sqrt(8)
    torch.testing.assert_close(seen(env).flatten(), torch.tensor([4.0, 2 / math.sqrt(8)]))


def test_clip_and_min_std():
    env = TransformedEnv(TableEnv([[0.0, 0.0], [0.0, 100.0]]), RunningRewardNorm("reward", clip=1.0))
    # step 1: {0, 0}: std 0 -> min_std 0.01, (0 - 0) / 0.01 = 0; step 2: {0, 0, 0, 100}: mean 25, std 50
    torch.testing.assert_close(seen(env).squeeze(-1), torch.tensor([[0.0, -0.5], [0.0, 1.0]]))


def test_each_constraint_has_its_statistic_and_the_raw_value_is_kept():
    costs = [[[1.0, 10.0], [3.0, 30.0]], [[2.0, 20.0], [6.0, 60.0]]]
    env = TransformedEnv(TableEnv([[0.0, 0.0], [0.0, 0.0]], costs), RunningRewardNorm("cost", raw_key="raw_cost"))
    td = env.rollout(2, break_when_any_done=False)
    a, b = -1 / math.sqrt(2), -1 / math.sqrt(14 / 3)  # scaling a cost leaves its standardised value
    torch.testing.assert_close(td["next", "cost"][0], torch.tensor([[a, a], [b, b]]))
    torch.testing.assert_close(td["next", "raw_cost"], torch.tensor(costs).transpose(0, 1))


def test_after_reward_sum_the_episode_return_stays_raw():
    env = TransformedEnv(TableEnv([[1.0, 3.0], [2.0, 6.0]]),
                         Compose(RewardSum(in_keys=["reward"], out_keys=["episode_reward"]), RunningRewardNorm()))
    td = env.rollout(2, break_when_any_done=False)
    torch.testing.assert_close(td["next", "episode_reward"][:, -1].flatten(), torch.tensor([3.0, 9.0]))


def test_freeze_and_state_dict():
    norm = RunningRewardNorm()
    env = TransformedEnv(TableEnv([[1.0, 3.0], [2.0, 6.0]]), norm)
    seen(env)
    state = {k: v.clone() for k, v in norm.state_dict().items()}
    assert (state["count"].item(), state["loc"].tolist()) == (4.0, [3.0])
    norm.freeze()
    frozen = seen(env).squeeze(-1)  # the same table again, divided by the statistics of the first pass
    torch.testing.assert_close(frozen, ((torch.tensor([[1.0, 2.0], [3.0, 6.0]]) - 3) / math.sqrt(14 / 3)))
    assert norm.count.item() == 4.0
    fresh = RunningRewardNorm()
    fresh.load_state_dict(state)
    assert fresh.loc.tolist() == [3.0] and fresh.count.item() == 4.0


def test_specs_check_and_a_bounded_reward_becomes_unbounded():
    env = TransformedEnv(TableEnv([[1.0, 3.0], [2.0, 6.0]], bounded_reward=True),
                         Compose(RunningRewardNorm("reward"), RunningRewardNorm("cost", raw_key="raw_cost")))
    check_env_specs(env)
    assert isinstance(env.full_reward_spec["reward"], Unbounded)
    assert env.full_reward_spec["raw_cost"].shape == env.full_reward_spec["cost"].shape


@pytest.mark.parametrize("kw, match", [({"clip": 0.0}, "clip"), ({"clip": float("inf")}, "clip"),
                                       ({"min_std": -1.0}, "min_std"), ({"clip": True}, "clip")])
def test_bad_arguments(kw, match):
    with pytest.raises(ValueError, match=match):
        RunningRewardNorm(**kw)


def test_a_key_the_env_lacks_and_a_nan_are_named():
    with pytest.raises(KeyError, match="in_key='penalty'"):
        TransformedEnv(TableEnv([[1.0]]), RunningRewardNorm("penalty")).full_reward_spec
    env = TransformedEnv(TableEnv([[1.0], [float("nan")]]), RunningRewardNorm())
    with pytest.raises(ValueError, match="non-finite 'reward'"):
        seen(env)
