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

import math
from collections.abc import Callable
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._validate import finite_array as _finite  # shared with estimator._base

FilterInit = Literal["matched", "zero"]


class ModelEvaluator:
    """Evaluate ``(f0(x, u), z(x, u))`` numerically, as fast as Python allows.

    For a :class:`~lbnmpc.Plant` both are compiled into ONE dense CasADi Function of the
    stacked argument ``[x; u]`` and called through CasADi's buffer interface, which skips
    the DM conversions that dominate a plain ``Function.__call__`` on arguments this small
    (``benchmarks/bench_estimator.py`` measures an update).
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


def filter_step(mu: float, x, xf, zf, ff, z_prev, f0_prev):
    """One step of the filters (34)–(36) and ``β = x_f(k+1) − f_f(k)``.

    The single definition of the filter: plain arithmetic, so it serves numpy arrays
    (:class:`RegressionFilter`) and CasADi symbols (the graph of
    :class:`FusedRegression`) alike.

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
    (:class:`FusedRegression`); ``r = z_f'β + Σ_i z_f(t_i)'β(t_i)``.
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
        return filter_step(self.mu, x, self.xf, self.zf, self.ff, z_prev, f0_prev)

    def commit(self, xf, zf, ff, beta) -> None:
        """Store what :meth:`propose` returned."""
        self.xf, self.zf, self.ff, self.beta = xf, zf, ff, beta
        self.k += 1


