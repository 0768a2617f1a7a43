"""The statistic of OmniSafe's benchmark tables, from our run logs: the final policy, mean ± std over seeds.

What OmniSafe 0.5.0 reports (its repository holds no script that makes the table, so
this is read from what it says and ships): its on-policy Table 2 is "evaluated after 1e7
training steps" (benchmarks/on-policy/README.md); the tool it ships for that,
`omnisafe.Evaluator.evaluate`, runs `num_episodes=10` episodes of the saved policy with
deterministic actions and returns their rewards and costs; its tables give mean and
standard deviation over seeds (0, 5, 10, 15, 20), and its figures' bands are seaborn's
`errorbar="sd"`, the sample standard deviation (ddof 1). So, per seed, the mean episode
reward and cost of `EVAL_EPISODES` deterministic episodes of the final policy (our
`eval_episodes`, logged at the run's end as `eval_episode_reward` and
`eval_episode_cost`); per algorithm, their mean and sample standard deviation over
the seeds.

A run without that evaluation (still running, or run with `eval_episodes` 0) gives its
last logged epoch's training episodes instead, marked `source: "training"`, with the
env steps it had reached: a partial value, shown as such, never mixed silently.

>>> over_seeds([10.0, 14.0])
{'mean': 12.0, 'std': 2.8284271247461903, 'n': 2}
>>> over_seeds([10.0])
{'mean': 10.0, 'std': None, 'n': 1}
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any, Iterable

from ..recipes.config import TrainConfig
from .report import _read_log

__all__ = ["EVAL_EPISODES", "seed_value", "over_seeds", "final_statistic"]

#: OmniSafe's `Evaluator.evaluate(num_episodes=10)`: the episodes of the final evaluation.
EVAL_EPISODES = 10
_SOURCES = {"evaluation": ("eval_episode_reward", "eval_episode_cost"),
            "training": ("episode_reward", "episode_cost")}


def _last(run_dir: Path, cfg: TrainConfig, metric: str) -> tuple[int, float] | None:
    """The last readable `(env_step, value)` row of a metric's log, or None without one."""
    path = run_dir / "train" / "scalars" / f"{metric}.csv"
    if not path.is_file():
        return None
    series, _ = _read_log(path, cfg)
    return next(reversed(series.items()), None)


def seed_value(run_dir: str | Path) -> dict[str, Any] | None:
    """One run's value for the table: `reward`, `cost`, `source`, `env_steps`, `total_steps`, `complete`.

    `source` is `"evaluation"` (the end-of-run evaluation) when the run logged one,
    else `"training"` (its last logged epoch's training episodes); `complete` says
    whether the run reached its `total_steps`. None for a run with no episodes logged.
    """
    run_dir = Path(run_dir)
    config = run_dir / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{run_dir} has no config.json: is it a run directory?")
    cfg = TrainConfig.load(config)
    steps = _last(run_dir, cfg, "epoch")
    for source, (reward_log, cost_log) in _SOURCES.items():
        reward, cost = _last(run_dir, cfg, reward_log), _last(run_dir, cfg, cost_log)
        if reward is not None and cost is not None:
            env_steps = steps[0] if steps is not None else reward[0]
            return {"reward": reward[1], "cost": cost[1], "source": source, "env_steps": env_steps,
                    "total_steps": cfg.total_steps, "complete": env_steps >= cfg.total_steps}
    return None


def over_seeds(values: Iterable[float]) -> dict[str, Any]:
    """`{"mean", "std", "n"}` of the seeds' values: the sample standard deviation (ddof 1), None for one seed,
    and both None for none."""
    values = list(values)
    return {"mean": statistics.fmean(values) if values else None,
            "std": statistics.stdev(values) if len(values) > 1 else None, "n": len(values)}


def final_statistic(run_dirs: Iterable[str | Path]) -> dict[str, Any]:
    """The table's cell of one algorithm from its seeds' run directories.

    `reward` and `cost` are `over_seeds` of the complete runs' values (evaluation or
    training, whichever each has: `sources` lists them); `seeds` holds every run's
    `seed_value` (None for a run with no episodes yet), partial runs included, which
    do not count in the mean.
    """
    seeds = [seed_value(d) for d in run_dirs]
    done = [s for s in seeds if s is not None and s["complete"]]
    return {"reward": over_seeds(s["reward"] for s in done), "cost": over_seeds(s["cost"] for s in done),
            "sources": sorted({s["source"] for s in done}), "seeds": seeds}
