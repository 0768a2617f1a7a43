"""The packed gradient step of each first-order loss beside that loss's loss-module step, in one process.

For `ClipPPOLagLoss`, `FOCOPSLoss`, `IPOLoss`, `PDOLoss`, `CELUPenaltyLoss` (IP3O) and
`P3OLoss`, on a synthetic epoch at SafetyPointGoal1 sizes (observation 60, action 2;
[64, 64] tanh networks, minibatch 64, Adam, gradient clip 40, one thread), it times
passes of `FusedPPOUpdater.step` and of `PPOUpdater.step` (forward, backward,
`clip_grad_norm_`, `Adam.step`), interleaved, and prints per loss the best and median
ms per gradient step and their ratio.

    python benchmarks/packed_losses.py [--passes 5] [--samples 4000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_safe.objectives import CELUPenaltyLoss, ClipPPOLagLoss, FOCOPSLoss, IPOLoss, P3OLoss, PDOLoss
from torchrl_safe.recipes import TrainConfig
from torchrl_safe.recipes.algorithms.ppo import shared_loss_kwargs
from torchrl_safe.recipes.fast import FusedPPOUpdater
from torchrl_safe.recipes.models import make_actor, make_critic
from torchrl_safe.recipes.updaters import PPOUpdater

sys.path.insert(0, str(Path(__file__).resolve().parent))
from packed_step import time_pass  # noqa: E402

OBS, ACT, HIDDEN, MINIBATCH = 60, 2, 64, 64
LOSSES = {"ppo_lag": (ClipPPOLagLoss, {}), "focops": (FOCOPSLoss, {}), "ipo": (IPOLoss, {}), "pdo": (PDOLoss, {}),
          "ip3o": (CELUPenaltyLoss, {}), "p3o": (P3OLoss, {})}


def build(cls, kwargs, fused: bool, samples: int, seed: int = 0):
    """`(updater, data)`: one loss's updater and its epoch's step input, the same networks and data on both paths."""
    torch.manual_seed(seed)
    actor = make_actor(OBS, ACT, (HIDDEN, HIDDEN))
    critic, cost_critic = make_critic(OBS, (HIDDEN, HIDDEN)), make_critic(OBS, (HIDDEN, HIDDEN), out_key="cost_value")
    loss = cls(actor, critic, cost_critic, num_constraints=1, **kwargs, **shared_loss_kwargs(TrainConfig()))
    optimizer = torch.optim.Adam([{"params": actor.parameters(), "lr": 3e-4},
                                  {"params": [*critic.parameters(), *cost_critic.parameters()], "lr": 3e-4}])
    updater_kwargs = dict(clip_groups=[list(actor.parameters()), list(critic.parameters()),
                                       list(cost_critic.parameters())],
                          update_iters=40, minibatch_size=MINIBATCH, target_kl=0.02, max_grad_norm=40.0,
                          apply_feedback=lambda feedback: None)
    updater = (FusedPPOUpdater.build(loss, actor.module[0], optimizer, **updater_kwargs) if fused
               else PPOUpdater(loss, actor.module[0], optimizer, **updater_kwargs))
    assert updater is not None, f"{cls.__name__} does not build the packed updater"
    if hasattr(loss, "set_episode_cost"):
        loss.set_episode_cost(24.0)
    else:
        loss.set_multiplier(torch.tensor([0.5]))
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        batch = actor(TensorDict({"observation": torch.randn(samples, OBS, generator=g)}, [samples]))
        batch.update({key: torch.randn(samples, 1, generator=g)
                      for key in ("advantage", "cost_advantage", "value_target", "cost_value_target")})
        for p in actor.parameters():  # the policy moved since the rollout: ratios differ from 1
            p.add_(0.02 * torch.randn(p.shape, generator=g))
    flat = batch.select(*loss.in_keys, "loc", "scale", "advantage", "cost_advantage", "value_target",
                        "cost_value_target", strict=False)
    return updater, updater.begin_epoch(flat)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--passes", type=int, default=5)
    p.add_argument("--samples", type=int, default=4000)
    args = p.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, {args.samples} samples, minibatch {MINIBATCH}, obs {OBS}, "
          f"act {ACT}; best and median of {args.passes} interleaved passes, ms per gradient step")
    print(f"  {'loss':10}{'packed best':>12}{'median':>9}{'module best':>13}{'median':>9}{'ratio':>8}")
    for name, (cls, kwargs) in LOSSES.items():
        runs = [build(cls, kwargs, fused, args.samples) for fused in (True, False)]
        times = [[], []]
        for i in range(args.passes):
            for k, (updater, data) in enumerate(runs):
                times[k].append(time_pass(updater, data, seed=i))
        (pb, pm), (mb, mm) = ((min(t), sorted(t)[len(t) // 2]) for t in times)
        print(f"  {name:10}{pb:>12.3f}{pm:>9.3f}{mb:>13.3f}{mm:>9.3f}{mb / pb:>8.2f}")


if __name__ == "__main__":
    main()
