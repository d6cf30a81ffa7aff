"""The design's tube for the tube-MPC initial constraint (``design(tube="rpi")``).

Mayne, Seron & Raković (Automatica 41, 2005): the first nominal state is a decision
variable with ``x − x̄(0) ∈ E`` and every stage is tightened by the same robust
positively invariant ``E`` of the error dynamics (:mod:`lbnmpc.tubes.rpi`). Lemma 1's
candidate is the previous plan shifted — ``x(t+1) − x̄*_1 ∈ A_K E ⊕ W ⊕ R ⊆ E`` — so the
terminal step needs only the *nominal* invariance of Ω inside ``X ⊖ E``,
``U ⊖ K_tube E``: the condition the paper's re-initialization ``x̄(0) = x`` fails on most
plants becomes one that (ii) already gives.

For a nonlinear plant the one-step bound is ``W ⊕ R`` with ``R`` the linearization
remainder ``r(x̄, ū, e)`` over ``x̄ ∈ X``, ``ū ∈ U`` and ``e`` in the interval hull of
``E`` — and ``E`` depends on ``R``: the fixed point ``R ← bound(r over E(W ⊕ R))``
from ``R = {0}`` (monotone), as for the remainder tube.

The tube gain: given weights or a gain are used as they are; by default the LQR with
Bryson weights ``Q_tube = q diag(1/room_x²)``, ``R_tube = diag(1/room_u²)`` for the
``q`` of :data:`Q_GRID` whose ``E`` (on W alone, cheap) takes the least room, the
stiffest first on a tie: a stiff gain makes ``E`` small, where the paper's gentle tube
gain makes the sums ``⊕ A_K^j W`` small over N steps only.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .gains import as_gain
from .plant import Plant
from .sets import Box, HPolytope
from .terminal import lqr_gain
from .tubes import ErrorTube, RemainderDivergenceError, bound_remainder, tighten
from .tubes.rpi import RPIInfeasibleError, rpi_set

#: The state-weight multipliers ``q`` of the default tube gain tried.
Q_GRID = (1.0, 10.0, 100.0, 1000.0)


def _hull(S: Box | HPolytope) -> Box:
    return S if isinstance(S, Box) else S.interval_hull()


def shrunk_box(S: Box, Z: Any) -> Box | None:
    """``S ⊖ Z`` for a box ``S`` and a zonotope ``Z`` (exact: a box again), or None if
    empty."""
    h = np.abs(Z.G).sum(axis=1)
    lo, hi = S.lb - Z.c + h, S.ub - Z.c - h
    if np.any(lo > hi):
        return None
    return Box(lo, hi)


def _rooms(S: Box, c: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.maximum(np.minimum(S.ub - c, c - S.lb), 1e-12)


def rpi_gain(plant: Plant, A: NDArray[np.float64], B: NDArray[np.float64], W: Box,
             X: Box, U: Box, *, tube_gain: Any = "lqr", Q_tube: Any = None,
             R_tube: Any = None, Q: Any = None, R: Any = None
             ) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """The tube gain of the RPI tube and how it was chosen (module docstring)."""
    if not (isinstance(tube_gain, str) and tube_gain == "lqr"):
        if isinstance(tube_gain, str):
            if tube_gain == "terminal":
                return lqr_gain(A, B, Q, R), {"gain": "terminal"}
            raise ValueError(f"tube='rpi' takes tube_gain 'lqr', 'terminal' or a matrix, "
                             f"got {tube_gain!r}")
        return as_gain(tube_gain, "tube_gain", A, B), {"gain": "given"}
    rx, ru = _rooms(X, plant.x_e), _rooms(U, plant.u_e)
    if Q_tube is not None or R_tube is not None:
        Qt = np.diag(1 / rx ** 2) if Q_tube is None else Q_tube
        Rt = np.diag(1 / ru ** 2) if R_tube is None else R_tube
        return lqr_gain(A, B, Qt, Rt), {"gain": "lqr (given weights)"}
    tried, best = [], None
    for q in sorted(Q_GRID, reverse=True):
        K = lqr_gain(A, B, q * np.diag(1 / rx ** 2), np.diag(1 / ru ** 2))
        try:
            lost = rpi_set(A + B @ K, W, K, X, U, plant.x_e, plant.u_e).lost
        except RPIInfeasibleError as exc:
            tried.append({"q": q, "error": str(exc)[:160]})
            continue
        tried.append({"q": q, "lost": lost})
        if best is None or lost < best[1] - 1e-3:
            best = (K, lost, q)
    if best is None:
        raise RPIInfeasibleError("no default tube gain gives an invariant error set: "
                                 + "; ".join(t["error"] for t in tried))
    return best[0], {"gain": "lqr (Bryson weights)", "q": best[2], "tried": tried}


def rpi_tube_result(plant: Plant, A: NDArray[np.float64], B: NDArray[np.float64], W: Box,
                    N: int, X_con: Box | HPolytope, U_con: Box | HPolytope, *,
                    tube_gain: Any, Q_tube: Any, R_tube: Any, Q: NDArray[np.float64],
                    R: NDArray[np.float64], remainder: bool, method: str, margin: float,
                    seed: int, options: dict[str, Any] | None = None, retry: bool = True,
                    max_iter: int = 30, rtol: float = 1e-3) -> dict[str, Any]:
    """The RPI tube, its remainder fixed point and its tightening: the fields of a
    :class:`~lbnmpc.tube_choice.TubeResult` of kind ``"rpi"``.

    Raises
    ------
    RPIInfeasibleError, RemainderDivergenceError, EmptyTighteningError
    """
    t0 = time.perf_counter()
    Xb, Ub = _hull(X_con), _hull(U_con)
    Kt, gain_diag = rpi_gain(plant, A, B, W, Xb, Ub, tube_gain=tube_gain, Q_tube=Q_tube,
                             R_tube=R_tube, Q=Q, R=R)
    A_K = A + B @ Kt
    nx = plant.nx
    zero = Box(np.zeros(nx), np.zeros(nx))
    R_raw = R_use = zero
    history: list[NDArray[np.float64]] = []
    width = Xb.ub - Xb.lb
    bound = None
    opts = dict(options or {})
    n_samples = int(opts.get("n_samples", 20000))
    for it in range(1, max_iter + 1):
        Wt = Box(W.lb + R_use.lb, W.ub + R_use.ub)
        rs = rpi_set(A_K, Wt, Kt, Xb, Ub, plant.x_e, plant.u_e)
        H = rs.set.interval_hull()
        if np.any(H.ub - H.lb > width):
            raise RemainderDivergenceError(
                f"tube='rpi': the invariant error set E outgrows the region at iteration "
                f"{it} (half-widths {np.round((H.ub - H.lb) / 2, 6).tolist()}); knobs: a "
                f"smaller W (Θ, the W region), the tube weights", it, R_use, H)
        if not remainder:
            break
        # Where the nominal plan may be: x̄(k) ∈ X ⊖ E, ũ(k) ∈ U ⊖ K_tube E (the
        # tightening, exact for boxes; a start x̄(0) = x has e = 0 and r = 0) — the
        # remainder needs bounding only there, not over all of X and U.
        Xn, Un = shrunk_box(Xb, rs.set), shrunk_box(Ub, Kt @ rs.set)
        if Xn is None or Un is None:
            raise RemainderDivergenceError(
                f"tube='rpi': X ⊖ E or U ⊖ K_tube E is empty at iteration {it}; knobs: a "
                f"smaller W (Θ, the W region), the tube weights", it, R_use, H)
        bound = bound_remainder(plant, A_K, Kt, Xn, Un, H, method=method,
                                n_samples=n_samples, seed=seed)
        b = bound.remainder
        history.append(np.maximum(np.abs(b.lb), np.abs(b.ub)))
        if np.all(b.lb >= R_use.lb) and np.all(b.ub <= R_use.ub):
            break
        R_raw = Box(np.minimum(R_raw.lb, b.lb), np.maximum(R_raw.ub, b.ub))
        m = np.maximum(np.abs(R_raw.lb), np.abs(R_raw.ub)) * max(margin, rtol)
        R_use = Box(R_raw.lb - m, R_raw.ub + m)
    else:
        raise RemainderDivergenceError(f"tube='rpi': no remainder fixed point within "
                                       f"{max_iter} iterations", max_iter, R_use, H)
    E = rs.set
    tube = (E,) * (N + 1)
    gaps = (E,) * N
    tg = tighten(X_con, U_con, Kt, tube, state_names=plant.state_names,
                 input_names=plant.input_names)
    wr = np.maximum(np.abs(W.lb), np.abs(W.ub))
    rr = np.maximum(np.abs(R_use.lb), np.abs(R_use.ub))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(wr + rr > 0, rr / (wr + rr), 0.0)
    et = ErrorTube(W=W, remainder=R_use, gaps=gaps, tube=tube, iterations=len(history),
                   history=tuple(history), converged=True, remainder_share=share,
                   bound=bound, settings={"remainder": bool(remainder), "method": method,
                                          "margin": margin, "n_samples": n_samples,
                                          "n_starts": 4, "seed": seed},
                   seconds=time.perf_counter() - t0)
    label = ("switched off" if not remainder else
             "certified (interval, mean-value form)" if et.certified else
             f"sampled/optimized ({n_samples} samples, 4 starts)")
    diag = {"rpi": {**rs.to_dict(), **gain_diag, "iterations": len(history),
                    "remainder_label": label},
            "remainder": {"enabled": bool(remainder), "method": method if remainder else None,
                          "certified": bool(et.certified), "iterations": len(history),
                          "share": share, "history": history, "gap_hull_lb": H.lb,
                          "gap_hull_ub": H.ub, "seconds": et.seconds, "label": label}}
    return dict(kind="rpi", K_tube=np.asarray(Kt, float), tube=tube, gaps=gaps,
                tightening=tg, remainder=R_use if remainder else None, diagnostics=diag,
                error_tube=et, rpi=rs, seconds=time.perf_counter() - t0)
