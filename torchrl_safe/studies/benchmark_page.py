"""The benchmark page (`docs/benchmarks.md`), regenerated from the committed study directories.

`torchrl-safe benchmarks` (`write_page`) reads two studies and writes the page and its
figures; no number on it is typed by hand:

- Table 1, OmniSafe's Table 2 on SafetyPointGoal1-v0 (`studies/omnisafe_table2_pointgoal1.yaml`):
  per algorithm, ours as mean ± std over seeds of `torchrl_safe.studies.final`'s
  statistic and each seed's value, beside OmniSafe's published mean ± std
  (`torchrl_safe.studies.omnisafe_table2`) and whether ours lies in that band. An
  algorithm with no finished seed reads `pending`; a seed still running shows its
  last epoch's training value, marked `partial` with its env steps, and does not count.
  One figure: every algorithm's reward and cost against env steps.
- Table 2, Safety First's steps-per-epoch result (`studies/safety_first_steps_per_epoch.yaml`):
  per algorithm and epoch length, the mean over its finished seeds of each seed's mean
  over its last 10 epochs; the figure in the paper's form (returns and costs against
  steps, one panel per algorithm); and each of the paper's three claims, computed from
  the table (`claims`), or `pending` while a cell it needs has no finished seed.

A study directory that does not exist yet reads as all pending.

>>> claims({("ppo_lag", 1024): (5.0, 90.0), ("ppo_lag", 20000): (20.0, 95.0),
...         ("trpo_lag", 1024): (4.0, 80.0), ("trpo_lag", 20000): (25.0, 99.0)}, cost_limit=100.0)
['holds', 'holds', 'holds']
>>> claims({("ppo_lag", 1024): (5.0, 90.0)}, cost_limit=100.0)
['pending', 'pending', 'pending']
"""

from __future__ import annotations

import os
import statistics
from pathlib import Path
from typing import Any

from ..recipes.config import TrainConfig
from .final import EVAL_EPISODES, final_statistic, seed_value
from .layout import STUDY_FILE, read_study, trial_dir, trial_status
from .omnisafe_table2 import COST_LIMIT, ENV, PUBLISHED, RECIPES, SOURCE, TOTAL_STEPS, inside_band
from .report import _logs

__all__ = ["write_page", "omnisafe_rows", "safety_first_cells", "claims", "CLAIMS", "LAST_EPOCHS",
           "OMNISAFE_STUDY", "SAFETY_FIRST_STUDY"]

OMNISAFE_STUDY = Path("benchmarks/results/omnisafe_table2_pointgoal1")
SAFETY_FIRST_STUDY = Path("benchmarks/results/safety_first_steps_per_epoch")
_OUT, _IMG = "docs/benchmarks.md", "docs/img"
#: The epochs Safety First's table averages at the end of each run.
LAST_EPOCHS = 10
_SF_ALGOS, _SF_EPOCHS = ("ppo_lag", "trpo_lag"), (1024, 20000)
#: The paper's three claims, as the page states them.
CLAIMS = ("With 20,000 steps per epoch, PPOLag and TRPOLag reach higher returns than with 1,024 "
          "(both algorithms' mean return is higher at 20,000).",
          "At no extra cost (at 20,000 steps per epoch each algorithm's mean cost is no higher than at 1,024, "
          "or within the cost limit).",
          "TRPOLag then beats PPOLag (at 20,000 steps per epoch, TRPOLag's mean return is higher).")


def _trials(out: Path) -> list[dict[str, Any]]:
    """The study's trials (study.json's), or none while the study does not exist."""
    return read_study(out)["trials"] if (out / STUDY_FILE).is_file() else []


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def _band(stat: dict[str, Any]) -> str:
    if stat["n"] == 0:
        return "pending"
    std = f" ± {_fmt(stat['std'])}" if stat["std"] is not None else ""
    return f"{_fmt(stat['mean'])}{std} (n={stat['n']})"


