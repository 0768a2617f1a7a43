"""The shared on-policy loop, read top to bottom in `OnPolicyRun.train`:

    EpochCollector or Collector (new episodes each epoch) -> finite check -> episode statistics
      -> ConstraintFeedback (J_C, d, J_C - d, the controller's lam) -> hooks.before_update
      -> reward and cost GAE -> updater.update(batch, feedback) -> finite check
      -> hooks.after_update -> logs -> checkpoint

The parts come from `torchrl_safe.recipes.build.build_run` (an `OnPolicyAlgorithm`'s
build); the loop reads no config field, and the skeleton it shares with the
off-policy loop (state, finite checks, seeding, evaluation, logs) is `Run`'s. A run that goes non-finite (an observation, a loss, a parameter)
stops with `NonFiniteError` naming what and the epoch, before its checkpoint is
overwritten. A resumed run is bit-identical to the uninterrupted one at any epoch
boundary: every epoch starts new episodes from seeds of the run's seed and the
epoch, and the checkpoint holds everything else (networks, optimiser, controller,
episode window, observation statistics, hooks' state, RNG states).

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

import time
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector

from ..envs.cost_spec import COST_KEY, EPISODE_COST_KEY, EPISODE_REWARD_KEY, RAW_COST_KEY
from ..record.progress import progress_bar
from .algorithm import OnPolicyAlgorithm
from .fast.collector import EpochCollector
from .feedback import ConstraintFeedback
from .nonfinite import NonFiniteRollout
from .rollout import CheckedPolicy
from .run import CHECKPOINT, LOG_NAME, NonFiniteError, Run

__all__ = ["OnPolicyRun", "NonFiniteError", "episode_statistics", "normalize_advantages", "CHECKPOINT",
           "LOG_NAME", "epoch_line"]

def episode_statistics(batch: TensorDictBase) -> dict[str, torch.Tensor]:
    """Rewards, costs and lengths of the episodes that end in `batch`."""
    nxt = batch.get("next")
    done = nxt.get("done").reshape(batch.batch_size)
    return {
        "reward": nxt.get(EPISODE_REWARD_KEY)[done].sum(-1),
        "cost": nxt.get(EPISODE_COST_KEY)[done],
        "length": nxt.get("step_count")[done].squeeze(-1).float(),
    }


def normalize_advantages(batch: TensorDictBase, loss) -> None:
    """Standardise the reward advantage and centre the cost advantage over the whole epoch (OmniSafe)."""
    keys = loss.tensor_keys
    adv = batch.get(keys.advantage)
    batch.set(keys.advantage, (adv - adv.mean()) / (adv.std() + 1e-8))
    cost_adv = batch.get(keys.cost_advantage)
    dims = tuple(range(cost_adv.ndim - 1))
    batch.set(keys.cost_advantage, cost_adv - cost_adv.mean(dims, keepdim=True))


def epoch_line(metrics: dict[str, Any], num_epochs: int) -> str:
    """One line per epoch: reward, cost (or "no episode finished"), multiplier, KL, speed
    (`OnPolicyAlgorithm.epoch_line`)."""
    return OnPolicyAlgorithm.epoch_line(None, metrics, num_epochs)


class _Ticking(TensorDictModuleBase):
    """The rollout policy, advancing the progress bar every `every` calls (`num_envs` env steps per call)."""

    def __init__(self, policy: TensorDictModuleBase, bar, num_envs: int, every: int):
        super().__init__()
        self.policy, self.bar, self.num_envs, self.every = policy, bar, num_envs, every
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.calls = 0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.calls += 1
        if self.calls % self.every == 0:
            self.bar.update(self.every * self.num_envs)
        return self.policy(tensordict)


class OnPolicyRun(Run):
    """One training run: the built parts, the run directory, the logger and the checkpoints.

    Args:
        cfg: the run's hyperparameters.
        run_dir: where `config.json`, the logs (`train/scalars/*.csv` for the CSV
            logger), `checkpoints/last.pt` and `curves.png` go.
        progress: show a progress bar (env steps) and one line per epoch.
        overwrite: start afresh in a `run_dir` that holds a run, deleting its
            config, logs and checkpoints. Without it such a `run_dir` is refused.

    Everything is built (and every config error raised) before `run_dir` is
    created. Continue a run with `OnPolicyRun.resume`.
    """

    family = OnPolicyAlgorithm

    # -- state ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The whole training state, as plain tensors and values (see `torchrl_safe.recipes.checkpoint`)."""
        return self._shared_state()

    def _load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_shared_state(state)

    # -- the loop ------------------------------------------------------------------------
    def _train(self) -> list[dict[str, float]]:
        """Run the remaining epochs; returns the per-epoch metrics of the whole run."""
        p = self.parts
        remaining = self.num_epochs - self.epoch
        if remaining <= 0:
            return self.history
        num_envs = max(1, p.env.batch_size.numel())
        bar = progress_bar(total=self.num_epochs * p.steps_per_epoch, desc=p.label, disable=not self.progress)
        bar.update(self.env_steps)
        frames = dict(frames_per_batch=p.steps_per_epoch, total_frames=remaining * p.steps_per_epoch)
        ticking = None
        if p.fast_rollout:  # the gate passed at the build (RunParts.paths)
            collector = self._seeded_collection(
                lambda: EpochCollector(p.env, p.rollout_policy, progress=bar.update, **frames), self.epoch)
        else:
            every = max(1, p.steps_per_epoch // num_envs // 50)
            ticking = _Ticking(CheckedPolicy(p.rollout_policy), bar, num_envs, every=every)
            collector = self._seeded_collection(lambda: Collector(
                p.env, ticking, **frames,
                reset_at_each_iter=True,  # every epoch starts new episodes (OmniSafe), so resume is exact
                auto_register_policy_transforms=False, device=p.env.device,
                trust_policy=True,  # the GaussianPolicy writes exactly its declared keys: skip the checks
                track_traj_ids=False,  # GAE reads the done flags; trajectory ids are not used
            ), self.epoch)
        if self.progress:
            bar.write(self._paths_line())
        try:
            t_start = time.perf_counter()
            for batch in collector:
                bar.update(self.env_steps + p.steps_per_epoch - bar.n)  # the ticks' remainder
                rollout_time = time.perf_counter() - t_start
                metrics = self._epoch(batch)
                metrics["rollout_time"] = rollout_time
                metrics["update_time"] = time.perf_counter() - t_start - rollout_time
                metrics["env_steps_per_s"] = p.steps_per_epoch / (time.perf_counter() - t_start)
                metrics.update(self._path_metrics())
                self._log(metrics)
                if self.progress:
                    bar.write(self.epoch_line(metrics))
                self._end_epoch(metrics, p.checkpoint_every)
                self._seed_epoch(self.epoch)  # the next epoch's resets
                if ticking is not None:
                    ticking.calls = 0
                t_start = time.perf_counter()
        except NonFiniteRollout as err:
            self._stop(str(err), self.epoch + 1)
        finally:
            bar.close()
            collector.shutdown()
        self._evaluate()
        return self.history

    def _epoch(self, batch: TensorDictBase) -> dict[str, float]:
        p = self.parts
        epoch = self.epoch + 1
        self._check_finite_data(batch, epoch)
        stats = episode_statistics(batch)
        # 1. the constraint feedback, from the recent finished episodes (before the policy update)
        episode_cost = p.window.update(batch)
        multiplier = p.controller.update(episode_cost) if p.controller is not None else torch.zeros(p.num_constraints)
        feedback = ConstraintFeedback.of(episode_cost, p.cost_limit, multiplier, episodes=len(p.window))
        metrics: dict[str, float] = {}
        for hook in p.hooks:
            metrics.update(hook.before_update(batch, feedback))
        # 2. reward and cost advantages, normalized over the epoch
        p.loss.compute_advantage(batch)
        normalize_advantages(batch, p.loss)
        # 3. the policy and critic update, at the epoch's actor learning rate
        if p.actor_lr is not None:
            metrics["actor_lr"] = p.actor_lr.set_epoch(self.epoch)
        metrics.update(p.updater.update(batch, feedback))
        self._check_finite_update(metrics, epoch)
        for hook in p.hooks:
            metrics.update(hook.after_update(batch, feedback))
        self.epoch = epoch
        self.env_steps += batch.numel()
        metrics.update(feedback.metrics())
        metrics.update(epoch=self.epoch, env_steps=self.env_steps, episodes=int(stats["cost"].shape[0]),
                       cost_rate=float(batch.get(("next", RAW_COST_KEY), batch.get(("next", COST_KEY))).mean()))
        if stats["cost"].shape[0]:
            metrics.update(episode_reward=float(stats["reward"].mean()),
                           episode_cost=float(stats["cost"].sum(-1).mean()),
                           episode_length=float(stats["length"].mean()))
        return metrics
