"""The PPO family: `ppo`, `ppo_lag`, `ppo_pid`, `pdo` and `ppo_early_terminated`.

All three train `ClipPPOLagLoss` (Schulman et al. 2017; Ray et al. 2019) with
minibatch passes and OmniSafe's KL early stop (`PPOUpdater`, or its fused form
`FusedPPOUpdater` where that is the same math). They differ only in the
multiplier: `ppo` keeps `lam = 0` (the cost critic still learns), `ppo_lag` steps
a gradient multiplier, `ppo_pid` a PID controller (Stooke et al. 2020). The
epoch's `ConstraintFeedback.multiplier` is written into the loss at the start of
each update. `pdo` trains `PDOLoss` (the same passes on the unclipped surrogate,
OmniSafe's `PDO`) with the gradient multiplier; `ppo_early_terminated` is `ppo` on
the early-terminated MDP (`CostBudgetTermination(cost_limit)` appended to the env:
each sub-env's episode ends once its own cost passes the limit).

Heavy imports (torch, the losses) sit inside the builders: importing the
algorithm table stays cheap for the command line.

>>> from torchrl_safe.recipes.algorithms.ppo import PPO_LAG
>>> PPO_LAG.name, PPO_LAG.multiplier
('ppo_lag', 'lagrange')
"""

from __future__ import annotations

from typing import Any

from ..algorithm import OnPolicyAlgorithm
from ..renamed import renamed

__all__ = ["PPO", "PPO_LAG", "PPO_PID", "PDO", "PPO_EARLY_TERMINATED", "ALGORITHMS", "make_pdo_loss",
           "cost_budget_termination", "shared_loss_kwargs", "penalty_normalization",
           "make_lagrangian_loss", "make_ppo_updater", "SHARED_LOSS_FIELDS", "LAGRANGIAN_LOSS_FIELDS",
           "PPO_UPDATER_FIELDS"]

#: The fields `shared_loss_kwargs` reads.
SHARED_LOSS_FIELDS = ("clip_epsilon", "entropy_coeff", "critic_l2_coeff")
#: The fields `make_lagrangian_loss` reads (a `pid` multiplier reads `pid_sum_norm`/`pid_diff_norm` instead of
#: `penalty_normalization`).
LAGRANGIAN_LOSS_FIELDS = (*SHARED_LOSS_FIELDS, "cost_surrogate", "penalty_normalization")
#: The fields `make_ppo_updater` reads.
PPO_UPDATER_FIELDS = ("update_iters", "minibatch_size", "target_kl", "max_grad_norm", "fused_update", "compile")


def shared_loss_kwargs(cfg) -> dict[str, Any]:
    """The settings every loss of the loop shares (OmniSafe's: l2 critic losses with the L2
    parameter penalty, no entropy by default).

    Advantages are normalized once per epoch over the whole batch by the loop
    (OmniSafe), so the loss's per-minibatch normalizations are off; the networks
    are called as modules (`functional=False`: no target networks, no parameter
    swapping per call); the cost critic's loss is logged as its own `loss_cost_critic`.
    """
    return dict(
        clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff, entropy_bonus=cfg.entropy_coeff > 0,
        loss_critic_type="l2", normalize_advantage=False, cost_advantage_normalization="none",
        functional=False, critic_l2_coeff=cfg.critic_l2_coeff, separate_cost_critic_loss=True,
    )


def penalty_normalization(cfg, multiplier: str) -> str:
    """The loss's `penalty_normalization`: the PID controller's `pid_sum_norm`/`pid_diff_norm`
    (OmniSafe's CPPOPID), else `cfg.penalty_normalization`."""
    if multiplier == "pid":
        return "diff" if cfg.pid_diff_norm else "sum" if cfg.pid_sum_norm else "none"
    return cfg.penalty_normalization


@renamed(num_costs="num_constraints")
def make_lagrangian_loss(cfg, nets, num_constraints: int, multiplier: str = "lagrange"):
    """`ClipPPOLagLoss` over `nets` with the loop's shared settings."""
    from ...objectives import ClipPPOLagLoss

    return ClipPPOLagLoss(
        nets.actor, nets.critic, nets.cost_critic, num_constraints=num_constraints,
        penalty_normalization=penalty_normalization(cfg, multiplier), cost_surrogate=cfg.cost_surrogate,
        **shared_loss_kwargs(cfg),
    )


