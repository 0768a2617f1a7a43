"""What both training loops share: the run directory, the config on disk, resume, logs, checkpoints.

`Run` is the base of `OnPolicyRun` and `OffPolicyRun`. It claims the run directory (a
directory that holds a run is refused unless resumed or overwritten, and is cleared only
once the new run could be built), builds the parts with the subclass's build step, writes
`config.json`, opens the logger, and on `Run.resume` reads the checkpoint: its config is
the run's (a `config.json` or flags that disagree are refused, naming them), the logs are cut
back to the checkpoint's step, and the subclass restores its parts. The subclasses bring
`_build`, `state_dict`, `_load_state_dict` and the loop.

>>> from torchrl_safe.recipes.run import CHECKPOINT
>>> str(CHECKPOINT)
'checkpoints/last.pt'
"""

from __future__ import annotations

import csv
import math
import shutil
import sys
from pathlib import Path
from typing import Any, Callable

from torchrl.record.loggers import get_logger

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import TrainConfig

__all__ = ["Run", "NonFiniteError", "CHECKPOINT", "LOG_NAME"]

CHECKPOINT = Path("checkpoints") / "last.pt"
LOG_NAME = "train"


class NonFiniteError(RuntimeError):
    """Training went non-finite; the message names what and the epoch, and where the last good checkpoint is."""


def _truncate_csv_logs(scalars: Path, env_steps: int) -> None:
    """Drop the CSV rows logged after `env_steps` (a run killed after its last checkpoint logged them)."""
    if not scalars.is_dir():
        return
    for path in scalars.glob("*.csv"):
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if len(r) == 2 and int(float(r[0])) <= env_steps]
        with open(path, "w", newline="") as f:
            csv.writer(f).writerows(rows)


def _claim_run_dir(run_dir: Path, overwrite: bool, clear: bool = True) -> None:
    """Refuse (or, with `overwrite` and `clear`, clear) a directory that already holds a run."""
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"the run directory {run_dir} is a file.")
    for parent in run_dir.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"the run directory {run_dir} is under a file ({parent}).")
    held = [p for p in (run_dir / "config.json", run_dir / CHECKPOINT.parent, run_dir / LOG_NAME,
                        run_dir / "curves.png") if p.exists()]
    if not held:
        return
    if not overwrite:
        raise FileExistsError(
            f"{run_dir} already holds a run ({', '.join(p.name for p in held)}): resume it (--resume), "
            "start it afresh (--overwrite), or choose another directory."
        )
    for path in held if clear else ():
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


