"""The off-policy loop, read top to bottom in `OffPolicyRun.train`:

    per epoch: Collector (new episodes, `update_every` steps per batch) -> replay buffer
      -> `update_iters` gradient steps per batch (after `start_learning_steps`), target updates
      -> episode statistics -> ConstraintFeedback (J_C, d, J_C - d, lam; the multiplier steps
      once per epoch, after `lambda_warmup_epochs`) -> logs -> checkpoint

It shares the on-policy recipes' config (`TrainConfig`), controllers, episode window,
`ConstraintFeedback`, checkpoints (`weights_only=True`) and run directory layout. The
multiplier the loss holds during an epoch is the one computed at the end of the previous
epoch (OmniSafe steps it at every update cycle instead; see the `omnisafe_offpolicy` preset).

**Resume.** Every epoch starts new episodes from seeds of the run's seed and the epoch (as
the on-policy loop; with `steps_per_epoch` a multiple of the episode length, as OmniSafe's
2,000 = 2 x 1,000, this cuts no episode). With `save_buffer=True` the checkpoint holds the
replay buffer and a resumed run is bit-identical to the uninterrupted one; without it the
resumed run starts from an empty buffer (and, past `start_learning_steps`, updates once the
buffer holds a minibatch): resume is then approximate.

Examples:
    >>> import tempfile
    >>> from torchrl_safe.recipes import TrainConfig
    >>> from torchrl_safe.recipes.off_policy import OffPolicyRun
    >>> cfg = TrainConfig(algo="sac_lag", env="SafetySwimmerVelocity-v1", total_steps=200, steps_per_epoch=100,
    ...                   update_every=20, update_iters=2, minibatch_size=32, start_learning_steps=40,
    ...                   hidden_sizes=(16,), max_episode_steps=50, normalize_obs=False)
    >>> history = OffPolicyRun(cfg, tempfile.mkdtemp(), progress=False).train()
    >>> len(history), history[-1]["env_steps"], history[-1]["gradient_steps"]
    (2, 200, 16)
"""

from __future__ import annotations

import time
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, MultiStep, ReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..envs.cost_spec import COST_KEY, RAW_COST_KEY
from ..lagrange import EpisodeCostWindow
from .algorithm import OffPolicyAlgorithm
from .build import ReplayParts, RunParts, make_controller, make_training_env, prepare_process
from .config import TrainConfig
from .fast.gates import update_path
from .feedback import ConstraintFeedback
from .loop import episode_statistics
from .models import networks_for
from .nonfinite import NonFiniteRollout
from .rollout import CheckedPolicy
from .run import Run
from .updaters.off_policy import reward_critic_params

__all__ = ["OffPolicyRun", "build_off_policy", "off_policy_epoch_line"]

_STORED_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", COST_KEY),
                ("next", "done"), ("next", "terminated"))


class _Explore(TensorDictModuleBase):
    """The behaviour policy: uniform random actions while `random`, else the actor (SAC: a sample;
    TD3/DDPG: the deterministic action plus Gaussian `noise`, clamped to the bounds)."""

    def __init__(self, actor, spec, stochastic: bool, noise: float):
        super().__init__()
        self.actor, self.stochastic, self.noise = actor, stochastic, noise
        self.low, self.high = spec.space.low, spec.space.high
        self.in_keys, self.out_keys = ["observation"], ["action"]
        self.random = True

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get("observation")
        if self.random:
            u = torch.rand(*obs.shape[:-1], self.low.shape[-1], device=obs.device)
            td.set("action", self.low + u * (self.high - self.low))
            return td
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            action = self.actor(td.select("observation")).get("action")
        if not self.stochastic and self.noise > 0:
            action = action + self.noise * torch.randn_like(action)
        td.set("action", torch.maximum(torch.minimum(action, self.high), self.low))  # CVPO's Gaussian samples
        return td


def _trainable(params) -> list[torch.Tensor]:
    """The parameters of a loss's `*_network_params` (not its buffers, e.g. the action bounds)."""
    return [p for p in params.values(True, True) if p.requires_grad]


