"""The concurrent-learning estimator of the paper's Section 3, eqs. (39)–(42), Theorem 2.

Update (42), with the current pair ``(z_f, β)`` and the history stack ``(z_f(t_i), β(t_i))``:

    θ̂+ = θ̂ − (k_I / λ_Z) (Z θ̂ − z_f'β − Σ_i z_f(t_i)'β(t_i)),
    Z   = z_f'z_f + Σ_i z_f(t_i)' z_f(t_i).

On noise-free data ``β = z_f θ`` (eq. 38, exactly with the matched filter start), so the
error ``θ̃ = θ̂ − θ`` obeys ``θ̃+ = (I − k_I Z/λ_Z) θ̃``. Two corrections to the paper
(see DESIGN.md, "Estimator"):

* the paper's ``λ_Z = 1 + λ_max(φ)`` with ``φ = Z/λ_Z`` is circular; we use
  ``λ_Z = 1 + λ_max(Z)`` for ``lambda_rule="paper"``;
* its proof (eq. 43 drops ``1/λ_Z``, eq. 47 drops ``k_I``) silently takes ``k_I = 1``. With
  ``φ = Z/λ_Z`` and ``0 ≤ φ < I`` the error contracts iff ``0 < k_I < 2``; the per-step
  factor is the spectral norm ``max(|1 − k_I λ_min(φ)|, |1 − k_I λ_max(φ)|)``, which is
  ``1 − k_I λ_min(Z)/λ_Z`` whenever ``k_I ≤ 2 λ_Z / (λ_min(Z) + λ_max(Z))`` (always for
  ``k_I ≤ 1``).

The paper's ``1 +`` makes the rate depend on the units of z (which carries a factor Ts,
so ``λ(Z) ∝ Ts²``): with ``λ_max(Z) ≪ 1`` it degrades to ``1 − k_I λ_min(Z)``, i.e. almost
no learning. The default ``lambda_rule="scale_invariant"`` uses ``λ_Z = ε + λ_max(Z)`` so the
rate is ``1 − k_I λ_min(Z)/λ_max(Z)``, set by the stack's conditioning alone.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import positive
from ..sets import Box
from ._base import EstimatorBase, check_open_interval
from .filters import FilterInit, normalized_update
from .history import HistoryStack, Selection, check_stack_settings, eig_extremes

LambdaRule = Literal["scale_invariant", "paper"]


def check_lambda_rule(rule: str, eps: float) -> float:
    """Validate ``lambda_rule`` and ``eps``; return ``eps`` as a float."""
    if rule not in ("scale_invariant", "paper"):
        raise ValueError(f"lambda_rule must be 'scale_invariant' or 'paper', got {rule!r}")
    return positive(eps, "eps")


def contraction_factor(a: float, lmin: float, lmax: float) -> float:
    """Spectral norm ``max(|1 − a λ_min|, |1 − a λ_max|)`` of ``I − a Z`` (Z symmetric)."""
    return max(abs(1.0 - a * lmin), abs(1.0 - a * lmax))


class NormalizedGradientEstimator(EstimatorBase):
    """Base of the estimators with the normalized update ``θ̂ − (k_I/λ_Z)(Z θ̂ − r)``.

    Holds the gain ``k_I``, the ``λ_Z`` rule and the contraction bound shared by
    :class:`ConcurrentLearningEstimator` (``Z`` with the history stack) and
    :class:`~lbnmpc.estimator.GradientEstimator` (``Z = z_f'z_f``). Not used directly.

    Parameters
    ----------
    plant, mu, theta0, project, regressor, f0, ntheta, nx, nu, filter_init, keep_history
        As in :class:`~lbnmpc.estimator.ConcurrentLearningEstimator`.

    Examples
    --------
    >>> from lbnmpc.estimator import (ConcurrentLearningEstimator, GradientEstimator,
    ...                               NormalizedGradientEstimator)
    >>> issubclass(ConcurrentLearningEstimator, NormalizedGradientEstimator)
    True
    >>> issubclass(GradientEstimator, NormalizedGradientEstimator)
    True
    """

    def _init_gain(self, k_I: float, lambda_rule: str, eps: float) -> None:
        self.k_I = check_open_interval(k_I, "k_I", 0.0, 2.0)
        self.eps = check_lambda_rule(lambda_rule, eps)
        self.lambda_rule = lambda_rule
        self._offset = 1.0 if lambda_rule == "paper" else self.eps

    def _reset_learner(self) -> None:
        self._lam = (0.0, 0.0)
        self._lambda_Z = float("nan")
        self._reg.set_gain(self.k_I, self._offset, self._lb, self._ub)

    def _fused_result(self) -> NDArray[np.float64]:
        theta, lmin, lmax, lam_Z = self._reg.step_result()
        self._lam = (lmin, lmax)
        self._lambda_Z = lam_Z
        return theta

    def _step(self, Z: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
        lmin, lmax = eig_extremes(Z)
        lam_Z = self._offset + lmax
        self._lam = (lmin, lmax)
        self._lambda_Z = lam_Z
        return normalized_update(self._theta, Z, r, self.k_I, lam_Z)

    @property
    def lambda_Z(self) -> float:
        """``λ_Z`` of the latest update (NaN before the first one)."""
        return self._lambda_Z

    @property
    def Z_eigs(self) -> tuple[float, float]:
        """``(λ_min(Z), λ_max(Z))`` of the latest update."""
        return self._lam

    @property
    def contraction_bound(self) -> float:
        """``max(|1 − k_I λ_min(Z)/λ_Z|, |1 − k_I λ_max(Z)/λ_Z|)`` of the latest update.

        The exact spectral norm of ``I − k_I Z/λ_Z``, so on noise-free data
        ``||θ̃(k+1)|| ≤ bound · ||θ̃(k)||`` (projection onto a box containing θ can only
        shrink the error). It equals Theorem 2's ``1 − k_I λ_min(Z)/λ_Z`` when
        ``k_I ≤ 2 λ_Z / (λ_min + λ_max)``, in particular for every ``k_I ≤ 1``.
        """
        if not np.isfinite(self._lambda_Z):
            return 1.0
        return contraction_factor(self.k_I / self._lambda_Z, *self._lam)


class ConcurrentLearningEstimator(NormalizedGradientEstimator):
    """Concurrent-learning estimate of θ in ``x+ = f0(x, u) + z(x, u) θ`` (eqs. 34–42).

    Parameters
    ----------
    plant : Plant, optional
        Supplies ``f0``, ``z``, θ0 (``theta_nominal``) and Θ (``theta_box``). Optional when
        ``regressor`` is given.
    mu : float
        Filter coefficient μ of (34)–(36), in (0, 1); the paper uses 0.2.
    k_I : float
        Adaptation gain, in (0, 2) (the range where ``I − k_I Z/λ_Z`` contracts).
    capacity : int
        History-stack size q.
    selection : {"min_eig", "rank"}
        Stack rule: Chowdhary's λ_min-maximizing selection, or Remark 9's "record
        everything until rank p, then freeze". See :mod:`lbnmpc.estimator.history`.
    lambda_rule : {"scale_invariant", "paper"}
        ``λ_Z = eps + λ_max(Z)`` (default) or the paper's ``λ_Z = 1 + λ_max(Z)``.
    eps : float
        The small positive offset of the scale-invariant rule. It only matters when
        ``λ_max(Z)`` is comparable to it: keep it well below the stack's ``λ_max`` (about
        0.09 for the manipulator at Ts = 0.01 with joint speeds ~1 rad/s). It also sets how
        small a current ``z_f`` still gets a full normalized step, which matters for the
        stack-less gradient estimator on noisy data.
    theta0 : array_like, optional
        Initial estimate; defaults to ``plant.theta_nominal`` (zeros without a plant).
    project : bool or Box or (lb, ub)
        Clip θ̂ onto a box after every update: True uses ``plant.theta_box`` (if any).
    regressor, f0 : callable, optional
        User model ``regressor(x, u) -> (nx, ntheta)`` and ``f0(x, u) -> (nx,)`` (numpy):
        the basis-function / neural-network reading of eq. (32), ``w ≈ z(x, u) θ``. Each
        overrides the plant's; without a plant, a missing ``f0`` means ``f0 = 0``.
    ntheta, nx, nu : int, optional
        Dimensions, needed only without a plant (``ntheta`` may come from ``theta0``, ``nu``
        from the first input).
    novelty : float
        Minimum relative change of ``z_f`` for a point to enter the stack.
    refresh_tol : float or None
        Automatic forgetting for a changing θ: when the relative prediction residual
        ``||β − z_f θ̂|| / ||β||`` exceeds this for ``refresh_patience`` consecutive samples,
        the stack is emptied (:meth:`reset_stack`). None (default) disables it. Choose it
        above the noise-to-signal ratio of β.
    refresh_patience : int
        Consecutive violations needed to refresh.
    holdoff : int or None
        Samples after a stack reset during which no point is recorded, so that data mixing
        the old and the new θ (their mismatch decays like μ^j through the filters) stay
        out. Default: the smallest h with ``μ^h ≤ 1e-10``.
    filter_init : {"matched", "zero"}
        See :class:`~lbnmpc.estimator.filters.RegressionFilter`.
    keep_history : bool
        Record θ̂ after every call in :attr:`history`.

    Notes
    -----
    The timing of :meth:`update` is that of :class:`~lbnmpc.estimator._base.EstimatorBase`:
    ``update(x(0))`` first, then ``update(x(k), u(k−1))``.

    Cost: for a Plant, one CasADi buffer call evaluates f0, z, the filters, β,
    ``z_f'z_f``, ``z_f'β``, the novelty data and (p ≤ 2) the update (42) with closed-form
    eigenvalues and the projection (:class:`~lbnmpc.estimator.fused.FusedRegression`);
    numpy work is left only for stack decisions. The stack sums are kept incrementally,
    and the batched λ_min of the candidate replacements is evaluated only for a novel point
    that passes an exact eigenvector screen. User callables take the (slower) numpy path.
    The cost of one update, both paths, is measured by ``benchmarks/bench_estimator.py``
    (timings are machine-specific, so they live there and in its results, not here).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.estimator import ConcurrentLearningEstimator
    >>> from lbnmpc.plants import pendulum
    >>> p = pendulum()
    >>> est = ConcurrentLearningEstimator(p)
    >>> x = np.array([0.3, 0.0])
    >>> _ = est.update(x)                          # the first call: x(0) only
    >>> for k in range(200):
    ...     u = np.array([np.sin(0.3 * k)])
    ...     x = p.step(x, u, p.theta_true)
    ...     _ = est.update(x, u)
    >>> bool(np.allclose(est.theta_hat, p.theta_true, atol=1e-3))
    True
    """

    def __init__(self, plant=None, mu: float = 0.2, k_I: float = 1.0, capacity: int = 20,
                 selection: Selection = "min_eig", lambda_rule: LambdaRule = "scale_invariant",
                 eps: float = 1e-9, theta0: ArrayLike | None = None,
                 project: bool | Box | tuple = True, regressor: Callable | None = None,
                 f0: Callable | None = None, ntheta: int | None = None,
                 nx: int | None = None, *, nu: int | None = None, novelty: float = 0.05,
                 refresh_tol: float | None = None, refresh_patience: int = 5,
                 holdoff: int | None = None, filter_init: FilterInit = "matched",
                 keep_history: bool = True) -> None:
        self._init_gain(k_I, lambda_rule, eps)
        mu_v = check_open_interval(mu, "mu", 0.0, 1.0)
        if refresh_tol is not None:
            refresh_tol = positive(refresh_tol, "refresh_tol")
        if isinstance(refresh_patience, bool) or not isinstance(
                refresh_patience, int | np.integer) or refresh_patience < 1:
            raise ValueError(f"refresh_patience must be an integer >= 1, "
                             f"got {refresh_patience!r}")
        if holdoff is None:
            holdoff = int(np.ceil(np.log(1e-10) / np.log(mu_v)))
        elif isinstance(holdoff, bool) or not isinstance(holdoff, int | np.integer) \
                or holdoff < 0:
            raise ValueError(f"holdoff must be None or an integer >= 0, got {holdoff!r}")
        self.refresh_tol, self.refresh_patience = refresh_tol, int(refresh_patience)
        self.holdoff = int(holdoff)
        # Dimensions are known only after the base class has read the plant/regressor, but
        # the stack settings must be validated first so that a bad one fails early.
        self.capacity, self.selection, self.novelty = check_stack_settings(
            capacity, selection, novelty)
        super().__init__(plant, mu=mu, theta0=theta0, project=project, regressor=regressor,
                         f0=f0, ntheta=ntheta, nx=nx, nu=nu, filter_init=filter_init,
                         keep_history=keep_history)

    def _reset_learner(self) -> None:
        super()._reset_learner()
        self.stack = HistoryStack(self.nx, self.ntheta, self.capacity, self.selection,
                                  self.novelty)
        # _reg.reset() zeroed the fused step's stack sums: in sync with the empty stack.
        self._synced = self.stack.version
        self._hold = 0
        self._n_bad = 0
        self.n_refreshes = 0

    def reset_stack(self) -> None:
        """Forget the recorded data (keep θ̂ and the filters), e.g. after θ changed.

        The next ``holdoff`` samples are not recorded (their filtered data still mix in
        the old θ). Without new excitation afterwards the estimator is a plain gradient
        estimator until the stack refills.
        """
        self.stack.clear()
        self._hold = self.holdoff
        self._n_bad = 0

    @property
    def stack_rank(self) -> int:
        """Numerical rank of ``Σ z_f(t_i)' z_f(t_i)``; p means finite excitation happened."""
        return self.stack.rank

    @property
    def stack_min_eig(self) -> float:
        """``λ_min(Σ z_f(t_i)' z_f(t_i))`` — Theorem 2 needs it > 0."""
        return self.stack.lambda_min

    @property
    def stack_size(self) -> int:
        """Number of samples in the history stack."""
        return self.stack.size

    @property
    def asymptotic_contraction(self) -> float:
        """``1 − k_I λ_min(S)/λ_Z(S)`` with the stack alone (the rate once z_f → 0)."""
        S = self.stack
        if S.size == 0:
            return 1.0
        return contraction_factor(self.k_I / (self._offset + S.lambda_max), S.lambda_min,
                                  S.lambda_max)

    def _watch(self, zf, beta, G) -> bool:
        """Change detection for :attr:`refresh_tol`.

        A sample votes for a refresh when θ̂ fits it much worse than it fits the stack:
        ``r_c = ||β − z_f θ̂||/||β|| > refresh_tol`` and ``r_c > 10 r_s`` with ``r_s`` the
        stack's relative fit error. Comparing with the stack (not with zero) keeps the
        detector quiet while θ̂ is still converging — then both fit badly. Samples whose
        regressor energy is below 1 % of the stack's average carry too little signal to
        judge (β is then mostly noise) and are skipped. A voting sample is not recorded
        in the stack (returns True), so a suspected change cannot contaminate the stack
        before it is confirmed by ``refresh_patience`` votes in a row.
        """
        S = self.stack
        if S.size == 0 or S.rank < self.ntheta:
            self._n_bad = 0
            return False
        if float(G.trace()) < 0.01 * float(S.S.trace()) / S.size:
            return False
        res = beta - zf @ self._theta
        bb = float(beta @ beta)
        r_c = float(np.sqrt(float(res @ res) / bb)) if bb > 0 else 0.0
        if r_c > self.refresh_tol and r_c > 10.0 * S.relative_fit_error(self._theta):
            self._n_bad += 1
            if self._n_bad >= self.refresh_patience:
                self.reset_stack()
                self.n_refreshes += 1
            return True
        self._n_bad = 0
        return False

    def _learn(self, zf, beta, G, g, d2, zz) -> NDArray[np.float64]:
        suspicious = self.refresh_tol is not None and self._watch(zf, beta, G)
        if self._hold > 0:
            self._hold -= 1
        elif not suspicious and self.stack.consider(zf, beta, G, g, self.k, d2=d2, zz=zz,
                                                    vGv=self._reg.novelty_screen()):
            self._reg.set_zlast(zf)
            self._reg.set_screen(self.stack.screen_vector)
        S = self.stack
        if self._reg.has_step and S.version == self._synced:
            return self._fused_result()  # the stack the fused step used is still current
        theta = self._project(self._step(G + S.S, g + S.b))
        if self._reg.has_step:
            self._reg.set_stack(S.S, S.b)
            self._synced = S.version
        return theta
