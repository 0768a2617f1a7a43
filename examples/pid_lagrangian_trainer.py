"""The PID Lagrangian through ``torchrl.trainers.Trainer`` and ``LagrangeHook``.

TorchRL's ``Trainer`` runs the loop: for each collected batch, its ``"batch_process"`` ops
in the order they were registered, then ``num_epochs`` x ``optim_steps_per_batch`` steps, each
on a minibatch from the ``"process_optim_batch"`` op, summing the loss's ``loss_*`` entries.
torchrl_safe adds one hook, ``LagrangeHook``, which steps a multiplier controller (here
``PIDLagrangeController``, Stooke et al. 2020) once per batch and writes ``lam`` into the loss.

The order of the ``"batch_process"`` ops matters:

1. ``LagrangeHook``: reads the finished episodes of the ``[num_envs, T]`` batch
   (``("next", "episode_cost")`` at done steps), steps the controller, sets ``lam``: before any
   optimisation step of the batch.
2. ``loss_module.compute_advantage``: reward and cost GAE on the ``[num_envs, T]`` batch,
   while its steps are still in time order.
3. ``ReplayBufferTrainer.extend``: flattens the batch into the buffer (the trainer carries on
   with the flat copy it returns), from which ``ReplayBufferTrainer.sample`` draws minibatches
   without replacement.

With 3 before 2, GAE would run on the flattened copy, whose sub-env rows follow one another
without a done flag between them; ``ClipPPOLagLoss`` would, without 2 at all, refuse to estimate
advantages on the shuffled minibatches (``ValueError`` naming ``compute_advantage``).

    python examples/pid_lagrangian_trainer.py            # 300k steps on SafetyHopperVelocity-v1
    python examples/pid_lagrangian_trainer.py --smoke    # a few seconds
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ValueEstimators
from torchrl.trainers import ReplayBufferTrainer, Trainer

from torchrl_safe.envs import make_env
from torchrl_safe.lagrange import LagrangeHook, PIDLagrangeController
from torchrl_safe.objectives import ClipPPOLagLoss


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="SafetyHopperVelocity-v1")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--total-frames", type=int, default=300_000)
    parser.add_argument("--frames-per-batch", type=int, default=4_000)
    parser.add_argument("--minibatch-size", type=int, default=64)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--cost-limit", type=float, default=25.0)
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

    loss_module = ClipPPOLagLoss(actor, critic, cost_critic, entropy_coeff=0.0, loss_critic_type="l2",
                                 normalize_advantage=True)  # OmniSafe standardises A_R (off by default)
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=3e-4)

    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames,
                          auto_register_policy_transforms=False)
    trainer = Trainer(
        collector=collector, total_frames=args.total_frames, frame_skip=1,
        optim_steps_per_batch=args.frames_per_batch // args.minibatch_size, num_epochs=args.epochs,
        loss_module=loss_module, optimizer=optimizer, clip_grad_norm=True, clip_norm=40.0,
        progress_bar=not args.smoke, save_trainer_file=None,
    )

    # "batch_process", in this order (see the module docstring)
    controller = PIDLagrangeController(cost_limit=args.cost_limit, kp=0.1, ki=0.01, kd=0.01)
    hook = LagrangeHook(controller, loss_module, episode_length=args.max_episode_steps)
    hook.register(trainer)                                            # 1. lam for this batch
    trainer.register_op("batch_process", loss_module.compute_advantage)  # 2. GAE on [num_envs, T]
    replay_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.frames_per_batch),
                                           sampler=SamplerWithoutReplacement())
    ReplayBufferTrainer(replay_buffer, batch_size=args.minibatch_size,
                        flatten_tensordicts=True).register(trainer)   # 3. extend; minibatches

    history = []
    trainer.register_op("post_steps", lambda: history.append({
        "frames": trainer.collected_frames,
        "episode_cost_estimate": float(hook.last_episode_cost.sum()),
        "lagrange_multiplier": float(loss_module.lagrange_multiplier.sum()),
    }))
    trainer.train()
    collector.shutdown()
    for h in history:
        print(f"frames {h['frames']:>8}  J_C {h['episode_cost_estimate']:7.2f}  lam {h['lagrange_multiplier']:.4f}")
    return {"history": history, "optim_steps": trainer._optim_count}


if __name__ == "__main__":
    main()
