"""What every estimator shares: the model source, the filters (34)–(36), validation,
projection onto Θ, the θ̂ history, and the ``update(x, u)`` timing convention."""

from __future__ import annotations

import copy as _copy
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector
from .._validate import finite_array as _finite
from ..sets import Box
from .evaluator import ModelEvaluator
from .filters import FilterInit, NumpyRegression, RegressionFilter
from .fused import FusedRegression


def check_open_interval(value: Any, name: str, lo: float, hi: float) -> float:
    """A float strictly inside ``(lo, hi)``; ValueError naming ``name`` otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number, got {value!r}") from exc
    if not (np.isfinite(v) and lo < v < hi):
        raise ValueError(f"{name} must lie in the open interval ({lo:g}, {hi:g}), "
                         f"got {value!r}")
    return v


def _as_box(value: Any, p: int) -> Box:
    if isinstance(value, Box):
        box = value
    else:
        try:
            lb, ub = value
        except (TypeError, ValueError) as exc:
            raise TypeError("project must be True, False, a Box or a (lower, upper) pair, "
                            f"got {value!r}") from exc
        box = Box(np.asarray(lb, float), np.asarray(ub, float))
    if box.lb.shape[0] != p:
        raise ValueError(f"project box must have dimension ntheta={p}, got {box.lb.shape[0]}")
    return box


class EstimatorBase:
    """Common machinery; subclasses implement :meth:`_learn`.

    Parameters
    ----------
    plant, mu, theta0, project, regressor, f0, ntheta, nx, nu, filter_init, keep_history
        As in :class:`~lbnmpc.estimator.ConcurrentLearningEstimator`.

    Notes
    -----
    Timing convention of :meth:`update`: call ``est.update(x(0))`` once with the first
    measurement, then once per sample ``est.update(x(k), u(k−1))`` with the newly
    measured state and the input that was held over the interval that ended with that
    measurement (the one applied at the previous call). The estimator keeps ``x(k−1)``
    itself and evaluates ``f0`` and ``z`` at ``(x(k−1), u(k−1))``. A closed loop
    therefore reads::

        est.update(x)
        for k in range(N):
            u = controller(x, est.theta_hat)
            x = plant.simulate_step(x, u)
            est.update(x, u)

    The θ̂ returned by ``update(x(k), u(k−1))`` uses every measurement up to ``x(k)``; it
    is the one to use when computing ``u(k)``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.estimator import EstimatorBase, RLSEstimator
    >>> est = RLSEstimator(regressor=lambda x, u: np.array([[u[0]]]), nx=1, nu=1,
    ...                    theta0=[0.0], project=False)
    >>> isinstance(est, EstimatorBase)
    True
    >>> _ = est.update(np.array([0.0]))
    >>> for _ in range(40):
    ...     _ = est.update(np.array([2.0]), np.array([1.0]))
    >>> round(float(est.theta_hat[0]), 3), est.history.shape
    (2.0, (41, 1))
    >>> est.reset()
    >>> est.theta_hat.tolist()
    [0.0]
    """

    #: set by subclasses that cannot report a contraction bound
    _has_contraction = True

    def __init__(self, plant=None, *, mu: float = 0.2, theta0: ArrayLike | None = None,
                 project: bool | Box | tuple = True, regressor: Callable | None = None,
                 f0: Callable | None = None, ntheta: int | None = None,
                 nx: int | None = None, nu: int | None = None,
                 filter_init: FilterInit = "matched", keep_history: bool = True) -> None:
        from ..plant import Plant  # local: the estimator must import without CasADi plants

        if plant is not None and not isinstance(plant, Plant):
            raise TypeError(f"plant must be an lbnmpc.Plant or None, got {type(plant).__name__}")
        if regressor is not None and not callable(regressor):
            raise TypeError("regressor must be a callable regressor(x, u) -> (nx, ntheta)")
        if f0 is not None and not callable(f0):
            raise TypeError("f0 must be a callable f0(x, u) -> (nx,)")
        if plant is None and regressor is None:
            raise ValueError("give a plant, or a regressor(x, u) callable (with ntheta or "
                             "theta0, and nx)")
        self.mu = check_open_interval(mu, "mu", 0.0, 1.0)

        # Dimensions: the plant's, unless a user regressor defines its own parameters.
        if regressor is None:
            p = plant.ntheta
            if ntheta is not None and int(ntheta) != p:
                raise ValueError(f"ntheta={ntheta} contradicts plant.ntheta={p}")
        elif ntheta is not None:
            p = int(ntheta)
        elif theta0 is not None:
            p = as_vector(theta0, "theta0").shape[0]
        elif plant is not None:
            p = plant.ntheta  # a user regressor replacing the plant's z, same parameters
        else:
            raise ValueError("with a user regressor give ntheta (or theta0) so the "
                             "regressor's shape (nx, ntheta) can be checked")
        if p < 1:
            raise ValueError(f"ntheta must be >= 1 (nothing to estimate), got {p}")
        if plant is not None:
            if nx is not None and int(nx) != plant.nx:
                raise ValueError(f"nx={nx} contradicts plant.nx={plant.nx}")
            if nu is not None and int(nu) != plant.nu:
                raise ValueError(f"nu={nu} contradicts plant.nu={plant.nu}")
            nx, nu = plant.nx, plant.nu
        if nx is None:
            raise ValueError("with a user regressor and no plant give nx (the state dimension)")
        nx = int(nx)
        if nx < 1:
            raise ValueError(f"nx must be >= 1, got {nx}")
        self.nx, self.ntheta, self.nu = nx, p, None if nu is None else int(nu)
        same_theta = plant is not None and plant.ntheta == p

        if theta0 is None:
            theta0 = plant.theta_nominal if same_theta else np.zeros(p)
        self.theta0 = as_vector(theta0, "theta0", p).copy()
        self.theta0.setflags(write=False)

        self.box: Box | None
        if project is True:
            self.box = plant.theta_box if same_theta else None
        elif project is False or project is None:
            self.box = None
        else:
            self.box = _as_box(project, p)
        if self.box is not None and not self.box.contains(self.theta0, tol=1e-12):
            raise ValueError(f"theta0 {self.theta0} lies outside the projection box "
                             f"[{self.box.lb}, {self.box.ub}]")
        self._lb = None if self.box is None else np.asarray(self.box.lb, float)
        self._ub = None if self.box is None else np.asarray(self.box.ub, float)

        self.plant = plant
        if plant is not None and regressor is None and f0 is None:
            self._reg = FusedRegression(plant, self.mu, filter_init)
        else:
            self._reg = NumpyRegression(
                ModelEvaluator(nx, p, self.nu, plant=plant, regressor=regressor, f0=f0),
                RegressionFilter(nx, p, self.mu, filter_init))
        self.filter_init = filter_init
        self.keep_history = bool(keep_history)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the freshly constructed state: θ̂ = θ0, filters and data forgotten."""
        self._theta = self.theta0.copy()
        self._reg.reset()
        self._started = False
        self._hist: list[NDArray[np.float64]] = [self._theta.copy()]
        self._reset_learner()

    def _reset_learner(self) -> None:
        """Subclass hook: forget the estimator-specific state."""

    def copy(self):
        """An independent deep copy (own filters, stack, history and CasADi buffers).

        The plant and user callables are shared, not copied: they are immutable inputs.

        Returns
        -------
        EstimatorBase
            The copy, of the same class.
        """
        return _copy.deepcopy(self)

    def __deepcopy__(self, memo):
        new = object.__new__(type(self))
        memo[id(self)] = new
        for key, val in self.__dict__.items():
            if key == "plant":
                new.__dict__[key] = val
            elif key == "_reg":
                new.__dict__[key] = val.clone()
            else:
                new.__dict__[key] = _copy.deepcopy(val, memo)
        return new

    @property
    def theta_hat(self) -> NDArray[np.float64]:
        """The current estimate θ̂ (a copy)."""
        return self._theta.copy()

    @property
    def history(self) -> NDArray[np.float64]:
        """θ̂ per sample, shape ``(k + 1, ntheta)``: row j is θ̂ after ``x(j)`` was processed.

        Row 0 is θ0 (also before the first call); with ``keep_history=False`` only row 0.
        """
        return np.array(self._hist)

    @property
    def k(self) -> int:
        """Index of the latest sample (−1 before the first call)."""
        return self._reg.k

    @property
    def z_f(self) -> NDArray[np.float64]:
        """The latest filtered regressor ``z_f(k)`` (eq. 35)."""
        return self._reg.zf.copy()

    @property
    def beta(self) -> NDArray[np.float64]:
        """The latest ``β(k) = x_f(k+1) − f_f(k)`` (≈ ``z_f(k) θ``)."""
        return self._reg.beta.copy()

    def prediction_residual(self, theta: ArrayLike | None = None) -> NDArray[np.float64]:
        """``β(k) − z_f(k) θ`` at θ (default θ̂): the filtered one-step prediction error.

        Parameters
        ----------
        theta : array_like, optional
            The parameters to test (default θ̂).

        Returns
        -------
        ndarray
            The residual, shape ``(nx,)``.
        """
        th = self._theta if theta is None else as_vector(theta, "theta", self.ntheta)
        return self._reg.beta - self._reg.zf @ th

    @property
    def contraction_bound(self) -> float:
        """Upper bound of ``||θ̃(k+1)|| / ||θ̃(k)||`` for the latest update (NaN if none)."""
        return float("nan")

    # ------------------------------------------------------------------ update
    def _check_x(self, x: ArrayLike, first: bool) -> NDArray[np.float64]:
        # Fast path for the common case. The fused CasADi step checks finiteness of x and u
        # in its single reduction (and names the culprit), so it needs no check here.
        if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (self.nx,):
            if self._reg.fused and not first:
                return x
            if _finite(x):
                return x.copy()
        return as_vector(x, "x", self.nx)

    def _check_u(self, u: ArrayLike | None, first: bool) -> NDArray[np.float64] | None:
        if u is None:
            if first:
                return None
            raise ValueError("u is required after the first call: pass the input u(k-1) "
                             "held since the previous measurement")
        if type(u) is np.ndarray and u.dtype == np.float64 and u.ndim == 1 \
                and (self.nu is None or u.shape[0] == self.nu):
            if self._reg.fused and not first:
                return u
            if _finite(u):
                return u.copy()
        return as_vector(u, "u", self.nu)

    def update(self, x: ArrayLike, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Take the measurement ``x(k)`` and the input ``u(k−1)``; return the new θ̂.

        Parameters
        ----------
        x : array_like (nx,)
            The newly measured state ``x(k)``.
        u : array_like (nu,) or None
            The input held from sample ``k−1`` to ``k``. Ignored (may be None) on the
            first call, which only initializes the filters with ``x(0)``.

        Returns
        -------
        ndarray (ntheta,)
            θ̂ after this sample.

        Raises
        ------
        ValueError
            On a wrong shape or a non-finite ``x``/``u``, or a regressor/f0 returning a wrong
            shape or non-finite values. Everything is validated before any state changes,
            so a rejected call leaves the estimator exactly as it was.
        """
        first = not self._started
        x = self._check_x(x, first)
        u = self._check_u(u, first)
        if first:
            if u is not None and self.nu is None:
                self.nu = u.shape[0]
            self._reg.start(x)
            self._started = True
            return self._theta.copy()  # x(0) alone carries no information: θ̂ = θ0
        # pure; raises on bad data. With θ̂ given, the fused path also computes update (42).
        zf, beta, G, g, d2, zz = self._reg.propose(x, u, self._theta)
        # ---- nothing below may raise: the state is mutated from here on
        if self.nu is None:
            self.nu = u.shape[0]
        self._reg.commit()
        theta = self._learn(zf, beta, G, g, d2, zz)
        # θ is a fresh array (never mutated in place), so history may keep it as is.
        self._theta = theta
        if self.keep_history:
            self._hist.append(theta)
        return theta.copy()

    def _project(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip onto the box Θ (a Euclidean projection, hence non-expansive towards any
        θ in the box: it never increases ||θ̂ − θ||)."""
        if self._lb is None:
            return theta
        return np.minimum(np.maximum(theta, self._lb), self._ub)

    def _learn(self, zf: NDArray[np.float64], beta: NDArray[np.float64],
               G: NDArray[np.float64], g: NDArray[np.float64], d2: float | None,
               zz: float | None) -> NDArray[np.float64]:  # pragma: no cover - abstract
        """The estimator's step from the pair ``(z_f, β)`` with ``G = z_f'z_f``,
        ``g = z_f'β`` and the novelty data ``d2 = ||z_f − z_last||²``, ``zz = ||z_f||²``
        (None when not precomputed). The arrays may be views into scratch buffers. Returns
        the new θ̂, already projected (:meth:`_project`), as a fresh array."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(ntheta={self.ntheta}, nx={self.nx}, mu={self.mu}, "
                f"k={self.k}, theta_hat={np.array2string(self._theta, precision=4)})")


def steps_to_relative_error(history: ArrayLike, theta_true: ArrayLike, tol: float = 0.01,
                            reference: ArrayLike | None = None) -> int | None:
    """First sample k after which ``||θ̂ − θ|| ≤ tol · ||θ_ref − θ||`` holds for good.

    With an estimator's :attr:`~EstimatorBase.history`, row k is θ̂ after ``x(k)``, so
    the result counts samples (Ts each) since the first measurement.

    ``reference`` defaults to the first row of ``history`` (θ0). Returns None if the
    history never settles below the tolerance.

    Parameters
    ----------
    history : array_like
        Estimates θ̂(k) as rows.
    theta_true : array_like
        The true θ.
    tol : float, optional
        The relative error to reach.
    reference : array_like, optional
        ``θ_ref``, the start of the error scale (default ``history[0]``).

    Returns
    -------
    int or None
        The first such k, or None if the error never stays below.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.estimator import steps_to_relative_error
    >>> history = np.array([[0.0], [0.5], [0.9], [0.995], [0.999]])
    >>> steps_to_relative_error(history, [1.0], tol=0.01)
    3
    """
    h = np.asarray(history, float)
    th = np.asarray(theta_true, float)
    ref = h[0] if reference is None else np.asarray(reference, float)
    e = np.linalg.norm(h - th, axis=1)
    bad = np.flatnonzero(e > tol * np.linalg.norm(ref - th))
    if bad.size == 0:
        return 0
    k = int(bad[-1]) + 1
    return None if k >= h.shape[0] else k
