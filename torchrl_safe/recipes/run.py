"""What both training loops share: the run directory, the config on disk, resume, logs, checkpoints.

`Run` is the base of `OnPolicyRun` and `OffPolicyRun`. It locks the run directory (one
writer: a second run, resume or overwrite of a live run is refused, naming the pid holding
it; see `torchrl_safe.dirlock`), claims it (a directory that holds a run is refused unless
resumed or overwritten, and is cleared only once the new run could be built), builds the
parts with the subclass's build step (its algorithm's `build`, refused for the other
family), writes `config.json` (with the fast paths the run takes), opens the logger, and
on `Run.resume` reads the checkpoint: its config is the run's (a `config.json` or flags
that disagree are refused, naming them), the logs are cut back to the checkpoint's step (a
damaged log is refused, naming its file and line), and the parts are restored. A run that
stops before its first checkpoint removes what it wrote. The skeleton both loops run is
written here once: the lock, the state shared by both checkpoints (`_shared_state`,
`_load_shared_state`), the finite checks of the data and of the update, the seeded start
of each collection (`_seeded_collection`), the end-of-run evaluation, the epoch's logs and
line. The subclasses bring `family`, the state only they hold and the loop itself (`_train`).

>>> from torchrl_safe.recipes.run import CHECKPOINT
>>> str(CHECKPOINT)
'checkpoints/last.pt'
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any, Callable

from torchrl.record.loggers import TensorboardLogger, get_logger

from ..dirlock import LOCK_FILE, DirectoryLock, unique_tmp
from .checkpoint import CheckpointError, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from .config import FAST_PATHS_KEY, TrainConfig
from .fast.gates import path_metrics, paths_line

__all__ = ["Run", "NonFiniteError", "FastPathChangedWarning", "CHECKPOINT", "LOG_NAME"]

CHECKPOINT = Path("checkpoints") / "last.pt"
LOG_NAME = "train"


class NonFiniteError(RuntimeError):
    """Training went non-finite; the message names what and the epoch, and where the last good checkpoint is."""


def _row_step(path: Path, number: int, line: bytes) -> float:
    """The step of a CSV log row `step,value`; a row that is not two numbers is refused, naming file and line."""
    text = line.decode("utf-8", "replace").rstrip("\r\n")
    fields = text.split(",")
    damaged = f"{path}, line {number}"
    fix = "the log is damaged: repair or delete that line (or start afresh with --overwrite), then resume."
    if len(fields) != 2:
        raise ValueError(f"{damaged}: expected 2 fields (step,value), got {len(fields)} ({text[:60]!r}); {fix}")
    try:
        step, _ = float(fields[0]), float(fields[1])
    except ValueError:
        raise ValueError(f"{damaged}: expected two numbers (step,value), got {text[:60]!r}; {fix}") from None
    if not math.isfinite(step) or step < 0 or step != int(step):
        raise ValueError(f"{damaged}: the step {fields[0].strip()!r} is not a whole number of env steps; {fix}")
    return step


def _log_cut(path: Path, env_steps: int) -> int | None:
    """The byte offset where `path` is cut: after its last row at or before `env_steps` (None: keep it all)."""
    offset, previous = 0, -1.0
    for number, line in enumerate(path.read_bytes().splitlines(keepends=True), 1):
        if not line.endswith(b"\n"):  # a last row whose write was cut short
            return offset
        step = _row_step(path, number, line)
        if step > env_steps:
            return offset
        if step < previous:
            raise ValueError(f"{path}, line {number}: step {step:.0f} comes after step {previous:.0f}; the log is "
                             "out of order: repair it (or start afresh with --overwrite), then resume.")
        previous = step
        offset += len(line)
    return None


def _truncate_csv_logs(scalars: Path, env_steps: int) -> None:
    """Cut the CSV logs after the rows at or before `env_steps` (a run killed after its last checkpoint
    logged more); the bytes kept are left as they are. Every log is checked before any is cut."""
    if not scalars.is_dir():
        return
    cuts = {path: _log_cut(path, env_steps) for path in sorted(scalars.glob("*.csv"))}
    for path, cut in cuts.items():
        if cut is not None:
            os.truncate(path, cut)


class _ResumedTensorboardLogger(TensorboardLogger):
    """torchrl's TensorBoard logger with `purge_step`: events a killed run logged at or after it are hidden."""

    def __init__(self, exp_name: str, log_dir: str, purge_step: int):
        self.purge_step = purge_step
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=self.purge_step)


