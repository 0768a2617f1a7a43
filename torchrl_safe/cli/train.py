"""`torchrl-safe algos | train | evaluate | plot`: the training recipes from the command line.

`train` starts a run from a preset, the flags below and `--set KEY=VALUE` for any
`TrainConfig` field (typed: `--set pid_kp=abc` is refused, naming the field);
`train --help` lists every field with its help, the docstring under the field.
`train --resume` continues the run in `--out` exactly as configured: a flag that
would change it is refused, except `--total-steps`, which extends the budget.
`train --config RUN/config.json` reruns a run from its config (flags and `--set` still
override a field); `--stop-after-steps N` stops a run (new, rerun or resumed) once it
has done N env steps, with a checkpoint, every schedule as in the whole run (the actor's
learning rate decays over `total_steps`), so a prefix of a run is the same as the
run's first N steps and `--resume` continues it.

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
import json
import signal
import sys
import textwrap
import threading
from pathlib import Path

from ..dirlock import live_holder
from ..recipes.config import PRESETS, TrainConfig, config_from, field_help, parse_override, renamed_fields
from ..recipes.algorithm import OffPolicyAlgorithm, check_reads
from ..recipes.registry import ALGORITHMS, default_preset, get_algorithm

__all__ = ["COMMANDS", "config_from_args"]

_DEFAULTS = TrainConfig(**PRESETS["omnisafe"])

# flag -> config field, for the knobs of the classic hyperparameter studies; the help is the field's
_FLAGS = {
    "--algo": ("algo", str),
    "--env": ("env", str),
    "--total-steps": ("total_steps", int),
    "--steps-per-epoch": ("steps_per_epoch", int),
    "--num-envs": ("num_envs", int),
    "--update-iters": ("update_iters", int),
    "--minibatch-size": ("minibatch_size", int),
    "--cost-limit": ("cost_limit", float),
    "--lambda-lr": ("lambda_lr", float),
    "--lambda-optimizer": ("lambda_optimizer", str),
    "--target-kl": ("target_kl", float),
    "--actor-lr": ("actor_lr", float),
    "--critic-lr": ("critic_lr", float),
    "--seed": ("seed", int),
    "--logger": ("logger", str),
    "--checkpoint-every": ("checkpoint_every", int),
    "--threads": ("threads", int),
    "--eval-episodes": ("eval_episodes", int),
}


def _help_text(text: str) -> str:
    """A field's help as argparse shows it: no Markdown backticks, `%` escaped."""
    return " ".join(text.replace("`", "").split()).replace("%", "%%")


def _fields_epilog(width: int = 100) -> str:
    """Every config field, its default and its help: the fields `--set` takes."""
    lines = ["config fields (--set KEY=VALUE; defaults of the omnisafe preset):"]
    for name, help_ in field_help().items():
        default = _DEFAULTS.to_dict()[name]
        shown = default if isinstance(default, str) else json.dumps(default)
        lines += textwrap.wrap(f"{name} ({shown}): {help_.replace('`', '')}", width,
                               initial_indent="  ", subsequent_indent="      ")
    return "\n".join(lines)


class _TrainHelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The flags' help wrapped, with their defaults; the field list (the epilog) as written."""


def _configure_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="run directory (logs, config, checkpoints)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="starting hyperparameters (omnisafe when not given; omnisafe_offpolicy for off-policy "
                        "--algo, cvpo for cvpo)")
    p.formatter_class, p.epilog = _TrainHelpFormatter, _fields_epilog()
    helps = field_help()
    for flag, (field, typ) in _FLAGS.items():
        p.add_argument(flag, type=typ, default=None,
                       help=f"{_help_text(helps[field])} (omnisafe preset: {getattr(_DEFAULTS, field)})")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any TrainConfig field, e.g. --set pid_kp=0.2 (the fields are listed below)")
    p.add_argument("--save-buffer", action="store_true", default=None,
                   help="off-policy: checkpoints hold the replay buffer, so --resume continues exactly")
    p.add_argument("--compile", action="store_true", default=None,
                   help="torch.compile the loss module's gradient step instead of taking the fused step")
    p.add_argument("--config", type=Path, default=None, metavar="CONFIG_JSON",
                   help="start from a run's config.json (a rerun of that run); flags and --set override it")
    p.add_argument("--stop-after-steps", type=int, default=None, metavar="N",
                   help="stop (with a checkpoint) once the run has done N env steps, a multiple of "
                        "steps_per_epoch; the schedules stay the whole run's, and --resume continues it")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint (--total-steps extends it)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run (its config, logs and checkpoints are deleted)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", help="do not write curves.png at the end")