class NumpyRegression:
    """Model evaluation + filters for user callables (and as the reference implementation).

    Same interface as :class:`FusedRegression`: :meth:`start`, a pure :meth:`propose`
    returning ``(z_f, β, G = z_f'z_f, g = z_f'β, d2, zz)`` (``d2``, ``zz`` — novelty data —
    are None here: the stack computes them), and :meth:`commit`.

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
        """A copy with its own evaluator buffers and filter states."""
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
        """Take the first measurement ``x(0)`` (see :meth:`RegressionFilter.start`)."""
        self._filt.start(x0)
        self._x_prev = x0

    def propose(self, x: NDArray[np.float64], u: NDArray[np.float64], theta=None):
        """Evaluate the sample (pure): ``(z_f, β, z_f'z_f, z_f'β, None, None)``."""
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
        """Unused here (the stack computes the novelty itself)."""

    def set_screen(self, v) -> None:
        """Unused here (the stack computes the screen itself)."""

    def set_gain(self, *args) -> None:
        """Unused here (no fused update)."""

    def set_stack(self, S, b) -> None:
        """Unused here (no fused update)."""

    def novelty_screen(self) -> None:
        """Unused here (the stack computes the screen itself): None."""
        return None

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


class FusedRegression:
    """Model, filters (34)–(36), β, ``z_f'z_f``, ``z_f'β``, novelty data and — for p ≤ 2 —
    the normalized update (42) itself, in ONE CasADi call.

    For a :class:`~lbnmpc.Plant` everything a sample needs is a fixed arithmetic graph of
    ``(x(k), u(k−1))``, the filter state, the stack sums and θ̂, so it is compiled into a
    single Function called through CasADi's buffer interface, replacing ~30 small numpy
    operations, each with its own call overhead (``benchmarks/bench_estimator.py``
    measures the update). The filter state
    ``[x(k−1); x_f(k+1); vec z_f(k); f_f(k); β(k)]`` lives in the Function's input buffer;
    :meth:`propose` writes only the output buffers and :meth:`commit` copies the new state
    back, so a rejected sample never touches the state.

    The fused update ``θ̂ − (k_I/λ_Z)((z_f'z_f + S) θ̂ − z_f'β − b)``, ``λ_Z = offset +
    λ_max(Z)`` (closed-form eigenvalues, so p ≤ 2 only), projected on ``[lb, ub]``, uses the
    stack sums ``S, b`` last given to :meth:`set_stack`; the caller must use it only when the
    stack did not change during the sample (else it recomputes in numpy).

    Parameters
    ----------
    plant : Plant
        The model.
    mu : float
        Filter coefficient μ.
    init : {"matched", "zero"}
        The filter start (see :class:`RegressionFilter`).
    """

    fused = True

    def __init__(self, plant, mu: float, init: FilterInit = "matched") -> None:
        if init not in ("matched", "zero"):
            raise ValueError(f"filter_init must be 'matched' or 'zero', got {init!r}")
        nx, nu, p = plant.nx, plant.nu, plant.ntheta
        self.nx, self.ntheta, self.mu, self.init = nx, p, float(mu), init
        self.has_step = p <= 2
        xu = ca.SX.sym("xu", nx + nu)
        s = ca.SX.sym("s", 4 * nx + nx * p)
        zlast = ca.SX.sym("zlast", nx * p)
        v = ca.SX.sym("v", p)
        # q = [vec S; b; θ̂; k_I; offset; lb; ub]
        q = ca.SX.sym("q", p * p + 4 * p + 2)
        x, u = xu[:nx], xu[nx:]
        x_prev, xf, ff = s[:nx], s[nx:2 * nx], s[2 * nx + nx * p:3 * nx + nx * p]
        zf = ca.reshape(s[2 * nx:2 * nx + nx * p], nx, p)  # column-major, as ca.vec
        xf_n, zf_n, ff_n, beta = filter_step(mu, x, xf, zf, ff, plant.z(x_prev, u),
                                             plant.f0(x_prev, u))
        zv = ca.vec(zf_n)
        d = zv - zlast
        state = ca.vertcat(x, xf_n, zv, ff_n, beta)
        zfv = ca.mtimes(zf_n, v)
        G = ca.mtimes(zf_n.T, zf_n)
        g = ca.mtimes(zf_n.T, beta)
        aux = ca.vertcat(ca.vec(G), g, ca.dot(zfv, zfv), ca.dot(d, d), ca.dot(zv, zv))
        chk = ca.sum1(state) + ca.sum1(aux) + ca.sum1(u)
        outs = [ca.densify(state), ca.densify(ca.vertcat(aux, chk))]
        if self.has_step:
            S = ca.reshape(q[:p * p], p, p)
            b = q[p * p:p * p + p]
            th = q[p * p + p:p * p + 2 * p]
            k_I, off = q[p * p + 2 * p], q[p * p + 2 * p + 1]
            lb, ub = q[p * p + 2 * p + 2:p * p + 3 * p + 2], q[p * p + 3 * p + 2:]
            Z = G + S
            if p == 1:
                lmin = lmax = Z[0, 0]
            else:
                a_, b_, c_ = Z[0, 0], Z[0, 1], Z[1, 1]
                lmax = 0.5 * (a_ + c_) + ca.sqrt(0.25 * (a_ - c_) ** 2 + b_ * b_)
                # The closed form of history.eig_extremes, in CasADi (det/λ_max keeps λ_min
                # accurate when Z is ill-conditioned).
                lmin = ca.if_else(lmax > 0, ca.fmax((a_ * c_ - b_ * b_) / lmax, 0), 0)
            lam_Z = off + lmax
            th_n = normalized_update(th, Z, g + b, k_I, lam_Z)
            th_n = ca.fmin(ca.fmax(th_n, lb), ub)
            outs.append(ca.densify(ca.vertcat(th_n, lmin, lmax, lam_Z)))
        else:
            outs.append(ca.DM.zeros(p + 3))
        self._fn = ca.Function("lbnmpc_filter_step", [xu, s, zlast, v, q], outs)
        self._q = np.zeros(p * p + 4 * p + 2)
        self._q[p * p + 2 * p + 2:p * p + 3 * p + 2] = -np.inf
        self._q[p * p + 3 * p + 2:] = np.inf
        self._setup()
        self.reset()

    def _setup(self) -> None:
        nx, p = self.nx, self.ntheta
        self._xu = np.zeros(self._fn.size1_in(0))
        self._s = np.zeros(self._fn.size1_in(1))
        self._zlast = np.zeros(nx * p)
        self._v = np.zeros(p)
        self._out = np.zeros(self._fn.size1_out(0))
        self._aux = np.zeros(self._fn.size1_out(1))
        self._th = np.zeros(self._fn.size1_out(2))
        buf, call = self._fn.buffer()
        for i, a in enumerate((self._xu, self._s, self._zlast, self._v, self._q)):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate((self._out, self._aux, self._th)):
            buf.set_res(i, memoryview(a))
        self._buf, self._call = buf, call
        # Views into the buffers, built once: slicing costs as much as the call itself.
        o, a, s, q = self._out, self._aux, self._s, self._q
        self._o_zf = o[2 * nx:2 * nx + nx * p].reshape(p, nx).T
        self._o_beta = o[3 * nx + nx * p:]
        self._a_G = a[:p * p].reshape(p, p)
        self._a_g = a[p * p:p * p + p]
        self._s_zf = s[2 * nx:2 * nx + nx * p].reshape(p, nx).T
        self._q_S = q[:p * p]
        self._q_b = q[p * p:p * p + p]
        self._q_th = q[p * p + p:p * p + 2 * p]
        self._th_new = self._th[:p]

    def clone(self) -> FusedRegression:
        """A copy with its own CasADi buffers (buffers cannot be shared)."""
        new = object.__new__(FusedRegression)
        new.__dict__.update({k: v for k, v in self.__dict__.items()
                             if k in ("nx", "ntheta", "mu", "init", "_fn", "k", "has_step")})
        new._q = self._q.copy()
        new._setup()
        new._s[:] = self._s
        new._zlast[:] = self._zlast
        new._v[:] = self._v
        return new

    def __deepcopy__(self, memo) -> FusedRegression:
        return self.clone()

    def __getstate__(self):
        raise TypeError("FusedRegression holds CasADi buffers; use estimator.copy() instead")

    def reset(self) -> None:
        """Zero the filters, the novelty data and the stack sums (keeps :meth:`set_gain`)."""
        self._s[:] = 0.0
        self._zlast[:] = 0.0
        self._v[:] = 0.0
        self._q_S[:] = 0.0
        self._q_b[:] = 0.0
        self.k = -1

    def set_gain(self, k_I: float, offset: float, lb=None, ub=None) -> None:
        """Gain, λ_Z offset (ε or 1) and projection bounds of the fused update."""
        p = self.ntheta
        q = self._q
        q[p * p + 2 * p] = k_I
        q[p * p + 2 * p + 1] = offset
        q[p * p + 2 * p + 2:p * p + 3 * p + 2] = -np.inf if lb is None else lb
        q[p * p + 3 * p + 2:] = np.inf if ub is None else ub

    def set_stack(self, S: NDArray[np.float64], b: NDArray[np.float64]) -> None:
        """The stack sums the fused update uses (call whenever the stack changed)."""
        self._q_S[:] = S.ravel()  # S symmetric: row/column-major alike
        self._q_b[:] = b

    def start(self, x0: NDArray[np.float64]) -> None:
        """Take the first measurement ``x(0)`` (see :meth:`RegressionFilter.start`)."""
        nx, p = self.nx, self.ntheta
        s = self._s
        s[:] = 0.0
        s[:nx] = x0
        s[nx:2 * nx] = x0  # x_f(1) = x(0) from x_f(0) = 0
        if self.init == "matched":
            s[2 * nx + nx * p:3 * nx + nx * p] = x0  # f_f(0) = x(0): y(0) = 0
        s[3 * nx + nx * p:] = s[nx:2 * nx] - s[2 * nx + nx * p:3 * nx + nx * p]
        self.k = 0

    def propose(self, x: NDArray[np.float64], u: NDArray[np.float64],
                theta: NDArray[np.float64] | None = None):
        """Evaluate the sample (pure). ``theta`` = θ̂ for the fused update (p ≤ 2)."""
        nx = self.nx
        self._xu[:nx] = x
        self._xu[nx:] = u
        if theta is not None:
            self._q_th[:] = theta
        self._call()
        a = self._aux
        if not math.isfinite(a[-1]) and not (_finite(self._out) and _finite(a)):
            # The caller skipped the finiteness checks of x and u: name the culprit here.
            if not _finite(x):
                raise ValueError(f"x must be finite, got {x}")
            if not _finite(u):
                raise ValueError(f"u must be finite, got {u}")
            raise ValueError(f"the model or the filtered signals are not finite at "
                             f"x(k-1)={self._s[:nx]}, u={u}")
        return self._o_zf, self._o_beta, self._a_G, self._a_g, float(a[-3]), float(a[-2])

    def step_result(self) -> tuple[NDArray[np.float64], float, float, float]:
        """Fused update of the latest proposal: ``(θ̂+ (a copy), λ_min(Z), λ_max(Z), λ_Z)``."""
        t = self._th
        p = self.ntheta
        return self._th_new.copy(), float(t[p]), float(t[p + 1]), float(t[p + 2])

    def novelty_screen(self) -> float:
        """``||z_f v||²`` of the latest proposal, with v from :meth:`set_screen`."""
        return float(self._aux[-4])

    def commit(self) -> None:
        """Store what :meth:`propose` computed."""
        self._s[:] = self._out
        self.k += 1

    def set_zlast(self, zf: NDArray[np.float64]) -> None:
        """The stack recorded ``zf``: novelty is now measured from it."""
        self._zlast[:] = zf.T.ravel()

    def set_screen(self, v: NDArray[np.float64]) -> None:
        """The stack's λ_min eigenvector, for the replacement screen ``||z_f v||²``."""
        self._v[:] = v

    @property
    def zf(self) -> NDArray[np.float64]:
        """``z_f(k)`` of the latest sample."""
        return self._s_zf

    @property
    def beta(self) -> NDArray[np.float64]:
        """``β(k)`` of the latest sample."""
        return self._s[3 * self.nx + self.nx * self.ntheta:]

    @property
    def xf(self) -> NDArray[np.float64]:
        """``x_f(k+1)`` after the latest sample."""
        return self._s[self.nx:2 * self.nx]

    @property
    def ff(self) -> NDArray[np.float64]:
        """``f_f(k)`` of the latest sample."""
        n, p = self.nx, self.ntheta
        return self._s[2 * n + n * p:3 * n + n * p]
