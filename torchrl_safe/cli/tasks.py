"""`torchrl-safe envs | rollout`: the registered tasks from the command line.

- `torchrl-safe envs`: the registered task ids with observation and action sizes;
- `torchrl-safe rollout --env ID --episodes N --seed S`: random-policy episodes,
  printing episode reward, episode cost and length.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

__all__ = ["COMMANDS"]


# -- envs ----------------------------------------------------------------------------
def _configure_envs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--family", choices=["velocity", "navigation"], default=None, help="only this family")


def _run_envs(args) -> int:
    from ..envs.registry import resolve_task, task_ids

    rows = []
    for env_id in task_ids(args.family):
        spec = resolve_task(env_id)
        env = spec.entry_point(**spec.kwargs)
        obs = env.observation_space.shape[0]
        act = env.action_space.shape[0]
        env.close()
        rows.append((env_id, spec.family, obs, act, spec.num_costs, spec.max_episode_steps))
    width = max(len(r[0]) for r in rows) if rows else 10
    print(f"{'id':<{width}}  {'family':<10} {'obs':>4} {'act':>4} {'costs':>5} {'steps':>6}")
    for r in rows:
        print(f"{r[0]:<{width}}  {r[1]:<10} {r[2]:>4} {r[3]:>4} {r[4]:>5} {r[5]:>6}")
    return 0


# -- rollout -------------------------------------------------------------------------
def _configure_rollout(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default="SafetyHalfCheetahVelocity-v1", help="task id")
    p.add_argument("--episodes", type=int, default=1, help="number of episodes")
    p.add_argument("--seed", type=int, default=0, help="seed of the env and the random policy")
    p.add_argument("--max-steps", type=int, default=None, help="override the 1000-step time limit")
    p.add_argument("--out", type=Path, default=None, help="write episodes.csv (and episodes.png) here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _run_rollout(args) -> int:
    import torch

    from ..envs import make_env
    from ..record.progress import progress_bar

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}.")
    torch.manual_seed(args.seed)
    env = make_env(args.env, seed=args.seed, max_episode_steps=args.max_steps)
    limit = env.base_env.max_episode_steps
    episodes = []
    with progress_bar(total=args.episodes * limit, desc=f"rollout {args.env}", disable=args.quiet) as bar:
        for k in range(args.episodes):
            td = env.rollout(limit, break_when_any_done=True)
            nxt = td["next"]
            ep = {
                "episode": k,
                "reward": float(nxt["episode_reward"][-1].item()),
                "cost": float(nxt["episode_cost"][-1].sum().item()),
                "length": int(td.shape[0]),
            }
            episodes.append(ep)
            bar.update(limit)
            bar.set_postfix_str(f"reward {ep['reward']:.1f} cost {ep['cost']:.1f}")
            bar.write(f"episode {k}: reward {ep['reward']:.2f} cost {ep['cost']:.1f} length {ep['length']}")
    env.close()
    if len(episodes) > 1:
        rewards = [e["reward"] for e in episodes]
        costs = [e["cost"] for e in episodes]
        print(
            f"mean over {len(episodes)} episodes: reward {sum(rewards) / len(rewards):.2f} "
            f"± {_std(rewards):.2f}, cost {sum(costs) / len(costs):.2f} ± {_std(costs):.2f}"
        )
    if args.out is not None:
        _write_episodes(args.out, episodes, args.env)
    return 0


def _std(xs: list[float]) -> float:
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / max(1, len(xs) - 1))


def _write_episodes(out: Path, episodes: list[dict], env_id: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(episodes[0]))
        writer.writeheader()
        writer.writerows(episodes)
    print(f"wrote {out / 'episodes.csv'}")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install 'torchrl-safe[plot]'): no plot written")
        return
    fig, axes = plt.subplots(1, 2, figsize=(8, 3))
    x = [e["episode"] for e in episodes]
    axes[0].plot(x, [e["reward"] for e in episodes], marker="o")
    axes[0].set(xlabel="episode", ylabel="episode reward", title=env_id)
    axes[1].plot(x, [e["cost"] for e in episodes], marker="o", color="tab:red")
    axes[1].set(xlabel="episode", ylabel="episode cost")
    fig.tight_layout()
    fig.savefig(out / "episodes.png", dpi=100)
    plt.close(fig)
    print(f"wrote {out / 'episodes.png'}")


COMMANDS = (
    ("envs", _configure_envs, _run_envs, "list the task ids with observation and action sizes"),
    ("rollout", _configure_rollout, _run_rollout, "random-policy episodes: reward, cost, length"),
)
