"""The shared on-policy training loop: PPO, PPO-Lagrangian and PID-Lagrangian.

One explicit TorchRL loop, read top to bottom in :meth:`OnPolicyRun.train`::

    Collector -> episode statistics -> multiplier update -> reward and cost GAE
              -> minibatch passes with KL early stop -> logging -> checkpoint

The algorithms differ only where their math does: ``ppo`` keeps the multiplier
at 0, ``ppo_lag`` steps a :class:`~torchrl_safe.lagrange.LagrangeMultiplier`,
``ppo_pid`` a :class:`~torchrl_safe.lagrange.PIDLagrangeController`. The
multiplier is updated once per epoch, before the policy update, from the mean
cost of the last ``episode_window`` finished episodes (OmniSafe).

Examples:
    >>> from torchrl_safe.recipes import OnPolicyRun, TrainConfig
    >>> cfg = TrainConfig(algo="ppo_lag", env="SafetySwimmerVelocity-v1", total_steps=400,
    ...                   steps_per_epoch=200, num_envs=2, update_iters=2, minibatch_size=100,
    ...                   max_episode_steps=50)
    >>> import tempfile
    >>> run = OnPolicyRun(cfg, tempfile.mkdtemp(), progress=False)
    >>> history = run.train()
    >>> len(history), history[-1]["epoch"], history[-1]["env_steps"]
    (2, 2, 400)
    >>> {"episode_cost", "lagrange_multiplier", "kl", "loss_objective"} <= set(history[-1])
    True
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ValueEstimators
from torchrl.record.loggers import get_logger

from ..envs import make_env
from ..envs.cost_spec import COST_KEY, EPISODE_COST_KEY, EPISODE_REWARD_KEY
from ..lagrange import EpisodeCostWindow, LagrangeMultiplier, PIDLagrangeController
from ..objectives import ClipPPOLagLoss
from .algorithms import ALGORITHMS
from ..record.progress import progress_bar
from .checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from .config import TrainConfig
from .models import GaussianPolicy, make_actor, make_critic

__all__ = ["OnPolicyRun", "evaluate_policy", "episode_statistics", "normalize_advantages", "make_training_env"]

CHECKPOINT = Path("checkpoints") / "last.pt"
LOG_NAME = "train"


def episode_statistics(batch: TensorDictBase) -> dict[str, Any]:
    """Rewards, costs and lengths of the episodes that end in ``batch``."""
    nxt = batch.get("next")
    done = nxt.get("done").reshape(batch.batch_size)
    return {
        "reward": nxt.get(EPISODE_REWARD_KEY)[done].sum(-1),
        "cost": nxt.get(EPISODE_COST_KEY)[done],
        "length": nxt.get("step_count")[done].squeeze(-1).float(),
    }


def make_training_env(cfg: TrainConfig, num_envs: int | None = None, seed: int | None = None):
    """The run's env: ``make_env`` with the config's settings, then the algorithm's transforms."""
    env = make_env(
        cfg.env, num_envs=cfg.num_envs if num_envs is None else num_envs,
        seed=cfg.seed if seed is None else seed, normalize_obs=cfg.normalize_obs,
        device=cfg.device, max_episode_steps=cfg.max_episode_steps,
    )
    for transform in ALGORITHMS[cfg.algo].env_transforms(cfg):
        env.append_transform(transform)
    return env


def normalize_advantages(batch: TensorDictBase, loss: ClipPPOLagLoss) -> None:
    """Standardise the reward advantage and centre the cost advantage over the whole epoch (OmniSafe)."""
    keys = loss.tensor_keys
    adv = batch.get(keys.advantage)
    batch.set(keys.advantage, (adv - adv.mean()) / (adv.std() + 1e-8))
    cost_adv = batch.get(keys.cost_advantage)
    dims = tuple(range(cost_adv.ndim - 1))
    batch.set(keys.cost_advantage, cost_adv - cost_adv.mean(dims, keepdim=True))


