"""Baselines on the same filtered regression ``β = z_f θ`` and the same interface.

* :class:`GradientEstimator` — the update (40) alone, i.e. (42) without the history stack:
  certainty-equivalence adaptation. Remark 9: it only guarantees ``z_f θ̃ → 0``, so θ̃
  converges only under persistent excitation and stalls when the excitation stops.
* :class:`RLSEstimator` — recursive least squares with exponential forgetting.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import positive
from ..sets import Box
from ._base import EstimatorBase
from .concurrent import LambdaRule, NormalizedGradientEstimator
from .filters import FilterInit


class GradientEstimator(NormalizedGradientEstimator):
    """Normalized-gradient (CE) estimator: eq. (40), ``Z = z_f'z_f``, no stored data.

    ``θ̂+ = θ̂ − (k_I/λ_Z) z_f'(z_f θ̂ − β)`` with ``λ_Z`` from the same ``lambda_rule``
    as :class:`~lbnmpc.estimator.ConcurrentLearningEstimator`, so the two differ only by
    the stack. Parameters are those of the concurrent-learning estimator without the
    stack settings.

    Parameters
    ----------
    plant : Plant, optional
        Supplies ``f0``, ``z``, θ0 and Θ; optional when ``regressor`` is given.
    mu : float
        Filter coefficient μ, in (0, 1).
    k_I : float
        Adaptation gain, in (0, 2).
    lambda_rule : {"scale_invariant", "paper"}
        ``λ_Z = eps + λ_max(Z)`` (default) or ``1 + λ_max(Z)``.
    eps : float
        The offset of the scale-invariant rule.
    theta0, project, regressor, f0, ntheta, nx, nu, filter_init, keep_history
        As in :class:`~lbnmpc.estimator.ConcurrentLearningEstimator`.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.estimator import GradientEstimator
    >>> est = GradientEstimator(regressor=lambda x, u: np.array([[u[0]]]), nx=1, nu=1,
    ...                         theta0=[0.0], project=False)
    >>> _ = est.update(np.array([0.0]))
    >>> for _ in range(40):
    ...     _ = est.update(np.array([2.0]), np.array([1.0]))
    >>> round(float(est.theta_hat[0]), 3)
    2.0
    """

    def __init__(self, plant=None, mu: float = 0.2, k_I: float = 1.0,
                 lambda_rule: LambdaRule = "scale_invariant", eps: float = 1e-9,
                 theta0: ArrayLike | None = None, project: bool | Box | tuple = True,
                 regressor: Callable | None = None, f0: Callable | None = None,
                 ntheta: int | None = None, nx: int | None = None, *, nu: int | None = None,
                 filter_init: FilterInit = "matched", keep_history: bool = True) -> None:
        self._init_gain(k_I, lambda_rule, eps)
        super().__init__(plant, mu=mu, theta0=theta0, project=project, regressor=regressor,
                         f0=f0, ntheta=ntheta, nx=nx, nu=nu, filter_init=filter_init,
                         keep_history=keep_history)

    def _learn(self, zf, beta, G, g, d2, zz) -> NDArray[np.float64]:
        if self._reg.has_step:  # the stack sums in the fused step stay zero
            return self._fused_result()
        return self._project(self._step(G, g))


class RLSEstimator(EstimatorBase):
    """Recursive least squares with forgetting on ``β(k) = z_f(k) θ``.

    Information form (p × p, no n × n inverse):
    ``R ← λ R + z_f'z_f + (1 − λ) δ I``, ``θ̂ ← θ̂ + R⁻¹ z_f'(β − z_f θ̂)``. This minimizes
    ``Σ_j λ^(k−j) ||β(j) − z_f(j) θ||² + δ ||θ − θ0||²``-like costs; the ``(1 − λ) δ I`` term
    keeps ``R ≥ δ I``, so the covariance ``R⁻¹`` stays bounded by ``1/δ`` when excitation
    stops (plain forgetting lets ``R`` decay like ``λ^k`` until it underflows). With a
    small δ the gain is still large then: on noisy data without excitation RLS with
    forgetting follows the noise (see ``benchmarks/bench_estimator.py``) — the windup the
    history stack avoids.

    Parameters
    ----------
    forgetting : float
        λ in (0, 1]; 1 means no forgetting. Default 0.98.
    delta : float
        Prior information δ > 0 (``R(0) = δ I``); keep it well below ``|z_f|²``.
    plant, mu, theta0, project, regressor, f0, ntheta, nx, nu, filter_init, keep_history
        As in :class:`~lbnmpc.estimator.ConcurrentLearningEstimator`.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.estimator import RLSEstimator
    >>> from lbnmpc.plants import pendulum
    >>> p = pendulum()
    >>> est = RLSEstimator(p, forgetting=0.99)
    >>> x = np.array([0.3, 0.0])
    >>> _ = est.update(x)
    >>> for k in range(200):
    ...     u = np.array([np.sin(0.1 * k)])
    ...     x = p.simulate_step(x, u)
    ...     _ = est.update(x, u)
    >>> bool(np.allclose(est.theta_hat, p.theta_true, atol=1e-3))
    True
    """

    def __init__(self, plant=None, mu: float = 0.2, forgetting: float = 0.98,
                 delta: float = 1e-9, theta0: ArrayLike | None = None,
                 project: bool | Box | tuple = True, regressor: Callable | None = None,
                 f0: Callable | None = None, ntheta: int | None = None, nx: int | None = None,
                 *, nu: int | None = None, filter_init: FilterInit = "matched",
                 keep_history: bool = True) -> None:
        lam = float(forgetting) if isinstance(forgetting, int | float | np.floating) else None
        if lam is None or not (np.isfinite(lam) and 0 < lam <= 1):
            raise ValueError(f"forgetting must lie in (0, 1], got {forgetting!r}")
        self.forgetting = lam
        self.delta = positive(delta, "delta")
        super().__init__(plant, mu=mu, theta0=theta0, project=project, regressor=regressor,
                         f0=f0, ntheta=ntheta, nx=nx, nu=nu, filter_init=filter_init,
                         keep_history=keep_history)

    def _reset_learner(self) -> None:
        self.R = self.delta * np.eye(self.ntheta)

    @property
    def covariance(self) -> NDArray[np.float64]:
        """``R⁻¹``, the (unscaled) parameter covariance."""
        return np.linalg.inv(self.R)

    def _learn(self, zf, beta, G, g, d2, zz) -> NDArray[np.float64]:
        lam = self.forgetting
        R = lam * self.R + G
        if lam < 1:
            R.flat[::self.ntheta + 1] += (1 - lam) * self.delta
        self.R = R
        rhs = g - G @ self._theta  # z_f'(β − z_f θ̂)
        return self._project(self._solve(R, rhs))

    def _solve(self, R, rhs) -> NDArray[np.float64]:
        if self.ntheta == 1:
            return self._theta + rhs / R[0, 0]
        if self.ntheta == 2:
            # Closed-form 2×2 solve: np.linalg.solve alone costs more than the whole update.
            a, b, c = R[0, 0], R[0, 1], R[1, 1]
            det = a * c - b * b
            r0, r1 = rhs[0], rhs[1]
            return self._theta + np.array([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det])
        return self._theta + np.linalg.solve(R, rhs)