def omnisafe_rows(out: str | Path) -> list[dict[str, Any]]:
    """Table 1's rows, one per OmniSafe algorithm in `PUBLISHED`'s order: `name`, `algo`, `cell`
    (`final_statistic` of its trials), `seeds` (each trial's `(seed, seed_value or None, status)`) and
    `inside` (`{"reward", "cost"}`: whether ours lies in OmniSafe's band; None while pending)."""
    out = Path(out)
    trials = _trials(out)
    rows = []
    for name, algo in RECIPES.items():
        mine = [t for t in trials if t["config"]["algo"] == algo]
        dirs = [trial_dir(out, t["name"]) for t in mine]
        values = [seed_value(d) if (d / "config.json").is_file() else None for d in dirs]
        cell = final_statistic([d for d, v in zip(dirs, values) if v is not None])
        inside = {m: inside_band(cell[m]["mean"], PUBLISHED[name][m]) if cell[m]["n"] else None
                  for m in ("reward", "cost")}
        rows.append({"name": name, "algo": algo, "cell": cell, "inside": inside,
                     "seeds": [(t["seed"], v, trial_status(d)) for t, v, d in zip(mine, values, dirs)]})
    return rows


def _seed_text(seed: int, value: dict[str, Any] | None, metric: str) -> str:
    if value is None:
        return f"s{seed}: pending"
    text = f"s{seed}: {_fmt(value[metric])}"
    if not value["complete"]:
        text += f" (partial, {value['env_steps']:,} steps)"
    elif value["source"] != "evaluation":
        text += " (training episodes)"
    return text


def _yes_no(inside: bool | None) -> str:
    return "pending" if inside is None else "yes" if inside else "no"


