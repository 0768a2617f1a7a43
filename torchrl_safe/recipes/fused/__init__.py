"""Fused gradient steps: PPO's packed into one batched MLP with a written-out backward pass, SAC's on plain tensors.

- `PackedMLPs`: several MLPs over one input as one batched network, parameters in one buffer;
- `PackedAdam`: the clipped Adam step of a `torch.optim.Adam` on that buffer;
- `FusedPPOUpdater`: `PPOUpdater`'s passes with the packed step, where it is the same math;
- `FusedSACUpdater`: the SAC(-Lagrangian) gradient step on plain tensors, where it is the same math.
"""

from .packed_adam import PackedAdam
from .packed_mlp import PackedMLPs
from .ppo import FusedPPOUpdater, clip_bounds, surrogate_and_grad
from .sac import FusedSACUpdater

__all__ = ["FusedPPOUpdater", "FusedSACUpdater", "PackedAdam", "PackedMLPs", "clip_bounds", "surrogate_and_grad"]
