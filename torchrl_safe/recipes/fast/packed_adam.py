"""The steps of a `torch.optim.Adam` over `PackedMLPs`, on the packed buffer.

`PackedAdam` computes exactly what `clip_grad_norm_` per network followed by
`torch.optim.Adam.step()` computes (same formulas, same order), but on the
`[K, S]` packed gradient: the K per-network clips are one norm and one
multiply, and the Adam update is a handful of operations over all networks
instead of a few per parameter tensor.

The moments live in two `[K, S]` buffers, and the Adam optimiser's own
`state` holds views of them: `optimizer.state_dict()` (a checkpoint) sees
the current moments and steps, and a state loaded into the optimiser (a
resume) is taken over by the next `PackedAdam.sync`. The learning rates
are read from the optimiser's param groups at each `sync`, so
a scheduler acting on the optimiser still works.

Examples:
    >>> import torch
    >>> from torchrl.modules import MLP
    >>> from torchrl_safe.recipes.fast import PackedAdam, PackedMLPs
    >>> nets = [MLP(in_features=3, out_features=1, num_cells=[4]) for _ in range(2)]
    >>> packed = PackedMLPs(nets)
    >>> opt = torch.optim.Adam([{"params": nets[0].parameters(), "lr": 1e-3},
    ...                         {"params": nets[1].parameters(), "lr": 1e-2}])
    >>> adam = PackedAdam(opt, packed, max_grad_norm=40.0)
    >>> _ = packed.grad.fill_(0.5)
    >>> before = nets[1][0].weight.detach().clone()
    >>> adam.step()
    >>> torch.allclose(nets[1][0].weight, before - 1e-2)  # Adam's first step is lr * sign(grad)
    True
    >>> int(opt.state_dict()["state"][0]["step"])
    1
"""

from __future__ import annotations

import math

import torch

from .packed_mlp import PackedMLPs

__all__ = ["PackedAdam"]


