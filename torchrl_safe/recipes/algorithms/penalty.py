"""The penalty methods: `ip3o` (CELU penalty, Hazra, Dasgupta, Dey 2025), `p3o` (ReLU, Zhang et al. 2022), `ipo`.

Each trains `CELUPenaltyLoss` (`penalty="celu"` or `"relu"`) with the PPO
family's minibatch passes and KL early stop. There is no multiplier controller:
the penalty weight `penalty_eta` is fixed, and the loss takes the epoch's
`ConstraintFeedback.episode_cost` (`J_C`) at the start of each update. A hook logs
the penalty at the update's start (`penalty_start`: ratio 1 and a centred cost
advantage give `L_C = J_C - d`, so the penalty is `eta * sum_i f(J_Ci - d_i)`) and its
slope there (`penalty_slope_start`).

The IP3O release's hyperparameters are the `ip3o` preset
(`torchrl-safe train --algo ip3o --preset ip3o`). `ipo` (Liu, Ding, Liu 2020) trains
`IPOLoss`, the clipped PPO loss whose cost weight `p = kappa / (d - J_C)` (the
log-barrier's slope; `ipo_penalty_max` at or beyond the limit) comes from the same
`J_C`; a hook logs it as `ipo_penalty`. OmniSafe's IPO defaults are its preset, `omnisafe_ipo`.

>>> from torchrl_safe.recipes.algorithms.penalty import IP3O, P3O
>>> IP3O.multiplier, P3O.multiplier
('none', 'none')
"""

from __future__ import annotations

from ..algorithm import EpochHook, OnPolicyAlgorithm
from .ppo import PPO_UPDATER_FIELDS, SHARED_LOSS_FIELDS, make_ppo_updater, shared_loss_kwargs

__all__ = ["IP3O", "P3O", "IPO", "ALGORITHMS", "make_penalty_loss", "make_ipo_loss", "PenaltyStartHook",
           "IPOPenaltyHook"]


def make_penalty_loss(penalty: str):
    """A `make_loss`: `CELUPenaltyLoss` with the config's penalty settings.

    Args:
        penalty: `"celu"` (IP3O) or `"relu"` (P3O).
    """

    def make_loss(cfg, nets, num_constraints: int):
        from ...objectives import CELUPenaltyLoss

        if penalty == "relu" and cfg.penalty_cut_h is not None:
            raise ValueError("penalty_cut_h is the CELU's cut (ip3o); p3o's ReLU has none.")
        return CELUPenaltyLoss(
            nets.actor, nets.critic, nets.cost_critic, num_constraints=num_constraints, cost_limit=cfg.cost_limit,
            penalty=penalty, alpha=cfg.celu_alpha, eta=cfg.penalty_eta,
            clip_cost_ratio=cfg.penalty_clip_ratio, horizon_factor=cfg.penalty_horizon_factor,
            cut_h=cfg.penalty_cut_h, **shared_loss_kwargs(cfg),
        )

    return make_loss


def _penalty_updater(cfg, nets, loss, optimizer):
    return make_ppo_updater(cfg, nets, loss, optimizer,
                            apply_feedback=lambda feedback: loss.set_episode_cost(feedback.episode_cost))


class PenaltyStartHook(EpochHook):
    """Logs the penalty at the update's start, `penalty_start = eta * sum_i f(J_Ci - d_i)`, and its
    slope `penalty_slope_start = f'(J_C1 - d_1)` (the first constraint's)."""

    name = "penalty"

    def __init__(self, loss):
        self.loss = loss

    def before_update(self, batch, feedback):
        import torch

        with torch.no_grad():
            gap = feedback.episode_cost - feedback.cost_limit
            gap = gap.to(self.loss.eta.device)
            start = self.loss.eta * self.loss.penalty_function(gap).sum()
            slope = self.loss.penalty_slope(gap)[0]
        return {"penalty_start": float(start), "penalty_slope_start": float(slope)}


def _hooks(cfg, env, loss):
    return [PenaltyStartHook(loss)]


_READS = (*SHARED_LOSS_FIELDS, *PPO_UPDATER_FIELDS, "penalty_eta", "penalty_clip_ratio", "penalty_horizon_factor")

IP3O = OnPolicyAlgorithm("ip3o", "IP3O: PPO with a CELU penalty on the cost surrogate (Hazra, Dasgupta, Dey 2025)",
                         make_penalty_loss("celu"), _penalty_updater, make_hooks=_hooks, tags=("penalty",),
                         reads=(*_READS, "celu_alpha", "penalty_cut_h"))
P3O = OnPolicyAlgorithm("p3o", "P3O: PPO with a ReLU penalty on the cost surrogate (Zhang et al. 2022)",
                        make_penalty_loss("relu"), _penalty_updater, make_hooks=_hooks, tags=("penalty",),
                        preset="omnisafe_p3o", reads=_READS)



def make_ipo_loss(cfg, nets, num_costs: int):
    """`IPOLoss` (the log-barrier's weight on the clipped PPO loss) with the config's `ipo_kappa`, `ipo_penalty_max`."""
    from ...checks import check_number
    from ...objectives import IPOLoss

    kappa = check_number(cfg.ipo_kappa, "ipo_kappa", low=0.0, low_open=True)
    penalty_max = check_number(cfg.ipo_penalty_max, "ipo_penalty_max", low=0.0, low_open=True)
    return IPOLoss(nets.actor, nets.critic, nets.cost_critic, cost_limit=cfg.cost_limit, kappa=kappa,
                   penalty_max=penalty_max, num_constraints=num_costs, **shared_loss_kwargs(cfg))


class IPOPenaltyHook(EpochHook):
    """Logs IPO's barrier weight of the epoch, `ipo_penalty = sum_i p_i` (`ipo_penalty`), before the update."""

    name = "ipo"

    def __init__(self, loss):
        self.loss = loss

    def before_update(self, batch, feedback):
        from ...objectives.ipo import ipo_penalty

        p = ipo_penalty(feedback.episode_cost, feedback.cost_limit, self.loss.kappa, self.loss.penalty_max)
        return {"ipo_penalty": float(p.sum())}


def _ipo_hooks(cfg, env, loss):
    return [IPOPenaltyHook(loss)]


#: IPO (Liu, Ding, Liu 2020; OmniSafe's `IPO`): PPO with the barrier weight `p = kappa / (d - J_C)` on the cost
#: advantage, from the epoch's `J_C`; OmniSafe's defaults are the `omnisafe_ipo` preset.
IPO = OnPolicyAlgorithm("ipo", "IPO: PPO with a log-barrier weight kappa / (d - J_C) on the cost (Liu et al. 2020)",
                        make_ipo_loss, _penalty_updater, make_hooks=_ipo_hooks, tags=("penalty",),
                        preset="omnisafe_ipo",
                        reads=(*SHARED_LOSS_FIELDS, *PPO_UPDATER_FIELDS, "ipo_kappa", "ipo_penalty_max"))

ALGORITHMS = (IP3O, P3O, IPO)
