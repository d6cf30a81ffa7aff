"""Terminal ingredients from a contraction metric: robust by construction, (ii) certified.

With the contraction tube (:mod:`lbnmpc.tubes.contraction`) the metric that bounds the
tube also gives the terminal set (Köhler, Soloperto, Müller & Allgöwer, IEEE TAC 66(2),
2021, Prop. 4; Bayer, Bürger & Allgöwer, ECC 2013). Take

    Ω = {x : |x − x_e|_{P_δ} <= r},   κ_f(x) = u_e + K_δ (x − x_e),
    V_f(x) = λ |x − x_e|²_{P_δ}.

Every Jacobian of the region's hull contracts in ``P_δ`` by ρ, and ``(x_e, u_e)`` is an
equilibrium of the nominal model, so for x in the region with ``κ_f(x)`` in U
(mean-value theorem along the segment to ``x_e``)

    |f(x, κ_f(x)) − x_e|_{P_δ} <= ρ |x − x_e|_{P_δ}.

**Lemma 1's terminal step.** The candidate's last state before the terminal step is the
previous plan's terminal state moved by at most ``e = ρ^{N−1} w̄`` (the tube's last gap), so
it lies within ``r + e`` of ``x_e`` and its successor within ``ρ (r + e)``:

    (a) ``ρ (r + e) <= r``, i.e. ``r >= r_min = ρ e / (1 − ρ)``        (robust invariance);
    (b) ``{|x − x_e| <= r + e} ⊆ X ⊖ T_{N−1}``, ``κ_f`` of it ``⊆ U ⊖ K_δ T_{N−1}``;
    (c) ``Ω ⊆ X ⊖ T_N``, ``κ_f(Ω) ⊆ U ⊖ K_δ T_N``                        (condition (i)).

(b) and (c) are exact per facet (``H_j x_e + (r + e) sqrt(H_j P⁻¹ H_j') <= h_j``); the
largest r they allow is ``r_max`` and the design takes ``r = r_max`` when
``r_max >= r_min`` (or, for tracking, a smaller r: ``radius``):
``s_N + r_min = w̄ / (1 − ρ)``, so the set exists exactly when the infinite tube fits.

**The decrease (ii)**, ``V_f(x⁺) − V_f(x) + |x − x_e|²_Q + |κ_f(x) − u_e|²_R <= 0``, follows
from the contraction: ``V_f(x⁺) − V_f(x) <= −λ (1 − ρ²) |x − x_e|²_{P_δ}``, so

    λ = λ_max(P_δ^{−1/2} (Q + K_δ' R K_δ) P_δ^{−1/2}) / (1 − ρ²)

makes it hold on all of Ω — certified by the same hull as the tube, no sampling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..sets import HPolytope
from .terminal_set import TerminalSet

#: Relative safety factor on λ (the eigenvalue is computed in floating point).
LAMBDA_SAFETY = 1.0 + 1e-6
#: r is taken this much (relative) inside the largest radius the facets allow.
R_INSIDE = 1e-9


@dataclass(frozen=True)
class ContractionTerminal:
    """Result of :func:`contraction_terminal`.

    Attributes
    ----------
    terminal : TerminalSet or None
        ``P = λ P_δ``, ``K = K_δ``, ``α = λ r²`` (None when no r exists).
    holds : bool
        ``r_max >= r_min``: (a)–(c) and (ii) hold.
    r, r_min, r_max : float
        Radii in the ``P_δ`` norm.
    lam : float
        λ of the terminal cost.
    binding : str
        The row that limits ``r_max``.
    margin : float
        ``(r − r_min) / r`` (>= 0 holds; the share of Ω's radius above the robust
        minimum).
    label : str
    """

    terminal: TerminalSet | None
    holds: bool
    r: float
    r_min: float
    r_max: float
    lam: float
    binding: str
    margin: float
    label: str

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (without the terminal set).

        Returns
        -------
        dict
        """
        return {"holds": self.holds, "r": self.r, "r_min": self.r_min, "r_max": self.r_max,
                "lambda": self.lam, "binding": self.binding, "margin": self.margin,
                "label": self.label}


