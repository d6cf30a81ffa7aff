"""The filtered regression of the paper's eqs. (34)–(38) (the model's numeric evaluation is
:mod:`lbnmpc.estimator.evaluator`, the compiled fused form :mod:`lbnmpc.estimator.fused`).

The plant is ``x(k+1) = f0(x(k), u(k)) + z(x(k), u(k)) θ`` (eq. 33). The state successor
is not available when ``z(k)`` is, so the paper filters all three signals with the same
stable first-order filter and regresses on the filtered quantities instead:

* (34) ``x_f(k+1) = −μ x_f(k) + x(k)``
* (35) ``z_f(k+1) = −μ z_f(k) + z(k)``
* (36) ``f_f(k+1) = −μ f_f(k) + f0(k)``

With ``β(k) = x_f(k+1) − f_f(k)`` the residual ``y(k) = β(k) − z_f(k) θ`` obeys
``y(k+1) = −μ y(k)`` (eqs. 37–38) exactly, for *any* filter initialization. Index timing:
``β(k)`` uses the state ``x(k)`` while ``z_f(k)`` and ``f_f(k)`` use the model only up to
``(x(k−1), u(k−1))``, so the pair ``(z_f(k), β(k))`` is complete as soon as ``x(k)`` is
measured — no future input is needed. This is what makes the estimator causal.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .._validate import finite_array as _finite  # shared with estimator._base
from .evaluator import ModelEvaluator

FilterInit = Literal["matched", "zero"]


def filter_step(mu: float, x, xf, zf, ff, z_prev, f0_prev):
    """One step of the filters (34)–(36) and ``β = x_f(k+1) − f_f(k)``.

    The single definition of the filter: plain arithmetic, so it serves numpy arrays
    (:class:`RegressionFilter`) and CasADi symbols (the graph of
    :class:`~lbnmpc.estimator.fused.FusedRegression`) alike.

    Parameters
    ----------
    mu : float
        Filter coefficient μ.
    x : array (nx,)
        The new measurement ``x(k)``.
    xf, zf, ff : arrays
        ``x_f(k)``, ``z_f(k−1)``, ``f_f(k−1)``.
    z_prev, f0_prev : arrays
        ``z`` and ``f0`` at ``(x(k−1), u(k−1))``.

    Returns
    -------
    xf, zf, ff, beta
        ``x_f(k+1)``, ``z_f(k)``, ``f_f(k)`` and ``β(k)``.
    """
    zf_n = z_prev - mu * zf
    ff_n = f0_prev - mu * ff
    xf_n = x - mu * xf
    return xf_n, zf_n, ff_n, xf_n - ff_n


def normalized_update(theta, Z, r, k_I, lam_Z):
    """The normalized update ``θ̂ − (k_I/λ_Z)(Z θ̂ − r)`` of eq. (42), unprojected.

    One definition for the numpy step
    (:class:`~lbnmpc.estimator.NormalizedGradientEstimator`) and the fused CasADi step
    (:class:`~lbnmpc.estimator.fused.FusedRegression`); ``r = z_f'β + Σ_i z_f(t_i)'β(t_i)``.
    """
    return theta - (k_I / lam_Z) * (Z @ theta - r)


class RegressionFilter:
    """The filters (34)–(36) and ``β = x_f+ − f_f`` (below eq. 41).

    Parameters
    ----------
    nx, ntheta : int
        Dimensions.
    mu : float
        Filter coefficient ``μ`` in (0, 1) (the paper's ``μ_f``; 0.2 in its Section 4).
    init : {"matched", "zero"}
        "zero": all filters start at 0 (the paper's implicit choice); then the first
        residual is ``y(0) = x(0)`` and ``β(k) − z_f(k) θ = (−μ)^k x(0)``.
        "matched" (default): ``f_f(0) = x(0)``, which makes ``y(0) = 0`` and therefore,
        by (38), ``β(k) = z_f(k) θ`` *exactly* for every k on noise-free data — the filter
        transient is removed rather than waited out.

    Notes
    -----
    Call :meth:`start` with ``x(0)``, then :meth:`propose` / :meth:`commit` once per
    sample with ``x(k)`` and the model evaluated at ``(x(k−1), u(k−1))``. ``propose`` is
    pure so that a caller can validate everything before mutating any state.
    """

    def __init__(self, nx: int, ntheta: int, mu: float, init: FilterInit = "matched") -> None:
        if init not in ("matched", "zero"):
            raise ValueError(f"filter_init must be 'matched' or 'zero', got {init!r}")
        self.nx, self.ntheta, self.mu, self.init = nx, ntheta, float(mu), init
        self.reset()

    def reset(self) -> None:
        """Forget everything; the next sample must go to :meth:`start`."""
        self.xf = np.zeros(self.nx)  # x_f(k+1) after the latest sample k
        self.zf = np.zeros((self.nx, self.ntheta))  # z_f(k)
        self.ff = np.zeros(self.nx)  # f_f(k)
        self.beta = np.zeros(self.nx)  # β(k)
        self.k = -1  # index of the latest sample; -1 before start

    def start(self, x0: NDArray[np.float64]) -> None:
        """Take the first measurement ``x(0)``: ``x_f(1) = x(0)`` (from ``x_f(0) = 0``).

        Parameters
        ----------
        x0 : ndarray, shape (nx,)
        """
        self.xf = x0.copy()
        self.zf = np.zeros((self.nx, self.ntheta))
        self.ff = x0.copy() if self.init == "matched" else np.zeros(self.nx)
        self.beta = self.xf - self.ff
        self.k = 0

    def propose(self, x: NDArray[np.float64], f0_prev: NDArray[np.float64],
                z_prev: NDArray[np.float64]):
        """The filter states after sample ``x(k)``, without storing them.

        Parameters
        ----------
        x : ndarray (nx,)
            The new measurement ``x(k)``.
        f0_prev, z_prev : ndarray
            ``f0`` and ``z`` at ``(x(k−1), u(k−1))``.

        Returns
        -------
        xf, zf, ff, beta
            ``x_f(k+1)``, ``z_f(k)``, ``f_f(k)`` and ``β(k) = x_f(k+1) − f_f(k)``.
        """
        return filter_step(self.mu, x, self.xf, self.zf, self.ff, z_prev, f0_prev)

    def commit(self, xf, zf, ff, beta) -> None:
        """Store what :meth:`propose` returned.

        Parameters
        ----------
        xf, zf, ff, beta : ndarray
            ``x_f(k+1)``, ``z_f(k)``, ``f_f(k)``, ``β(k)``.
        """
        self.xf, self.zf, self.ff, self.beta = xf, zf, ff, beta
        self.k += 1


class NumpyRegression:
    """Model evaluation + filters for user callables (and as the reference implementation).

    Same interface as :class:`~lbnmpc.estimator.fused.FusedRegression`: :meth:`start`, a
    pure :meth:`propose` returning ``(z_f, β, G = z_f'z_f, g = z_f'β, d2, zz)`` (``d2``,
    ``zz`` — novelty data — are None here: the stack computes them), and :meth:`commit`.

    Parameters
    ----------
    evaluator : ModelEvaluator
        Evaluates ``f0`` and ``z``.
    filt : RegressionFilter
        The filters.
    """

    fused = False
    has_step = False

    def __init__(self, evaluator: ModelEvaluator, filt: RegressionFilter) -> None:
        self._eval, self._filt = evaluator, filt
        self._x_prev: NDArray[np.float64] | None = None
        self._pending = None

    def clone(self) -> NumpyRegression:
        """A copy with its own evaluator buffers and filter states.

        Returns
        -------
        NumpyRegression
        """
        import copy

        new = object.__new__(NumpyRegression)
        new._eval = self._eval.clone()
        new._filt = copy.deepcopy(self._filt)
        new._x_prev = None if self._x_prev is None else self._x_prev.copy()
        new._pending = None
        return new

    def __deepcopy__(self, memo) -> NumpyRegression:
        return self.clone()

    def reset(self) -> None:
        """Forget everything; the next sample must go to :meth:`start`."""
        self._filt.reset()
        self._x_prev = None

    def start(self, x0: NDArray[np.float64]) -> None:
        """Take the first measurement ``x(0)`` (see :meth:`RegressionFilter.start`).

        Parameters
        ----------
        x0 : ndarray, shape (nx,)
        """
        self._filt.start(x0)
        self._x_prev = x0

    def propose(self, x: NDArray[np.float64], u: NDArray[np.float64], theta=None):
        """Evaluate the sample (pure).

        Parameters
        ----------
        x : ndarray, shape (nx,)
            The new measurement ``x(k)``.
        u : ndarray, shape (nu,)
            The input applied since ``x(k−1)``.
        theta : ndarray, optional
            Unused here (no fused update).

        Returns
        -------
        tuple
            ``(z_f, β, z_f'z_f, z_f'β, None, None)``.

        Raises
        ------
        ValueError
            When the filtered signals overflow.
        """
        f0p, zp = self._eval(self._x_prev, u)
        xf, zf, ff, beta = self._filt.propose(x, f0p, zp)
        chk = float(xf.sum()) + float(zf.sum()) + float(ff.sum())
        if not math.isfinite(chk) and not (_finite(xf) and _finite(zf) and _finite(ff)):
            raise ValueError("the filtered signals overflowed; check the scale of x and z")
        self._pending = (x, xf, zf, ff, beta)
        return zf, beta, zf.T @ zf, zf.T @ beta, None, None

    def commit(self) -> None:
        """Store what :meth:`propose` computed."""
        x, xf, zf, ff, beta = self._pending
        self._filt.commit(xf, zf, ff, beta)
        self._x_prev = x
        self._pending = None

    def set_zlast(self, zf) -> None:
        """Unused here (the stack computes the novelty itself).

        Parameters
        ----------
        zf : ndarray
        """

    def set_screen(self, v) -> None:
        """Unused here (the stack computes the screen itself).

        Parameters
        ----------
        v : ndarray
        """

    def set_gain(self, *args) -> None:
        """Unused here (no fused update).

        Parameters
        ----------
        *args
            :meth:`~lbnmpc.estimator.fused.FusedRegression.set_gain`'s, ignored.
        """

    def set_stack(self, S, b) -> None:
        """Unused here (no fused update).

        Parameters
        ----------
        S, b : ndarray
        """

    def novelty_screen(self) -> None:
        """Unused here (the stack computes the screen itself)."""

    @property
    def k(self) -> int:
        """Index of the latest sample (-1 before :meth:`start`)."""
        return self._filt.k

    @property
    def zf(self) -> NDArray[np.float64]:
        """``z_f(k)`` of the latest sample."""
        return self._filt.zf

    @property
    def beta(self) -> NDArray[np.float64]:
        """``β(k)`` of the latest sample."""
        return self._filt.beta

    @property
    def xf(self) -> NDArray[np.float64]:
        """``x_f(k+1)`` after the latest sample."""
        return self._filt.xf

    @property
    def ff(self) -> NDArray[np.float64]:
        """``f_f(k)`` of the latest sample."""
        return self._filt.ff