def build_off_policy(cfg: TrainConfig, algorithm: OffPolicyAlgorithm) -> RunParts:
    """The parts of an off-policy run of `algorithm` (`OffPolicyAlgorithm.build`): the env, networks, loss,
    optimiser, updater, controller, window, and the replay buffer with its update cycle (`RunParts.replay`)."""
    if cfg.update_every % cfg.num_envs:
        raise ValueError(f"update_every ({cfg.update_every}) must be a multiple of num_envs ({cfg.num_envs}): "
                         "each update cycle follows one step of every sub-env.")
    if cfg.replay_size < cfg.minibatch_size:
        raise ValueError(f"replay_size ({cfg.replay_size}) is below minibatch_size ({cfg.minibatch_size}).")
    prepare_process(cfg)
    env = make_training_env(cfg, algorithm)
    episode_length = env.base_env.max_episode_steps
    if algorithm.fixed_horizon and not isinstance(episode_length, int):
        env.close()
        raise ValueError(f"{cfg.algo} needs a fixed episode length (its per-step cost limit is "
                         f"d (1 - gamma^T) / ((1 - gamma) T)); task {cfg.env} has none: set max_episode_steps.")
    try:
        num_constraints = env.full_reward_spec[COST_KEY].shape[-1]
        spec = env.action_spec
        nets = networks_for(cfg, algorithm, env)
        if cfg.device != "cpu":  # before the loss takes the parameters: the rollout actor shares them
            for module in nets.modules().values():
                module.to(cfg.device)
            nets.action_spec = nets.action_spec.to(cfg.device)
        loss = algorithm.make_loss(cfg, nets, num_constraints, episode_length)
        loss.make_value_estimator(gamma=cfg.gamma)
        loss.to(cfg.device)  # the loss's own buffers and duals
        groups = [{"params": _trainable(loss.actor_network_params), "lr": cfg.actor_lr}]
        critics = [*_trainable(loss.cost_qvalue_network_params), *_trainable(reward_critic_params(loss))]
        groups.append({"params": critics, "lr": cfg.critic_lr})
        if getattr(loss, "log_alpha", None) is not None and loss.log_alpha.requires_grad:
            groups.append({"params": [loss.log_alpha], "lr": cfg.actor_lr})
        # torch's fused Adam: one kernel over all tensors (about 1 ms of a 15 ms SAC step at 256x256)
        optimizer = torch.optim.Adam(groups, fused=torch.device(cfg.device).type in ("cpu", "cuda"))
        updater = algorithm.make_updater(cfg, nets, loss, optimizer)
    except Exception:
        env.close()
        raise
    buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.replay_size, device=cfg.device),
                          batch_size=cfg.minibatch_size)
    controller = make_controller(cfg, algorithm.multiplier, num_constraints)
    if controller is not None:
        loss.set_multiplier(controller.lagrange_multiplier)
    return RunParts(
        cfg=cfg, algorithm=algorithm, env=env, episode_length=episode_length, nets=nets,
        rollout_policy=_Explore(nets.actor, spec, nets.stochastic, cfg.exploration_noise), loss=loss,
        optimizer=optimizer, updater=updater, controller=controller,
        window=EpisodeCostWindow(cfg.episode_window, episode_length=episode_length),
        cost_limit=torch.full((num_constraints,), cfg.cost_limit), steps_per_epoch=cfg.steps_per_epoch,
        num_epochs=cfg.num_epochs, checkpoint_every=cfg.checkpoint_every, eval_episodes=cfg.eval_episodes,
        seed=cfg.seed, fast_rollout=False, label=f"{cfg.algo} {cfg.env}",
        make_eval_env=lambda: make_training_env(cfg, algorithm, num_envs=1), checked={"loss": loss},
        replay=ReplayParts(buffer=buffer, update_every=cfg.update_every, update_iters=cfg.update_iters,
                           minibatch_size=cfg.minibatch_size, start_learning_steps=cfg.start_learning_steps,
                           lambda_warmup_epochs=cfg.lambda_warmup_epochs, n_step=cfg.n_step, gamma=cfg.gamma,
                           save_buffer=cfg.save_buffer),
        paths={"rollout": "Collector", **update_path(updater)},
    )


def off_policy_epoch_line(metrics: dict[str, Any], num_epochs: int) -> str:
    """One line per epoch: reward, cost (or "no episode finished"), multiplier, gradient steps, speed
    (`OffPolicyAlgorithm.epoch_line`)."""
    return OffPolicyAlgorithm.epoch_line(None, metrics, num_epochs)


