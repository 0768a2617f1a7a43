"""The packed PPO gradient step beside an earlier revision's, and beside its arithmetic floor.

In one process, one thread, on a synthetic epoch (OmniSafe's PPOLag settings:
[64, 64] tanh networks, minibatch 64, Adam, gradient clip 40) at two sizes,
SafetyPointGoal1 (observation 60, action 2) and HalfCheetah (17, 6), it prints
per size the ms per gradient step of `FusedPPOUpdater.step` of this tree and,
with `--ref REV`, of revision `REV` (exported with `git archive` as the package
`torchrl_safe_ref`, built from the same seed on the same data, its passes
interleaved with ours, and checked to end on the same parameters, bit for bit),
with the ratio; and the arithmetic floor: the step's GFLOP (the three networks'
forward and backward products) divided by the GFLOP/s this process measures for
a `[K, 64, 64]` `bmm`.

    python benchmarks/packed_step.py [--passes 5] [--samples 20000] [--ref 324a9f4]

`REV` must have `torchrl_safe.recipes.fast.FusedPPOUpdater.build` (the packed
step's interface since the recipes were redesigned).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fused_backward import import_ref  # noqa: E402

SIZES = {"SafetyPointGoal1 (obs 60, act 2)": (60, 2), "HalfCheetah (obs 17, act 6)": (17, 6)}
HIDDEN, MINIBATCH = 64, 64


def build(package: str, obs_dim: int, act_dim: int, samples: int, seed: int = 0):
    """`(updater, batch)`: the packed updater of `package` and a synthetic epoch, the same for every package."""
    from tensordict import TensorDict

    recipes = importlib.import_module(f"{package}.recipes")
    ppo = importlib.import_module(f"{package}.recipes.algorithms.ppo")
    models = importlib.import_module(f"{package}.recipes.models")
    objectives = importlib.import_module(f"{package}.objectives")
    fast = importlib.import_module(f"{package}.recipes.fast")
    torch.manual_seed(seed)
    actor = models.make_actor(obs_dim, act_dim, (HIDDEN, HIDDEN))
    critic = models.make_critic(obs_dim, (HIDDEN, HIDDEN))
    cost_critic = models.make_critic(obs_dim, (HIDDEN, HIDDEN), out_key="cost_value")
    loss = objectives.ClipPPOLagLoss(actor, critic, cost_critic, num_constraints=1,
                                     **ppo.shared_loss_kwargs(recipes.TrainConfig()))
    optimizer = torch.optim.Adam([{"params": actor.parameters(), "lr": 3e-4},
                                  {"params": [*critic.parameters(), *cost_critic.parameters()], "lr": 3e-4}])
    updater = fast.FusedPPOUpdater.build(
        loss, actor.module[0], optimizer,
        clip_groups=[list(actor.parameters()), list(critic.parameters()), list(cost_critic.parameters())],
        update_iters=40, minibatch_size=MINIBATCH, target_kl=0.02, max_grad_norm=40.0,
        apply_feedback=ppo.set_multiplier(loss))
    assert updater is not None, f"{package} does not build the packed updater"
    loss.set_multiplier(torch.tensor([0.5]))
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        batch = loss.actor_network(TensorDict({"observation": torch.randn(samples, obs_dim, generator=g)}, [samples]))
        batch.update({key: torch.randn(samples, 1, generator=g)
                      for key in ("advantage", "cost_advantage", "value_target", "cost_value_target")})
        for p in actor.parameters():  # the policy moved since the rollout: ratios differ from 1
            p.add_(0.02 * torch.randn(p.shape, generator=g))
    return updater, batch


def step_gflop(obs_dim: int, act_dim: int) -> float:
    """GFLOP of one step's matrix products: per network, forward `2 B in out` a layer, the weight
    gradient as much, the input gradient as much for every layer but the first."""
    widths = [(obs_dim, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, max(act_dim, 1))]
    flops = sum(2 * MINIBATCH * i * o * (3 if layer else 2) for layer, (i, o) in enumerate(widths))
    return 3 * flops / 1e9


def bmm_gflops(k: int = 256, reps: int = 200) -> float:
    """The best GFLOP/s of `[k, 64, 64] @ [k, 64, 64]` over a few timed runs."""
    a, b = torch.randn(k, HIDDEN, HIDDEN), torch.randn(k, HIDDEN, HIDDEN)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            torch.bmm(a, b)
        best = min(best, time.perf_counter() - t0)
    return 2 * k * HIDDEN ** 3 * reps / best / 1e9


def time_pass(updater, data, seed: int) -> float:
    """ms per step of one pass over `data` (the packed columns, or a flat TensorDict) in the permutation
    drawn from `seed`."""
    idxs = torch.randperm(data.shape[0], generator=torch.Generator().manual_seed(seed)).split(MINIBATCH)
    t0 = time.perf_counter()
    for idx in idxs:
        updater.step(data, idx)
    return (time.perf_counter() - t0) / len(idxs) * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--passes", type=int, default=5)
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--ref", default=None, help="a git revision whose packed step is timed beside")
    args = p.parse_args()
    torch.set_num_threads(1)
    packages = {"this tree": "torchrl_safe"}
    if args.ref:
        import_ref(args.ref)
        packages[args.ref] = "torchrl_safe_ref"
    rate = bmm_gflops()
    print(f"torch {torch.__version__}, 1 thread, {args.samples} samples, minibatch {MINIBATCH}, "
          f"best and median of {args.passes} interleaved passes; bmm [256, 64, 64]: {rate:.1f} GFLOP/s")
    for size, (obs_dim, act_dim) in SIZES.items():
        runs = {}
        for name, package in packages.items():
            updater, batch = build(package, obs_dim, act_dim, args.samples)
            runs[name] = (updater, updater.begin_epoch(batch))
        times = {name: [] for name in runs}
        for i in range(args.passes):
            for name, (updater, data) in runs.items():
                times[name].append(time_pass(updater, data, seed=i))
        ends = [updater.packed.data for updater, _ in runs.values()]
        same = all(torch.equal(ends[0], e) for e in ends[1:])
        floor = step_gflop(obs_dim, act_dim) / rate * 1e3
        base = min(times["this tree"])
        print(f"{size}: {step_gflop(obs_dim, act_dim) * 1e3:.2f} MFLOP a step, floor {floor:.3f} ms"
              + (f"; parameters after the passes bit-identical: {same}" if len(runs) > 1 else ""))
        print(f"  {'ms per gradient step':24}{'best':>8}{'median':>9}{'ratio':>8}{'x floor':>9}")
        for name, values in times.items():
            print(f"  {name:24}{min(values):>8.3f}{sorted(values)[len(values) // 2]:>9.3f}"
                  f"{min(values) / base:>8.2f}{min(values) / floor:>9.1f}")


if __name__ == "__main__":
    main()