def _given(args: argparse.Namespace) -> dict:
    """The config fields the command line sets explicitly (flags, then `--set`; a renamed field's old name
    as its new one, with a warning)."""
    values = {}
    for flag, (field, _) in _FLAGS.items():
        value = getattr(args, flag[2:].replace("-", "_"))
        if value is not None:
            values[field] = value
    if getattr(args, "compile", None):
        values["compile"] = True
    if getattr(args, "save_buffer", None):
        values["save_buffer"] = True
    for item in args.set:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}.")
        values[key.strip()] = parse_override(key.strip(), raw)
    return renamed_fields(values)


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, list[str]]:
    """The preset (the algorithm's: `omnisafe`, `omnisafe_offpolicy`, `cvpo`), then the flags, then `--set`
    overrides; returns the config and notes on what was adjusted. A field set here that the algorithm
    does not read is refused, naming the algorithm."""
    given = _given(args)
    if getattr(args, "config", None) is not None:  # a rerun: the run's own config, the command line over it
        if args.preset is not None:
            raise ValueError("--config gives every field: --preset cannot be used with it.")
        base = TrainConfig.load(args.config).to_dict()
        check_reads(get_algorithm(given.get("algo", base["algo"])), given)
        return TrainConfig.from_dict({**base, **given}), []
    algo = given.get("algo", _DEFAULTS.algo)
    check_reads(get_algorithm(algo), given)
    return config_from(args.preset or default_preset(algo), given)


class _StoppedAfter(Exception):
    """`--stop-after-steps` reached: the run stops where it is, its checkpoint written."""


