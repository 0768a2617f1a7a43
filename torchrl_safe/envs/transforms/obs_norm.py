"""``RunningObservationNorm``: observation normalisation by running mean and variance.

The statistics are shared by every sub-env of a batched env (as OmniSafe's
normaliser is), updated at every step and reset with the samples seen, and live
in buffers: ``state_dict`` checkpoints them and `freeze` stops the updates
for evaluation. It does what ``VecNormV2(reduce_batch_dims=True, decay=1)``
does for one key, with a handful of tensor operations per step instead of
several TensorDict passes (about 1 ms per env step less on a velocity task; see
``benchmarks/train_throughput.py``).

>>> import torch
>>> from torchrl.envs import TransformedEnv
>>> from torchrl_safe.envs import make_env
>>> env = make_env("SafetySwimmerVelocity-v1", seed=0, normalize_obs=True)
>>> td = env.rollout(200)
>>> bool(td["next", "observation"].mean(0).abs().max() < 2.0)
True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import Transform

__all__ = ["RunningObservationNorm"]


class RunningObservationNorm(Transform):
    """Normalise ``in_key`` by the running mean and standard deviation of all samples seen.

    Args:
        in_key: the observation entry (normalised in place). Defaults to ``"observation"``.
        eps: added to the standard deviation. Defaults to ``1e-8``.
        clip: if given, normalised values are clipped to ``[-clip, clip]``.

    The update is the exact parallel (Chan et al.) combination of the running
    moments with each batch of samples, so the statistics equal those of all
    observations seen so far, whatever the batch shape.
    """

    def __init__(self, in_key: NestedKey = "observation", eps: float = 1e-8, clip: float | None = None):
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}.")
        if clip is not None and not clip > 0:
            raise ValueError(f"clip must be > 0, got {clip}.")
        super().__init__(in_keys=[in_key], out_keys=[in_key])
        self.eps = float(eps)
        self.clip = clip
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("loc", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("frozen", torch.zeros((), dtype=torch.bool))

    def freeze(self) -> "RunningObservationNorm":
        """Stop updating the statistics (evaluation)."""
        self.frozen.fill_(True)
        return self

    def unfreeze(self) -> "RunningObservationNorm":
        self.frozen.fill_(False)
        return self

    @property
    def scale(self) -> torch.Tensor:
        """The current standard deviation (plus ``eps``)."""
        var = self.m2 / self.count.clamp_min(1.0)
        return var.sqrt() + self.eps

    def _update(self, x: torch.Tensor) -> None:
        flat = x.reshape(-1, x.shape[-1]).to(torch.float64)
        n = flat.shape[0]
        if n == 0:
            return
        if self.loc.numel() != flat.shape[-1]:
            if self.count > 0:
                raise ValueError(
                    f"RunningObservationNorm: observation size changed from {self.loc.numel()} to {flat.shape[-1]}."
                )
            self.loc = torch.zeros(flat.shape[-1], dtype=torch.float64, device=flat.device)
            self.m2 = torch.zeros_like(self.loc)
        if n == 1:  # Welford's update, the common case of an unbatched env
            x = flat[0]
            self.count.add_(1.0)
            delta = x - self.loc
            self.loc.add_(delta / self.count)
            self.m2.addcmul_(delta, x - self.loc)
            return
        # Chan et al.'s parallel combination
        total = self.count + n
        mean = flat.mean(0)
        delta = mean - self.loc
        self.loc.add_(delta * (n / total))
        self.m2.add_(((flat - mean) ** 2).sum(0) + delta**2 * (self.count * n / total))
        self.count.copy_(total)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        if not bool(self.frozen):
            self._update(obs)
            return self._normalise(obs, seen=True)
        return self._normalise(obs)

    def _normalise(self, obs: torch.Tensor, seen: bool = False) -> torch.Tensor:
        if not seen and self.count == 0:
            return obs
        out = ((obs - self.loc) / self.scale).to(obs.dtype)
        if self.clip is not None:
            out = out.clamp(-self.clip, self.clip)
        return out

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        obs = tensordict_reset.get(key, None)
        if obs is None:
            return tensordict_reset
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is not None and not bool(reset.all()):
            # only the sub-envs that reset bring a new observation
            mask = reset.reshape(obs.shape[:-1])
            if not bool(self.frozen):
                self._update(obs[mask])
            out = self._normalise(obs)
            tensordict_reset.set(key, torch.where(mask.unsqueeze(-1), out, tensordict.get(key, out)))
            return tensordict_reset
        tensordict_reset.set(key, self._apply_transform(obs))
        return tensordict_reset

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # the statistics' size is only known once data was seen: adopt the saved shapes
        for name in ("loc", "m2"):
            key = prefix + name
            if key in state_dict:
                setattr(self, name, torch.empty_like(state_dict[key]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