def _claim_run_dir(run_dir: Path, overwrite: bool) -> None:
    """Refuse (or, with ``overwrite``, clear) a directory that already holds a run."""
    held = [p for p in (run_dir / "config.json", run_dir / CHECKPOINT.parent, run_dir / LOG_NAME) if p.exists()]
    if not held:
        return
    if not overwrite:
        raise FileExistsError(
            f"{run_dir} already holds a run ({', '.join(p.name for p in held)}): resume it (resume=True, "
            "--resume), start it afresh (overwrite=True, --overwrite), or choose another directory."
        )
    for path in held:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


def _make_controller(cfg: TrainConfig, num_costs: int):
    limit = [cfg.cost_limit] * num_costs
    if cfg.controller == "lagrange":
        return LagrangeMultiplier(
            limit, lr=cfg.lambda_lr, init=cfg.lambda_init, optimizer=cfg.lambda_optimizer,
            upper_bound=None if math.isinf(cfg.lambda_max) else cfg.lambda_max,
        )
    if cfg.controller == "pid":
        return PIDLagrangeController(
            limit, kp=cfg.pid_kp, ki=cfg.pid_ki, kd=cfg.pid_kd, delay=cfg.pid_delay,
            ema_alpha_p=cfg.pid_ema_p, ema_alpha_d=cfg.pid_ema_d, integral_init=cfg.pid_i_init,
            penalty_max=cfg.pid_penalty_max, sum_norm=cfg.pid_sum_norm, diff_norm=cfg.pid_diff_norm,
        )
    return None


