"""Constrained losses: PPO-Lagrangian and the cost value estimator.

- :class:`ClipPPOLagLoss`: clipped PPO with a cost critic and Lagrange multipliers.
- :func:`make_cost_value_estimator` / :class:`CostValueEstimator`: GAE (or any
  TorchRL value estimator) on the cost, for ``m >= 1`` constraints.
- :class:`CELUPenaltyLoss` / :class:`P3OLoss`: the penalty methods IP3O (CELU) and P3O (ReLU).

- :class:`SACLagLoss` / :class:`TD3LagLoss` / :class:`DDPGLagLoss`: the off-policy Lagrangian losses
  (a cost Q-critic with target nets; off_policy).
- :class:`CVPOLoss`: Constrained Variational Policy Optimization (E-step dual, M-step with KL duals; cvpo).

- :class:`NaturalGradientStep`, :func:`conjugate_gradient`: the TRPO step (trust_region).
- :class:`CPOStep`, :func:`cpo_direction`: Constrained Policy Optimization (cpo).

The multiplier controllers live in :mod:`torchrl_safe.lagrange`.
"""

from .cost_value import CostValueEstimator, make_cost_value_estimator
from .cpo import CPO_CASES, CPOSolution, CPOStep, cpo_direction
from .ppo_lag import ClipPPOLagLoss
from .trust_region import NaturalGradientStep, conjugate_gradient, independent_normal
from .penalty import CELUPenaltyLoss, P3OLoss
from .off_policy import DDPGLagLoss, SACLagLoss, TD3LagLoss
from .cvpo import CVPOLoss

__all__ = ["ClipPPOLagLoss", "CostValueEstimator", "make_cost_value_estimator"]
__all__ += ["NaturalGradientStep", "conjugate_gradient", "independent_normal"]
__all__ += ["CPO_CASES", "CPOSolution", "CPOStep", "cpo_direction"]
__all__ += ["CELUPenaltyLoss", "P3OLoss"]
__all__ += ["SACLagLoss", "TD3LagLoss", "DDPGLagLoss"]
__all__ += ["CVPOLoss"]
