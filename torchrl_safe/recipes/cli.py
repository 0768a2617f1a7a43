"""``torchrl-safe train | evaluate | plot``: the training recipe from the command line.

>>> from torchrl_safe.cli import main
>>> import tempfile
>>> run = tempfile.mkdtemp()
>>> main(["train", "--algo", "ppo_lag", "--env", "SafetySwimmerVelocity-v1", "--total-steps", "200",
...       "--steps-per-epoch", "200", "--num-envs", "2", "--update-iters", "1", "--minibatch-size", "100",
...       "--set", "max_episode_steps=50", "--out", run, "--no-progress", "--no-plot"])  # doctest: +ELLIPSIS
epoch 1/1 ...
0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from ..cli import add_command
from .algorithms import ALGORITHMS
from .config import PRESETS, TrainConfig

__all__ = ["config_from_args"]

# flag -> config field, for the knobs of the classic hyperparameter studies
_FLAGS = {
    "--algo": ("algo", str, "algorithm: " + ", ".join(sorted(ALGORITHMS))),
    "--env": ("env", str, "task id"),
    "--total-steps": ("total_steps", int, "environment steps of the run"),
    "--steps-per-epoch": ("steps_per_epoch", int, "environment steps per epoch"),
    "--num-envs": ("num_envs", int, "sub-envs stepped together"),
    "--update-iters": ("update_iters", int, "passes over each epoch's data"),
    "--minibatch-size": ("minibatch_size", int, "samples per gradient step"),
    "--cost-limit": ("cost_limit", float, "limit d on the expected episode cost"),
    "--lambda-lr": ("lambda_lr", float, "learning rate of the Lagrange multiplier"),
    "--lambda-optimizer": ("lambda_optimizer", str, "adam (OmniSafe) or sgd"),
    "--target-kl": ("target_kl", float, "KL early-stop threshold"),
    "--actor-lr": ("actor_lr", float, "actor learning rate"),
    "--critic-lr": ("critic_lr", float, "critics' learning rate"),
    "--seed": ("seed", int, "seed"),
    "--logger": ("logger", str, "csv (default), tensorboard or wandb"),
    "--checkpoint-every": ("checkpoint_every", int, "epochs between checkpoints"),
    "--threads": ("threads", int, "torch intra-op threads (default 1)"),
    "--eval-episodes": ("eval_episodes", int, "deterministic evaluation episodes at the end"),
}


def _configure_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="run directory (logs, config, checkpoints)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="omnisafe",
                   help="starting hyperparameters (default: OmniSafe's)")
    for flag, (_, typ, help_) in _FLAGS.items():
        p.add_argument(flag, type=typ, default=None, help=help_)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any TrainConfig field (JSON value), e.g. --set pid_kp=0.2")
    p.add_argument("--compile", action="store_true", default=None,
                   help="torch.compile the loss module's gradient step instead of taking the packed step")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run (its config, logs and checkpoints are deleted)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", help="do not write curves.png at the end")


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The preset, then the flags, then ``--set`` overrides."""
    values = dataclasses.asdict(TrainConfig())
    values.update(PRESETS[args.preset])
    for flag, (field, _, _) in _FLAGS.items():
        value = getattr(args, flag[2:].replace("-", "_"))
        if value is not None:
            values[field] = value
    if getattr(args, "compile", None):
        values["compile"] = True
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    for item in args.set:
        key, sep, raw = item.partition("=")
        if not sep or key not in names:
            raise ValueError(f"--set expects KEY=VALUE with KEY a TrainConfig field, got {item!r}.")
        try:
            values[key] = json.loads(raw)
        except json.JSONDecodeError:
            values[key] = raw
    return TrainConfig.from_dict(values)


def _run_train(args) -> int:
    from .on_policy import OnPolicyRun

    if args.resume:
        cfg_path = args.out / "config.json"
        if not cfg_path.is_file():
            raise ValueError(f"--resume: {args.out} holds no config.json; start the run without --resume.")
        cfg = TrainConfig.load(cfg_path)
    else:
        cfg = config_from_args(args)
    if args.resume and args.overwrite:
        raise ValueError("--resume and --overwrite exclude each other.")
    run = OnPolicyRun(cfg, args.out, resume=args.resume, progress=not args.no_progress, overwrite=args.overwrite)
    start = run.epoch
    history = run.train()
    for m in history[start:]:
        print(
            f"epoch {m['epoch']}/{run.num_epochs} steps {m['env_steps']} "
            f"reward {m.get('episode_reward', float('nan')):.2f} cost {m.get('episode_cost', float('nan')):.2f} "
            f"lam {m['lagrange_multiplier']:.4f} kl {m['kl']:.4f} steps/s {m['env_steps_per_s']:.0f}"
        )
    if not args.no_plot:
        _plot([args.out], args.out / "curves.png")
    return 0


def _plot(run_dirs, out) -> None:
    try:
        from ..record.plot import plot_runs

        print(f"wrote {plot_runs(run_dirs, out)}")
    except ImportError:
        print("matplotlib is not installed (pip install 'torchrl-safe[plot]'): no plot written")


def _configure_evaluate(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", type=Path, help="a checkpoint (RUN_DIR/checkpoints/last.pt) or a run directory")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")


def _run_evaluate(args) -> int:
    from .on_policy import CHECKPOINT, evaluate_policy

    path = args.checkpoint / CHECKPOINT if args.checkpoint.is_dir() else args.checkpoint
    result = evaluate_policy(path, episodes=args.episodes, seed=args.seed, deterministic=not args.stochastic)
    for k, ep in enumerate(result["episodes"]):
        print(f"episode {k}: reward {ep['reward']:.2f} cost {ep['cost']:.1f} length {ep['length']}")
    mean = result["mean"]
    print(f"mean over {args.episodes}: reward {mean['reward']:.2f} cost {mean['cost']:.2f} "
          f"length {mean['length']:.0f}")
    return 0


def _configure_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", type=Path, help="run directories (seeds of one setting are averaged)")
    p.add_argument("--out", type=Path, default=Path("curves.png"), help="PNG file to write")


def _run_plot(args) -> int:
    from ..record.plot import plot_runs

    try:
        print(f"wrote {plot_runs(args.runs, args.out)}")
    except FileNotFoundError as err:
        print(f"torchrl-safe plot: error: {err}", file=sys.stderr)
        return 2
    return 0


add_command("train", _configure_train, _run_train, "train a safe-RL agent (--algo: ppo_lag, ppo_pid, cpo, ip3o, ...)")
add_command("evaluate", _configure_evaluate, _run_evaluate, "deterministic evaluation of a checkpoint")
add_command("plot", _configure_plot, _run_plot, "reward / cost / multiplier curves of run directories")
