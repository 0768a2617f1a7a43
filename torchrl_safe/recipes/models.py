"""The networks of the on-policy recipes: a Gaussian actor and two critics.

As in OmniSafe: MLP actor producing the mean, a state-independent log standard
deviation, and separate MLP critics for the reward (`"state_value"`) and the
cost (`"cost_value"`, one output per constraint).

>>> import torch
>>> from tensordict import TensorDict
>>> from torchrl_safe.recipes.models import make_actor, make_critic
>>> actor = make_actor(3, 2, (16, 16))
>>> td = actor(TensorDict({"observation": torch.zeros(5, 3)}, [5]))
>>> td["action"].shape, td["action_log_prob"].shape
(torch.Size([5, 2]), torch.Size([5]))
>>> make_critic(3, (16,), out_key="cost_value", num_outputs=2)(td)["cost_value"].shape
torch.Size([5, 2])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator

__all__ = ["GaussianHead", "GaussianPolicy", "Networks", "make_actor", "make_critic", "make_networks",
           "gaussian_log_prob", "gaussian_kl"]

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def gaussian_log_prob(action, loc, scale) -> torch.Tensor:
    """Log-density of a diagonal Gaussian, summed over the action dimension."""
    return (-0.5 * ((action - loc) / scale) ** 2 - scale.log() - _LOG_SQRT_2PI).sum(-1)


def gaussian_kl(old_loc, old_scale, new_loc, new_scale) -> torch.Tensor:
    """`KL(old || new)` of diagonal Gaussians, summed over the action dimension."""
    var_ratio = (old_scale / new_scale) ** 2
    t1 = ((old_loc - new_loc) / new_scale) ** 2
    return 0.5 * (var_ratio + t1 - 1 - var_ratio.log()).sum(-1)


_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


class GaussianHead(nn.Module):
    """`obs -> (loc, scale)` with an MLP mean and a learned state-independent log std."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], activation: str = "tanh",
                 init_log_std: float = -0.5):
        super().__init__()
        self.mean = MLP(in_features=obs_dim, out_features=act_dim, num_cells=list(hidden_sizes),
                        activation_class=_ACTIVATIONS[activation])
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(obs)
        return loc, self.log_std.exp().expand_as(loc)


class GaussianPolicy(TensorDictModuleBase):
    """The actor's Gaussian policy with plain tensor operations, for collecting rollouts.

    Writes the same entries as the `ProbabilisticActor` of
    `make_actor` over the same `GaussianHead` (`"loc"`, `"scale"`,
    `"action"`, `"action_log_prob"`) and follows the exploration type
    (`RANDOM` samples, `DETERMINISTIC`/`MODE`/`MEAN` take the mean), without
    the distribution and TensorDict machinery: a step of the collector costs
    less. The loss keeps using the ProbabilisticActor; both share the head's parameters.

    Args:
        head: the actor's `GaussianHead`, or the actor's first module (the
            TensorDictModule over it).
        obs_key: the observation entry.
    """

    def __init__(self, head: GaussianHead | TensorDictModule, obs_key="observation"):
        super().__init__()
        if isinstance(head, TensorDictModule):  # the actor's first module: take the plain network
            head = head.module
        if not isinstance(head, GaussianHead):
            raise TypeError(f"head must be a GaussianHead (or a TensorDictModule over one), got {type(head).__name__}.")
        self.head = head
        self.in_keys = [obs_key]
        self.out_keys = ["loc", "scale", "action", "action_log_prob"]

    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """`(loc, scale, action, action_log_prob)` for `obs`, on plain tensors (what `forward` writes)."""
        loc, scale = self.head(obs)
        if exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN):
            action = loc
        else:
            action = loc + scale * torch.randn_like(loc)
        return loc, scale, action, gaussian_log_prob(action, loc, scale)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale, action, log_prob = self.act(tensordict.get(self.in_keys[0]))
        tensordict.set("loc", loc)
        tensordict.set("scale", scale)
        tensordict.set("action", action)
        tensordict.set("action_log_prob", log_prob)
        return tensordict


def make_actor(obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (64, 64), activation: str = "tanh",
               init_log_std: float = -0.5, obs_key="observation") -> ProbabilisticActor:
    """A Gaussian policy writing `"action"` and `"action_log_prob"`."""
    head = TensorDictModule(GaussianHead(obs_dim, act_dim, hidden_sizes, activation, init_log_std),
                            in_keys=[obs_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(head, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                              return_log_prob=True)


def make_critic(obs_dim: int, hidden_sizes: Sequence[int] = (64, 64), activation: str = "tanh",
                out_key: str = "state_value", num_outputs: int = 1, obs_key="observation") -> ValueOperator:
    """An MLP critic `obs -> out_key` with `num_outputs` entries."""
    net = MLP(in_features=obs_dim, out_features=num_outputs, num_cells=list(hidden_sizes),
              activation_class=_ACTIVATIONS[activation])
    return ValueOperator(net, in_keys=[obs_key], out_keys=[out_key])


@dataclass
class Networks:
    """The run's networks: the actor (its first module, `policy_head`, writes `"loc"`/`"scale"`) and the critics."""

    actor: ProbabilisticActor
    critic: ValueOperator
    cost_critic: ValueOperator

    @property
    def policy_head(self) -> TensorDictModule:
        return self.actor.module[0]

    @property
    def head(self) -> GaussianHead:
        """The plain `GaussianHead` behind `policy_head`."""
        return self.policy_head.module

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critic": self.critic, "cost_critic": self.cost_critic}


def make_networks(obs_dim: int, act_dim: int, num_costs: int, hidden_sizes: Sequence[int] = (64, 64),
                  activation: str = "tanh", init_log_std: float = -0.5) -> Networks:
    """The Gaussian actor, the reward critic (`"state_value"`) and the cost critic (`"cost_value"`, `num_costs` wide)."""
    return Networks(
        actor=make_actor(obs_dim, act_dim, hidden_sizes, activation, init_log_std),
        critic=make_critic(obs_dim, hidden_sizes, activation, "state_value"),
        cost_critic=make_critic(obs_dim, hidden_sizes, activation, "cost_value", num_costs),
    )
