"""The fast paths, together: each computes what the general path does, where its gate lets it.

- `collector`: `EpochCollector`, a whole epoch of `make_env`'s standard stack on plain
  arrays (against TorchRL's `Collector`);
- `policy`: `GaussianPolicy`, the on-policy actor on plain tensors (against the
  `ProbabilisticActor`), which collects on both rollout paths;
- `mlp`: the one parser of `Linear (activation Linear)*` networks and their one plain
  forward, which the policy, the packed networks and the SAC step run;
- `packed_mlp`, `packed_adam`, `ppo`, `policy_terms`: `FusedPPOUpdater`, PPO's gradient step with the
  three networks packed into one (against `PPOUpdater`), for each first-order loss whose policy
  objective `policy_terms` differentiates in closed form;
- `sac`: `FusedSACUpdater`, SAC's gradient step on plain tensors (against `OffPolicyUpdater`);
- `gates`: the record of the path each stage takes and why a fast one was declined.

The names below are imported on first use (the recipes import this package without the
updaters' dependencies). `torchrl_safe.recipes.fused`, `torchrl_safe.recipes.fast_paths`
and `torchrl_safe.recipes.rollout.EpochCollector` are the old import paths, kept.

>>> from torchrl_safe.recipes.fast import EpochCollector, FusedPPOUpdater
>>> from torchrl_safe.recipes.fast.collector import EpochCollector as same
>>> same is EpochCollector
True
"""

import importlib

_LAZY = {
    "EpochCollector": "collector",
    "GaussianPolicy": "policy",
    "PackedMLPs": "packed_mlp",
    "PackedAdam": "packed_adam",
    "FusedPPOUpdater": "ppo",
    "clip_bounds": "ppo",
    "surrogate_and_grad": "ppo",
    "FusedSACUpdater": "sac",
}

__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