def _open_logger(logger: str, run_dir: Path, resumed_at: int | None):
    """The run's logger; a resumed TensorBoard log drops what was logged after the checkpoint's step."""
    if logger == "tensorboard" and resumed_at is not None:
        return _ResumedTensorboardLogger(LOG_NAME, str(run_dir), purge_step=resumed_at + 1)
    return get_logger(logger, logger_name=str(run_dir), experiment_name=LOG_NAME)


class FastPathChangedWarning(UserWarning):
    """A resumed run takes other fast paths than it trained with (newer code): the same math to float
    tolerance, but not bit-identical to an uninterrupted run."""


def _warn_if_paths_changed(config: Path, paths: dict[str, str]) -> None:
    """Warn (`FastPathChangedWarning`) where `config`'s recorded `fast_paths` differ from the ones taken now."""
    try:
        before = json.loads(config.read_text()).get(FAST_PATHS_KEY)
    except (OSError, ValueError):
        return  # no readable record to compare with (the checkpoint's config is checked elsewhere)
    if isinstance(before, dict) and before != dict(paths):
        changed = ", ".join(f"{k}: {before.get(k)!r} -> {paths.get(k)!r}" for k in sorted(before.keys() | paths.keys())
                            if before.get(k) != paths.get(k))
        warnings.warn(f"{config.parent}: this run trained on other fast paths than this code takes ({changed}); "
                      "it continues with the same math, but not bit-identical to an uninterrupted run.",
                      FastPathChangedWarning, stacklevel=3)


def _save_config(cfg: TrainConfig, path: Path, fast_paths: dict[str, str] | None = None) -> None:
    """`cfg.save(path, fast_paths)`, atomically: through a temporary file unique to this writer."""
    tmp = unique_tmp(path)
    try:
        cfg.save(tmp, fast_paths=fast_paths)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _check_run_dir_path(run_dir: Path) -> None:
    """Refuse a run directory that cannot be one: a file, under a file, a dangling symlink."""
    if run_dir.is_symlink() and not run_dir.exists():
        raise ValueError(f"the run directory {run_dir} is a dangling symlink (to {os.readlink(run_dir)}).")
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"the run directory {run_dir} is a file.")
    for parent in run_dir.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"the run directory {run_dir} is under a file ({parent}).")


def _lock_run_dir(run_dir: Path) -> tuple[DirectoryLock, list[Path]]:
    """Lock `run_dir` (created if missing); returns the lock and what it created (the directories, the lock file)."""
    _check_run_dir_path(run_dir)
    created = []
    for path in (run_dir, *run_dir.parents):
        if os.path.lexists(path):
            break
        created.append(path)
    if not os.path.lexists(run_dir / LOCK_FILE):
        created.insert(0, run_dir / LOCK_FILE)
    try:
        return DirectoryLock(run_dir, what="run"), created
    except OSError as err:
        _remove_created(created)
        raise ValueError(f"cannot write the run directory {run_dir}: {err.strerror or err}.") from None


def _remove_created(created: list[Path]) -> None:
    """Remove the lock file and the (now empty) directories that taking the lock created."""
    for path in created:
        try:
            path.rmdir() if path.name != LOCK_FILE else path.unlink(missing_ok=True)
        except OSError:  # not empty (someone else writes there) or already gone: leave it
            pass


def _run_files(run_dir: Path) -> list[Path]:
    """What a run writes in its directory (the lock file aside)."""
    return [run_dir / "config.json", run_dir / CHECKPOINT.parent, run_dir / LOG_NAME, run_dir / "curves.png"]


