"""The packed PPO step's policy objectives, one per loss, each with its derivative in closed form.

A term reads the epoch's columns it needs (`columns`, once per epoch) and, per
minibatch, returns its `loss_*` values (`names`), the derivative of their sum with
respect to each sample's log-density, and, where the loss has a KL to the old
policy (FOCOPS), the derivative with respect to the Gaussian's loc (per sample)
and log std (summed over the minibatch). `FusedPPOUpdater.step` carries them back
through the networks. Each derivative is written from the loss's own pieces
(`combine`, `penalty_function`, `penalty_slope`, ...), with the masks and clips
the loss module applies; tests check each equal to autograd through the loss's forward.

- `ClippedTerm`: `ClipPPOLagLoss` and `IPOLoss` (`IPOLoss` is `ClipPPOLagLoss`'s mixed
  surrogate with the barrier weight as the multiplier);
- `UnclippedTerm`: `PDOLoss`'s `-mean(r A)`;
- `FOCOPSTerm`: `FOCOPSLoss`'s `mean(KL * w - r A / lam * w')`, both KL masks;
- `PenaltyTerm`: `CELUPenaltyLoss`/`P3OLoss`'s clipped reward loss plus `eta * sum_i f(L_Ci)`,
  whose `L_Ci` is a minibatch mean: the slope `f'(L_Ci)` couples the samples.

>>> import torch
>>> from torchrl_safe.recipes.fast.policy_terms import UnclippedTerm
>>> (objective,), d_log_prob, kl_grads = UnclippedTerm.objective(torch.ones(2, 1), torch.tensor([[1.0], [3.0]]),
...                                                              torch.tensor(-0.5))
>>> float(objective), d_log_prob.flatten().tolist(), kl_grads
(-2.0, [-0.5, -1.5], None)
"""

from __future__ import annotations

import torch
from torch import Tensor


__all__ = ["ClippedTerm", "UnclippedTerm", "FOCOPSTerm", "PenaltyTerm", "policy_term", "declined", "surrogate_and_grad",
           "clipped_surrogate_and_grad"]


def clipped_surrogate_and_grad(ratio, clipped_ratio, adv):
    """`min(r A, c A)` `[*B, 1]` for one advantage `A`, and its derivative in the log-ratio
    (see `surrogate_and_grad`)."""
    unclipped, clipped = ratio * adv, clipped_ratio * adv
    return torch.minimum(unclipped, clipped), (unclipped <= clipped) * unclipped


def surrogate_and_grad(loss, ratio, clipped_ratio, reward_adv, cost_adv):
    """`ClipPPOLagLoss`'s per-sample policy surrogate `[*B, 1]` and its derivative in the log-ratio.

    With `ratio = exp(w)` and `clipped_ratio = exp(clamp(w))`, `d min(r a, c a) / d w`
    is `a r` where `r a <= c a` and 0 elsewhere, and `d max(r a, c a) / d w` is `a r`
    where `r a >= c a`: the clipped branch carries a gradient only inside the
    clamp, where it equals the unclipped one (autograd splits ties in halves,
    which sum to the same). `combine` is linear, so the pessimistic surrogate's
    gradient is `combine` of its parts' gradients. Tested equal to autograd through
    the loss's forward.
    """
    if loss.cost_surrogate == "mixed":
        return clipped_surrogate_and_grad(ratio, clipped_ratio, loss.mixed_advantage(reward_adv, cost_adv))
    r_unclipped, r_clipped = ratio * reward_adv, clipped_ratio * reward_adv
    c_unclipped, c_clipped = ratio * cost_adv, clipped_ratio * cost_adv
    gain = loss.combine(torch.minimum(r_unclipped, r_clipped), torch.maximum(c_unclipped, c_clipped))
    return gain, loss.combine((r_unclipped <= r_clipped) * r_unclipped, (c_unclipped >= c_clipped) * c_unclipped)


