"""`RunningRewardNorm`: a reward (or cost) standardised by the running statistics of its raw steps.

What OmniSafe 0.5.0's `RewardNormalize` / `CostNormalize` wrappers (`reward_normalize`,
`cost_normalize` in IPO.yaml and PDO.yaml) do with their `Normalizer((), clip=5)`, for one
reward-spec entry: at every env step the raw values of all sub-envs join one running sample
(shared by the sub-envs; Chan et al.'s exact combination), and the learner gets

    x' = clip((x - mean) / max(std, min_std), -clip, clip)

with `std` the sample standard deviation (`n - 1`) of every raw value seen so far, this
step's included (the statistics update before normalising); while a single value has been
seen, `x' = x`. Appended after `make_env`'s `RewardSum`, the logged episode reward and cost
stay the raw ones (as OmniSafe logs `info["original_reward"]`).

>>> import torch
>>> from torchrl.envs.utils import check_env_specs
>>> from torchrl_safe.envs import make_env
>>> from torchrl_safe.envs.transforms import RunningRewardNorm
>>> env = make_env("SafetySwimmerVelocity-v1", num_envs=2, seed=0, max_episode_steps=20)
>>> env = env.append_transform(RunningRewardNorm("reward", raw_key="raw_reward"))
>>> check_env_specs(env)
>>> td = env.rollout(10)
>>> bool(torch.allclose(td["next", "episode_reward"][:, -1], td["next", "raw_reward"].sum(1)))  # the raw return
True
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["RunningRewardNorm"]


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"RunningRewardNorm: {name} must be a finite number > 0, got {value!r}.")
    return float(value)


class RunningRewardNorm(Transform):
    """Standardise the reward-spec entry `in_key` by the running mean and std of its raw step values.

    The statistics (float64 buffers `count`, `loc`, `m2`; one per element of
    the entry's trailing shape, e.g. one per constraint of `"cost"`) take every
    sub-env's value at every step, shared by the sub-envs; `state_dict`
    checkpoints them and `freeze` stops the updates (evaluation). Resets change
    nothing.

    Args:
        in_key: the reward-spec entry normalised in place (`"reward"` or `"cost"`).

    Keyword Args:
        clip: normalised values are clipped to `[-clip, clip]` (OmniSafe 5).
        min_std: the smallest standard deviation divided by (OmniSafe 1e-2).
        raw_key: if given, the raw value is also written there (a reward-spec
            entry of the same shape), e.g. for a cost rate in raw units.

    Raises:
        ValueError: a `clip` or `min_std` not finite and `> 0`; a non-finite
            value at a step (it would poison the statistics).
        KeyError: `in_key` not in the env's reward spec, or missing at a step.
    """

    invertible = False

    def __init__(self, in_key: NestedKey = "reward", *, clip: float = 5.0, min_std: float = 1e-2,
                 raw_key: NestedKey | None = None):
        self.clip = _positive("clip", clip)
        self.min_std = _positive("min_std", min_std)
        super().__init__(in_keys=[in_key], out_keys=[in_key] if raw_key is None else [in_key, raw_key])
        self.raw_key = raw_key
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("loc", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("frozen", torch.zeros((), dtype=torch.bool))

    def freeze(self) -> "RunningRewardNorm":
        """Stop updating the statistics (evaluation)."""
        self.frozen.fill_(True)
        return self

    def unfreeze(self) -> "RunningRewardNorm":
        self.frozen.fill_(False)
        return self

    @property
    def std(self) -> torch.Tensor:
        """The divisor: the sample standard deviation of the values seen, at least `min_std`."""
        return (self.m2 / (self.count - 1).clamp_min(1.0)).sqrt().clamp_min(self.min_std)

    # -- specs -------------------------------------------------------------------------
    def transform_output_spec(self, output_spec: Composite) -> Composite:
        output_spec = output_spec.clone()
        reward_spec = output_spec["full_reward_spec"]
        key = self.in_keys[0]
        keys = list(reward_spec.keys(True, True))
        if key not in keys:
            raise KeyError(f"RunningRewardNorm: in_key={key!r} is not in the env's reward spec (reward keys: {keys}).")
        spec = reward_spec[key]
        if self.raw_key is not None:
            reward_spec[self.raw_key] = spec.clone()
        if isinstance(spec, Bounded):  # the normalised values leave the env's bounds
            reward_spec[key] = Unbounded(shape=spec.shape, dtype=spec.dtype, device=spec.device)
        return output_spec

    # -- data --------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        value = next_tensordict.get(key, None)
        if value is None:
            raise KeyError(f"RunningRewardNorm: no {('next', key)!r} in the step output "
                           f"({list(next_tensordict.keys(True, True))}).")
        event = value.shape[len(next_tensordict.batch_size):]
        flat = value.detach().reshape(-1, event.numel()).to(torch.float64)
        if not bool(torch.isfinite(flat).all()):
            raise ValueError(f"RunningRewardNorm: non-finite {key!r} {flat[~torch.isfinite(flat)][:3].tolist()} at a "
                             "step; it would poison the running statistics.")
        if not bool(self.frozen):
            self._update(flat)
        if self.raw_key is not None:
            next_tensordict.set(self.raw_key, value.clone())
        if self.count > 1:
            out = ((flat - self.loc) / self.std).clamp(-self.clip, self.clip)
            next_tensordict.set(key, out.to(value.dtype).reshape(value.shape))
        return next_tensordict

    def _update(self, flat: torch.Tensor) -> None:
        """Chan et al.'s combination of the running moments with this step's `[n, F]` values."""
        if self.loc.numel() != flat.shape[-1]:
            if self.count > 0:
                raise ValueError(f"RunningRewardNorm: {self.in_keys[0]!r} changed size from {self.loc.numel()} to "
                                 f"{flat.shape[-1]}.")
            self.loc = torch.zeros(flat.shape[-1], dtype=torch.float64, device=flat.device)
            self.m2 = torch.zeros_like(self.loc)
        n = flat.shape[0]
        total = self.count + n
        mean = flat.mean(0)
        delta = mean - self.loc
        self.loc.add_(delta * (n / total))
        self.m2.add_(((flat - mean) ** 2).sum(0) + delta**2 * (self.count * n / total))
        self.count.copy_(total)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Refuses: the statistics follow env steps, not stored transitions."""
        raise RuntimeError("RunningRewardNorm acts on env steps only (append it to an env).")

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # the statistics' size is only known once data was seen: adopt the saved shapes
        for name in ("loc", "m2"):
            if prefix + name in state_dict:
                setattr(self, name, torch.empty_like(state_dict[prefix + name]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(in_key={self.in_keys[0]!r}, clip={self.clip}, min_std={self.min_std})"
