"""IP3O (CELU-penalised PPO, Hazra et al. 2025) in TorchRL's PPO loop.

``CELUPenaltyLoss`` is a ``ClipPPOLoss`` whose policy loss adds, per constraint,
``eta * CELU(L_C, alpha)`` with ``L_C = mean(r A_C) + (J_C - d)``: a penalty above the limit and
a small incentive below it. There is no multiplier to learn; the loss needs the current mean
episode cost ``J_C``, handed to it once per batch with ``set_episode_cost``. ``penalty="relu"``
(or ``P3OLoss``) gives P3O.

    python examples/ip3o.py            # 300k steps on SafetyHopperVelocity-v1
    python examples/ip3o.py --smoke    # a few seconds
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ValueEstimators

from torchrl_safe.envs import make_env
from torchrl_safe.lagrange import EpisodeCostWindow
from torchrl_safe.objectives import CELUPenaltyLoss


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="SafetyHopperVelocity-v1")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--total-frames", type=int, default=300_000)
    parser.add_argument("--frames-per-batch", type=int, default=4_000)
    parser.add_argument("--minibatch-size", type=int, default=64)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--cost-limit", type=float, default=25.0)
    parser.add_argument("--alpha", type=float, default=5.0, help="the CELU's scale, in episode-cost units")
    parser.add_argument("--eta", type=float, default=20.0, help="the penalty's weight")
    parser.add_argument("--penalty", choices=["celu", "relu"], default="celu", help="relu: P3O")
    parser.add_argument("--max-episode-steps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="a tiny run, for the test suite")
    args = parser.parse_args(argv)
    if args.smoke:
        args.num_envs, args.total_frames, args.frames_per_batch = 2, 400, 200
        args.minibatch_size, args.epochs, args.max_episode_steps = 50, 2, 50
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    env = make_env(args.env, num_envs=args.num_envs, seed=args.seed, normalize_obs=True,
                   max_episode_steps=args.max_episode_steps)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]

    def mlp(out_features):
        return MLP(in_features=obs_dim, out_features=out_features, num_cells=[64, 64], activation_class=nn.Tanh)

    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(2 * act_dim), NormalParamExtractor()),
                         in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=True,
    )
    critic = ValueOperator(mlp(1), in_keys=["observation"])
    cost_critic = ValueOperator(mlp(1), in_keys=["observation"], out_keys=["cost_value"])

    loss_module = CELUPenaltyLoss(actor, critic, cost_critic, cost_limit=args.cost_limit, penalty=args.penalty,
                                  alpha=args.alpha, eta=args.eta, entropy_coeff=0.0, loss_critic_type="l2",
                                  normalize_advantage=True)  # A_R standardised (off by default, as ClipPPOLoss)
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=3e-4)
    window = EpisodeCostWindow(window=100, episode_length=args.max_episode_steps)

    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames,
                          auto_register_policy_transforms=False)
    replay_buffer = ReplayBuffer(storage=LazyTensorStorage(args.frames_per_batch),
                                 sampler=SamplerWithoutReplacement(), batch_size=args.minibatch_size)
    history = []
    for i, data in enumerate(collector):
        episode_cost = window.update(data)                  # J_C, [m]
        loss_module.set_episode_cost(episode_cost)          # the penalty's constant, once per batch
        loss_module.compute_advantage(data)                 # reward and cost GAE, before the shuffle
        replay_buffer.extend(data.reshape(-1))
        penalties = []
        for _ in range(args.epochs):
            for _ in range(args.frames_per_batch // args.minibatch_size):
                out = loss_module(replay_buffer.sample())
                loss = out["loss_objective"] + out["loss_penalty"] + out["loss_critic"] + out["loss_entropy"]
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 40.0)
                optimizer.step()
                penalties.append(out["loss_penalty"].item())
        history.append({"frames": (i + 1) * args.frames_per_batch, "episode_cost": float(episode_cost.sum()),
                        "loss_penalty": sum(penalties) / len(penalties),
                        "penalty_slope": float(out["penalty_slope"].sum())})
        h = history[-1]
        print(f"frames {h['frames']:>8}  J_C {h['episode_cost']:7.2f} (limit {args.cost_limit:g})  "
              f"penalty {h['loss_penalty']:8.3f}  slope f'(L_C) {h['penalty_slope']:.3f}")
    collector.shutdown()
    return {"history": history}


if __name__ == "__main__":
    main()