def _radius_limits(P_delta, K, x_e, u_e, sets):
    """Largest radius per facet: ``(h_j − H_j c) / sqrt(H_j M H_j')`` for each
    (set, offset of the radius, M) and the binding facet's name."""
    Pi = np.linalg.inv(P_delta)
    best, where = np.inf, ""
    for S, extra, kind, name in sets:
        M = Pi if kind == "state" else K @ Pi @ K.T
        c = x_e if kind == "state" else u_e
        w = np.sqrt(np.maximum(np.einsum("ji,ik,jk->j", S.H, M, S.H), 0.0))
        room = S.h - S.H @ c
        with np.errstate(divide="ignore", invalid="ignore"):
            lim = np.where(w > 0, room / np.where(w > 0, w, 1.0), np.where(room >= 0,
                                                                           np.inf, -np.inf))
        lim = lim - extra
        j = int(np.argmin(lim))
        if lim[j] < best:
            best, where = float(lim[j]), f"{name} row {j}"
    return best, where


def contraction_terminal(A: NDArray[np.float64], B: NDArray[np.float64],
                         P_delta: NDArray[np.float64], K: NDArray[np.float64], rho: float,
                         wbar: float, N: int, Q: NDArray[np.float64], R: NDArray[np.float64],
                         x_e: NDArray[np.float64], u_e: NDArray[np.float64],
                         X_N: HPolytope, U_N: HPolytope, X_prev: HPolytope,
                         U_prev: HPolytope, *, tau: float = 0.0,
                         hull_label: str = "the tube's Jacobian hull",
                         radius: float = 1.0) -> ContractionTerminal:
    """The terminal set, feedback and cost of a contraction metric (module docstring).

    Parameters
    ----------
    A, B : ndarray
        The linearization (stored in the terminal set).
    P_delta, K, rho, wbar : ndarray, ndarray, float, float
        The metric, its gain ``K_δ``, its rate and the model error's size in it.
    N : int
        Horizon (the last gap is ``ρ^{N−1} w̄``).
    Q, R : ndarray
        Stage weights.
    x_e, u_e : ndarray
        The equilibrium.
    X_N, U_N, X_prev, U_prev : HPolytope
        The stage-N and stage-(N−1) tightened sets.
    tau : float
        Stored in the terminal set (τ of eq. (8)); the decrease here needs none.
    hull_label : str
        How the contraction is established (for the label).
    radius : float
        Where r lies in ``[r_min, r_max]``: 1 (default) the largest Ω, for regulation;
        0 the smallest robust one, which leaves a reference the most room to move
        (:func:`tracking_terminal_check`).

    Returns
    -------
    ContractionTerminal

    Raises
    ------
    ValueError
        If ``radius`` is not in [0, 1].

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import HPolytope
    >>> box = HPolytope(np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]))
    >>> ct = contraction_terminal(np.eye(1) * 0.5, np.eye(1), np.eye(1), np.zeros((1, 1)),
    ...                           0.5, 0.1, 3, np.eye(1), np.eye(1), np.zeros(1),
    ...                           np.zeros(1), box, box, box, box)
    >>> ct.holds, round(ct.r_min, 4), round(ct.r_max, 4)
    (True, 0.025, 0.975)
    """
    P_delta = 0.5 * (np.asarray(P_delta, float) + np.asarray(P_delta, float).T)
    K = np.asarray(K, float)
    e = float(wbar) * float(rho) ** (int(N) - 1)
    r_min = float(rho) * e / (1.0 - float(rho))
    r_max, binding = _radius_limits(P_delta, K, x_e, u_e, (
        (X_prev, e, "state", "X ⊖ T_(N−1)"), (U_prev, e, "input", "U ⊖ K T_(N−1)"),
        (X_N, 0.0, "state", "X ⊖ T_N"), (U_N, 0.0, "input", "U ⊖ K T_N")))
    L = np.linalg.cholesky(P_delta)
    Li = np.linalg.inv(L)
    M = Li @ (np.asarray(Q, float) + K.T @ np.asarray(R, float) @ K) @ Li.T
    lam = float(np.linalg.eigvalsh(0.5 * (M + M.T)).max()) / (1.0 - float(rho) ** 2)
    lam = max(lam, 1e-12) * LAMBDA_SAFETY
    if not 0.0 <= float(radius) <= 1.0:
        raise ValueError(f"radius must be in [0, 1] (0: r_min, room for a reference to "
                         f"move; 1: r_max, the largest Ω), got {radius!r}")
    # r a little inside r_max: a file stores α = λ r², and r recomputed from it must
    # still meet the facets after rounding (and a little above r_min for (a)).
    r_hi = float(r_max) * (1.0 - R_INSIDE)
    r_lo = min(r_min * (1.0 + R_INSIDE), r_hi)
    r = r_lo + float(radius) * (r_hi - r_lo) if np.isfinite(r_max) else r_hi
    holds = bool(np.isfinite(r_max) and r >= r_min and r > 0)
    margin = float((r - r_min) / r) if np.isfinite(r_max) and r > 0 else -1.0
    if holds:
        term = TerminalSet(A=A, B=B, K=K, P=lam * P_delta, alpha=lam * r * r, x_e=x_e,
                           u_e=u_e, Q=Q, R=R, time="discrete", tau=float(tau), kappa=None,
                           level=None,
                           settings={"method": "contraction", "rho": float(rho),
                                     "wbar": float(wbar), "r": r, "lambda": lam,
                                     "r_min": r_min})
        label = (f"certified (contraction metric, {hull_label}): ρ (r + ρ^(N−1) w̄) ≤ r "
                 f"with r = {r:.4g} ≥ r_min = {r_min:.4g}; the facets exact; (ii) by "
                 f"λ (1 − ρ²) P_δ ⪰ Q + K′ R K")
    else:
        r, term = float("nan"), None
        label = (f"fails: the terminal set of the contraction metric needs r ≥ {r_min:.4g}, "
                 f"the tightened sets allow {r_max:.4g} ({binding} binds): the infinite "
                 f"tube w̄ / (1 − ρ) does not fit")
    return ContractionTerminal(term, holds, r, r_min, float(r_max), lam, binding, margin,
                               label)