class Run:
    """The life cycle of a run directory (see the module docstring).

    Args:
        cfg: the run's hyperparameters.
        run_dir: where `config.json`, the logs (`train/scalars/*.csv` for the CSV
            logger), `checkpoints/last.pt` and `curves.png` go.
        progress: show progress (and one line per epoch).
        overwrite: start afresh in a `run_dir` that holds a run, deleting its
            config, logs and checkpoints. Without it such a `run_dir` is refused.

    Everything is built (and every config error raised) before `run_dir` is
    created. Continue a run with `resume`. Each callable in `on_epoch` is called with
    the epoch's metrics once the epoch is logged and, when due, checkpointed (a study
    reports them to Ray Tune this way).
    """

    @staticmethod
    def _build(cfg: TrainConfig):
        """The run's parts from its config (the subclass's build step)."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def _load_state_dict(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, progress: bool = True, overwrite: bool = False,
                 _state: dict[str, Any] | None = None):
        self.run_dir = Path(run_dir)
        if _state is None:
            _claim_run_dir(self.run_dir, overwrite, clear=False)  # refused before anything is built
        self.parts = self._build(cfg)
        if _state is None:
            _claim_run_dir(self.run_dir, overwrite)  # cleared only once the new run could be built
        self.cfg = cfg
        self.progress = progress
        self.epoch = 0
        self.env_steps = 0
        self.history: list[dict[str, float]] = []
        self.on_epoch: list[Callable[[dict[str, float]], Any]] = []
        self._rng_to_restore = None
        self._saved_epoch = None  # the epoch of the checkpoint on disk, if this run wrote or resumed one
        if _state is not None:
            self._load_state_dict(_state)
            self._saved_epoch = self.epoch
            _truncate_csv_logs(self.run_dir / LOG_NAME / "scalars", self.env_steps)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        cfg.save(self.run_dir / "config.json")
        self.logger = get_logger(cfg.logger, logger_name=str(self.run_dir), experiment_name=LOG_NAME)

    @classmethod
    def resume(cls, run_dir: str | Path, total_steps: int | None = None, progress: bool = True,
               expect: dict[str, Any] | None = None) -> "Run":
        """Continue the run in `run_dir` from `checkpoints/last.pt`, exactly where it stopped.

        Args:
            run_dir: a run directory.
            total_steps: extend (or keep) the run's budget; it may not drop below the steps done.
            progress: as for the constructor.
            expect: config fields the caller expects the run to have (e.g. the flags of
                `train --resume`); any that differ from the run's are refused, naming them.
        """
        run_dir = Path(run_dir)
        state = load_checkpoint(run_dir / CHECKPOINT)
        try:
            cfg = TrainConfig.from_dict(state["config"])
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"{run_dir / CHECKPOINT} holds no valid config ({err}).") from None
        on_disk = run_dir / "config.json"
        if on_disk.is_file():
            described = TrainConfig.load(on_disk).to_dict()
            differ = sorted(k for k, v in cfg.to_dict().items() if k != "total_steps" and described.get(k) != v)
            if differ:
                raise CheckpointError(
                    f"{run_dir / CHECKPOINT} does not belong to this run: it was written by a {cfg.algo} run on "
                    f"{cfg.env}, but config.json describes a {described['algo']} run on {described['env']} "
                    f"(they differ in {', '.join(differ)})."
                )
        conflicts = {k: (v, getattr(cfg, k)) for k, v in (expect or {}).items()
                     if k != "total_steps" and getattr(cfg, k) != v}
        if conflicts:
            said = ", ".join(f"{k}={v!r} (the run has {have!r})" for k, (v, have) in conflicts.items())
            raise ValueError(f"--resume continues the run as configured; these differ from it: {said}. "
                             "Start a new run (another --out, or --overwrite) to change them.")
        if total_steps is not None and total_steps != cfg.total_steps:
            if total_steps < state["env_steps"]:
                raise ValueError(f"total_steps ({total_steps}) is below the steps the run has done "
                                 f"({state['env_steps']}).")
            cfg = TrainConfig.from_dict({**cfg.to_dict(), "total_steps": total_steps})
        return cls(cfg, run_dir, progress=progress, _state=state)

    def _end_epoch(self, metrics: dict[str, float], checkpoint_every: int) -> None:
        """Checkpoint when due (every `checkpoint_every` epochs and at the end), then call `on_epoch`."""
        if self.epoch % checkpoint_every == 0 or self.epoch == self.num_epochs:
            self.save()
        for callback in self.on_epoch:
            callback(metrics)

    def _log_evaluation(self, result: dict[str, Any]) -> None:
        """Add the final evaluation's means (`eval_episode_reward`, ...) to the last epoch's metrics and the logs."""
        final = {f"eval_episode_{k}": v for k, v in result["mean"].items()}
        self.history[-1].update(final)
        for name, value in final.items():
            self.logger.log_scalar(name, float(value), step=self.env_steps)

    def save(self) -> Path:
        path = self.run_dir / CHECKPOINT
        save_checkpoint(path, self.state_dict())
        self._saved_epoch = self.epoch
        return path

    def _stop(self, what: str, epoch: int) -> None:
        last = self.run_dir / CHECKPOINT
        kept = f"the last good checkpoint is {last} (epoch {self._saved_epoch})" if self._saved_epoch is not None \
            else "no checkpoint was written before it"
        raise NonFiniteError(f"epoch {epoch}: {what}; training stopped, {kept}.")

    def _log(self, metrics: dict[str, float]) -> None:
        self.history.append(dict(metrics))
        for name, value in metrics.items():
            if isinstance(value, (int, float)) and math.isfinite(value):
                self.logger.log_scalar(name, float(value), step=self.env_steps)
        sys.stdout.flush()
