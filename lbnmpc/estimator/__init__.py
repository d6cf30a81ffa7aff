"""Online parameter estimation for ``x+ = f0(x, u) + z(x, u) θ`` (paper Section 3).

* :class:`ConcurrentLearningEstimator` — the paper's estimator (eqs. 34–42) with a
  history stack (Chowdhary's λ_min-maximizing selection or Remark 9's rank rule),
  projection onto Θ and stack refresh for a changing θ;
* baselines on the same filtered regression: :class:`GradientEstimator` (no stack, needs
  persistent excitation) and :class:`RLSEstimator` (recursive least squares with
  forgetting).

All share one timing convention: ``est.update(x(0))`` first, then
``est.update(x(k), u(k−1))`` once per sample with the newly measured state and the input
held since the previous call; the returned θ̂ is the one to use for ``u(k)``.
"""

from ._base import EstimatorBase, steps_to_relative_error
from .baselines import GradientEstimator, RLSEstimator
from .concurrent import ConcurrentLearningEstimator, NormalizedGradientEstimator
from .evaluator import ModelEvaluator
from .filters import NumpyRegression, RegressionFilter
from .fused import FusedRegression
from .history import HistoryStack, batched_lambda_min, eig_extremes

__all__ = [
    "ConcurrentLearningEstimator",
    "EstimatorBase",
    "FusedRegression",
    "GradientEstimator",
    "HistoryStack",
    "ModelEvaluator",
    "NormalizedGradientEstimator",
    "NumpyRegression",
    "RLSEstimator",
    "RegressionFilter",
    "batched_lambda_min",
    "eig_extremes",
    "steps_to_relative_error",
]