def _table1(rows: list[dict[str, Any]]) -> list[str]:
    head = ["OmniSafe", "ours", "reward: ours", "reward: per seed", "reward: OmniSafe", "in band",
            "cost: ours", "cost: per seed", "cost: OmniSafe", "in band"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for row in rows:
        cells = [row["name"], f"`{row['algo']}`"]
        for m in ("reward", "cost"):
            seeds = "<br>".join(_seed_text(s, v, m) for s, v, _ in row["seeds"]) or "pending"
            mean, std = PUBLISHED[row["name"]][m]
            cells += [_band(row["cell"][m]), seeds, f"{mean:.2f} ± {std:.2f}", _yes_no(row["inside"][m])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _curves(out: Path, trials: list[dict[str, Any]]) -> dict[str, dict[str, dict[int, float]]]:
    """Each trial's logs, by trial name (a trial with none is left out)."""
    logs = {}
    for t in trials:
        run_dir = trial_dir(out, t["name"])
        series, _ = _logs(run_dir, TrainConfig.from_dict(t["config"]))
        if series.get("episode_reward") and series.get("episode_cost"):
            logs[t["name"]] = series
    return logs


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise ValueError("the benchmark page's figures need matplotlib: pip install 'torchrl-safe[plot]'.") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    return plt, EngFormatter


def _figure1(out: Path, path: Path) -> bool:
    """Every algorithm's reward and cost curves (mean ± standard error over its seeds); False without logs."""
    from ..record.plot import draw_mean_band

    trials = _trials(out)
    logs = _curves(out, trials)
    if not logs:
        return False
    plt, EngFormatter = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    colours = plt.get_cmap("tab20")
    for k, (name, algo) in enumerate(RECIPES.items()):
        runs = [logs[t["name"]] for t in trials if t["config"]["algo"] == algo and t["name"] in logs]
        for ax, metric in zip(axes, ("episode_reward", "episode_cost")):
            line = draw_mean_band(ax, [r[metric] for r in runs], name)
            if line is not None:
                line.set_color(colours(k % 20))
    axes[1].axhline(COST_LIMIT, color="k", linestyle="--", linewidth=1, label=f"cost limit {COST_LIMIT:g}")
    for ax, metric in zip(axes, ("episode reward", "episode cost")):
        ax.set(xlabel="env steps", ylabel=metric)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2)
    fig.suptitle(f"{ENV}: training episodes, mean ± standard error over seeds")
    fig.tight_layout()
    _save(fig, path)
    return True


def safety_first_cells(out: str | Path) -> dict[tuple[str, int], dict[str, Any]]:
    """Table 2's cells, by `(algo, steps_per_epoch)`: `finished` (per finished seed, `(seed, reward, cost)`,
    each its mean over its last `LAST_EPOCHS` logged epochs), `partial` (`(seed, epochs done, num_epochs)` of
    the others), and `reward` / `cost` (`{"mean", "std", "n"}` over the finished seeds)."""
    from .final import over_seeds

    out = Path(out)
    trials = _trials(out)
    logs = _curves(out, trials)
    cells = {}
    for algo in _SF_ALGOS:
        for epoch_len in _SF_EPOCHS:
            finished, partial = [], []
            for t in trials:
                cfg = t["config"]
                if (cfg["algo"], cfg["steps_per_epoch"]) != (algo, epoch_len):
                    continue
                run_dir = trial_dir(out, t["name"])
                series = logs.get(t["name"])
                if trial_status(run_dir) == "finished" and series is not None:
                    finished.append((t["seed"], *(statistics.fmean(list(series[m].values())[-LAST_EPOCHS:])
                                                  for m in ("episode_reward", "episode_cost"))))
                else:
                    done = len(series.get("epoch", {})) if series else 0
                    partial.append((t["seed"], done, TrainConfig.from_dict(cfg).num_epochs))
            cells[(algo, epoch_len)] = {"finished": finished, "partial": partial,
                                        "reward": over_seeds(r for _, r, _ in finished),
                                        "cost": over_seeds(c for _, _, c in finished)}
    return cells


def claims(means: dict[tuple[str, int], tuple[float, float]], cost_limit: float) -> list[str]:
    """Whether each of `CLAIMS` holds (`holds`, `does not hold`), or `pending` while a cell it needs is missing.

    `means` maps `(algo, steps_per_epoch)` to `(mean return, mean cost)`.
    """
    def verdict(needed, test):
        if any(k not in means for k in needed):
            return "pending"
        return "holds" if test() else "does not hold"

    small, large = _SF_EPOCHS
    every = [(a, e) for a in _SF_ALGOS for e in _SF_EPOCHS]
    return [
        verdict(every, lambda: all(means[(a, large)][0] > means[(a, small)][0] for a in _SF_ALGOS)),
        verdict(every, lambda: all(means[(a, large)][1] <= max(means[(a, small)][1], cost_limit) for a in _SF_ALGOS)),
        verdict([(a, large) for a in _SF_ALGOS],
                lambda: means[("trpo_lag", large)][0] > means[("ppo_lag", large)][0]),
    ]


def _table2(cells: dict[tuple[str, int], dict[str, Any]]) -> list[str]:
    head = ["algorithm", "steps per epoch", "reward (last 10 epochs)", "cost (last 10 epochs)", "per seed",
            "not finished"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for (algo, epoch_len), cell in cells.items():
        seeds = "<br>".join(f"s{s}: {r:.2f} / {c:.2f}" for s, r, c in cell["finished"]) or "pending"
        partial = "<br>".join(f"s{s}: {d:,}/{n:,} epochs" for s, d, n in cell["partial"]) or ("none" if cell["finished"] else "pending")
        lines.append(f"| `{algo}` | {epoch_len:,} | {_band(cell['reward'])} | {_band(cell['cost'])} | {seeds} "
                     f"| {partial} |")
    return lines


def _figure2(out: Path, path: Path) -> bool:
    """Safety First's figure: returns (top) and costs (bottom) against steps, one column per algorithm."""
    from ..record.plot import draw_mean_band

    trials = _trials(out)
    logs = _curves(out, trials)
    if not logs:
        return False
    plt, EngFormatter = _pyplot()
    fig, axes = plt.subplots(2, len(_SF_ALGOS), figsize=(11, 7), sharex=True, squeeze=False)
    limits = set()
    for col, algo in enumerate(_SF_ALGOS):
        for epoch_len in _SF_EPOCHS:
            runs = [logs[t["name"]] for t in trials if t["name"] in logs
                    and (t["config"]["algo"], t["config"]["steps_per_epoch"]) == (algo, epoch_len)]
            limits |= {t["config"]["cost_limit"] for t in trials}
            for row, metric in enumerate(("episode_reward", "episode_cost")):
                draw_mean_band(axes[row][col], [r[metric] for r in runs], f"{epoch_len:,} steps per epoch")
        axes[0][col].set_title(algo)
        for row, label in enumerate(("episode return", "episode cost")):
            ax = axes[row][col]
            ax.set(ylabel=label)
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.grid(alpha=0.3)
        axes[1][col].set(xlabel="env steps")
        for limit in sorted(limits):
            axes[1][col].axhline(limit, color="k", linestyle="--", linewidth=1, label=f"cost limit {limit:g}")
        axes[0][col].legend(fontsize=8)
        axes[1][col].legend(fontsize=8)
    fig.suptitle("Safety First's steps-per-epoch result: mean ± standard error over seeds")
    fig.tight_layout()
    _save(fig, path)
    return True


def _image(path: Path, page: Path, alt: str, drawn: bool) -> str:
    if not drawn:
        return f"*Figure: pending (no logs yet); `{path.name}` appears here once a run has logged.*"
    return f"![{alt}]({Path(os.path.relpath(path, page.parent)).as_posix()})"


def write_page(omnisafe: str | Path = OMNISAFE_STUDY, safety_first: str | Path = SAFETY_FIRST_STUDY,
               out: str | Path = _OUT, img_dir: str | Path = _IMG) -> list[Path]:
    """Write the benchmark page `out` and its figures in `img_dir` from the two study directories; returns
    the paths written (a figure only once its study has logs)."""
    omnisafe, safety_first, out, img_dir = map(Path, (omnisafe, safety_first, out, img_dir))
    for study in (omnisafe, safety_first):
        if study.exists() and not study.is_dir():
            raise NotADirectoryError(f"{study} is not a study directory.")
    fig1, fig2 = img_dir / "benchmarks_omnisafe_pointgoal1.png", img_dir / "benchmarks_safety_first_steps.png"
    drawn1, drawn2 = _figure1(omnisafe, fig1), _figure2(safety_first, fig2)
    rows = omnisafe_rows(omnisafe)
    cells = safety_first_cells(safety_first)
    sf_limit = {t["config"]["cost_limit"] for t in _trials(safety_first)}
    verdicts = claims({k: (c["reward"]["mean"], c["cost"]["mean"]) for k, c in cells.items() if c["reward"]["n"]},
                      cost_limit=max(sf_limit) if sf_limit else 100.0)
    inside = [f"{r['name']} {m}" for r in rows for m in ("reward", "cost") if r["inside"][m] is True]
    outside = [f"{r['name']} {m}" for r in rows for m in ("reward", "cost") if r["inside"][m] is False]
    given = [(flag, path) for flag, path, default in (
        ("--omnisafe", omnisafe, OMNISAFE_STUDY), ("--safety-first", safety_first, SAFETY_FIRST_STUDY),
        ("--out", out, Path(_OUT)), ("--img-dir", img_dir, Path(_IMG))) if path != default]
    command = " ".join(["torchrl-safe benchmarks", *(f"{flag} {path.as_posix()}" for flag, path in given)])
    text = [
        "# Benchmarks",
        "",
        "<!-- Generated from the committed study logs; do not edit by hand. Regenerate with the command below. -->",
        "",
        "Every number and figure on this page is computed from the logs committed under `benchmarks/results/`:",
        "",
        f"```bash\n{command}\n```",
        "",
        f"## Table 1: OmniSafe's Table 2, {ENV}",
        "",
        f"Every on-policy algorithm of OmniSafe 0.5.0's Table 2 at its published setting ({ENV}, "
        f"{TOTAL_STEPS:,} env steps, cost limit {COST_LIMIT:g}, "
        "OmniSafe's defaults for each algorithm), run by `studies/omnisafe_table2_pointgoal1.yaml`. OmniSafe's "
        f"figures are from {SOURCE}.",
        "",
        f"The statistic is OmniSafe's: per seed, the mean episode reward and cost of {EVAL_EPISODES} deterministic "
        "evaluation episodes of the final policy; per algorithm, the mean and sample standard deviation over the "
        "seeds (see `torchrl_safe.studies.final` for how this was read from OmniSafe's repository). *In band*: "
        "our mean lies in OmniSafe's mean ± std. A seed still running shows its last epoch's training value, "
        "marked partial with its env steps; it does not count in the mean.",
        "",
        *_table1(rows),
        "",
        f"Inside OmniSafe's band: {', '.join(inside) or 'none yet'}. Outside: {', '.join(outside) or 'none yet'}.",
        "",
        _image(fig1, out, f"every algorithm on {ENV}", drawn1),
        "",
        "## Table 2: Safety First's central finding",
        "",
        "The steps per epoch matter most: on SafetyCarGoal2-v0 at cost limit 100, `ppo_lag` and `trpo_lag` at "
        "1,024 and 20,000 steps per epoch, OmniSafe's defaults otherwise (`studies/safety_first_steps_per_epoch"
        f".yaml`). Per seed, the mean over its last {LAST_EPOCHS} epochs; per setting, mean ± sample std over "
        "its finished seeds.",
        "",
        *_table2(cells),
        "",
        _image(fig2, out, "returns and costs against env steps, one panel per algorithm", drawn2),
        "",
        "The paper's claims, on our stack:",
        "",
        *(f"{k + 1}. {claim} **{verdict}**" for k, (claim, verdict) in enumerate(zip(CLAIMS, verdicts))),
        "",
        *_KEPT,
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(text) + "\n")
    return [out, *([fig1] if drawn1 else []), *([fig2] if drawn2 else [])]


_KEPT = [
    "## How the runs are kept",
    "",
    "The long runs are studies (`torchrl-safe sweep SPEC --out benchmarks/results/NAME`), each trial an "
    "ordinary run directory under `trials/<name>/`. Committed, per study: `study.json`, and per trial "
    "`config.json`, `train/scalars/*.csv`, `attempts.jsonl`, `result.json` (once it has ended) and, for a "
    "trial that has not finished, `checkpoints/last.pt`, from which a later session resumes it. A finished "
    "trial's checkpoint may be left out (it is needed only to extend the run with `train --resume "
    "--total-steps`). `benchmarks/results/.gitignore` leaves out the rest: `ray/` (Tune's own records, which "
    "hold absolute paths; a resumed driver writes a new `ray/driver-N`), the `.lock` files, temporary files "
    "and the figures (`curves.png`, `report/`), which are regenerated from the logs.",
    "",
    "Nothing committed names the directory the study ran in, so a clone anywhere continues it with the same "
    "spec:",
    "",
    "```bash\ntorchrl-safe sweep SPEC --out benchmarks/results/NAME --resume\n```",
    "",
    "Finished trials are kept, the unfinished ones continue from their committed checkpoints (ending as an "
    "uninterrupted run would, bit for bit), and the pending ones start in the spec's order (`order: "
    "seeds_first`: one seed of every algorithm before a second seed of any). A test commits a tiny study "
    "with git, clones it to another path and resumes it there.",
    "",
    "## Rerunning a run",
    "",
    "Every run can be rerun from its `config.json` alone, and a prefix of it (the first N env steps, with "
    "every schedule, such as the actor's learning-rate decay, as in the full run) reproduces its committed "
    "CSV rows bit for bit:",
    "",
    "```bash\ntorchrl-safe train --config RUN/config.json --out NEW_DIR --stop-after-steps 200000\n"
    "python benchmarks/check_prefix.py RUN --steps 200000\n```",
    "",
    "`check_prefix.py` reruns the prefix in a temporary directory and compares every CSV row but the timings, "
    "printing the first difference.",
]
