"""Training recipes: the configuration, the algorithm table, the build step, the loops, checkpoints.

`TrainConfig` and the algorithm table import only the standard library; the
torch-side names (`OnPolicyRun`, `OffPolicyRun`, `build_run`, `evaluate_policy`, ...) are
imported on first use, so the command line answers `--help` at once.

>>> from torchrl_safe.recipes import TrainConfig, ALGORITHMS
>>> "ppo_lag" in ALGORITHMS
True
"""

import importlib

from .algorithm import Algorithm, EpochHook
from .config import PRESETS, TrainConfig, config_from
from .registry import ALGORITHMS, get_algorithm, register_algorithm

_LAZY = {
    "ConstraintFeedback": "feedback",
    "RunParts": "build",
    "build_run": "build",
    "OnPolicyRun": "loop",
    "OffPolicyRun": "off_policy",
    "evaluate_policy": "evaluate",
    "evaluate_checkpoint": "evaluate",
}

__all__ = ["ALGORITHMS", "Algorithm", "EpochHook", "PRESETS", "TrainConfig", "config_from", "get_algorithm",
           "register_algorithm", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