def _claim_run_dir(run_dir: Path, overwrite: bool, clear: bool = True) -> None:
    """Refuse (or, with `overwrite` and `clear`, clear) a directory that already holds a run."""
    held = [p for p in _run_files(run_dir) if p.exists()]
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

    Everything is built (and every config error raised) before anything is written in
    `run_dir`. Continue a run with `resume`. Each callable in `on_epoch` is called with
    the epoch's metrics once the epoch is logged and, when due, checkpointed (a study
    reports them to Ray Tune this way).

    The run holds `run_dir`'s lock (`run_dir/.lock`) from its construction until `train`
    returns, or, used as a context manager, until the `with` block ends; `close` gives it
    back early. A second writer meanwhile (another run, `resume`, `overwrite`) is refused
    with `DirectoryBusyError`, naming the pid. A run that stops before its first checkpoint
    (an error, a non-finite epoch, Ctrl-C) removes its config and logs, and the directory if
    it created it, so the same start can simply be rerun.
    """

    #: The algorithm type this loop trains (`OnPolicyAlgorithm`, `OffPolicyAlgorithm`).
    family: type = object

    @classmethod
    def _build(cls, cfg: TrainConfig):
        """The run's parts from its config: its algorithm's build, refused for another family's algorithm."""
        from .build import refuse_other_family

        return refuse_other_family(cfg, cls.family, cls.__name__).build(cfg)

    def state_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def _load_state_dict(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, progress: bool = True, overwrite: bool = False,
                 _state: dict[str, Any] | None = None, _lock: tuple[DirectoryLock, list[Path]] | None = None):
        self.run_dir = Path(run_dir)
        self._lock, self._created = _lock if _lock is not None else _lock_run_dir(self.run_dir)
        self._wrote = False  # whether the run directory's files are this (fresh) run's, to remove if it stops early
        self._saved_epoch = None  # the epoch of the checkpoint on disk, if this run wrote or resumed one
        self._in_with = False
        try:
            if _state is None:
                _claim_run_dir(self.run_dir, overwrite, clear=False)  # refused before anything is built
            self.parts = self._build(cfg)
            if _state is None:
                _claim_run_dir(self.run_dir, overwrite)  # cleared only once the new run could be built
                self._wrote = True
            self.cfg = cfg
            self.progress = progress
            self.epoch = 0
            self.env_steps = 0
            self.history: list[dict[str, float]] = []
            self.on_epoch: list[Callable[[dict[str, float]], Any]] = []
            self._rng_to_restore = None
            if _state is not None:
                self._load_state_dict(_state)
                _truncate_csv_logs(self.run_dir / LOG_NAME / "scalars", self.env_steps)
                self._saved_epoch = self.epoch
                _warn_if_paths_changed(self.run_dir / "config.json", self.parts.paths)
            _save_config(cfg, self.run_dir / "config.json", self.parts.paths)
            self.logger = _open_logger(cfg.logger, self.run_dir, self.env_steps if _state is not None else None)
        except BaseException:
            self._abandon()
            raise

    def _abandon(self) -> None:
        """Give the lock back; a run with no checkpoint also removes what it wrote and created."""
        if self._saved_epoch is None:
            for path in _run_files(self.run_dir) if self._wrote else ():
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
            self._lock.release(remove_file=self.run_dir / LOCK_FILE in self._created)
            _remove_created([p for p in self._created if p.name != LOCK_FILE])
        self._lock.release()

    def close(self) -> None:
        """Give the run directory's lock back (idempotent)."""
        self._lock.release()

    def __enter__(self) -> "Run":
        self._in_with = True
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._in_with = False
        if exc_type is not None:
            self._abandon()
        self.close()

    def train(self) -> list[dict[str, float]]:
        """Run the remaining epochs; returns the per-epoch metrics of the whole run.

        The run directory stays locked while it trains. Stopped before its first
        checkpoint, the run removes what it wrote (see the class docstring).
        """
        if not self._lock.held:  # trained again after giving the lock back
            self._lock = DirectoryLock(self.run_dir, what="run")
        try:
            return self._train()
        except BaseException:
            self._abandon()
            raise
        finally:
            flush = getattr(self.logger.experiment, "flush", None)
            if flush is not None:  # TensorBoard's writer buffers events
                flush()
            if not self._in_with:
                self.close()

    def _train(self) -> list[dict[str, float]]:
        """The loop (the subclass's)."""
        raise NotImplementedError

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
        if not run_dir.is_dir():
            raise CheckpointError(f"no run directory at {run_dir} (nothing to resume).")
        lock = _lock_run_dir(run_dir)
        try:
            state, cfg = cls._resumable(run_dir, total_steps, expect)
            return cls(cfg, run_dir, progress=progress, _state=state, _lock=lock)
        except BaseException:
            lock[0].release(remove_file=run_dir / LOCK_FILE in lock[1])
            raise

    @staticmethod
    def _resumable(run_dir: Path, total_steps: int | None, expect: dict[str, Any] | None):
        """The checkpoint of `run_dir` and the config it continues with, checked (see `resume`)."""
        state = load_checkpoint(run_dir / CHECKPOINT)
        try:
            cfg = TrainConfig.from_dict(state["config"])
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"{run_dir / CHECKPOINT} holds no valid config ({err}).") from None
        epoch, env_steps = state.get("epoch"), state.get("env_steps")
        if not (type(epoch) is int and type(env_steps) is int and 0 <= epoch
                and env_steps == epoch * cfg.steps_per_epoch):
            raise CheckpointError(
                f"{run_dir / CHECKPOINT} holds impossible counters: epoch {epoch!r} and env_steps {env_steps!r} "
                f"(expected an epoch >= 0 and env_steps = epoch x steps_per_epoch {cfg.steps_per_epoch}).")
        on_disk = run_dir / "config.json"
        if on_disk.is_file():
            described = TrainConfig.load(on_disk).to_dict()
            differ = sorted(k for k, v in cfg.to_dict().items() if k != "total_steps" and described.get(k) != v)
            if differ:
                said = ", ".join(f"{k} (checkpoint {cfg.to_dict()[k]!r}, config.json {described.get(k)!r})"
                                 for k in differ)
                raise CheckpointError(
                    f"{run_dir / CHECKPOINT} does not belong to this run ({cfg.algo} on {cfg.env}): it and "
                    f"config.json differ in {said}."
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
        return state, cfg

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

    # -- the skeleton both loops run ----------------------------------------------------------
    @property
    def num_epochs(self) -> int:
        return self.parts.num_epochs

    def _shared_state(self) -> dict[str, Any]:
        """The checkpoint entries of both loops (the subclasses add theirs)."""
        p = self.parts
        return {
            "config": self.cfg.to_dict(),
            "epoch": self.epoch,
            "env_steps": self.env_steps,
            "loss": p.loss.state_dict(),
            "actor": p.nets.actor.state_dict(),  # also in the loss's state (off-policy): for evaluate_checkpoint
            "optimizer": p.optimizer.state_dict(),
            "controller": p.controller.state_dict() if p.controller is not None else None,
            "window": p.window.state_dict(),
            "env_transform": p.env.transform.state_dict(),
            "hooks": {h.name: h.state_dict() for h in p.hooks},
            "history": self.history,
            "rng": rng_state(),
        }

    def _load_shared_state(self, state: dict[str, Any], restore_more: Callable[[], None] = lambda: None) -> None:
        """Restore `_shared_state`'s entries, then `restore_more()`; a checkpoint that does not fit is a
        `CheckpointError` naming the run."""
        p = self.parts
        try:
            p.loss.load_state_dict(state["loss"])
            p.optimizer.load_state_dict(state["optimizer"])
            if p.controller is not None:
                p.controller.load_state_dict(state["controller"])
            p.window.load_state_dict(state["window"])
            p.env.transform.load_state_dict(state["env_transform"])
            for hook in p.hooks:
                hook.load_state_dict(state["hooks"][hook.name])
            restore_more()
            self.epoch, self.env_steps = int(state["epoch"]), int(state["env_steps"])
            self.history = list(state["history"])
            self._rng_to_restore = state["rng"]
        except (KeyError, RuntimeError, TypeError, ValueError) as err:
            raise CheckpointError(f"the checkpoint does not fit a {p.label} run "
                                  f"({type(err).__name__}: {str(err).splitlines()[0][:200]}).") from None

    def _seeded_collection(self, make_collector: Callable[[], Any], epoch: int) -> Any:
        """`make_collector()`, with the env's transform state and the RNG put back afterwards (building a
        collector resets the env, which feeds the observation statistics, and may draw from the RNG; on
        resume the checkpoint's RNG state is the one put back), then the resets of `epoch` seeded."""
        p = self.parts
        env_state = {k: v.clone() for k, v in p.env.transform.state_dict().items()}
        rng = self._rng_to_restore if self._rng_to_restore is not None else rng_state()
        self._rng_to_restore = None
        collector = make_collector()
        p.env.transform.load_state_dict(env_state)
        set_rng_state(rng)
        self._seed_epoch(epoch)
        return collector

    def _seed_epoch(self, epoch: int) -> None:
        """Seed the resets that start epoch `epoch` (`episode_seed` of the run's seed)."""
        from .build import episode_seed

        p = self.parts
        p.env.set_seed(episode_seed(p.seed, epoch, max(1, p.env.batch_size.numel())))

    def _check_finite_data(self, batch, epoch: int) -> None:
        """Stop at a non-finite observation, reward or cost in `batch`, naming it and the steps it is in."""
        import torch

        from ..envs.cost_spec import COST_KEY

        for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", COST_KEY)):
            value = batch.get(key, None)
            if value is not None and not bool(torch.isfinite(value).all()):
                bad = int((~torch.isfinite(value)).reshape(*batch.batch_size, -1).any(-1).sum())
                name = key if isinstance(key, str) else "/".join(key)
                self._stop(f"non-finite {name} in {bad} of {batch.numel()} collected steps", epoch)

    def _check_finite_update(self, metrics: dict[str, float], epoch: int) -> None:
        """Stop at a non-finite loss metric, or a non-finite parameter of the parts' `checked` modules."""
        import torch

        for name, value in metrics.items():
            if name.startswith("loss_") and not math.isfinite(value):
                self._stop(f"non-finite {name} ({value}) in the update", epoch)
        for net, module in self.parts.checked.items():
            for pname, param in module.named_parameters():
                if not bool(torch.isfinite(param).all()):
                    self._stop(f"non-finite parameter {net}.{pname} after the update (a non-finite gradient)", epoch)

    def _path_metrics(self) -> dict[str, float]:
        """The fast paths taken, as per-epoch metrics (`fast.gates.path_metrics`: 1 or 0 per stage)."""
        return path_metrics(self.parts.paths)

    def _evaluate(self) -> None:
        """The end-of-run evaluation (`eval_episodes` deterministic episodes), added to the last epoch's metrics."""
        from .evaluate import evaluate_policy

        p = self.parts
        if p.eval_episodes > 0 and self.history:
            self._log_evaluation(evaluate_policy(p.nets, p.make_eval_env(), episodes=p.eval_episodes,
                                                 env_state=p.env.transform.state_dict()))

    def epoch_line(self, metrics: dict[str, Any]) -> str:
        """The epoch's line, as its algorithm writes it."""
        return self.parts.algorithm.epoch_line(metrics, self.num_epochs)

    def _paths_line(self) -> str:
        """`paths: rollout EpochCollector, ...` (`fast.gates.paths_line`: a declined path with its reason)."""
        return paths_line(self.parts.paths)
