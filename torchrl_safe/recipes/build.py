"""The build step: a `TrainConfig` unpacked, once, into the parts of a run.

`build_run(cfg)` is the one entry point, for both loop families: it hands `cfg` to
its algorithm's `build` (`build_on_policy` here, `off_policy.build_off_policy` for
an `OffPolicyAlgorithm`), which makes the env (with the algorithm's transforms), the
networks, the loss, the optimiser, the updater, the multiplier controller, the
episode window, the algorithm's hooks (the off-policy family: the replay buffer and
its update cycle) and returns them as one `RunParts`. The build is the only place
that reads the config: the loops read none of its fields; every part holds its own
values. `RunParts.paths` records which fast path each stage takes and, for a path
declined, why. Anything wrong with the config (an unknown task or algorithm, a
Sauté discount that overflows, a missing logger package, a device this machine
lacks) is refused here, before a run directory is touched.

>>> from torchrl_safe.recipes import TrainConfig
>>> from torchrl_safe.recipes.build import build_run
>>> parts = build_run(TrainConfig(algo="ppo_pid", env="SafetySwimmerVelocity-v1", steps_per_epoch=200,
...                               total_steps=400, minibatch_size=100, max_episode_steps=50))
>>> type(parts.updater).__name__, type(parts.controller).__name__, parts.num_epochs
('FusedPPOUpdater', 'PIDLagrangeController', 2)
>>> parts.paths["rollout"], parts.paths["update"]
('EpochCollector', 'FusedPPOUpdater')
"""

from __future__ import annotations

import importlib.util
import random
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch
from torchrl.envs import TransformedEnv
from torchrl.objectives import ValueEstimators

from ..envs import make_env
from ..envs.cost_spec import COST_KEY, RAW_COST_KEY
from ..envs.transforms import RunningRewardNorm
from ..lagrange import EpisodeCostWindow, LagrangeMultiplier, PIDLagrangeController
from .algorithm import MULTIPLIER_ARGS, Algorithm, EpochHook, OnPolicyAlgorithm
from .config import TrainConfig, check_threads_fit
from .fast.gates import rollout_path, update_path
from .fast.policy import GaussianPolicy
from .lr_decay import ActorLRDecay
from .models import Networks, OffPolicyNetworks, networks_for
from .registry import get_algorithm
from .renamed import renamed

__all__ = ["RunParts", "ReplayParts", "build_run", "build_on_policy", "prepare_process", "make_training_env",
           "make_controller", "CONTROLLERS", "episode_seed", "refuse_other_family"]


@dataclass
class ReplayParts:
    """What the off-policy family adds to `RunParts`: the replay buffer and its update cycle.

    Attributes:
        buffer: the replay buffer (`minibatch_size` samples per draw).
        update_every: env steps collected (all envs together) per update cycle.
        update_iters: gradient steps per update cycle.
        minibatch_size: the buffer's sample size (no update before it holds as many).
        start_learning_steps: uniform random actions, and no updates, before.
        lambda_warmup_epochs: epochs before the multiplier moves.
        n_step: the critics' n-step returns (1: TD(0)), with discount `gamma`.
        save_buffer: checkpoints hold the buffer (exact resume).
    """

    buffer: object
    update_every: int
    update_iters: int
    minibatch_size: int
    start_learning_steps: int
    lambda_warmup_epochs: int
    n_step: int
    gamma: float
    save_buffer: bool


