"""Model evaluation and the filtered regression of the paper's eqs. (34)–(38).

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

from collections.abc import Callable
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

FilterInit = Literal["matched", "zero"]


def _finite(a: NDArray[np.float64]) -> bool:
    # One reduction instead of isfinite().all(): a sum of finite numbers is finite unless it
    # overflows, and that rare case falls through to the exact check.
    s = float(a.sum())
    if s == s and s not in (np.inf, -np.inf):
        return True
    return bool(np.isfinite(a).all())


class ModelEvaluator:
    """Evaluate ``(f0(x, u), z(x, u))`` numerically, as fast as Python allows.

    For a :class:`~lbnmpc.Plant` both are compiled into ONE dense CasADi Function of the
    stacked argument ``[x; u]`` and called through CasADi's buffer interface, which skips
    the DM conversions (a plain ``Function.__call__`` costs ~30 µs, the buffer call < 1 µs).
    User callables (a basis-function / neural-network regressor, the paper's eq. 32 reading)
    are called as they are and their outputs checked.

    Parameters
    ----------
    nx, ntheta : int
        State and parameter dimensions; outputs are checked against them.
    nu : int or None
        Input dimension; ``None`` means "learn it from the first input".
    plant : Plant, optional
        Source of the CasADi ``f0`` and ``z`` when the callables are not given.
    regressor : callable, optional
        ``regressor(x, u) -> (nx, ntheta)`` array; overrides the plant's ``z``.
    f0 : callable, optional
        ``f0(x, u) -> (nx,)`` array; overrides the plant's ``f0``. Without a plant and
        without ``f0`` the known part is zero: ``x+ = z(x, u) θ``.
    """

    def __init__(self, nx: int, ntheta: int, nu: int | None, *, plant=None,
                 regressor: Callable | None = None, f0: Callable | None = None) -> None:
        self.nx, self.ntheta, self.nu = int(nx), int(ntheta), nu
        self._user_z = regressor
        self._user_f0 = f0
        self._fn: ca.Function | None = None
        self._plant_f0 = None
        if plant is not None and (regressor is None or f0 is None):
            xs = ca.SX.sym("x", plant.nx)
            us = ca.SX.sym("u", plant.nu)
            outs = []
            if f0 is None:
                outs.append(plant.f0(xs, us))
            if regressor is None:
                outs.append(ca.vec(plant.z(xs, us)))  # column-major, undone in __call__
            self._fn = ca.Function("f0_and_z", [ca.vertcat(xs, us)],
                                   [ca.densify(ca.vertcat(*outs))])
        self._setup_buffer()

    def _setup_buffer(self) -> None:
        self._buf = None
        if self._fn is None:
            return
        self._arg = np.zeros(self._fn.size1_in(0))
        self._res = np.zeros(self._fn.size1_out(0))
        try:
            buf, call = self._fn.buffer()
            buf.set_arg(0, memoryview(self._arg))
            buf.set_res(0, memoryview(self._res))
        except (AttributeError, RuntimeError, NotImplementedError):  # pragma: no cover
            return  # older CasADi: fall back to the ordinary (slower) call
        self._buf, self._call = buf, call

    def clone(self) -> ModelEvaluator:
        """A copy with its own buffers (buffers hold raw pointers and cannot be shared)."""
        new = object.__new__(ModelEvaluator)
        new.__dict__.update(self.__dict__)
        new._setup_buffer()
        return new

    def __deepcopy__(self, memo) -> ModelEvaluator:
        return self.clone()

    def __getstate__(self):
        raise TypeError("ModelEvaluator holds CasADi buffers; use estimator.copy() instead")

    def __call__(self, x: NDArray[np.float64], u: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f0, z)`` at ``(x, u)``; raises ValueError on a wrong shape or non-finite value.

        The returned arrays may be views into an internal buffer that the next call
        overwrites: copy them to keep them.
        """
        nx, p = self.nx, self.ntheta
        out = None
        if self._fn is not None:
            if self._buf is not None:
                self._arg[:nx] = x
                self._arg[nx:] = u
                self._call()
                out = self._res
            else:  # pragma: no cover
                out = np.asarray(self._fn(np.concatenate([x, u]))).ravel()
        off = 0
        if out is not None and self._user_f0 is None and self._user_z is None:
            # Fast path: views into the result buffer, valid until the next call (the
            # filters consume them at once); a single reduction checks finiteness.
            if not _finite(out):
                raise ValueError(f"the model is not finite at x={x}, u={u}")
            return out[:nx], out[nx:].reshape(p, nx).T
        if self._user_f0 is None and out is not None:
            f0 = out[:nx].copy()
            off = nx
        elif self._user_f0 is None:
            f0 = np.zeros(nx)
        else:
            f0 = np.asarray(self._user_f0(x, u), dtype=float)
            if f0.shape != (nx,):
                if f0.size == nx and f0.ndim == 2 and 1 in f0.shape:
                    f0 = f0.reshape(nx)
                else:
                    raise ValueError(f"f0(x, u) must return shape ({nx},), got {f0.shape}")
        if self._user_z is None:
            # CasADi's vec() is column-major: reshape to (p, nx) and transpose back.
            z = out[off:off + nx * p].reshape(p, nx).T.copy()
        else:
            z = np.asarray(self._user_z(x, u), dtype=float)
            if z.shape != (nx, p):
                if p == 1 and z.shape == (nx,):
                    z = z.reshape(nx, 1)
                else:
                    raise ValueError(f"regressor(x, u) must return shape ({nx}, {p}) "
                                     f"(nx, ntheta), got {z.shape}")
        if not (_finite(f0) and _finite(z)):
            raise ValueError(f"the model is not finite at x={x}, u={u}: f0={f0}, z={z}")
        return f0, z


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
        """Take the first measurement ``x(0)``: ``x_f(1) = x(0)`` (from ``x_f(0) = 0``)."""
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
        mu = self.mu
        zf = z_prev - mu * self.zf
        ff = f0_prev - mu * self.ff
        xf = x - mu * self.xf
        return xf, zf, ff, xf - ff

    def commit(self, xf, zf, ff, beta) -> None:
        """Store what :meth:`propose` returned."""
        self.xf, self.zf, self.ff, self.beta = xf, zf, ff, beta
        self.k += 1

    def residual(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y(k) = β(k) − z_f(k) θ`` (eq. 38): decays like ``(−μ)^k`` for the true θ."""
        return self.beta - self.zf @ theta
