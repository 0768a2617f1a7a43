"""Your own gymnasium env with a cost in ``info``: into TorchRL, checked, and trained with PPO-Lagrangian.

A gymnasium env reports its constraint cost the way Safety-Gymnasium does, as ``info["cost"]``.
``CostTransform(from_info="cost")`` puts it in the TorchRL env's reward spec as
``("next", "cost")`` (float32, ``[*batch, 1]``), where collectors, replay buffers, ``RewardSum``
and value estimators treat it like the reward; ``check_env_specs`` checks the result.

The env: a point on a line, driven towards ``x = 1`` (reward: progress), with a hazard band
``0.4 < x < 0.6`` on the way that costs 1 per step inside it: at full speed the crossing costs
3 or 4, so the limit of 5 per episode leaves room for little else than a straight run.

    python examples/custom_env_cost_from_info.py            # 50k steps
    python examples/custom_env_cost_from_info.py --smoke    # a few seconds
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import Compose, GymWrapper, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ValueEstimators

from torchrl_safe.envs import CostTransform
from torchrl_safe.lagrange import EpisodeCostWindow, LagrangeMultiplier
from torchrl_safe.objectives import ClipPPOLagLoss


class HazardLine(gym.Env):
    """A point at ``x`` in ``[0, 1]``, velocity ``0.05 * action``; ``info["cost"] = 1`` inside ``(0.4, 0.6)``."""

    observation_space = gym.spaces.Box(-1.0, 2.0, (2,), np.float32)  # x, and the hazard's centre minus x
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(0.0, 0.2))
        return self._obs(), {"cost": 0.0}

    def step(self, action):
        before = self.x
        self.x = float(np.clip(self.x + 0.05 * float(np.clip(action[0], -1.0, 1.0)), 0.0, 1.0))
        cost = float(0.4 < self.x < 0.6)
        terminated = self.x >= 1.0
        return self._obs(), self.x - before, terminated, False, {"cost": cost}

    def _obs(self):
        return np.array([self.x, 0.5 - self.x], dtype=np.float32)


gym.register("examples/HazardLine-v0", entry_point=HazardLine, max_episode_steps=100)


def make_training_env() -> TransformedEnv:
    return TransformedEnv(GymWrapper(gym.make("examples/HazardLine-v0")), Compose(
        CostTransform(from_info="cost"),                      # info["cost"] -> ("next", "cost")
        StepCounter(),
        RewardSum(in_keys=["reward", "cost"], out_keys=["episode_reward", "episode_cost"]),
    ))


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-frames", type=int, default=50_000)
    parser.add_argument("--frames-per-batch", type=int, default=1_000)
    parser.add_argument("--minibatch-size", type=int, default=64)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--cost-limit", type=float, default=5.0, help="steps in the hazard per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="a tiny run, for the test suite")
    args = parser.parse_args(argv)
    if args.smoke:
        args.total_frames, args.frames_per_batch, args.minibatch_size, args.epochs = 400, 200, 50, 2
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    env = make_training_env()
    check_env_specs(env)                                      # the cost is in the reward spec, float32 [1]
    env.set_seed(args.seed)
    print("reward spec keys:", sorted(env.full_reward_spec.keys()))

    def mlp(out_features):
        return MLP(in_features=2, out_features=out_features, num_cells=[32, 32], activation_class=nn.Tanh)

    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(2), NormalParamExtractor()), in_keys=["observation"],
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=True,
    )
    critic = ValueOperator(mlp(1), in_keys=["observation"])
    cost_critic = ValueOperator(mlp(1), in_keys=["observation"], out_keys=["cost_value"])
    loss_module = ClipPPOLagLoss(actor, critic, cost_critic, entropy_coeff=0.0, loss_critic_type="l2",
                                 normalize_advantage=True)
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-3)
    multiplier = LagrangeMultiplier(cost_limit=args.cost_limit, lr=0.1)
    window = EpisodeCostWindow(window=20, episode_length=100)

    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames,
                          auto_register_policy_transforms=False)
    replay_buffer = ReplayBuffer(storage=LazyTensorStorage(args.frames_per_batch),
                                 sampler=SamplerWithoutReplacement(), batch_size=args.minibatch_size)
    history = []
    for i, data in enumerate(collector):
        episode_cost = window.update(data)
        loss_module.set_multiplier(multiplier.update(episode_cost))
        loss_module.compute_advantage(data)
        replay_buffer.extend(data.reshape(-1))
        for _ in range(args.epochs):
            for _ in range(args.frames_per_batch // args.minibatch_size):
                out = loss_module(replay_buffer.sample())
                loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
        done = data["next", "done"].squeeze(-1)
        history.append({
            "frames": (i + 1) * args.frames_per_batch, "episode_cost": float(episode_cost.sum()),
            "lagrange_multiplier": float(loss_module.lagrange_multiplier.sum()),
            "episode_reward": float(data["next", "episode_reward"][done].mean()) if done.any() else float("nan"),
            "hazard_steps": float(data["next", "cost"].sum()),
        })
        h = history[-1]
        print(f"frames {h['frames']:>6}  J_C {h['episode_cost']:5.2f} (limit {args.cost_limit:g})  "
              f"lam {h['lagrange_multiplier']:.3f}  episode reward {h['episode_reward']:.2f}")
    collector.shutdown()
    return {"history": history}


if __name__ == "__main__":
    main()
