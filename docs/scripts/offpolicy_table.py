"""The table of the off-policy tutorial's runs: final reward and cost of each run directory.

For each run: the mean episode reward and cost over the epochs of its last `--last` env
steps (the training episodes, as logged per epoch), the deterministic evaluation at the
end (`eval_episodes`), the gradient steps and the wall time (from the checkpoints' log).

    python docs/scripts/offpolicy_table.py runs/offpolicy300k/hopper/* --last 50000
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_safe.record.plot import read_scalars


def row(run_dir: Path, last: int) -> dict:
    cfg = json.loads((run_dir / "config.json").read_text())
    scalars = read_scalars(run_dir)
    end = max(scalars["episode_reward"])
    window = [s for s in scalars["episode_reward"] if s > end - last]

    def mean(metric, steps=window):
        values = [scalars[metric][s] for s in steps if s in scalars.get(metric, {})]
        return sum(values) / len(values) if values else float("nan")

    evaluation = {k: next(iter(scalars[k].values()), float("nan")) if k in scalars else float("nan")
                  for k in ("eval_episode_reward", "eval_episode_cost")}
    grad = scalars.get("gradient_steps", {})
    return {"algo": cfg["algo"], "env": cfg["env"], "env_steps": end, "reward": mean("episode_reward"),
            "cost": mean("episode_cost"), "eval_reward": evaluation["eval_episode_reward"],
            "eval_cost": evaluation["eval_episode_cost"], "gradient_steps": int(grad[max(grad)]) if grad else None,
            "epochs_in_window": len(window)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--last", type=int, default=50_000, help="env steps at the end to average over")
    args = parser.parse_args()
    print(f"| algo | task | env steps | reward (last {args.last // 1000}k) | cost (last {args.last // 1000}k) "
          "| eval reward | eval cost | gradient steps |")
    print("|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        r = row(run, args.last)
        grads = f"{r['gradient_steps']:,}" if r["gradient_steps"] is not None else "-"
        ev = {k: "-" if r[k] != r[k] else f"{r[k]:.1f}" for k in ("eval_reward", "eval_cost")}  # NaN: no eval
        print(f"| `{r['algo']}` | {r['env']} | {r['env_steps']:,} | {r['reward']:.1f} | {r['cost']:.1f} "
              f"| {ev['eval_reward']} | {ev['eval_cost']} | {grads} |")


if __name__ == "__main__":
    main()
