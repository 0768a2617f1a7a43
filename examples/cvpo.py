"""CVPO (Liu et al. 2022) on SafetyPointGoal1-v0, in a plain TorchRL off-policy loop.

The parts:

- ``make_env``: a Safety-Gymnasium task whose steps carry ``("next", "cost")``;
- TorchRL's ``MultiStep`` on the collected batches, told to sum the cost as well as the reward
  (2-step returns for both critics, as FSRL's CVPO);
- ``CVPOLoss``: the E-step (per state, ``K`` sampled actions reweighted by
  ``softmax((Q_R - lam . Q_C) / eta)``, with ``(eta, lam)`` from the E-step dual under the per-step
  cost limit ``d (1 - gamma^T) / ((1 - gamma) T)``), the M-step (weighted maximum likelihood with
  decoupled KL bounds on the mean and the std) and the twin reward critics and the cost critic;
- TorchRL's ``SoftUpdate`` for the critics' target nets.

The networks are TorchRL's own (``ProbabilisticActor`` with ``IndependentNormal``,
``ValueOperator`` critics on ``["observation", "action"]``). The update cycle is FSRL's: collect
``frames_per_batch`` steps, reset the M-step duals, take ``updates`` gradient steps (critics,
E-step dual, M-step actor and duals, each with its own Adam; the E-step duals clamped after each),
then make the old policy the current one. FSRL's defaults otherwise (the ``cvpo`` preset of
``torchrl-safe train``).

    python examples/cvpo.py            # 200k steps
    python examples/cvpo.py --smoke    # a few seconds
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, MultiStep, ReplayBuffer
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import SoftUpdate

from torchrl_safe.envs import make_env
from torchrl_safe.lagrange import EpisodeCostWindow
from torchrl_safe.objectives import CVPOLoss


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="SafetyPointGoal1-v0")
    parser.add_argument("--total-frames", type=int, default=200_000)
    parser.add_argument("--frames-per-batch", type=int, default=10_000, help="env steps per update cycle")
    parser.add_argument("--updates", type=int, default=2_000, help="gradient steps per update cycle")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--cost-limit", type=float, default=25.0, help="d, per episode")
    parser.add_argument("--max-episode-steps", type=int, default=1000)
    parser.add_argument("--gamma", type=float, default=0.995)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="a tiny run, for the test suite")
    args = parser.parse_args(argv)
    if args.smoke:
        args.total_frames, args.frames_per_batch, args.updates = 200, 100, 5
        args.batch_size, args.max_episode_steps = 32, 50
    return args


def mlp(in_features: int, out_features: int) -> MLP:
    return MLP(in_features=in_features, out_features=out_features, num_cells=[128, 128], activation_class=nn.ReLU)


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)

    env = make_env(args.env, seed=args.seed, normalize_obs=False, max_episode_steps=args.max_episode_steps)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    num_costs = env.full_reward_spec["cost"].shape[-1]

    # --- a Gaussian actor (the M-step's KL bounds are on its mean and std) and the critics ---
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(obs_dim, 2 * act_dim), NormalParamExtractor()),
                         in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=IndependentNormal,
        return_log_prob=False,
    )
    qvalue = ValueOperator(mlp(obs_dim + act_dim, 1), in_keys=["observation", "action"])
    cost_qvalue = ValueOperator(mlp(obs_dim + act_dim, num_costs), in_keys=["observation", "action"],
                                out_keys=["cost_state_action_value"])

    loss_module = CVPOLoss(actor, qvalue, cost_qvalue, cost_limit=args.cost_limit,
                           episode_length=args.max_episode_steps, gamma=args.gamma, num_constraints=num_costs,
                           action_spec=env.action_spec)
    loss_module.make_value_estimator(gamma=args.gamma)
    target_update = SoftUpdate(loss_module, tau=0.05)
    trainable = lambda params: [p for p in params.values(True, True) if p.requires_grad]  # noqa: E731
    optimizer = torch.optim.Adam([
        {"params": trainable(loss_module.actor_network_params), "lr": 5e-4},
        {"params": trainable(loss_module.qvalue_network_params) + trainable(loss_module.cost_qvalue_network_params),
         "lr": 1e-3},
    ])
    estep_optimizer = torch.optim.Adam([loss_module.estep_dual], lr=0.02)
    window = EpisodeCostWindow(window=10, episode_length=args.max_episode_steps)

    multi_step = MultiStep(gamma=args.gamma, n_steps=2)
    multi_step.reward_keys = ("reward", "cost")   # the cost critic gets 2-step returns too
    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames,
                          postproc=multi_step, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(200_000), batch_size=args.batch_size)

    history = []
    for i, data in enumerate(collector):
        buffer.extend(data.reshape(-1))
        episode_cost = window.update(data)
        # one update cycle: the M-step duals (and their Adam) start afresh, pi_old is synced at the end
        loss_module.reset_mstep_duals()
        mstep_optimizer = torch.optim.Adam([loss_module.mstep_dual], lr=0.1)
        for _ in range(args.updates):
            out = loss_module(buffer.sample())
            loss = sum(v for k, v in out.items() if k.startswith("loss_"))  # each term reaches its own parameters
            for opt in (optimizer, estep_optimizer, mstep_optimizer):
                opt.zero_grad()
            loss.backward()
            for opt in (optimizer, estep_optimizer, mstep_optimizer):
                opt.step()
            loss_module.project_duals()
            target_update.step()
        loss_module.sync_old_actor()
        history.append({
            "frames": (i + 1) * args.frames_per_batch,
            "episode_cost": float(episode_cost.sum()),
            "eta": float(out["eta"]),
            "lagrange_multiplier": float(out["lagrange_multiplier"].sum()),
            "kl_mu": float(out["kl_mu"]),
            "kl_std": float(out["kl_std"]),
        })
        h = history[-1]
        print(f"frames {h['frames']:>8}  J_C {h['episode_cost']:7.2f}  eta {h['eta']:.3f}  "
              f"lam {h['lagrange_multiplier']:.3f}  KL mean {h['kl_mu']:.2e}  KL std {h['kl_std']:.2e}")
    collector.shutdown()
    return {"history": history, "loss": loss_module, "buffer": buffer}


if __name__ == "__main__":
    main()
