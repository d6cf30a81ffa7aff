"""The linearization remainder of the error dynamics, and the tube it makes sound.

LBNMPC re-initializes the nominal plan at the measured state every step (``x̄(0) = x``).
Recursive feasibility (Lemma 1) rests on the candidate built from the previous plan
``(ū*, x̄*)``: ``ũ_j = ū*_{j+1} + K_tube e_j`` with ``e_j = x̄_j − x̄*_{j+1}`` the gap
between the new nominal rollout and the old plan. That gap obeys::

    e_0     = x(t+1) − x̄*_1 = w                         (the model error, w ∈ W)
    e_{j+1} = f(x̄*_{j+1} + e_j, ū*_{j+1} + K_tube e_j) − f(x̄*_{j+1}, ū*_{j+1})
            = A_K e_j + r(x̄*_{j+1}, ū*_{j+1}, e_j),
    r(x̄, ū, e) = f(x̄ + e, ū + K_tube e) − f(x̄, ū) − A_K e   (the remainder),

with ``A_K = A + B K_tube`` at the equilibrium and f the nominal model. With a box
``R ∋ r`` over the region the plan may visit, the gaps lie in

    E_0 = W,   E_{j+1} = A_K E_j ⊕ R,   i.e.  E_j = A_K^j W ⊕ ⊕_{i<j} A_K^i R,

and the stage-wise tightening that makes the candidate feasible is

    T_0 = {0},  T_{k+1} = T_k ⊕ E_k:  x̄(k) ∈ X ⊖ T_k,  ũ(k) ∈ U ⊖ K_tube T_k

(``x̄*_{j+1} ∈ X ⊖ T_{j+1}`` and ``e_j ∈ E_j`` give ``x̄_j ∈ X ⊖ T_j``; the linear map
distributes over ⊕ exactly, so the inputs follow). With ``R = {0}`` this is the paper's
``C_k = ⊕_{j<k} A_K^j W``. Since ``T_N`` grows like ``Σ_i (N−1−i) A_K^i R`` in R, the
remainder counts more than in a one-step bound; in exchange it is bounded over the gaps
``E_j`` (one model error propagated), not over the whole tube ``C_N``, which is why we
chose this formulation: it is what Lemma 1's candidate actually needs, and tighter.

R depends on the gaps, which depend on R: :func:`error_tube` iterates
``R ← bound of r over (X, U, hull ∪_{j<N} E_j(R))`` from ``R = {0}`` (monotone) to the
fixed point, and raises :class:`RemainderDivergenceError`, naming the knobs, when it
does not settle.

The bound of r over one gap box (the methods ``"optimize"``, ``"sample"`` and the
certified ``"interval"``) is :mod:`lbnmpc.tubes.remainder_bound`; its public names
are importable from here too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix, positive
from ..plant import Plant
from ..sets import Box, Zonotope
from .remainder_bound import (
    RemainderBound,
    RemainderSearch,
    bound_remainder,
    deprecated_remainder,
    remainder_function,
    sample_remainder,
)


class RemainderDivergenceError(ValueError):
    """The remainder fixed point of :func:`error_tube` did not settle.

    Attributes
    ----------
    iterations : int
    remainder : Box
        The last remainder bound (also as the deprecated ``R``).
    hull : Box
        The last hull of the gaps E_j.
    message : str
        The explanation (``str(error)``).
    """

    def __init__(self, message: str, iterations: int, remainder: Box, hull: Box) -> None:
        super().__init__(message)
        self.iterations = iterations
        self.remainder = remainder
        self.hull = hull

    @property
    def R(self) -> Box:
        """Deprecated alias of :attr:`remainder` (R is the input weight elsewhere)."""
        return deprecated_remainder(self, "RemainderDivergenceError")


@dataclass(frozen=True, eq=False)
class ErrorTube:
    """The sound tube of LBNMPC for a nonlinear plant (see the module docstring).

    Attributes
    ----------
    W : Box
        Model-error bound the tube starts from (``E_0``).
    remainder : Box
        Remainder bound used (margin included): the fixed point. Formerly ``R``
        (deprecated: R is the input weight everywhere else).
    gaps : tuple of Zonotope
        ``E_0 .. E_{N−1}``: where the gap between Lemma 1's candidate and the previous
        plan lies at each stage. ``gaps[-1]`` perturbs the terminal stage.
    tube : tuple of Zonotope
        ``T_0 .. T_N`` with ``T_{k+1} = T_k ⊕ E_k``: the tightening sets.
    iterations : int
        Fixed-point iterations (0 when the remainder was switched off).
    history : tuple of ndarray
        The remainder half-widths (max of both sides) after each iteration.
    converged : bool
    remainder_share : ndarray
        Per component, ``|R| / (|W| + |R|)`` (half-widths; 0 where both are 0): how
        much of the one-step bound ``W ⊕ R`` the remainder takes.
    bound : RemainderBound or None
        The last bound computed (None with the remainder off).
    settings : dict
    seconds : float
    """

    W: Box
    remainder: Box
    gaps: tuple[Zonotope, ...]
    tube: tuple[Zonotope, ...]
    iterations: int
    history: tuple[NDArray[np.float64], ...]
    converged: bool
    remainder_share: NDArray[np.float64]
    bound: RemainderBound | None
    settings: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def R(self) -> Box:
        """Deprecated alias of :attr:`remainder`."""
        return deprecated_remainder(self, "ErrorTube")

    @property
    def W_total(self) -> Box:
        """``W ⊕ remainder``: the one-step bound of the error dynamics ``e+ − A_K e``."""
        return Box(self.W.lb + self.remainder.lb, self.W.ub + self.remainder.ub)

    @property
    def gap_hull(self) -> Box:
        """Interval hull of ``∪_j E_j`` (where r was bounded over e)."""
        return gap_hull(self.gaps)

    @property
    def certified(self) -> bool:
        """True when R was bounded by the interval method (or is switched off: then the
        tube is the paper's, and no claim about r is made — see ``settings``)."""
        return self.bound is not None and self.bound.certified


def gap_hull(gaps) -> Box:
    """Interval hull of ``∪_j E_j`` (exact: the union of the exact hulls).

    Parameters
    ----------
    gaps : sequence of Zonotope
        The sets ``E_j``.

    Returns
    -------
    Box
    """
    his = [Z.interval_hull() for Z in gaps]
    return Box(np.min([h.lb for h in his], axis=0), np.max([h.ub for h in his], axis=0))


def gap_sets(A_K: ArrayLike, W, R: Box | None, N: int) -> tuple[Zonotope, ...]:
    """``E_0 .. E_{N−1}`` with ``E_0 = W``, ``E_{j+1} = A_K E_j ⊕ R`` (exact zonotopes).

    Parameters
    ----------
    A_K : array_like
        The closed-loop error matrix.
    W : Box or Zonotope
        The disturbance set ``E_0``.
    R : Box or None
        The remainder bound (None: no remainder).
    N : int
        How many sets.

    Returns
    -------
    tuple of Zonotope
    """
    Wz = W.to_zonotope() if isinstance(W, Box) else W
    A = np.asarray(A_K, float)
    E = [Wz]
    Rz = None if R is None or not np.any(R.ub - R.lb) and not np.any(R.center) \
        else R.to_zonotope()
    for _ in range(N - 1):
        Z = A @ E[-1]
        E.append(Z if Rz is None else Z + Rz)
    return tuple(E)


def stage_tube(gaps) -> tuple[Zonotope, ...]:
    """``T_0 = {0}``, ``T_{k+1} = T_k ⊕ E_k`` (exact zonotopes).

    Parameters
    ----------
    gaps : sequence of Zonotope
        The sets ``E_k``.

    Returns
    -------
    tuple of Zonotope
        ``T_0 .. T_N``.
    """
    n = gaps[0].dim
    T = [Zonotope.point(np.zeros(n))]
    for Ek in gaps:
        T.append(T[-1] + Ek)
    return tuple(T)


def error_tube(plant: Plant, A_K: ArrayLike, K_tube: ArrayLike, W: Box, N: int, X: Box,
               U: Box, *, remainder: bool = True, method: str = "optimize",
               margin: float = 0.05, rtol: float = 1e-3, max_iter: int = 40,
               n_samples: int = 20000, n_starts: int = 4, seed: int = 0,
               max_boxes: int = 20000) -> ErrorTube:
    """The remainder fixed point and the sound tube ``T_0 .. T_N`` (module docstring).

    Parameters
    ----------
    plant : Plant
    A_K, K_tube : array_like
        Error-dynamics matrix ``A + B K_tube`` and the tube gain.
    W : Box
        Model-error bound (``E_0``).
    N : int
        Horizon.
    X, U : Box
        Region the nominal plan may visit (the W region intersected with X, U).
    remainder : bool
        False gives the paper's tube ``⊕ A_K^j W`` (sound only for a linear f).
    method : {"optimize", "sample", "interval"}
        How r is bounded (only "interval" certifies it).
    margin : float
        Relative safety margin on R (each side moved out by ``margin · max|R_i|``).
    rtol : float
        Fixed point reached when one more bound grows no component beyond
        ``(1 + rtol)`` of the R in use.
    max_iter : int
        Iterations before :class:`RemainderDivergenceError`.
    n_samples, n_starts, seed, max_boxes
        For :func:`bound_remainder`.

    Returns
    -------
    ErrorTube

    Raises
    ------
    RemainderDivergenceError
        The iteration grows without settling (or the gaps outgrow the region).
    """
    t0 = time.perf_counter()
    nx = plant.nx
    if not isinstance(N, int | np.integer) or N < 1:
        raise ValueError(f"N must be an integer >= 1, got {N!r}")
    margin = positive(margin, "margin", allow_zero=True)
    settings = {"remainder": bool(remainder), "method": method, "margin": margin,
                "rtol": rtol, "max_iter": max_iter, "n_samples": n_samples,
                "n_starts": n_starts, "seed": seed}
    zero = Box(np.zeros(nx), np.zeros(nx))
    if not remainder:
        gaps = gap_sets(A_K, W, None, N)
        return ErrorTube(W=W, remainder=zero, gaps=gaps, tube=stage_tube(gaps), iterations=0,
                         history=(), converged=True, remainder_share=np.zeros(nx),
                         bound=None, settings=settings, seconds=time.perf_counter() - t0)
    if method not in ("optimize", "sample", "interval"):
        raise ValueError(f"method must be 'optimize', 'sample' or 'interval', got {method!r}")
    search = RemainderSearch(plant, A_K, K_tube, X, U, n_samples, n_starts, seed, max_boxes)
    width = np.maximum(X.ub - X.lb, 1e-300)

    def padded(b: Box) -> Box:
        m = np.maximum(np.abs(b.lb), np.abs(b.ub)) * max(margin, rtol)
        return Box(b.lb - m, b.ub + m)

    R_raw = zero
    R_use = zero
    history: list[NDArray[np.float64]] = []
    # Sampling drives the iteration (cheap); the costly method runs once the samples
    # have settled, and the iteration goes on if it moves R.
    fine = method != "sample"
    stage_method = "sample"
    bound = None
    for it in range(1, int(max_iter) + 1):
        gaps = gap_sets(A_K, W, R_use, N)
        H = gap_hull(gaps)
        if np.any(H.ub - H.lb > width):
            raise RemainderDivergenceError(
                _divergence_message(it, R_use, H, plant, "the gaps E_j outgrow the region"),
                it, R_use, H)
        bound = search.bound(H, stage_method, 0.05 if rtol < 0.05 else rtol)
        b = bound.remainder
        history.append(np.maximum(np.abs(b.lb), np.abs(b.ub)))
        inside = bool(np.all(b.lb >= R_use.lb) and np.all(b.ub <= R_use.ub))
        if inside:
            if fine and stage_method == "sample":
                stage_method = method
                continue
            share = _share(W, R_use)
            return ErrorTube(W=W, remainder=R_use, gaps=gaps, tube=stage_tube(gaps),
                             iterations=it,
                             history=tuple(history), converged=True, remainder_share=share,
                             bound=bound, settings=settings,
                             seconds=time.perf_counter() - t0)
        R_raw = Box(np.minimum(R_raw.lb, b.lb), np.maximum(R_raw.ub, b.ub))
        R_use = padded(R_raw)
    gaps = gap_sets(A_K, W, R_use, N)
    H = gap_hull(gaps)
    raise RemainderDivergenceError(
        _divergence_message(int(max_iter), R_use, H, plant,
                            f"no fixed point within {max_iter} iterations"),
        int(max_iter), R_use, H)


def _share(W: Box, R: Box) -> NDArray[np.float64]:
    wr = np.maximum(np.abs(W.lb), np.abs(W.ub))
    rr = np.maximum(np.abs(R.lb), np.abs(R.ub))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wr + rr > 0, rr / (wr + rr), 0.0)