class PackedAdam:
    """Per-network gradient clipping and Adam steps of `optimizer` on the buffers of `packed`.

    Args:
        optimizer: a `torch.optim.Adam` over exactly the packed parameters, each
            member's parameters in one param group, with the defaults
            `supports` checks (no weight decay, AMSGrad, maximize,
            `fused`/`capturable`/`differentiable`) and the same betas and
            eps in every group.
        packed: the networks (their parameters are views of `packed.data`).
        max_grad_norm: the clip of each member's gradient norm (`None`: no clip),
            as `torch.nn.utils.clip_grad_norm_` on that member's parameters.

    On the CPU the update runs in torch's fused Adam kernel (`torch._fused_adam_`,
    the one behind `Adam(fused=True)`; `fused_kernel`), one call per run of
    networks sharing a learning rate; elsewhere, and where torch lacks the kernel,
    in the foreach formulas (about 10 operations on the packed buffer).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, packed: PackedMLPs, max_grad_norm: float | None):
        reason = self.unsupported(optimizer, packed)
        if reason:
            raise ValueError(f"PackedAdam cannot step this optimiser: {reason}.")
        self.optimizer = optimizer
        self.packed = packed
        self.max_grad_norm = max_grad_norm
        self.exp_avg = torch.zeros_like(packed.data)
        self.exp_avg_sq = torch.zeros_like(packed.data)
        group = optimizer.param_groups[0]
        self.beta1, self.beta2 = group["betas"]
        self.eps = group["eps"]
        self.steps = 0
        self.fused_kernel = hasattr(torch, "_fused_adam_") and packed.data.device.type == "cpu"
        self.sync()

    @staticmethod
    def unsupported(optimizer: torch.optim.Optimizer, packed: PackedMLPs) -> str | None:
        """Why `optimizer` cannot be stepped on `packed` (`None` when it can)."""
        if type(optimizer) is not torch.optim.Adam:
            return f"it is a {type(optimizer).__name__}, not a torch.optim.Adam"
        groups = optimizer.param_groups
        for key, default in (("weight_decay", 0), ("amsgrad", False), ("maximize", False), ("fused", None),
                             ("capturable", False), ("differentiable", False)):
            if any(bool(g.get(key, default)) != bool(default) for g in groups):
                return f"{key} is set"
        if any(g["betas"] != groups[0]["betas"] or g["eps"] != groups[0]["eps"] for g in groups):
            return "the param groups have different betas or eps"
        if any(torch.is_tensor(g["lr"]) for g in groups):
            return "a learning rate is a tensor"
        group_of = {id(p): i for i, g in enumerate(groups) for p in g["params"]}
        packed_ids = {id(p) for k in range(packed.members) for p in packed.parameters(k)}
        if set(group_of) != packed_ids:
            return "its parameters are not exactly the packed networks' parameters"
        for k in range(packed.members):
            if len({group_of[id(p)] for p in packed.parameters(k)}) != 1:
                return f"the parameters of network {k} are in several param groups"
        return None

    def _group_of_member(self) -> list[int]:
        group_of = {id(p): i for i, g in enumerate(self.optimizer.param_groups) for p in g["params"]}
        return [group_of[id(self.packed.parameters(k)[0])] for k in range(self.packed.members)]

    def sync(self) -> None:
        """Take over the optimiser's state and learning rates (after a `load_state_dict`, a scheduler step...).

        The optimiser's `state` then holds views of the packed moments.
        """
        if not self.packed.bound():
            self.packed.bind()
        groups = self.optimizer.param_groups
        lrs = [float(groups[g]["lr"]) for g in self._group_of_member()]
        # runs of consecutive members with the same learning rate: one fused kernel call each
        runs: list[tuple[slice, float]] = []
        for k, lr in enumerate(lrs):
            if runs and runs[-1][1] == lr:
                runs[-1] = (slice(runs[-1][0].start, k + 1), lr)
            else:
                runs.append((slice(k, k + 1), lr))
        buffers = (self.packed.data, self.packed.grad, self.exp_avg, self.exp_avg_sq)
        self._runs = [(tuple(b[rows] for b in buffers), lr) for rows, lr in runs]
        state = self.optimizer.state
        slots = list(zip(self.packed.views(self.exp_avg), self.packed.views(self.exp_avg_sq)))
        present = [bool(state.get(p)) for (p, _), _ in slots]
        if any(present) and not all(present):
            raise ValueError("The optimiser has state for some packed parameters only.")
        if not any(present):
            self.exp_avg.zero_()
            self.exp_avg_sq.zero_()
            self.steps = 0
        else:
            steps = {float(state[p]["step"]) for (p, _), _ in slots}
            if len(steps) != 1:
                raise ValueError(f"The optimiser's parameters are at different step counts {sorted(steps)}; "
                                 "the packed update steps them all together.")
            self.steps = int(steps.pop())
        # every parameter's "step" is an entry of one tensor: one increment per step for all
        self._step_counts = torch.full((len(slots),), float(self.steps))  # on the CPU, as torch's Adam keeps them
        self._step_count = self._step_counts[:1]
        self._one = torch.ones((), dtype=self._step_counts.dtype)  # add_(1.0) would wrap the number each step
        for i, ((p, m), (_, v)) in enumerate(slots):
            st = state[p]
            if st:
                if st["exp_avg"].data_ptr() != m.data_ptr():
                    m.copy_(st["exp_avg"])
                if st["exp_avg_sq"].data_ptr() != v.data_ptr():
                    v.copy_(st["exp_avg_sq"])
            state[p] = {"step": self._step_counts[i], "exp_avg": m, "exp_avg_sq": v}

    @torch.no_grad()
    def clip_(self) -> torch.Tensor:
        """Clip each member's gradient norm in place; returns the norms before clipping `[K, 1]`."""
        grad = self.packed.grad
        norms = torch.linalg.vector_norm(grad, dim=1, keepdim=True)
        # clip_grad_norm_ multiplies by min(max / (norm + 1e-6), 1): skip the product by exactly 1
        if self.max_grad_norm is not None and float(norms.max()) >= self.max_grad_norm * (1 - 1e-5):
            grad.mul_((self.max_grad_norm / (norms + 1e-6)).clamp_(max=1.0))
        return norms

    @torch.no_grad()
    def step(self) -> None:
        """Clip the packed gradient per member, then one Adam step of every packed parameter."""
        self.clip_()
        self.steps += 1
        self._step_counts.add_(self._one)
        step = self._step_count
        for (data, grad, m, v), lr in self._runs:
            if self.fused_kernel:  # torch's fused CPU Adam: the formulas below in one pass
                torch._fused_adam_([data], [grad], [m], [v], [], [step], lr=lr, beta1=self.beta1,
                                   beta2=self.beta2, weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False)
                continue
            m.lerp_(grad, 1 - self.beta1)
            v.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
            bias_correction1 = 1 - self.beta1 ** self.steps
            bias_correction2_sqrt = math.sqrt(1 - self.beta2 ** self.steps)
            denom = (v.sqrt() / bias_correction2_sqrt).add_(self.eps)
            data.addcdiv_(m, denom, value=-lr / bias_correction1)