def check_contraction_terminal(term: TerminalSet, P_delta: NDArray[np.float64],
                               K: NDArray[np.float64], rho: float, wbar: float, N: int,
                               X_N: HPolytope, U_N: HPolytope, X_prev: HPolytope,
                               U_prev: HPolytope) -> tuple[float, str]:
    """Re-check a stored contraction terminal set from its own numbers: ``P = λ P_δ``,
    ``K = K_δ``, (a)–(c) at ``r = sqrt(α / λ)`` and ``λ (1 − ρ²) P_δ ⪰ Q + K' R K``.

    Parameters
    ----------
    term : TerminalSet
        The stored terminal set.
    P_delta, K : ndarray
        The contraction metric and gain.
    rho, wbar : float
        Contraction rate and disturbance radius.
    N : int
        The horizon.
    X_N, U_N, X_prev, U_prev : HPolytope
        The sets conditions (a)–(c) are checked against (as stored by the design).

    Returns
    -------
    float, str
        The smallest margin (>= 0 holds; relative) and what binds.
    """
    P_delta = 0.5 * (np.asarray(P_delta, float) + np.asarray(P_delta, float).T)
    lam = float(term.P[0, 0] / P_delta[0, 0])
    scale = max(1.0, float(np.abs(term.P).max()))
    if not np.allclose(term.P, lam * P_delta, rtol=1e-9, atol=1e-12 * scale):
        return -1.0, "terminal P is not a multiple of P_δ"
    if not np.allclose(term.K, K, rtol=1e-12, atol=1e-12):
        return -1.0, "terminal K is not K_tube"
    r = float(np.sqrt(term.alpha / lam))
    e = float(wbar) * float(rho) ** (int(N) - 1)
    margins = {"robust invariance ρ (r + e) ≤ r": (r - rho * (r + e)) / r}
    r_max, binding = _radius_limits(P_delta, K, term.x_e, term.u_e, (
        (X_prev, e, "state", "X ⊖ T_(N−1)"), (U_prev, e, "input", "U ⊖ K T_(N−1)"),
        (X_N, 0.0, "state", "X ⊖ T_N"), (U_N, 0.0, "input", "U ⊖ K T_N")))
    margins[f"facets ({binding})"] = (r_max - r) / max(r, 1e-300)
    L = np.linalg.cholesky(P_delta)
    Li = np.linalg.inv(L)
    M = Li @ (term.Q + K.T @ term.R @ K) @ Li.T
    need = float(np.linalg.eigvalsh(0.5 * (M + M.T)).max())
    margins["decrease λ (1 − ρ²) ≥ λ_max"] = (lam * (1 - rho ** 2) - need) / max(need,
                                                                                   1e-300)
    what = min(margins, key=margins.get)
    return float(margins[what]), what


