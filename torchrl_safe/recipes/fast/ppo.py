"""`FusedPPOUpdater`: `PPOUpdater`'s gradient step with the three networks packed into one.

Where it is the same math (`FusedPPOUpdater.same_math`: a `ClipPPOLagLoss`, `IPOLoss`,
`PDOLoss`, `FOCOPSLoss`, `CELUPenaltyLoss` or `P3OLoss`, whose policy objective and its
derivative are a term of `policy_terms`, with a Gaussian head and l2 critic losses,
no entropy bonus, no value clipping, no per-minibatch normalisation; MLPs of equal widths on one observation key; a
default `torch.optim.Adam` with one clip group per network), the actor's mean
MLP, its log std and both critics run as one batched MLP (`PackedMLPs`) and the
clipped Adam step is taken on the packed buffer (`PackedAdam`). The passes, the
KL early stop and the metric names are `PPOUpdater`'s; a test checks a whole
epoch equal to the loss-module update.

The backward pass is written out (`PackedMLPs.backward` and the chain rule in
`FusedPPOUpdater.step`) rather than taken by autograd over the packed forward:
`benchmarks/fused_backward.py` measures both in the same process, interleaved,
and autograd's costs 2.6x as much per gradient step (2.28 against 0.87 ms, the
best of 5 passes on 2 CPU cores): most of a step is fixed per-operation cost, and
autograd's graph doubles the operations. The written-out pass is kept for that,
although it is the longer code; the benchmark checks that both give the same update.

>>> from torchrl_safe.recipes.fast import FusedPPOUpdater  # built by make_ppo_updater where it applies
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from ..._math import LOG_SQRT_2PI
from ..models import GaussianHead
from ..updaters.ppo import PPOUpdater, update_metric_names
from .packed_adam import PackedAdam
from .packed_mlp import PackedMLPs
from .policy_terms import clipped_surrogate_and_grad, declined, policy_term, surrogate_and_grad

__all__ = ["FusedPPOUpdater", "surrogate_and_grad", "clipped_surrogate_and_grad", "clip_bounds"]


def clip_bounds(loss) -> tuple[float, float]:
    """The log-ratio clip `(log(1 - eps_low), log(1 + eps_high))` of a `ClipPPOLoss` (symmetric or not)."""
    buffers = dict(loss.named_buffers(recurse=False))
    if "clip_epsilon" in buffers:
        low = high = float(buffers["clip_epsilon"])
    else:
        low, high = float(buffers["clip_epsilon_low"]), float(buffers["clip_epsilon_high"])
    return math.log1p(-low), math.log1p(high)


class FusedPPOUpdater(PPOUpdater):
    """`PPOUpdater` with the packed gradient step (see the module docstring); same arguments.

    Build it with `FusedPPOUpdater.build`, which returns `None` where the packed
    step would not be the same math.
    """

    @staticmethod
    def same_math(loss, policy_head) -> bool:
        """Whether the packed step computes exactly what `loss` does (the loss and head side)."""
        return FusedPPOUpdater._loss_declined(loss, policy_head) is None

    @staticmethod
    def _loss_declined(loss, policy_head) -> str | None:
        """Why the packed step would not compute what `loss` does (the loss and head side), or `None`."""

        obs_keys = [list(m.in_keys) for m in (policy_head, loss.critic_network, loss.cost_critic_network)]
        plain = (
            isinstance(getattr(policy_head, "module", None), GaussianHead)
            and len(obs_keys[0]) == 1 and obs_keys[1] == obs_keys[2] == obs_keys[0]
            and not loss.entropy_bonus
            and loss.critic_coeff is not None
            and not loss.clip_value
            and not loss.functional
            and not loss.normalize_advantage
            and loss.cost_advantage_normalization == "none"
            and loss.reduction == "mean"
            and loss.loss_critic_type == "l2"
            and loss.separate_cost_critic_loss  # the two critic terms, as the fused step logs them
        )
        if not plain:
            return ("the loss is not over a GaussianHead with l2 critics, without an entropy bonus, value clipping "
                    "or per-minibatch normalisation")
        return declined(loss, policy_head)

    @classmethod
    def _pack(cls, loss, policy_head, optimizer, clip_groups) -> tuple[PackedMLPs | None, str | None]:
        """The packed networks, or `None` and why they cannot be packed into the same math."""
        reason = cls._loss_declined(loss, policy_head)
        if reason is not None:
            return None, reason
        head = policy_head.module
        try:
            packed = PackedMLPs([head.mean, loss.critic_network.module, loss.cost_critic_network.module],
                                extras=[[head.log_std], [], []])
        except TypeError as err:
            return None, f"the networks cannot be packed ({err})"
        reason = PackedAdam.unsupported(optimizer, packed)
        if reason is not None:
            return None, f"the optimiser cannot be packed ({reason})"
        groups = {frozenset(map(id, g)) for g in clip_groups}
        if groups != {frozenset(map(id, packed.parameters(k))) for k in range(packed.members)}:
            return None, "the clip groups are not the three networks"  # the packed step clips per network
        return packed, None

    @classmethod
    def unsupported(cls, loss, policy_head, optimizer, *, clip_groups) -> str | None:
        """Why the fused step would not be the loss-module step's math, or `None` when it would."""
        return cls._pack(loss, policy_head, optimizer, clip_groups)[1]

    @classmethod
    def build(cls, loss, policy_head, optimizer, *, clip_groups, **kwargs) -> "FusedPPOUpdater | None":
        """The fused updater, or `None` where the loss, the networks or the optimiser cannot be packed
        (`unsupported` says why)."""
        packed, _ = cls._pack(loss, policy_head, optimizer, clip_groups)
        if packed is None:
            return None
        return cls(loss, policy_head, optimizer, clip_groups=clip_groups, packed=packed, **kwargs)

    def __init__(self, loss, policy_head, optimizer, *, clip_groups, packed: PackedMLPs, **kwargs):
        super().__init__(loss, policy_head, optimizer, clip_groups, **kwargs)
        self.packed = packed
        self.adam = PackedAdam(optimizer, packed, self.max_grad_norm)
        self._log_std, self._log_std_grad = packed.extra(0), packed.extra_grad(0)

        self.term = policy_term(loss)
        names = [*self.term.names, "loss_critic", "loss_cost_critic", "clip_fraction"]
        if loss.critic_l2_coeff:
            names.insert(-1, "loss_critic_l2")
        if set(names) != set(update_metric_names(loss)):  # one set of names on both paths
            raise AssertionError(f"fused metrics {names} differ from the loss's {update_metric_names(loss)}.")
        self.metric_names = names

    def begin_epoch(self, flat: TensorDictBase) -> torch.Tensor:
        """Take over the optimiser's state, read the loss's constants, and put the columns the step
        reads side by side in one `[N, F]` tensor (one gather per minibatch).

        Between the log-probabilities and the value targets lie the policy term's columns
        (`policy_terms`): with a mixed advantage `combine(A_R, A_C)`, which depends on the
        samples and the epoch's multiplier only, that is computed here, once for the epoch
        (elementwise, the same numbers as per minibatch), and stored as one column.
        """
        self.term.check()
        self.adam.sync()
        self._clip = clip_bounds(self.loss)
        self._critic_coeffs = (float(self.loss.critic_coeff), float(self.loss.cost_critic_coeff))
        keys = self.loss.tensor_keys
        names = [self.policy_head.in_keys[0], keys.action, keys.sample_log_prob, keys.advantage,
                 keys.cost_advantage, keys.value_target, keys.cost_value_target]
        columns = [flat.get(k).reshape(flat.numel(), -1) for k in names]
        columns[3:5] = self.term.columns(flat, columns[3], columns[4])
        self._columns, start = [], 0
        for c in columns:
            self._columns.append(slice(start, start + c.shape[-1]))
            start += c.shape[-1]
        # the step's scalars as 0-dim tensors: an operation with a Python number first wraps it in one
        act_dim = self.packed.out_features[0]
        self._consts = {name: torch.tensor(value, dtype=self.packed.data.dtype) for name, value in (
            ("-0.5", -0.5), ("1", 1.0), ("log_norm", act_dim * LOG_SQRT_2PI), ("critic", self._critic_coeffs[0]),
            ("cost_critic", self._critic_coeffs[1]), ("critic_l2", self.loss.critic_l2_coeff))}
        self._per_size = {}
        return torch.cat(columns, -1)

    def _size_buffers(self, size: int) -> tuple[torch.Tensor, ...]:
        """For minibatches of `size`: the output gradient buffer (its padding stays 0) and the
        scales of the policy and critic terms' gradients, made once per size."""
        if size not in self._per_size:
            packed, (critic_coeff, cost_critic_coeff) = self.packed, self._critic_coeffs
            dtype, num_costs = packed.data.dtype, packed.out_features[2]
            self._per_size[size] = (
                torch.zeros(packed.members, size, max(packed.out_features), dtype=dtype, device=packed.data.device),
                torch.tensor(-1.0 / size, dtype=dtype),
                torch.tensor(2 * critic_coeff / size, dtype=dtype),
                torch.tensor(2 * cost_critic_coeff / (size * num_costs), dtype=dtype))
        return self._per_size[size]

    @torch.inference_mode()  # no autograd anywhere in the step: skip its bookkeeping (about 10% faster)
    def step(self, data: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """One gradient step on the packed networks; returns the values of `metric_names`.

        Forward: the three networks as one batched MLP. The policy term and its
        gradient are the loss's term (`policy_terms`); the critic terms are the l2 loss (and the
        L2 parameter penalty). The backward pass (Gaussian log-density, then the
        networks) is written out: no autograd graph.
        """
        loss, packed, const = self.loss, self.packed, self._consts
        minibatch = data.index_select(0, idx)
        obs, action, log_prob_old, *advantages, value_target, cost_value_target = (
            minibatch[:, c] for c in self._columns)
        grad_out, d_scale, value_scale, cost_value_scale = self._size_buffers(len(obs))
        out, cache = packed.forward(obs)
        act_dim, num_costs = packed.out_features[0], packed.out_features[2]
        loc = out[0, :, :act_dim]
        log_std = self._log_std
        inv_scale = (-log_std).exp()
        z = (action - loc) * inv_scale
        z2 = z * z
        log_prob = (z2 * const["-0.5"] - log_std).sum(-1, keepdim=True) - const["log_norm"]
        log_weight = log_prob - log_prob_old
        clipped = log_weight.clamp(*self._clip)
        ratio, clipped_ratio = log_weight.exp(), clipped.exp()
        value_error = out[1, :, :1] - value_target
        cost_value_error = out[2, :, :num_costs] - cost_value_target
        policy_terms, d_log_prob, kl_grads = self.term(advantages, ratio, clipped_ratio, loc, log_std, d_scale)
        terms = [
            *policy_terms,
            value_error.square().mean() * const["critic"],
            cost_value_error.square().mean() * const["cost_critic"],
        ]
        l2 = loss.critic_l2_coeff
        if l2:  # l2 * sum(theta^2) over the critics: their rows of the packed buffer (the padding is 0)
            terms.append(packed.data[1:].square().sum() * const["critic_l2"])
        terms.append((clipped != log_weight).float().mean())  # the clip fraction
        # the chain rule, written out: loss terms -> log-density -> (loc, log std) and the values
        torch.mul(d_log_prob * z, inv_scale, out=grad_out[0, :, :act_dim])  # d log N(a; loc, s) / d loc = z / s
        if kl_grads is not None:  # the term's own dependence on loc
            grad_out[0, :, :act_dim].add_(kl_grads[0])
        torch.mul(value_error, value_scale, out=grad_out[1, :, :1])
        torch.mul(cost_value_error, cost_value_scale, out=grad_out[2, :, :num_costs])
        packed.backward(grad_out, cache)
        if l2:
            packed.grad[1:].add_(packed.data[1:], alpha=2 * l2)
        torch.sum(d_log_prob * (z2 - const["1"]), 0, out=self._log_std_grad)  # d / d log s = z^2 - 1
        if kl_grads is not None:  # and on log s
            self._log_std_grad.add_(kl_grads[1])
        self.adam.step()
        return torch.stack(terms)