@dataclass
class RunParts:
    """Everything a run is made of, built from its config by `build_run`.

    Attributes:
        cfg: the config the parts were built from (kept for checkpoints, not read by the loop).
        algorithm: the `Algorithm` (its type is the loop family).
        env: the training env (`make_env` plus the algorithm's transforms).
        episode_length: the env's time limit.
        nets: the actor and the critics (`Networks`, `OffPolicyNetworks`).
        rollout_policy: the policy that collects (on-policy: the actor's `GaussianPolicy`; off-policy:
            the behaviour policy, random actions before `start_learning_steps`).
        loss: the loss module.
        optimizer: Adam over the actor (`actor_lr`) and the critics (`critic_lr`).
        updater: `update(batch, feedback) -> metrics`.
        controller: the multiplier controller (`None` for algorithms without one).
        window: the episode-cost window behind `J_C`.
        cost_limit: `d`, one entry per constraint.
        hooks: the algorithm's `EpochHook`s.
        steps_per_epoch, num_epochs, checkpoint_every, eval_episodes, seed: the loop's schedule.
        fast_rollout: collect with `EpochCollector` (its gate passed: `paths["rollout"]`).
        label: `"<algo> <task>"`, for progress bars and messages.
        make_eval_env: `() -> env`, a one-env copy of the training env, for evaluation.
        checked: the modules whose parameters are checked finite after each update, by name.
        replay: the off-policy family's `ReplayParts` (`None` on-policy).
        paths: the fast path each stage takes (`rollout`, `update`) and, where one was declined,
            why (`rollout_declined`, `update_declined`); written to `config.json` and logged.
        actor_lr: sets the actor's learning rate of each epoch (`ActorLRDecay`; on-policy).
    """

    cfg: TrainConfig
    algorithm: Algorithm
    env: TransformedEnv
    episode_length: int
    nets: Networks | OffPolicyNetworks
    rollout_policy: torch.nn.Module
    loss: torch.nn.Module
    optimizer: torch.optim.Optimizer
    updater: object
    controller: object | None
    window: EpisodeCostWindow
    cost_limit: torch.Tensor
    hooks: list[EpochHook] = field(default_factory=list)
    steps_per_epoch: int = 0
    num_epochs: int = 0
    checkpoint_every: int = 1
    eval_episodes: int = 0
    seed: int = 0
    fast_rollout: bool = True
    label: str = ""
    make_eval_env: object = None
    checked: dict[str, torch.nn.Module] = field(default_factory=dict)
    replay: ReplayParts | None = None
    paths: dict[str, str] = field(default_factory=dict)
    actor_lr: ActorLRDecay | None = None

    @property
    def num_constraints(self) -> int:
        """The constraints `m` (the width of `cost_limit`)."""
        return int(self.cost_limit.numel())

    @property
    def num_costs(self) -> int:
        """The old name of `num_constraints`."""
        warnings.warn("RunParts.num_costs is now num_constraints: the old name will go away.", FutureWarning,
                      stacklevel=2)
        return self.num_constraints


def episode_seed(seed: int, epoch: int, num_envs: int) -> int:
    """The seed of the resets that start epoch `epoch` (sub-env `i` takes it plus `i`).

    Every epoch starts new episodes (as OmniSafe's rollout does) from seeds that
    depend only on the run's seed and the epoch, so the env's random state at an
    epoch boundary needs no checkpoint: a resumed run draws the same episodes.
    """
    return seed * 100_003 + epoch * num_envs


def make_training_env(cfg: TrainConfig, algorithm: Algorithm, num_envs: int | None = None) -> TransformedEnv:
    """`make_env` with the config's settings, then the algorithm's transforms, then the reward and cost
    normalisation (`normalize_reward`, `normalize_cost`: after `make_env`'s `RewardSum`, which logs raw values,
    and after the algorithm's transforms, which read the raw cost)."""
    env = make_env(cfg.env, num_envs=cfg.num_envs if num_envs is None else num_envs,
                   normalize_obs=cfg.normalize_obs, device=cfg.device, max_episode_steps=cfg.max_episode_steps)
    try:
        for transform in algorithm.env_transforms(cfg, env.base_env.max_episode_steps):
            env.append_transform(transform)
        if cfg.normalize_reward:
            env.append_transform(RunningRewardNorm("reward"))
        if cfg.normalize_cost:
            env.append_transform(RunningRewardNorm(COST_KEY, raw_key=RAW_COST_KEY))
    except Exception:
        env.close()
        raise
    return env


#: The controller of each multiplier but `none`; its arguments are the config's `MULTIPLIER_ARGS`.
CONTROLLERS = {"lagrange": LagrangeMultiplier, "pid": PIDLagrangeController}


@renamed(num_costs="num_constraints")
def make_controller(cfg: TrainConfig, multiplier: str, num_constraints: int):
    """The multiplier controller of `multiplier` (`none`, `lagrange`, `pid`) with the config's settings
    (`MULTIPLIER_ARGS`: the field of each argument is the argument, prefixed)."""
    controller = CONTROLLERS.get(multiplier)
    if controller is None:
        return None
    prefix, args = MULTIPLIER_ARGS[multiplier]
    return controller([cfg.cost_limit] * num_constraints, **{arg: getattr(cfg, prefix + arg) for arg in args})