class _Term:
    """What the terms share: the loss, the names of the values they return, the check before an epoch,
    and the mixed advantage `combine(A_R, A_C)` as the one advantage column (formed once per epoch,
    elementwise: the same numbers as per minibatch)."""

    names = ("loss_objective",)
    mixed = True

    def __init__(self, loss):
        self.loss = loss

    def check(self) -> None:
        """Refuse what the loss's forward refuses (`IPOLoss` and the penalty losses without `J_C`)."""
        episode_cost = getattr(self.loss, "episode_cost", None)
        if episode_cost is not None and bool(torch.isnan(episode_cost).any()):
            raise RuntimeError(f"{type(self.loss).__name__} needs the episode cost J_C: call "
                               "loss.set_episode_cost(J_C) before the update.")

    def columns(self, flat, reward_adv: Tensor, cost_adv: Tensor) -> list[Tensor]:
        """The epoch's columns the term reads, `[N, *]` each."""
        return [self.loss.mixed_advantage(reward_adv, cost_adv)] if self.mixed else [reward_adv, cost_adv]


class ClippedTerm(_Term):
    """`ClipPPOLagLoss`'s (and `IPOLoss`'s) clipped surrogate: `surrogate_and_grad`; with the
    pessimistic cost surrogate the columns are `A_R` and `A_C` side by side."""

    def __init__(self, loss):
        super().__init__(loss)
        self.mixed = loss.cost_surrogate == "mixed"

    def __call__(self, cols, ratio, clipped_ratio, loc, log_std, d_scale):
        """`([loss_objective], d/d log-density, None)`; `d_scale` is `-1 / minibatch size`."""
        if self.mixed:
            gain, d_gain = clipped_surrogate_and_grad(ratio, clipped_ratio, cols[0])
        else:
            gain, d_gain = surrogate_and_grad(self.loss, ratio, clipped_ratio, *cols)
        return [-gain.mean()], d_gain.mul_(d_scale), None


class UnclippedTerm(_Term):
    """`PDOLoss`'s `-mean(r A)` with `A = combine(A_R, A_C)`: the derivative in the log-ratio is `r A`."""

    @staticmethod
    def objective(ratio, adv, d_scale):
        """`([-mean(r A)], -r A / N, None)` (`d_scale = -1 / N`)."""
        gain = ratio * adv
        objective = -gain.mean()
        return [objective], gain.mul_(d_scale), None

    def __call__(self, cols, ratio, clipped_ratio, loc, log_std, d_scale):
        return self.objective(ratio, cols[0], d_scale)


class FOCOPSTerm(_Term):
    """`FOCOPSLoss`: `mean(KL * w - r A / lam * w')`, `w = 1[KL <= delta]` per sample (detached), `w' = w`
    (`kl_mask="per_sample"`) or `mean(w)` (`"omnisafe"`).

    `KL = sum_j [0.5 (v + t^2 - 1 - log v)]` with `v = (s / s_old)^2` and `t = (loc - loc_old) / s_old`
    (torch's Normal KL, in its order of operations), so `d KL / d loc = t / s_old` and
    `d KL / d log s = v - 1`; the surrogate's derivative in the log-density is `r A / lam * w'`.
    The old policy's loc and scale are the columns the collector stored.
    """

    def __init__(self, loss):
        super().__init__(loss)
        self.per_sample = loss.kl_mask == "per_sample"

    def columns(self, flat, reward_adv, cost_adv):
        from ...objectives.policy_kl import distribution_param_keys

        loc_key, scale_key = distribution_param_keys(self.loss.actor_network)
        return [self.loss.mixed_advantage(reward_adv, cost_adv),
                *(flat.get(k).reshape(flat.numel(), -1) for k in (loc_key, scale_key))]

    def __call__(self, cols, ratio, clipped_ratio, loc, log_std, d_scale):
        adv, old_loc, old_scale = cols
        var_ratio = (log_std.exp() / old_scale).pow(2)
        offset = (loc - old_loc) / old_scale
        kl = (0.5 * (var_ratio + offset.pow(2) - 1 - var_ratio.log())).sum(-1, keepdim=True)
        weight = (kl <= self.loss.delta).to(kl.dtype)
        surrogate = ratio * adv / self.loss.temperature * (weight if self.per_sample else weight.mean())
        objective = (kl * weight - surrogate).mean()
        kl_weight = weight * -d_scale  # d mean(KL * w) / d KL, per sample
        return ([objective], surrogate.mul_(d_scale),
                (offset / old_scale * kl_weight, ((var_ratio - 1) * kl_weight).sum(0)))