def set_multiplier(loss):
    """The feedback a Lagrangian loss takes: `loss.set_multiplier(feedback.multiplier)`."""
    return lambda feedback: loss.set_multiplier(feedback.multiplier)


def make_ppo_updater(cfg, nets, loss, optimizer, apply_feedback=None):
    """Minibatch passes with KL early stop; fused (`torchrl_safe.recipes.fast.ppo`) where it is the same math."""
    from ..fast.gates import fused_or_plain
    from ..fast.ppo import FusedPPOUpdater
    from ..updaters import PPOUpdater

    kwargs = dict(
        clip_groups=[list(nets.actor.parameters()), list(nets.critic.parameters()),
                     list(nets.cost_critic.parameters())],
        update_iters=cfg.update_iters, minibatch_size=cfg.minibatch_size, target_kl=cfg.target_kl,
        max_grad_norm=cfg.max_grad_norm, apply_feedback=apply_feedback or set_multiplier(loss),
    )
    if not cfg.fused_update:
        declined = "fused_update is off"
    elif cfg.compile:
        declined = "compile is on (the loss module's step is compiled)"
    else:
        declined = FusedPPOUpdater.unsupported(loss, nets.policy_head, optimizer, clip_groups=kwargs["clip_groups"])
    return fused_or_plain(declined, lambda: FusedPPOUpdater.build(loss, nets.policy_head, optimizer, **kwargs),
                          lambda: PPOUpdater(loss, nets.policy_head, optimizer, compile=cfg.compile, **kwargs))


def _pid_loss(cfg, nets, num_constraints):
    return make_lagrangian_loss(cfg, nets, num_constraints, multiplier="pid")


_READS = (*LAGRANGIAN_LOSS_FIELDS, *PPO_UPDATER_FIELDS)

PPO = OnPolicyAlgorithm("ppo", "PPO, unconstrained (the multiplier stays 0; the cost critic still learns)",
                        make_lagrangian_loss, make_ppo_updater, reads=_READS)
PPO_LAG = OnPolicyAlgorithm("ppo_lag", "PPO-Lagrangian: gradient multiplier (Ray et al. 2019)",
                            make_lagrangian_loss, make_ppo_updater, multiplier="lagrange", reads=_READS)
PPO_PID = OnPolicyAlgorithm("ppo_pid", "PPO with the PID Lagrangian (Stooke et al. 2020)",
                            _pid_loss, make_ppo_updater, multiplier="pid",
                            reads=tuple(f for f in _READS if f != "penalty_normalization"))



def make_pdo_loss(cfg, nets, num_costs: int):
    """`PDOLoss` (the unclipped Lagrangian surrogate) over `nets` with the loop's shared settings."""
    from ...objectives import PDOLoss

    return PDOLoss(nets.actor, nets.critic, nets.cost_critic, num_constraints=num_costs,
                   penalty_normalization=cfg.penalty_normalization, **shared_loss_kwargs(cfg))


def cost_budget_termination(cfg, episode_length: int) -> list:
    """The early-terminated MDP's transform: `CostBudgetTermination(cost_limit)`, each sub-env's episode ending
    once its own episode cost passes the limit (the step's reward replaced by 0, OmniSafe's)."""
    from ...envs.transforms import CostBudgetTermination

    return [CostBudgetTermination(cfg.cost_limit)]


#: PDO (OmniSafe's `PDO`, on its `PolicyGradient`): the Lagrangian of the unclipped surrogate, Adam on the actor
#: with KL early stop, the gradient multiplier (no upper bound); OmniSafe's defaults are the `omnisafe_pdo` preset.
PDO = OnPolicyAlgorithm("pdo", "PDO: primal-dual policy gradient, the unclipped Lagrangian surrogate (Chow et al. "
                        "2017)", make_pdo_loss, make_ppo_updater, multiplier="lagrange", preset="omnisafe_pdo",
                        reads=tuple(f for f in _READS if f != "cost_surrogate"))
#: PPO on the early-terminated MDP (Sun et al. 2021; OmniSafe's `PPOEarlyTerminated`), any number of envs.
PPO_EARLY_TERMINATED = OnPolicyAlgorithm(
    "ppo_early_terminated", "PPO on the early-terminated MDP: an episode ends once its cost passes cost_limit",
    make_lagrangian_loss, make_ppo_updater, env_transforms=cost_budget_termination, tags=("early_terminated",),
    reads=_READS)

ALGORITHMS = (PPO, PPO_LAG, PPO_PID, PDO, PPO_EARLY_TERMINATED)
