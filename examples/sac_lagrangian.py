"""SAC-Lagrangian (PID multiplier) on SafetyPointGoal1-v0, in TorchRL's own SAC loop.

TorchRL's SAC recipe, with four parts of torchrl_safe swapped in:

- ``make_env``: a Safety-Gymnasium task whose steps carry ``("next", "cost")``, which the
  replay buffer stores beside the reward;
- ``SACLagLoss``: ``SACLoss`` plus a cost Q-critic trained on ``("next", "cost")`` (with its own
  target copy, updated by the same ``SoftUpdate``) and the actor objective
  ``(alpha log pi - Q_R + lam . Q_C) / (1 + sum(lam))``;
- ``PIDLagrangeController`` (Stooke et al. 2020) for ``lam``, fed once per epoch;
- ``EpisodeCostWindow``: the mean cost ``J_C`` of the last finished episodes.

The networks are TorchRL's own (``ProbabilisticActor`` with ``TanhNormal``, ``ValueOperator``
critics on ``["observation", "action"]``). The loop is the recipe's: random actions for the first
``init_random_frames``, then ``Collector`` batches of ``frames_per_batch`` steps into a
``ReplayBuffer`` with one gradient step per ``update_every`` env steps, target nets updated after
each gradient step, and the multiplier once per epoch.

    python examples/sac_lagrangian.py            # 200k steps
    python examples/sac_lagrangian.py --smoke    # a few seconds
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SoftUpdate

from torchrl_safe.envs import make_env
from torchrl_safe.lagrange import EpisodeCostWindow, PIDLagrangeController
from torchrl_safe.objectives import SACLagLoss


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="SafetyPointGoal1-v0")
    parser.add_argument("--total-frames", type=int, default=200_000)
    parser.add_argument("--frames-per-epoch", type=int, default=2_000, help="env steps between multiplier updates")
    parser.add_argument("--update-every", type=int, default=5, help="env steps per gradient step")
    parser.add_argument("--init-random-frames", type=int, default=10_000)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--cost-limit", type=float, default=25.0, help="d, per episode")
    parser.add_argument("--max-episode-steps", type=int, default=1000)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="a tiny run, for the test suite")
    args = parser.parse_args(argv)
    if args.smoke:
        args.total_frames, args.frames_per_epoch, args.init_random_frames = 400, 200, 100
        args.batch_size, args.max_episode_steps = 32, 50
    return args


def mlp(in_features: int, out_features: int) -> MLP:
    return MLP(in_features=in_features, out_features=out_features, num_cells=[256, 256], activation_class=nn.ReLU)


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)

    # --- env: one sub-env, costs as ("next", "cost") ---------------------------------------
    env = make_env(args.env, seed=args.seed, normalize_obs=False, max_episode_steps=args.max_episode_steps)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    num_costs = env.full_reward_spec["cost"].shape[-1]

    # --- TorchRL's SAC networks, and a cost Q-critic with one output per constraint ----------
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(obs_dim, 2 * act_dim), NormalParamExtractor()),
                         in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=True,
    )
    qvalue = ValueOperator(mlp(obs_dim + act_dim, 1), in_keys=["observation", "action"])
    cost_qvalue = ValueOperator(mlp(obs_dim + act_dim, num_costs), in_keys=["observation", "action"],
                                out_keys=["cost_state_action_value"])

    # --- the loss: SACLoss's arguments, plus the cost critic ---------------------------------
    loss_module = SACLagLoss(actor, qvalue, cost_qvalue, num_constraints=num_costs, action_spec=env.action_spec,
                             alpha_init=0.2, fixed_alpha=True, loss_function="l2")
    loss_module.make_value_estimator(gamma=0.99)
    target_update = SoftUpdate(loss_module, tau=0.005)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=args.lr)
    controller = PIDLagrangeController(cost_limit=args.cost_limit, num_constraints=num_costs)
    window = EpisodeCostWindow(window=10, episode_length=args.max_episode_steps)

    collector = Collector(env, actor, frames_per_batch=args.update_every, total_frames=args.total_frames,
                          init_random_frames=args.init_random_frames, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(min(args.total_frames, 1_000_000)), batch_size=args.batch_size)

    cost_critic_before = [p.detach().clone() for p in loss_module.cost_qvalue_network_params.values(True, True)]
    history, frames, episode_cost, out = [], 0, torch.zeros(num_costs), None
    for data in collector:                                   # update_every env steps
        buffer.extend(data.reshape(-1))
        episode_cost = window.update(data)                   # J_C over the last finished episodes, [m]
        frames += data.numel()
        if frames > args.init_random_frames:
            out = loss_module(buffer.sample())               # one gradient step on replayed steps
            loss = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"] + out["loss_cost_qvalue"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            target_update.step()                             # reward and cost target nets
        if frames % args.frames_per_epoch == 0:              # the multiplier, once per epoch
            loss_module.set_multiplier(controller.update(episode_cost))
            history.append({
                "frames": frames,
                "episode_cost": float(episode_cost.sum()),
                "lagrange_multiplier": float(loss_module.lagrange_multiplier.sum()),
                "loss_cost_qvalue": float(out["loss_cost_qvalue"].detach()) if out is not None else float("nan"),
            })
            h = history[-1]
            print(f"frames {h['frames']:>8}  J_C {h['episode_cost']:7.2f}  lam {h['lagrange_multiplier']:.4f}  "
                  f"cost critic loss {h['loss_cost_qvalue']:.4f}")
    collector.shutdown()
    cost_critic_moved = any(not torch.equal(a, b) for a, b in zip(
        cost_critic_before, loss_module.cost_qvalue_network_params.values(True, True)))
    return {"history": history, "cost_critic_trained": cost_critic_moved, "buffer": buffer}


if __name__ == "__main__":
    main()