class OnPolicyRun:
    """One training run: env, networks, loss, optimiser, controller, logger and checkpoints.

    Args:
        cfg: the run's hyperparameters.
        run_dir: where ``config.json``, the logs (``train/scalars/*.csv`` for the
            CSV logger) and ``checkpoints/last.pt`` go.
        resume: continue from ``run_dir/checkpoints/last.pt``.
        progress: show a progress bar.
        overwrite: start a new run in a ``run_dir`` that holds one, deleting its
            config, logs and checkpoints. Without it (and without ``resume``) such
            a ``run_dir`` is refused: the new logs would be appended to the old ones.
    """

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
                 overwrite: bool = False):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        if not resume:
            _claim_run_dir(self.run_dir, overwrite)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.algorithm = ALGORITHMS[cfg.algo]
        self.env = make_training_env(cfg)
        self.episode_length = self.env.base_env.max_episode_steps
        obs_dim = self.env.observation_spec["observation"].shape[-1]
        act_dim = self.env.action_spec.shape[-1]
        self.num_costs = self.env.full_reward_spec[COST_KEY].shape[-1]
        self.actor = make_actor(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation, cfg.init_log_std)
        self.policy_head = self.actor.module[0]  # writes "loc" and "scale"
        self.rollout_policy = GaussianPolicy(self.policy_head)  # same parameters, lighter per step
        self.critic = make_critic(obs_dim, cfg.hidden_sizes, cfg.activation, "state_value")
        self.cost_critic = make_critic(obs_dim, cfg.hidden_sizes, cfg.activation, "cost_value", self.num_costs)
        self.loss = self.algorithm.make_loss(cfg, self.actor, self.critic, self.cost_critic, self.num_costs)
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
        critic_params = list(self.critic.parameters()) + list(self.cost_critic.parameters())
        self.optimizer = torch.optim.Adam(
            [{"params": list(self.actor.parameters()), "lr": cfg.actor_lr},
             {"params": critic_params, "lr": cfg.critic_lr}],
            foreach=True,
        )
        self.updater = self.algorithm.make_updater(self)
        self.controller = _make_controller(cfg, self.num_costs)
        self.window = EpisodeCostWindow(cfg.episode_window, episode_length=self.episode_length)
        self.loss.set_multiplier(
            self.controller.lagrange_multiplier if self.controller else torch.zeros(self.num_costs)
        )
        self.epoch = 0
        self.env_steps = 0
        self.history: list[dict[str, float]] = []
        self.batch: TensorDictBase | None = None  # the current epoch's data, for the algorithm's hooks
        # the algorithm's own stateful objects (e.g. a Simmer controller), checkpointed with the run
        make_extra = self.algorithm.make_extra_state
        self.extra_state: dict[str, Any] = dict(make_extra(self)) if make_extra is not None else {}
        logger_state = None
        if resume:
            state = load_checkpoint(self.run_dir / CHECKPOINT)
            logger_state = self.load_state_dict(state)
        else:
            cfg.save(self.run_dir / "config.json")
        self.logger = get_logger(
            cfg.logger, logger_name=str(self.run_dir), experiment_name=LOG_NAME, state_dict=logger_state
        )

    @property
    def num_epochs(self) -> int:
        return math.ceil(self.cfg.total_steps / self.cfg.steps_per_epoch)

    # -- state ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The whole training state (see :mod:`torchrl_safe.recipes.checkpoint`)."""
        return {
            "config": self.cfg.to_dict(),
            "epoch": self.epoch,
            "env_steps": self.env_steps,
            "loss": self.loss.state_dict(),
            "actor": self.actor.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "controller": self.controller.state_dict() if self.controller else None,
            "window": self.window.state_dict(),
            "env_transform": self.env.transform.state_dict(),
            "extra": {name: obj.state_dict() for name, obj in self.extra_state.items()},
            "logger": self.logger.state_dict() if hasattr(self.logger, "state_dict") else None,
            "history": self.history,
            "rng": rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]):
        """Restore :meth:`state_dict`; returns the saved logger state."""
        self.epoch = state["epoch"]
        self.env_steps = state["env_steps"]
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.controller is not None:
            self.controller.load_state_dict(state["controller"])
        self.window.load_state_dict(state["window"])
        self.env.transform.load_state_dict(state["env_transform"])
        extra = state.get("extra", {})
        for name, obj in self.extra_state.items():
            if name not in extra:
                raise KeyError(f"The checkpoint holds no state for {name!r} (it has {sorted(extra)}).")
            obj.load_state_dict(extra[name])
        self.history = list(state["history"])
        set_rng_state(state["rng"])
        return state.get("logger")

    def save(self) -> Path:
        path = self.run_dir / CHECKPOINT
        save_checkpoint(path, self.state_dict())
        return path

    # -- the loop ------------------------------------------------------------------------
    def train(self) -> list[dict[str, float]]:
        """Run the remaining epochs; returns the per-epoch metrics of the whole run."""
        cfg = self.cfg
        remaining = self.num_epochs - self.epoch
        if remaining <= 0:
            return self.history
        collector = Collector(
            self.env, self.rollout_policy, frames_per_batch=cfg.steps_per_epoch,
            total_frames=remaining * cfg.steps_per_epoch, auto_register_policy_transforms=False,
            device=cfg.device,  # one device for env, policy and storage: no per-step casts
            trust_policy=True,  # the GaussianPolicy writes exactly its declared keys: skip the checks
            track_traj_ids=False,  # GAE reads the done flags; trajectory ids are not used
        )
        bar = progress_bar(total=self.num_epochs, desc=f"{cfg.algo} {cfg.env}", disable=not self.progress)
        bar.update(self.epoch)
        shown = (float("nan"), float("nan"))  # the last finished episodes' reward and cost
        try:
            t_start = time.perf_counter()
            for batch in collector:
                rollout_time = time.perf_counter() - t_start
                metrics = self._epoch(batch)
                metrics["rollout_time"] = rollout_time
                metrics["update_time"] = time.perf_counter() - t_start - rollout_time
                metrics["env_steps_per_s"] = cfg.steps_per_epoch / (time.perf_counter() - t_start)
                self._log(metrics)
                bar.update(1)
                if "episode_cost" in metrics:
                    shown = (metrics["episode_reward"], metrics["episode_cost"])
                bar.set_postfix_str(
                    f"reward {shown[0]:.1f} cost {shown[1]:.1f} lam {metrics['lagrange_multiplier']:.3f}"
                )
                if self.epoch % cfg.checkpoint_every == 0 or self.epoch == self.num_epochs:
                    self.save()
                t_start = time.perf_counter()
        finally:
            bar.close()
            collector.shutdown()
        if cfg.eval_episodes > 0:
            result = evaluate_policy(self.run_dir / CHECKPOINT, episodes=cfg.eval_episodes)
            final = {f"eval_episode_{k}": v for k, v in result["mean"].items()}
            self.history[-1].update(final)
            for name, value in final.items():
                self.logger.log_scalar(name, float(value), step=self.env_steps)
        return self.history

    def _epoch(self, batch: TensorDictBase) -> dict[str, float]:
        self.epoch += 1
        self.env_steps += batch.numel()
        self.batch = batch
        stats = episode_statistics(batch)
        # 1. the multiplier, from the recent finished episodes (before the policy update)
        episode_cost = self.window.update(batch)
        if self.controller is not None:
            self.loss.set_multiplier(self.controller.update(episode_cost))
        extra = self.algorithm.before_update(self, episode_cost) if self.algorithm.before_update else {}
        # 2. reward and cost advantages
        self.loss.compute_advantage(batch)
        normalize_advantages(batch, self.loss)
        # 3. the policy and critic update
        metrics = self.updater.update(batch)
        metrics.update(extra)
        if self.algorithm.after_update is not None:
            metrics.update(self.algorithm.after_update(self, episode_cost))
        lam = self.loss.lagrange_multiplier
        metrics.update(
            epoch=self.epoch,
            env_steps=self.env_steps,
            cost_rate=float(batch.get(("next", COST_KEY)).mean()),
            episode_cost_estimate=float(episode_cost.sum()),
            lagrange_multiplier=float(lam.sum()),
            episodes=int(stats["cost"].shape[0]),
        )
        if stats["cost"].shape[0]:
            metrics.update(
                episode_reward=float(stats["reward"].mean()),
                episode_cost=float(stats["cost"].sum(-1).mean()),
                episode_length=float(stats["length"].mean()),
            )
        return metrics

    def _log(self, metrics: dict[str, float]) -> None:
        self.history.append(dict(metrics))
        for name, value in metrics.items():
            if isinstance(value, (int, float)) and math.isfinite(value):
                self.logger.log_scalar(name, float(value), step=self.env_steps)


