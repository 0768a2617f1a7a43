"""TorchRL transforms of torchrl_safe."""

from .cost import CostInfoReader, CostTransform
from .early_termination import CostBudgetTermination
from .obs_norm import RunningObservationNorm
from .reward_norm import RunningRewardNorm
from .saute import SauteStateAugmentation

__all__ = ["CostTransform", "CostInfoReader", "SauteStateAugmentation", "RunningObservationNorm"]
__all__ += ["CostBudgetTermination", "RunningRewardNorm"]