class PenaltyTerm(_Term):
    """`CELUPenaltyLoss`/`P3OLoss`: `-mean(min(r A_R, c A_R))` and `eta * sum_i f(L_Ci)`,
    `L_Ci = k mean(g(r, A_Ci)) + (J_Ci - d_i)`.

    `L_Ci` is a mean over the minibatch, so each sample's derivative in the log-density
    carries the minibatch's slope: `d eta f(L_Ci) / d w_n = eta f'(L_Ci) k g'_n / N`, with
    `f'` the loss's `penalty_slope` and `g'_n = r A_Ci` (or `(r A >= c A) r A` for the
    clipped `g = max(r A, c A)`).
    """

    names = ("loss_objective", "loss_penalty")
    mixed = False

    def check(self) -> None:
        super().check()
        self.scale = self.loss._horizon_scale()  # the loss's k, once per epoch (it reads the estimator's gamma)
        self.gap = self.loss.episode_cost - self.loss.cost_limit

    def __call__(self, cols, ratio, clipped_ratio, loc, log_std, d_scale):
        loss = self.loss
        reward_adv, cost_adv = cols
        gain, d_gain = clipped_surrogate_and_grad(ratio, clipped_ratio, reward_adv)
        per_sample = ratio * cost_adv
        if loss.clip_cost_ratio:
            clipped = clipped_ratio * cost_adv
            d_cost = (per_sample >= clipped) * per_sample
            per_sample = torch.maximum(per_sample, clipped)
        else:
            d_cost = per_sample
        surrogate = self.scale * per_sample.mean(0) + self.gap
        slope = loss.penalty_slope(surrogate) * (loss.eta * self.scale) * -d_scale
        d_log_prob = d_gain.mul_(d_scale).add_((d_cost * slope).sum(-1, keepdim=True))
        return [-gain.mean(), loss.eta * loss.penalty_function(surrogate).sum()], d_log_prob, None


def _terms() -> dict:
    from ...objectives import CELUPenaltyLoss, ClipPPOLagLoss, FOCOPSLoss, IPOLoss, P3OLoss, PDOLoss

    return {ClipPPOLagLoss: ClippedTerm, IPOLoss: ClippedTerm, PDOLoss: UnclippedTerm, FOCOPSLoss: FOCOPSTerm,
            CELUPenaltyLoss: PenaltyTerm, P3OLoss: PenaltyTerm}


def declined(loss, policy_head=None) -> str | None:
    """Why the packed step has no term for `loss`'s policy objective, or `None` when it has one."""
    terms = _terms()
    if type(loss) not in terms:
        return (f"the packed step has no closed form for {type(loss).__name__}'s policy objective (it has "
                + ", ".join(t.__name__ for t in terms) + ")")
    if terms[type(loss)] is FOCOPSTerm:
        from torchrl.modules import IndependentNormal

        from ...objectives.policy_kl import distribution_param_keys

        dist = [m for m in loss.actor_network.modules() if hasattr(m, "distribution_class")]
        if not dist or dist[-1].distribution_class is not IndependentNormal:
            return "FOCOPS's KL is written for an IndependentNormal policy"
        if len(distribution_param_keys(loss.actor_network)) != 2 or (
                policy_head is not None and list(policy_head.out_keys) != distribution_param_keys(loss.actor_network)):
            return "FOCOPS's KL reads the old policy's loc and scale, which the policy head does not write"
    return None


def policy_term(loss):
    """The term for `loss` (see `declined` for the losses it has)."""
    return _terms()[type(loss)](loss)
