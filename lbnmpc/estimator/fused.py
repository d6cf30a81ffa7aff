"""The fused regression of the estimators: model evaluation, the filters (34)–(36), the
regression data and the novelty of a sample as one compiled CasADi function on buffers
(:class:`FusedRegression`; :class:`~lbnmpc.estimator.filters.NumpyRegression` is the
reference implementation for user callables)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._validate import finite_array as _finite
from .filters import FilterInit, filter_step, normalized_update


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
        """A copy with its own CasADi buffers (buffers cannot be shared).

        Returns
        -------
        FusedRegression
        """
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
        """Gain, λ_Z offset (ε or 1) and projection bounds of the fused update.

        Parameters
        ----------
        k_I : float
            The learning gain.
        offset : float
            The λ_Z offset.
        lb, ub : ndarray, optional
            Projection bounds of θ̂ (default unbounded).
        """
        p = self.ntheta
        q = self._q
        q[p * p + 2 * p] = k_I
        q[p * p + 2 * p + 1] = offset
        q[p * p + 2 * p + 2:p * p + 3 * p + 2] = -np.inf if lb is None else lb
        q[p * p + 3 * p + 2:] = np.inf if ub is None else ub

    def set_stack(self, S: NDArray[np.float64], b: NDArray[np.float64]) -> None:
        """The stack sums the fused update uses (call whenever the stack changed).

        Parameters
        ----------
        S : ndarray, shape (ntheta, ntheta)
            Σ z_f' z_f (symmetric).
        b : ndarray, shape (ntheta,)
            Σ z_f' β.
        """
        self._q_S[:] = S.ravel()  # S symmetric: row/column-major alike
        self._q_b[:] = b

    def start(self, x0: NDArray[np.float64]) -> None:
        """Take the first measurement ``x(0)`` (see :meth:`RegressionFilter.start`).

        Parameters
        ----------
        x0 : ndarray, shape (nx,)
        """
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
        """Evaluate the sample (pure).

        Parameters
        ----------
        x : ndarray, shape (nx,)
            The new measurement ``x(k)``.
        u : ndarray, shape (nu,)
            The input applied since ``x(k−1)``.
        theta : ndarray, optional
            θ̂ for the fused update (p ≤ 2).

        Returns
        -------
        tuple
            ``(z_f, β, z_f'z_f, z_f'β, d2, zz)``: the regression data and the novelty data.

        Raises
        ------
        ValueError
            When x, u, the model or the filtered signals are not finite (named).
        """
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
        """Fused update of the latest proposal.

        Returns
        -------
        tuple
            ``(θ̂+ (a copy), λ_min(Z), λ_max(Z), λ_Z)``.
        """
        t = self._th
        p = self.ntheta
        return self._th_new.copy(), float(t[p]), float(t[p + 1]), float(t[p + 2])

    def novelty_screen(self) -> float:
        """``||z_f v||²`` of the latest proposal, with v from :meth:`set_screen`.

        Returns
        -------
        float
        """
        return float(self._aux[-4])

    def commit(self) -> None:
        """Store what :meth:`propose` computed."""
        self._s[:] = self._out
        self.k += 1

    def set_zlast(self, zf: NDArray[np.float64]) -> None:
        """The stack recorded ``zf``: novelty is now measured from it.

        Parameters
        ----------
        zf : ndarray, shape (nx, ntheta)
        """
        self._zlast[:] = zf.T.ravel()

    def set_screen(self, v: NDArray[np.float64]) -> None:
        """The stack's λ_min eigenvector, for the replacement screen ``||z_f v||²``.

        Parameters
        ----------
        v : ndarray, shape (ntheta,)
        """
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


__all__ = ["FusedRegression"]