class OffPolicyRun(Run):
    """One off-policy training run (see the module docstring); the interface of `OnPolicyRun`.

    Args:
        cfg: the run's hyperparameters (`cfg.algo` an off-policy algorithm).
        run_dir: where `config.json`, the logs, `checkpoints/last.pt` go.
        progress: print one line per epoch.
        overwrite: start afresh in a `run_dir` that holds a run.
    """

    family = OffPolicyAlgorithm

    # -- state ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The training state as plain tensors and values; the replay buffer with `save_buffer`."""
        p = self.parts
        buffer = None
        if p.replay.save_buffer:
            n = len(p.replay.buffer)
            data = p.replay.buffer.storage[:n] if n else None
            writer = p.replay.buffer._writer.state_dict()
            buffer = {"data": data.to_dict() if data is not None else None,
                      "writer": {"_cursor": int(writer["_cursor"]), "_write_count": int(writer["_write_count"])}}
        return {**self._shared_state(), "updater": p.updater.state_dict(), "buffer": buffer}

    def _load_state_dict(self, state: dict[str, Any]) -> None:
        from tensordict import TensorDict

        p = self.parts

        def restore_updater_and_buffer():
            p.updater.load_state_dict(state["updater"])
            buffer = state.get("buffer")
            if buffer is not None and buffer["data"] is not None:
                data = TensorDict(buffer["data"]).auto_batch_size_(1)
                p.replay.buffer.extend(data)
                p.replay.buffer._writer.load_state_dict(buffer["writer"])

        self._load_shared_state(state, restore_updater_and_buffer)

    # -- the loop ------------------------------------------------------------------------
    def _train(self) -> list[dict[str, float]]:
        """Run the remaining epochs; returns the per-epoch metrics of the whole run."""
        if self.progress and self.epoch < self.num_epochs:
            print(self._paths_line())
        while self.epoch < self.num_epochs:
            metrics = self._epoch()
            metrics.update(self._path_metrics())
            self._log(metrics)
            if self.progress:
                print(self.epoch_line(metrics))
            self._end_epoch(metrics, self.parts.checkpoint_every)
        self._evaluate()
        return self.history

    def _collector(self) -> Collector:
        p, replay = self.parts, self.parts.replay
        postproc = None
        if replay.n_step > 1:  # n-step returns, looking ahead within each collected batch
            postproc = MultiStep(replay.gamma, replay.n_step)
            postproc.reward_keys = ("reward", COST_KEY)
        collector = self._seeded_collection(lambda: Collector(
            p.env, CheckedPolicy(p.rollout_policy), frames_per_batch=replay.update_every,
            total_frames=p.steps_per_epoch, auto_register_policy_transforms=False, device=p.env.device,
            trust_policy=True, track_traj_ids=False, postproc=postproc), self.epoch)
        collector.reset()
        return collector

    def _epoch(self) -> dict[str, float]:
        p, replay = self.parts, self.parts.replay
        epoch = self.epoch + 1
        t0 = time.perf_counter()
        p.rollout_policy.random = self.env_steps < replay.start_learning_steps
        collector = self._collector()
        stored = (*_STORED_KEYS, *(("steps_to_next_obs",) if replay.n_step > 1 else ()))
        finished, costs, sums, updates = [], [], {}, 0
        try:
            for batch in collector:
                batch = batch.reshape(-1)
                self._check_finite_data(batch, epoch)
                episode_cost = p.window.update(batch)
                stats = episode_statistics(batch)
                finished.append(stats)
                costs.append(batch.get(("next", RAW_COST_KEY), batch.get(("next", COST_KEY))))
                replay.buffer.extend(batch.select(*stored).clone())
                self.env_steps += batch.numel()
                p.rollout_policy.random = self.env_steps < replay.start_learning_steps
                if self.env_steps > replay.start_learning_steps and len(replay.buffer) >= replay.minibatch_size:
                    for k, v in p.updater.update(replay.buffer.sample, replay.update_iters).items():
                        sums[k] = sums.get(k, 0.0) + v
                    updates += replay.update_iters
        except NonFiniteRollout as err:
            self._check_finite_update(sums, epoch)  # a NaN action most likely follows a diverged update: name it
            self._stop(str(err), epoch)
        finally:
            collector.shutdown()
        self._check_finite_update(sums, epoch)
        # the multiplier, once per epoch, from the recent finished episodes
        if p.controller is not None and epoch > replay.lambda_warmup_epochs:
            multiplier = p.controller.update(episode_cost)
        else:  # a frozen multiplier, or CVPO's E-step lam
            multiplier = p.loss.lagrange_multiplier.detach().cpu()
        feedback = ConstraintFeedback.of(episode_cost, p.cost_limit, multiplier, episodes=len(p.window))
        if p.controller is not None:
            p.loss.set_multiplier(feedback.multiplier)
        self.epoch = epoch
        rewards = torch.cat([s["reward"] for s in finished])
        ep_costs = torch.cat([s["cost"] for s in finished])
        lengths = torch.cat([s["length"] for s in finished])
        metrics = {k: v / updates for k, v in sums.items()} if updates else {}
        metrics.update(feedback.metrics())
        metrics.update(epoch=self.epoch, env_steps=self.env_steps, gradient_steps=p.updater.gradient_steps,
                       episodes=int(ep_costs.shape[0]), cost_rate=float(torch.cat(costs).mean()),
                       env_steps_per_s=p.steps_per_epoch / (time.perf_counter() - t0), updates=updates)
        if ep_costs.shape[0]:
            metrics.update(episode_reward=float(rewards.mean()), episode_cost=float(ep_costs.sum(-1).mean()),
                           episode_length=float(lengths.mean()))
        return metrics