def _check_machine(cfg: TrainConfig) -> None:
    for logger, package in (("tensorboard", "tensorboard"), ("wandb", "wandb")):
        if cfg.logger == logger and importlib.util.find_spec(package) is None:
            raise ValueError(f"logger {logger} needs the {package} package: pip install 'torchrl-safe[{logger}]'.")
    device = torch.device(cfg.device)
    available = {"cpu": True, "cuda": torch.cuda.is_available(),
                 "mps": getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available(),
                 "xpu": hasattr(torch, "xpu") and torch.xpu.is_available()}
    if not available.get(device.type, False):
        raise ValueError(f"device {cfg.device} is not available on this machine.")
    check_threads_fit(cfg.threads)


def prepare_process(cfg: TrainConfig) -> None:
    """What a run sets for its process: the machine checked (logger package, device, threads), torch's
    threads and flush-denormal mode, and the seeds of torch, numpy and Python."""
    _check_machine(cfg)
    torch.set_num_threads(cfg.threads)
    torch.set_flush_denormal(cfg.flush_denormal)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)


def build_run(cfg: TrainConfig) -> RunParts:
    """Build every part of a run from `cfg` with its algorithm's build (see the module docstring); seeds torch,
    numpy and Python."""
    return get_algorithm(cfg.algo).build(cfg)


def refuse_other_family(cfg: TrainConfig, family: type[Algorithm], run: str) -> Algorithm:
    """`cfg`'s algorithm, refused unless it is of `family` (the loop `run` trains only that family)."""
    algorithm = get_algorithm(cfg.algo)
    if not isinstance(algorithm, family):
        raise ValueError(f"algo {cfg.algo!r} is {algorithm.family}: {run} trains the {family.family} algorithms; "
                         f"train it with {algorithm.run_class().__name__} (or build_run).")
    return algorithm


def build_on_policy(cfg: TrainConfig, algorithm: OnPolicyAlgorithm) -> RunParts:
    """The parts of an on-policy run of `algorithm` (`OnPolicyAlgorithm.build`)."""
    if cfg.save_buffer:
        raise ValueError(f"save_buffer (--save-buffer) is for the off-policy algorithms' replay buffer; {cfg.algo!r} "
                         "is on-policy and has none (its checkpoints resume exactly as they are).")
    prepare_process(cfg)
    env = make_training_env(cfg, algorithm)
    try:
        num_constraints = env.full_reward_spec[COST_KEY].shape[-1]
        nets = networks_for(cfg, algorithm, env)
        if cfg.device != "cpu":
            for module in nets.modules().values():
                module.to(cfg.device)
        loss = algorithm.make_loss(cfg, nets, num_constraints)
        loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
        optimizer = torch.optim.Adam(
            [{"params": list(nets.actor.parameters()), "lr": cfg.actor_lr},
             {"params": [*nets.critic.parameters(), *nets.cost_critic.parameters()], "lr": cfg.critic_lr}],
            foreach=True,
        )
        updater = algorithm.make_updater(cfg, nets, loss, optimizer)
        hooks = list(algorithm.make_hooks(cfg, env, loss))
        names = [h.name for h in hooks]
        if len(set(names)) != len(names):
            raise ValueError(f"{cfg.algo}: its hooks must have distinct names, got {names}.")
    except Exception:
        env.close()
        raise
    episode_length = env.base_env.max_episode_steps
    rollout_policy = GaussianPolicy(nets.head)
    rollout = rollout_path(cfg.fast_rollout, env, rollout_policy)
    return RunParts(
        cfg=cfg, algorithm=algorithm, env=env, episode_length=episode_length, nets=nets,
        rollout_policy=rollout_policy, loss=loss, optimizer=optimizer, updater=updater,
        controller=make_controller(cfg, algorithm.multiplier, num_constraints),
        window=EpisodeCostWindow(cfg.episode_window, episode_length=episode_length),
        cost_limit=torch.full((num_constraints,), cfg.cost_limit), hooks=hooks,
        steps_per_epoch=cfg.steps_per_epoch, num_epochs=cfg.num_epochs, checkpoint_every=cfg.checkpoint_every,
        eval_episodes=cfg.eval_episodes, seed=cfg.seed, fast_rollout=rollout["rollout"] == "EpochCollector",
        label=f"{cfg.algo} {cfg.env}", make_eval_env=lambda: make_training_env(cfg, algorithm, num_envs=1),
        checked=nets.modules(), paths={**rollout, **update_path(updater)},
        actor_lr=ActorLRDecay(optimizer, 0, cfg.actor_lr, cfg.num_epochs, cfg.actor_lr_decay),
    )
