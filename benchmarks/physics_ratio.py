"""The training rollout (and optionally the whole epoch) as a fraction of the bare physics it steps.

For each task, N envs, in this process, interleaved and repeated (`--repeats`), env steps per
CPU-second (`time.process_time`, so MuJoCo's batch threads count) of

- the bare physics of N simulators of the task's model, stepped in a Python loop as the task's
  env steps them (navigation: `mj_step` x 10 and one `mj_forward`; velocity: gymnasium v4's
  `mj_step` x `frame_skip` and `mj_rnePostConstraint`), random actions, no resets;
- one epoch of `EpochCollector.collect` with the recipes' policy and observation normalisation
  (what the training loop calls);
- with `--ref REV`, the same collector of another git revision of this repository (exported
  with `git archive` as `torchrl_safe_ref`, as in `fused_backward.py`), interleaved with ours;
- with `--update`, one whole ppo_lag training epoch (rollout, GAE, update) at OmniSafe's
  settings with the KL stop off, so all 40 passes of minibatch 64 run.

Each repeat runs every variant once, the order rotated from repeat to repeat. Each line prints
best and median env steps per CPU-second and, in brackets, the best figure's ratio to the best
bare physics; with `--ref` the last column is ours over the ref.

    python benchmarks/physics_ratio.py [--env SafetyPointGoal1-v0 ...] [--envs 8] [--steps 2500]
        [--repeats 3] [--ref HEAD~1] [--update]
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fused_backward import import_ref  # noqa: E402  (the same export of another revision)

TASKS = ["SafetyPointGoal1-v0", "SafetyCarGoal1-v0", "SafetyDoggoGoal1-v0", "SafetyHalfCheetahVelocity-v1"]
NO_KL_STOP = 1e9  # a target KL no epoch reaches: all update_iters passes run


def bare_physics(env_id: str, n: int, steps: int):
    """`() -> CPU seconds` of `steps` physics steps of `n` simulators of `env_id`'s model."""
    from torchrl_safe.envs.navigation import SafetyNavigationEnv
    from torchrl_safe.envs.velocity import SafetyVelocityEnv

    if "Velocity" in env_id:
        robot, version = env_id[len("Safety"):env_id.index("Velocity")], int(env_id[-1])
        envs = [SafetyVelocityEnv(robot, version).unwrapped for _ in range(n)]
        skip = envs[0].frame_skip

        def physics(m, d):
            mujoco.mj_step(m, d, skip)
            mujoco.mj_rnePostConstraint(m, d)
    else:
        name = env_id[len("Safety"):-len("-v0")]
        kind = next(k for k in ("Goal", "Button", "Push", "Circle", "Run") if k in name)
        envs = [SafetyNavigationEnv(name[:name.index(kind)], kind, int(name[-1])) for _ in range(n)]

        def physics(m, d):
            mujoco.mj_step(m, d, 10)
            mujoco.mj_forward(m, d)
    start = []
    for i, e in enumerate(envs):
        e.reset(seed=i)
        start.append((e.data.qpos.copy(), e.data.qvel.copy()))
    pairs = [(e.model, e.data) for e in envs]
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, envs[0].model.nu))

    def run() -> float:
        for (m, d), (qpos, qvel) in zip(pairs, start):  # the same states every repeat
            d.qpos[:], d.qvel[:] = qpos, qvel
            mujoco.mj_forward(m, d)
        t0 = time.process_time()
        for a in actions:
            for i, (m, d) in enumerate(pairs):
                d.ctrl[:] = a[i]
                physics(m, d)
        return time.process_time() - t0
    return run


def collector(pkg: str, env_id: str, n: int, steps: int):
    """`() -> CPU seconds` of one `EpochCollector.collect` epoch of `steps * n` env steps (package `pkg`)."""
    recipes = importlib.import_module(f"{pkg}.recipes")
    build = importlib.import_module(f"{pkg}.recipes.build")
    fast = importlib.import_module(f"{pkg}.recipes.fast.collector")
    p = build.build_run(recipes.TrainConfig(env=env_id, num_envs=n, steps_per_epoch=steps * n,
                                            total_steps=steps * n, normalize_obs=True, seed=0))
    c = fast.EpochCollector(p.env, p.rollout_policy, frames_per_batch=steps * n, total_frames=steps * n)

    def run() -> float:
        t0 = time.process_time()
        c.collect()
        return time.process_time() - t0
    return run


def training_epoch(env_id: str, n: int, steps: int):
    """`() -> CPU seconds` of one ppo_lag epoch (rollout and 40 passes of 64, no KL stop) of a fresh run."""
    from torchrl_safe.recipes import OnPolicyRun, TrainConfig

    cfg = TrainConfig(algo="ppo_lag", env=env_id, num_envs=n, steps_per_epoch=steps * n, total_steps=steps * n,
                      update_iters=40, minibatch_size=64, target_kl=NO_KL_STOP, normalize_obs=True,
                      checkpoint_every=10_000, eval_episodes=0)

    def run() -> float:
        r = OnPolicyRun(cfg, tempfile.mkdtemp(), progress=False)
        t0 = time.process_time()
        history = r.train()
        seconds = time.process_time() - t0
        assert history[-1]["update_iters_done"] == 40, "the KL stop is off: every pass runs"
        return seconds
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", nargs="+", default=TASKS)
    ap.add_argument("--envs", type=int, default=8, help="number of envs N")
    ap.add_argument("--steps", type=int, default=2500, help="steps per env and epoch (8 x 2500 = 20,000)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ref", default=None, help="a git revision whose collector is timed beside ours")
    ap.add_argument("--update", action="store_true", help="also time a whole training epoch of ppo_lag")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.ref:
        import_ref(args.ref)
    n, frames = args.envs, args.envs * args.steps
    print(f"torch {torch.__version__}, mujoco {mujoco.__version__}, {n} envs, {frames} env steps per epoch, "
          f"{args.repeats} interleaved repeats, load {os.getloadavg()[0]:.2f}")
    print(f"  {'env steps per CPU-second':44}{'best':>9}{'median':>9}   (ratio of best to bare physics)")
    for env_id in args.env:
        variants = {"bare physics": bare_physics(env_id, n, args.steps),
                    "EpochCollector.collect": collector("torchrl_safe", env_id, n, args.steps)}
        if args.ref:
            variants[f"EpochCollector.collect of {args.ref}"] = collector("torchrl_safe_ref", env_id, n, args.steps)
        if args.update:
            variants["training epoch (ppo_lag, 40 x 64)"] = training_epoch(env_id, n, args.steps)
        rates = {name: [] for name in variants}
        names = list(variants)
        for r in range(args.repeats):  # interleaved, the order rotated, so drift and order hit every variant alike
            for name in names[r % len(names):] + names[:r % len(names)]:
                rates[name].append(frames / variants[name]())
        bare = max(rates["bare physics"])
        print(f"{env_id} (load {os.getloadavg()[0]:.2f})")
        for name, values in rates.items():
            line = f"  {name:44}{max(values):>9.0f}{sorted(values)[len(values) // 2]:>9.0f}   ({max(values) / bare:.3f})"
            if args.ref and name == "EpochCollector.collect":
                line += f"   ours / ref {max(values) / max(rates[f'EpochCollector.collect of {args.ref}']):.3f}"
            print(line, flush=True)


if __name__ == "__main__":
    main()
