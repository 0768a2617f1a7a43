"""PDO, primal-dual optimisation: the Lagrangian on the plain (unclipped) policy-gradient surrogate."""

from __future__ import annotations

from .ppo_lag import ClipPPOLagLoss

__all__ = ["PDOLoss"]


class PDOLoss(ClipPPOLagLoss):
    """The primal-dual policy-gradient loss: `-mean(r * combine(A_R, A_C))`, no clip (PDO).

    Primal-dual optimisation (Chow et al. 2017; OmniSafe's `PDO`) ascends the
    Lagrangian `J_R - sum_i lam_i (J_Ci - d_i)` in the policy and descends it in
    `lam`. OmniSafe 0.5.0's PDO is its vanilla policy gradient (`PolicyGradient`:
    Adam on the actor over minibatch passes, stopped early when the mean KL
    passes `target_kl`) on the importance-sampled surrogate of the mixed
    advantage, and `lam` moved once per epoch, before the policy, by Adam on
    `-lam (J_C - d)` (`LagrangeMultiplier`, `upper_bound=None`). This loss is
    `ClipPPOLagLoss` with the ratio left unclipped:

        loss_objective = -mean(r * combine(A_R, A_C)),   combine(A_R, A_C) = (A_R - lam . A_C) / (1 + sum(lam))

    (`combine` set by `penalty_normalization`, default `"sum"` as OmniSafe), for
    any number of constraints. Everything else (critics, keys, advantage
    normalisation, outputs) is `ClipPPOLagLoss`'s; `clip_fraction` reports
    the share of ratios outside `[1 - clip_epsilon, 1 + clip_epsilon]`, a
    diagnostic only. There is no `cost_surrogate` argument: the cost enters
    through the mixed advantage.

    **The first pass overshoots `target_kl`.** Without a clip, nothing holds
    the ratio near 1 within a pass, and the KL early stop (OmniSafe's and the
    recipe's `PPOUpdater`) looks at the KL only after a whole pass: at
    PDO.yaml's settings that is 313 Adam steps (20,000 samples, minibatch 64)
    before the first check. On SafetyPointGoal1 (`--preset omnisafe`, seed 0)
    the first epoch's single pass ended at KL 0.43 against a target of 0.02,
    the second at 0.057 (0.43 and 0.17 with `omnisafe_pdo`'s normalised reward
    and cost). OmniSafe's own `PDO._update` on the same batch, the
    same minibatch order and weights ends at the same KL
    (`benchmarks/omnisafe_one_update.py`, row `pdo_kl`: 1.4393 on both
    sides, difference 0): it is PDO's, not a bug of this loss.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.modules import ValueOperator
        >>> from torchrl_safe.recipes.models import make_actor
        >>> from torchrl_safe.objectives import PDOLoss
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <...>
        >>> actor = make_actor(3, 2, (16,))
        >>> critic = ValueOperator(torch.nn.Linear(3, 1), in_keys=["observation"])
        >>> cost_critic = ValueOperator(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["cost_value"])
        >>> loss = PDOLoss(actor, critic, cost_critic, cost_advantage_normalization="none")
        >>> loss.set_multiplier(torch.tensor([1.0]))
        >>> with torch.no_grad():
        ...     data = actor(TensorDict({"observation": torch.randn(8, 3)}, [8]))
        >>> data.update({"advantage": torch.ones(8, 1), "cost_advantage": 3 * torch.ones(8, 1),
        ...              "value_target": torch.zeros(8, 1), "cost_value_target": torch.zeros(8, 1)})  # doctest: +ELLIPSIS
        TensorDict(...)
        >>> round(loss(data)["loss_objective"].item(), 4)  # -(1 - 1 * 3) / (1 + 1) at ratio 1
        1.0

    References:
        Chow, Ghavamzadeh, Janson, Pavone (2017), "Risk-Constrained Reinforcement
        Learning with Percentile Risk Criteria", JMLR. Ray, Achiam, Amodei (2019),
        "Benchmarking Safe Exploration in Deep Reinforcement Learning".
    """

    def __init__(self, actor_network=None, critic_network=None, cost_critic_network=None, **kwargs):
        if "cost_surrogate" in kwargs:
            raise TypeError("PDOLoss has no cost_surrogate argument: the cost enters through the mixed advantage.")
        super().__init__(actor_network, critic_network, cost_critic_network, **kwargs)

    def _policy_gain(self, ratio, clipped_ratio, reward_adv, cost_adv):
        """The unclipped surrogate `r * combine(A_R, A_C)` `[*B, 1]`, and `r * A_C` for logging."""
        return ratio * self.mixed_advantage(reward_adv, cost_adv), ratio * cost_adv