def _stop_after(run, steps: int) -> None:
    """Stop `run` (with a checkpoint) at the end of the epoch that reaches `steps` env steps."""
    if steps % run.cfg.steps_per_epoch or not 0 < steps <= run.cfg.total_steps:
        raise ValueError(f"--stop-after-steps must be a multiple of steps_per_epoch ({run.cfg.steps_per_epoch}) "
                         f"in [{run.cfg.steps_per_epoch}, total_steps {run.cfg.total_steps}], got {steps}.")
    if steps <= run.env_steps:
        raise ValueError(f"--stop-after-steps {steps}: the run has already done {run.env_steps} env steps.")

    def check(metrics) -> None:
        if run.env_steps >= steps and run.epoch < run.num_epochs:
            run.save()
            raise _StoppedAfter()

    run.on_epoch.append(check)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the run is, so that it ends as Ctrl-C does (temporary files removed)."""


def _terminate(signum, frame):
    raise _Terminated()


def _run_train(args) -> int:
    """`train`, with SIGTERM ending it as Ctrl-C does (`interrupted`, exit status 143; resumable)."""
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        return _train(args)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _train(args)
    except _Terminated:
        print("torchrl-safe train: interrupted (SIGTERM)", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _train(args) -> int:
    if args.resume and args.overwrite:
        raise ValueError("--resume and --overwrite exclude each other.")
    if args.resume and args.preset is not None:
        raise ValueError("--resume continues the run as configured: --preset cannot change it.")
    if args.resume and args.config is not None:
        raise ValueError("--resume continues the run as configured: --config cannot change it.")
    if args.stop_after_steps is not None and args.stop_after_steps < 1:
        raise ValueError(f"--stop-after-steps must be >= 1, got {args.stop_after_steps}.")
    # the command line is checked in full before torch is imported
    given = _given(args) if args.resume else None
    cfg, notes = (None, []) if args.resume else config_from_args(args)
    if args.resume:
        described = args.out / "config.json"
        algo = TrainConfig.load(described).algo if described.is_file() else _DEFAULTS.algo
        algorithm = get_algorithm(algo)
        run = algorithm.run_class().resume(args.out, total_steps=given.pop("total_steps", None),  # imports torch
                                           progress=not args.no_progress, expect=given)
        if isinstance(algorithm, OffPolicyAlgorithm) and not run.cfg.save_buffer and run.epoch < run.num_epochs:
            print("note: the run's checkpoints hold no replay buffer (it was started without --save-buffer): "
                  "it resumes with an empty buffer, so it will not match an uninterrupted run.")
    else:
        for note in notes:
            print(f"note: {note}")
        run = get_algorithm(cfg.algo).run_class()(cfg, args.out, progress=not args.no_progress,
                                                   overwrite=args.overwrite)
    if args.no_progress:  # with the bar, the loop prints these
        run.on_epoch.append(lambda m: print(run.epoch_line(m), flush=True))
    with run:  # the run directory stays locked until its plot is written
        if args.stop_after_steps is not None:
            _stop_after(run, args.stop_after_steps)  # refused: a new run removes what it wrote, as any stop
        try:
            run.train()
        except _StoppedAfter:
            print(f"stopped after {run.env_steps} env steps (epoch {run.epoch}/{run.num_epochs}), checkpointed: "
                  f"continue with torchrl-safe train --out {args.out} --resume")
        if not args.no_plot:
            _plot([args.out], args.out / "curves.png")
    return 0


def _plot(run_dirs, out) -> None:
    try:
        from ..record.plot import plot_runs
    except ImportError:
        print("matplotlib is not installed (pip install 'torchrl-safe[plot]'): no plot written")
        return
    print(f"wrote {plot_runs(run_dirs, out)}")


def _configure_evaluate(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", type=Path, help="a run directory or its checkpoint (RUN_DIR/checkpoints/last.pt)")
    p.add_argument("--episodes", type=int, default=10, help="full episodes")
    p.add_argument("--seed", type=int, default=12345, help="seed of the evaluation env")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")


def _run_evaluate(args) -> int:
    from ..recipes.evaluate import evaluate_checkpoint
    from ..recipes.loop import CHECKPOINT

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}.")
    path = args.checkpoint / CHECKPOINT if args.checkpoint.is_dir() else args.checkpoint
    run_dir = path.parent.parent if path.parent.name == CHECKPOINT.parent.name else path.parent
    holder = live_holder(run_dir)
    if holder is not None:  # the checkpoint is read through one handle: a consistent snapshot
        print(f"note: {run_dir} is being trained (pid {holder}): this evaluates its checkpoint as it is now.")
    result = evaluate_checkpoint(path, episodes=args.episodes, seed=args.seed, deterministic=not args.stochastic)
    for k, ep in enumerate(result["episodes"]):
        print(f"episode {k}: reward {ep['reward']:.2f} cost {ep['cost']:.1f} length {ep['length']}")
    mean = result["mean"]
    print(f"mean over {args.episodes}: reward {mean['reward']:.2f} cost {mean['cost']:.2f} "
          f"length {mean['length']:.0f}")
    return 0


def _configure_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", type=Path, help="run directories (seeds of one setting are averaged)")
    p.add_argument("--out", type=Path, default=Path("curves.png"), help="PNG file to write")
    p.add_argument("--title", default=None, help="figure title (default: algorithm, task and seeds)")


def _run_plot(args) -> int:
    from ..record.plot import plot_runs

    print(f"wrote {plot_runs(args.runs, args.out, title=args.title)}")
    return 0


def _configure_algos(p: argparse.ArgumentParser) -> None:
    pass


def _run_algos(args) -> int:
    width = max(map(len, ALGORITHMS))
    for name in sorted(ALGORITHMS):
        a = ALGORITHMS[name]
        print(f"{name:<{width}}  {a.multiplier:<8}  {a.description}")
    return 0


COMMANDS = (
    ("algos", _configure_algos, _run_algos, "list the algorithms of train --algo"),
    ("train", _configure_train, _run_train, "train a safe-RL agent (--algo: ppo_lag, ppo_pid, cpo, ip3o, ...)"),
    ("evaluate", _configure_evaluate, _run_evaluate, "deterministic evaluation of a checkpoint"),
    ("plot", _configure_plot, _run_plot, "reward / cost / multiplier curves of run directories"),
)