def tracking_terminal_check(term: TerminalSet, P_delta: NDArray[np.float64],
                            K: NDArray[np.float64], rho: float, wbar: float, N: int,
                            X_N: HPolytope, U_N: HPolytope, X_prev: HPolytope,
                            U_prev: HPolytope, f_nominal: Any,
                            x_ref: NDArray[np.float64], u_ref: NDArray[np.float64]
                            ) -> dict[str, Any]:
    """Lemma 1's terminal step along a reference, for the contraction terminal set
    translated to it: ``Ω_j = {|x − x_r(j)|_{P_δ} <= r}``, ``κ_f(x, j) = u_r(j) +
    K_δ (x − x_r(j))`` (reference-generic terminal ingredients: the metric contracts
    between any two points of the region, not only towards ``x_e``; Köhler, Müller &
    Allgöwer, IEEE TAC 2020).

    At time k the terminal constraint is ``Ω_{k+N}``. Lemma 1's candidate at ``k + 1``
    has its stage-(N−1) state within ``r + e`` of ``x_r(j)``, ``j = k + N``,
    ``e = ρ^{N−1} w̄``, and its last state within ``ρ (r + e) + d_j`` of ``x_r(j + 1)``,
    where ``d_j = |x_r(j+1) − f_nom(x_r(j), u_r(j))|_{P_δ}`` is the reference's own
    inconsistency with the nominal model. So the step holds for every w when, at every j:

        (a) ``ρ (r + e) + d_j <= r``;
        (b) ``{|x − x_r(j)| <= r + e} ⊆ X ⊖ T_{N−1}``, ``κ_f`` of it ``⊆ U ⊖ K_δ T_{N−1}``;
        (c) ``Ω_j ⊆ X ⊖ T_N``, ``κ_f(Ω_j) ⊆ U ⊖ K_δ T_N``.

    (b), (c) are exact per facet, (a) and the contraction are certified by the metric's
    hull (``x_r(j)``, ``u_r(j)`` must lie in the region: (b) implies it). The decrease (ii)
    along the reference, ``V_f(x⁺, j+1) − V_f(x, j) + ℓ <= 0`` with ``V_f = λ |x −
    x_r|²_{P_δ}``, holds exactly where ``d_j = 0`` (the λ of the regulation case); where
    ``d_j > 0`` the increase is at most ``λ (2 ρ r d_j + d_j²)`` (reported, not a
    failure of the terminal step).

    Parameters
    ----------
    term : TerminalSet
        The contraction terminal set (``P = λ P_δ``, ``α = λ r²``).
    P_delta, K, rho, wbar, N
        The metric, ``K_δ``, the rate, the model error's size, the horizon.
    X_N, U_N, X_prev, U_prev : HPolytope
        The stage-N and stage-(N−1) tightened sets.
    f_nominal : callable
        ``f_nom(x, u)`` (CasADi function of the plant).
    x_ref, u_ref : ndarray, shapes (J+1, nx), (J, nu)
        The reference at the terminal stages checked (``x_r(j)``, ``j = N .. N+J``).

    Returns
    -------
    dict
        ``holds``, ``label``, ``margin`` (the smallest relative margin; ``>= 0`` holds),
        ``worst_step`` (index into ``u_ref``), ``binding``, ``d_max``,
        ``exact_decrease_steps`` (steps with ``d_j = 0`` to rounding) and ``steps``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.reference import Reference
    >>> p = pendulum().replace(X=Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0])))
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(p, np.eye(2), 0.1, 10, verification=VerifyOptions(verify=False),
    ...            tube="contraction")
    >>> d.tracking_check(Reference.constant(p.x_e, p.u_e), 5)["holds"]
    True
    """
    x_ref = np.asarray(x_ref, float)
    u_ref = np.asarray(u_ref, float)
    steps = u_ref.shape[0]
    if x_ref.shape[0] != steps + 1:
        raise ValueError(f"x_ref needs one row more than u_ref, got {x_ref.shape[0]} and "
                         f"{steps}")
    P_delta = 0.5 * (np.asarray(P_delta, float) + np.asarray(P_delta, float).T)
    lam = float(term.P[0, 0] / P_delta[0, 0])
    r = float(np.sqrt(term.alpha / lam))
    e = float(wbar) * float(rho) ** (int(N) - 1)
    fx = np.asarray(f_nominal(x_ref[:-1].T, u_ref.T), float).T
    dev = x_ref[1:] - fx
    d = np.sqrt(np.maximum(np.einsum("ji,ik,jk->j", dev, P_delta, dev), 0.0))
    L = np.linalg.cholesky(P_delta)
    Li = np.linalg.inv(L)
    M = Li @ (term.Q + K.T @ term.R @ K) @ Li.T
    need = float(np.linalg.eigvalsh(0.5 * (M + M.T)).max())
    dec = (lam * (1 - rho ** 2) - need) / max(need, 1e-300)
    worst, worst_j, binding = np.inf, 0, ""
    for j in range(steps):
        margins = {"(a) ρ (r + e) + d_j ≤ r": (r - rho * (r + e) - d[j]) / r,
                   "decrease λ (1 − ρ²) ≥ λ_max": dec}
        for tag, c_x, c_u, sets in (
                ("(b)", x_ref[j], u_ref[j], ((X_prev, e, "state", "X ⊖ T_(N−1)"),
                                             (U_prev, e, "input", "U ⊖ K T_(N−1)"))),
                ("(c)", x_ref[j], u_ref[j], ((X_N, 0.0, "state", "X ⊖ T_N"),
                                             (U_N, 0.0, "input", "U ⊖ K T_N")))):
            r_max, where = _radius_limits(P_delta, K, c_x, c_u, sets)
            margins[f"{tag} facets ({where})"] = (r_max - r) / max(r, 1e-300)
        what = min(margins, key=margins.get)
        if margins[what] < worst:
            worst, worst_j, binding = float(margins[what]), j, what
    scale = np.sqrt(np.einsum("ji,ik,jk->j", x_ref[1:], P_delta, x_ref[1:]))
    exact = int(np.count_nonzero(d <= 1e-12 * np.maximum(1.0, scale)))
    return {"holds": bool(steps > 0 and worst >= 0), "margin": worst,
            "worst_step": worst_j, "binding": binding, "d_max": float(d.max(initial=0.0)),
            "exact_decrease_steps": exact, "steps": steps,
            "label": "certified (the contraction metric's hull; (b), (c) exact per facet; "
                     "d_j evaluated in floating point)"}