def evaluate_policy(
    checkpoint: str | Path, episodes: int = 10, seed: int = 12345, deterministic: bool = True
) -> dict[str, Any]:
    """Evaluate a checkpoint's policy: per-episode reward, cost and length, with their means.

    Args:
        checkpoint: a ``checkpoints/last.pt`` written by :class:`OnPolicyRun`.
        episodes: number of full episodes.
        seed: seed of the evaluation env (distinct from training seeds by default).
        deterministic: act with the mean action (``ExplorationType.DETERMINISTIC``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}.")
    state = load_checkpoint(checkpoint)
    cfg = TrainConfig.from_dict(state["config"])
    cfg.num_envs = 1
    cfg.steps_per_epoch = max(cfg.steps_per_epoch, cfg.minibatch_size)
    env = make_training_env(cfg, num_envs=1, seed=seed)
    env.transform.load_state_dict(state["env_transform"])
    for transform in env.transform:
        if hasattr(transform, "freeze"):
            transform.freeze()
    obs_dim = env.observation_spec["observation"].shape[-1]
    actor = make_actor(obs_dim, env.action_spec.shape[-1], cfg.hidden_sizes, cfg.activation, cfg.init_log_std)
    actor.load_state_dict(state["actor"])
    limit = env.base_env.max_episode_steps
    rows = []
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with torch.no_grad(), set_exploration_type(exploration):
        for _ in range(episodes):
            td = env.rollout(limit, GaussianPolicy(actor.module[0]), break_when_any_done=True)
            nxt = td["next"]
            rows.append({
                "reward": float(nxt[EPISODE_REWARD_KEY][-1].sum()),
                "cost": float(nxt[EPISODE_COST_KEY][-1].sum()),
                "length": int(td.shape[0]),
            })
    env.close()
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in ("reward", "cost", "length")}
    return {"episodes": rows, "mean": mean, "config": cfg.to_dict()}
