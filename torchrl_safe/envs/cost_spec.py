"""The cost convention of torchrl_safe, in one place.

A constraint cost is a reward-like entry:

- key `"cost"` (`COST_KEY`), read as `("next", "cost")` in rollouts;
- declared in the env's **reward spec**, beside `"reward"`;
- float32, shape `[*batch, m]` with `m` the number of constraints (1 by default);
- summed per episode by `torchrl.envs.RewardSum` into `"episode_cost"`
  (`EPISODE_COST_KEY`).

Because it is in the reward spec, TorchRL's collectors, replay buffers,
`RewardSum` and value estimators (`GAE(...).set_keys(reward="cost", ...)`)
treat it exactly like the reward.

>>> from torchrl_safe.envs.cost_spec import cost_spec
>>> spec = cost_spec((4,), num_costs=2)
>>> spec.shape, spec.dtype
(torch.Size([4, 2]), torch.float32)
"""

from __future__ import annotations

from typing import Sequence

import torch
from torchrl.data import Unbounded

__all__ = ["COST_KEY", "EPISODE_COST_KEY", "EPISODE_REWARD_KEY", "RAW_COST_KEY", "cost_spec", "check_cost"]

#: Key of the step cost, in the reward spec.
COST_KEY = "cost"
#: Key written by `RewardSum` for the running episode cost.
EPISODE_COST_KEY = "episode_cost"
#: Key written by `RewardSum` for the running episode reward.
EPISODE_REWARD_KEY = "episode_reward"
#: Key of the raw step cost where the learner's `"cost"` is normalised (`RunningRewardNorm(raw_key=...)`).
RAW_COST_KEY = "raw_cost"


def cost_spec(
    batch_shape: Sequence[int] | torch.Size = (),
    num_costs: int = 1,
    device: torch.device | str | None = None,
) -> Unbounded:
    """The spec of a cost entry: float32, shape `[*batch_shape, num_costs]`."""
    if not isinstance(num_costs, int) or num_costs < 1:
        raise ValueError(f"num_costs must be a positive int, got {num_costs!r}.")
    return Unbounded(shape=(*batch_shape, num_costs), dtype=torch.float32, device=device)


def check_cost(
    cost: torch.Tensor,
    key,
    expected_shape: torch.Size,
    where: str,
    nonfinite_cost: float | None = None,
) -> torch.Tensor:
    """Bring `cost` to the convention, or raise a clear error.

    Args:
        cost: the raw cost, shape `expected_shape`, `expected_shape[:-1]`
            (a scalar per env, when `m == 1`) or broadcast-free equivalent.
        key: the key the cost was read from, for error messages.
        expected_shape: `[*batch, m]`.
        where: a description of the step (e.g. `"step 12"`), for error messages.
        nonfinite_cost: if given, NaN and infinite costs are replaced by this
            value; otherwise they raise.

    Returns:
        the cost as float32 of shape `expected_shape`.

    Raises:
        TypeError: `cost` is `None`, a string, complex, or not convertible to a tensor.
        ValueError: a wrong shape, or a non-finite value without `nonfinite_cost`.

    >>> import torch
    >>> check_cost(torch.tensor([0.0, 2.0]), "cost", torch.Size([2, 1]), "step 3")
    tensor([[0.],
            [2.]])
    >>> check_cost(None, "fn=my_cost", torch.Size([1]), "step 3")
    Traceback (most recent call last):
    ...
    TypeError: Cost from key 'fn=my_cost' at step 3 is None (NoneType); expected a tensor of shape (1,) ([*batch, m]) or ().
    """
    expected_shape = torch.Size(expected_shape)
    if not isinstance(cost, torch.Tensor):
        described = f"{cost!r}"[:60] + f" ({type(cost).__name__})"
        if cost is None or isinstance(cost, (str, bytes)):
            raise TypeError(
                f"Cost from key {key!r} at {where} is {described}; expected a tensor of shape "
                f"{tuple(expected_shape)} ([*batch, m]) or {tuple(expected_shape[:-1])}."
            )
        try:
            cost = torch.as_tensor(cost)
        except (TypeError, ValueError, RuntimeError) as err:
            raise TypeError(
                f"Cost from key {key!r} at {where} is {described}, not convertible to a tensor; expected "
                f"numbers of shape {tuple(expected_shape)} ([*batch, m])."
            ) from err
    if cost.shape != expected_shape:
        if cost.numel() == expected_shape.numel() and (
            cost.shape == expected_shape[:-1] or cost.shape == (*expected_shape[:-1], 1, 1)
        ):
            cost = cost.reshape(expected_shape)
        else:
            raise ValueError(
                f"Cost from key {key!r} at {where} has shape {tuple(cost.shape)}; "
                f"expected {tuple(expected_shape)} ([*batch, m]) or {tuple(expected_shape[:-1])}."
            )
    if cost.is_complex():
        raise TypeError(f"Cost from key {key!r} at {where} is complex ({cost.dtype}); expected real numbers.")
    cost = cost.to(torch.float32)
    finite = torch.isfinite(cost)
    if not bool(finite.all()):
        if nonfinite_cost is None:
            bad = cost[~finite].flatten()[:3].tolist()
            raise ValueError(
                f"Non-finite cost {bad} from key {key!r} at {where}. Pass "
                f"nonfinite_cost=<penalty> to CostTransform to replace such costs by a finite penalty."
            )
        cost = torch.where(finite, cost, torch.full_like(cost, nonfinite_cost))
    return cost
