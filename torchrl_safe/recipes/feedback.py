"""The constraint feedback of one epoch: what every part of the update learns about the constraint.

The loop computes it once per epoch, after the collection and before the update,
and hands the same object to the updater and to every algorithm hook. It is the
only channel by which the episode cost `J_C` reaches the update: a Lagrangian
loss reads `multiplier`, a penalty loss `episode_cost`, CPO `violation`, a Simmer
schedule `episode_cost`.

>>> import torch
>>> fb = ConstraintFeedback.of(torch.tensor([30.0]), torch.tensor([25.0]), torch.tensor([0.5]), episodes=12)
>>> fb.violation, fb.multiplier, fb.episodes
(tensor([5.]), tensor([0.5000]), 12)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["ConstraintFeedback"]


@dataclass(frozen=True)
class ConstraintFeedback:
    """`J_C`, the limit `d`, the violation `J_C - d` and the multiplier `lam` of one epoch, each `[m]`.

    Attributes:
        episode_cost: `J_C`, the mean cost of the last `episode_window` finished
            episodes (the cost rate times the episode length while none has finished).
        cost_limit: `d`.
        violation: `J_C - d`.
        multiplier: the multiplier controller's output for this epoch (zeros
            for algorithms without one).
        episodes: finished episodes in the window behind `episode_cost` (0: the estimate
            comes from the cost rate).
    """

    episode_cost: torch.Tensor
    cost_limit: torch.Tensor
    violation: torch.Tensor
    multiplier: torch.Tensor
    episodes: int

    @classmethod
    def of(cls, episode_cost: torch.Tensor, cost_limit: torch.Tensor, multiplier: torch.Tensor,
           episodes: int) -> "ConstraintFeedback":
        """The feedback with `violation = episode_cost - cost_limit`."""
        episode_cost = episode_cost.detach().float().reshape(-1)
        cost_limit = torch.as_tensor(cost_limit, dtype=torch.float32).reshape(-1)
        return cls(episode_cost, cost_limit, episode_cost - cost_limit,
                   multiplier.detach().float().reshape(-1), int(episodes))

    def metrics(self) -> dict[str, float]:
        """`episode_cost_estimate`, `constraint_violation` and `lagrange_multiplier`, summed over constraints."""
        return {"episode_cost_estimate": float(self.episode_cost.sum()),
                "constraint_violation": float(self.violation.sum()),
                "lagrange_multiplier": float(self.multiplier.sum())}