def _divergence_message(it: int, R: Box, H: Box, plant, why: str) -> str:
    names = plant.state_names or tuple(f"x{i + 1}" for i in range(plant.nx))
    rr = np.maximum(np.abs(R.lb), np.abs(R.ub))
    i = int(np.argmax(rr))
    return (f"the linearization remainder of the error dynamics has no fixed point: {why} "
            f"(iteration {it}; largest remainder {rr[i]:.3g} on {names[i]}, gap hull "
            f"half-widths {np.round(0.5 * (H.ub - H.lb), 6).tolist()}). The Jacobian varies "
            f"too much over the region for this tube. Knobs: shrink the W region "
            f"(W_region_x / W_region_u), strengthen the tube gain (Q_tube up or R_tube "
            f"down: a faster A_K keeps the gaps small), shorten N, or reduce Ts")


def sample_error_dynamics(plant: Plant, A_K: ArrayLike, K_tube: ArrayLike, X: Box, U: Box,
                          E: Box, n: int, seed: int = 0, *, theta_box: Box | None = None
                          ) -> NDArray[np.float64]:
    """Fresh samples of the one-step error of the error dynamics, shape ``(n, nx)``:

        ``f_true(x̄ + e, ū + K_tube e; θ) + d − f(x̄, ū) − A_K e``

    (model error plus remainder) with ``θ`` in Θ (half at its corners), ``d`` in the
    plant's D, ``e`` in the box E (half at its vertices), and ``x̄``, ``ū`` such that the
    true state and input ``x̄ + e``, ``ū + K_tube e`` stay in X, U where that leaves room
    (else the sample is clipped into X, U). A sound design has every sample in
    ``W ⊕ R`` (:attr:`ErrorTube.W_total`).

    Parameters
    ----------
    plant : Plant
        The true model's source (θ in Θ, d in D).
    A_K, K_tube : array_like
        The closed-loop error matrix and the tube gain.
    X, U, E : Box
        State, input and error boxes.
    n, seed : int
        Samples and random seed.
    theta_box : Box, optional
        Θ (default the plant's).

    Returns
    -------
    ndarray
    """
    rng = np.random.default_rng(seed)
    nx, nu, p = plant.nx, plant.nu, plant.ntheta
    A_K = as_matrix(A_K, "A_K", (nx, nx))
    K = as_matrix(K_tube, "K_tube", (nu, nx))
    es = rng.uniform(E.lb, E.ub, (n, nx))
    es[: n // 2] = np.where(rng.random((n // 2, nx)) < 0.5, E.lb, E.ub)
    lo, hi = X.lb - E.lb, X.ub - E.ub
    lo, hi = np.where(lo <= hi, lo, X.lb), np.where(lo <= hi, hi, X.ub)
    xs = rng.uniform(lo, hi, (n, nx))
    us = rng.uniform(U.lb, U.ub, (n, nu))
    ut = np.clip(us + es @ K.T, U.lb, U.ub)
    us = ut - es @ K.T
    Tb = plant.theta_box if theta_box is None else theta_box
    if p:
        th = rng.uniform(Tb.lb, Tb.ub, (n, p))
        th[: n // 2] = np.where(rng.random((n // 2, p)) < 0.5, Tb.lb, Tb.ub)
    else:
        th = np.zeros((n, 0))
    x, u, e = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("e", nx)
    t = ca.SX.sym("th", p)
    ue = u + ca.mtimes(ca.DM(K), e)
    w = (plant.f_learned(x + e, ue, t) - plant.f_nominal(x, u) - ca.mtimes(ca.DM(A_K), e))
    F = ca.Function("err_dyn", [x, u, e, t], [w]).map(n)
    out = np.asarray(F(xs.T, us.T, es.T, th.T)).T
    if plant.D is not None:
        out = out + rng.uniform(plant.D.lb, plant.D.ub, (n, nx))
    return out


__all__ = ["ErrorTube", "RemainderBound", "RemainderDivergenceError", "bound_remainder",
           "error_tube", "gap_hull", "gap_sets", "remainder_function",
           "sample_error_dynamics", "sample_remainder",
           "stage_tube"]
