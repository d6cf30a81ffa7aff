"""The terminal conditions Lemma 1 needs for every model error, not only for w = 0.

Lemma 1's candidate puts the shifted plan's last state ``x̄*_N ∈ Ω`` at
``x̄_{N−1} = x̄*_N + e_{N−1}`` with the gap ``e_{N−1} ∈ E_{N−1}`` (see
:mod:`lbnmpc.tubes.remainder`; ``E_{N−1} = A_K^{N−1} W ⊕ …`` — the paper's ``A_K^{N−1} w``
plus the remainder), then applies ``κ_f``. The candidate is feasible when, with
``V_f(x) = (x − x_e)' P (x − x_e)``, ``Ω = {V_f <= α}``:

(iii) ``f(x, κ_f(x)) ∈ Ω`` for every ``x ∈ Ω ⊕ E_{N−1}`` (robust invariance), and
(iv)  ``κ_f(Ω ⊕ E_{N−1}) ⊆ U ⊖ K_tube T_{N−1}`` and ``Ω ⊕ E_{N−1} ⊆ X ⊖ T_{N−1}``
      (the candidate's stage N−1 meets its tightened constraints).

(iv) is exact in closed form per facet: ``g'u_e + sqrt(α g'K P⁻¹K'g) + h_E(K'g) <= h``
(``h_E`` the support of the zonotope E). For (iii) we give a sufficient condition that
reduces it to (ii): if (ii) ``V_f(f(x, κ_f(x))) − V_f(x) + l(x, κ_f(x)) <= 0`` holds on the
larger level ``β = (sqrt(α) + ε)²`` with ``ε = max_{e ∈ E} ||e||_P``, then on Ω_β
``V_f(x+) <= (1 − c) V_f(x)``, ``c = λ_min(P⁻¹(Q + K'RK))``, and for ``x ∈ Ω ⊕ E ⊆ Ω_β``

    sqrt(V_f(x+)) <= ρ (sqrt(α) + ε) <= sqrt(α)   iff   sqrt(α) >= ρ ε / (1 − ρ),
    ρ = sqrt(1 − c).

So (iii) holds when ``α_needed = (ρ ε / (1 − ρ))² <= α`` and (ii) holds on Ω_β. This is
the DESIGN note's ``sqrt(V_f(x+)) + max ||w||_P <= sqrt(α)`` with the perturbation entering
before the step. Its labels: the closed forms are exact; ε is exact (vertex enumeration)
for a zonotope with few generators and an outer bound (triangle inequality) otherwise;
(ii) on Ω_β is *sampled* (samples + multistart IPOPT) unless certified by
:func:`lbnmpc.terminal.certify_decrease`. Besides, (iii) is searched directly — samples
of ``y ∈ ∂Ω`` and vertices of E, ``max V_f(f(y + e, κ_f(y + e))) / α`` — as evidence that
does not rely on the contraction bound (less conservative, never a certificate).

For a moving reference, ``κ_f(x, k) = u_r(k) + K (x − x_r(k))`` and the decrease must hold
around every reference sample: :func:`reference_decrease` checks it step by step
(sampled). Nothing here certifies the translated terminal set of a tracking run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..sets import Zonotope, as_set
from .level import check_decrease, unit_ball_samples

_VERTEX_LIMIT = 16  # generators up to which max ||e||_P is taken over all sign vectors
#: Largest ``V_f(x+)/α − 1`` of a direct sample still read as "inside Ω" (rounding).
SAMPLED_TOL = 1e-12


@dataclass(frozen=True)
class RobustTerminalReport:
    """Outcome of :func:`robust_terminal`.

    Attributes
    ----------
    holds : bool
        (iii) by the contraction bound and (iv): Lemma 1's terminal step is guaranteed
        (as far as the label says).
    label : str
        ``"certified"`` ((ii) on Ω_β certified), ``"sampled (n points, m starts)"``
        ((ii) on Ω_β searched) or ``"fails: …"`` with the first failing condition.
    alpha, beta, epsilon, rho, alpha_needed : float
        See the module docstring; ``beta = (sqrt(alpha) + epsilon)²``.
    epsilon_exact : bool
        ε by vertex enumeration (True) or the triangle-inequality outer bound (False).
    decrease_holds_at_beta : bool
    decrease_worst_at_beta : float
        Largest value of the decrease function found (or bounded) on Ω_β.
    input_margin, state_margin : float
        Smallest ``h − support`` of (iv) over the facets (>= 0 holds).
    sampled_worst : float
        Largest ``V_f(f(y + e, κ_f(y + e))) / α − 1`` over the direct samples (<= 0: the
        candidate's terminal state stayed in Ω on every sample).
    n_samples : int
        Direct samples of (iii).
    """

    holds: bool
    label: str
    alpha: float
    beta: float
    epsilon: float
    epsilon_exact: bool
    rho: float
    alpha_needed: float
    decrease_holds_at_beta: bool
    decrease_worst_at_beta: float
    input_margin: float
    state_margin: float
    sampled_worst: float
    n_samples: int

    @property
    def holds_sampled(self) -> bool:
        """(iii) held on every direct sample and (iv) holds: evidence only."""
        return (self.sampled_worst <= SAMPLED_TOL
                and min(self.input_margin, self.state_margin) >= 0)

    @property
    def margin(self) -> float:
        """The smallest of the conditions' margins, each ``>= 0`` exactly when it holds:
        ``(α − α_needed)/α``, the facet margins of (iv), ``SAMPLED_TOL − sampled_worst``
        and, when (ii) fails on Ω_β, ``−`` its worst value. ``margin >= 0`` iff
        :attr:`holds`."""
        parts = [(self.alpha - self.alpha_needed) / self.alpha, self.input_margin,
                 self.state_margin, SAMPLED_TOL - self.sampled_worst]
        if not self.decrease_holds_at_beta:
            parts.append(-max(abs(self.decrease_worst_at_beta), np.finfo(float).tiny))
        m = float(min(parts))
        return m if self.holds else min(m, -np.finfo(float).tiny)

    def to_dict(self) -> dict[str, Any]:
        """Plain floats (JSON-compatible).

        Returns
        -------
        dict
        """
        return asdict(self)


def max_p_norm(E: Zonotope, P: NDArray[np.float64]) -> tuple[float, bool]:
    """``max_{e ∈ E} ||e||_P`` and whether it is exact.

    A convex function peaks at a vertex: with at most 16 generators every sign vector
    is tried (exact); beyond, ``||P^½ c|| + Σ ||P^½ g_i||`` (an outer bound).

    Parameters
    ----------
    E : Zonotope
        The set.
    P : ndarray
        The weight.

    Returns
    -------
    value : float
        ``max_{e ∈ E} ||e||_P`` (an upper bound when not exact).
    exact : bool
        Whether it is exact.
    """
    L = np.linalg.cholesky(P)
    c, G = L.T @ E.c, L.T @ E.G
    m = G.shape[1]
    if m <= _VERTEX_LIMIT:
        signs = ((np.arange(2 ** m)[:, None] >> np.arange(m)) & 1) * 2.0 - 1.0
        pts = c[None, :] + signs @ G.T
        return float(np.sqrt(np.max(np.einsum("ij,ij->i", pts, pts)))), True
    return float(np.linalg.norm(c) + np.linalg.norm(G, axis=0).sum()), False


def _facet_margin(S, center, D, Pinv, alpha: float, E: Zonotope, what: str, dim: int
                  ) -> float:
    """Smallest ``h − H c − sqrt(α) ||D'H_i||_{P⁻¹} − h_E(D'H_i)`` over the facets, rounded
    outward: each term's floating-point error is bounded by a few ulps of the magnitudes
    summed, and that bound is subtracted, so a margin >= 0 holds in real arithmetic too
    (a facet that touches Ω ⊕ E to rounding fails instead of passing by luck)."""
    Hp = as_set(S, what, dim).to_hpolytope()
    HD = Hp.H @ D
    spread = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", HD, Pinv, HD), 0.0))
    Hc = Hp.H @ center
    sup = np.atleast_1d(E.support(HD))
    terms = np.abs(Hp.h) + np.abs(Hc) + np.sqrt(alpha) * spread + np.abs(sup)
    # The products and sums above carry n + 4 roundings each; the support and the
    # quadratic form a few more: 8 (n + 4) ulps of the magnitudes covers them.
    rounding = 8.0 * (dim + 4) * np.finfo(float).eps * terms
    return float(np.min(Hp.h - Hc - np.sqrt(alpha) * spread - sup - rounding))


def robust_terminal(plant, terminal, E_last: Zonotope, X_prev, U_prev, *,
                    n_samples: int = 4000, n_starts: int = 6, seed: int = 0,
                    certify: bool = False) -> RobustTerminalReport:
    """Check (iii) and (iv) of the module docstring for a designed terminal set.

    Parameters
    ----------
    plant : Plant
        The nominal model f (discrete time).
    terminal : TerminalSet
        ``P``, ``K``, ``α``, ``Q``, ``R``, ``x_e``, ``u_e``.
    E_last : Zonotope
        The gap set ``E_{N−1}`` (``ErrorTube.gaps[-1]``).
    X_prev, U_prev : Box or HPolytope
        ``X ⊖ T_{N−1}`` and ``U ⊖ K_tube T_{N−1}``.
    n_samples, n_starts, seed
        Sampling of (ii) on Ω_β and of the direct check.
    certify : bool
        Certify (ii) on Ω_β by branch and bound (:func:`certify_decrease`) instead of
        searching it.

    Returns
    -------
    RobustTerminalReport

    Raises
    ------
    ValueError
        For a continuous-time terminal set.
    """
    if terminal.time != "discrete":
        raise ValueError("robust_terminal is implemented for discrete-time terminal sets")
    P, K, alpha = terminal.P, terminal.K, float(terminal.alpha)
    Q, R = terminal.Q, terminal.R
    x_e, u_e = terminal.x_e, terminal.u_e
    n = plant.nx
    eps, exact = max_p_norm(E_last, P)
    Lq = Q + K.T @ R @ K
    # c = λ_min(P⁻¹ (Q + K'RK)) through the symmetric form L⁻¹ (Q + K'RK) L⁻ᵀ.
    Lc = np.linalg.cholesky(P)
    Li = np.linalg.inv(Lc)
    c = float(np.clip(np.linalg.eigvalsh(Li @ Lq @ Li.T).min(), 0.0, 1.0))
    rho = float(np.sqrt(1.0 - c))
    alpha_needed = float(np.inf) if rho >= 1.0 else float((rho * eps / (1.0 - rho)) ** 2)
    beta = float((np.sqrt(alpha) + eps) ** 2)
    if certify:
        from .certify import certify_decrease

        cert = certify_decrease(plant, P, K, Q, R, beta, x_e, u_e)
        dec_ok, dec_val = bool(cert.certified), float(cert.worst_upper_bound)
        how = "certified"
    else:
        dec_ok, dec_val, _ = check_decrease(plant, P, K, Q, R, beta, x_e, u_e,
                                            n_samples=n_samples, n_starts=n_starts,
                                            seed=seed)
        how = f"sampled ({n_samples} points, {n_starts} starts)"
    Pinv = np.linalg.inv(P)
    Pinv = 0.5 * (Pinv + Pinv.T)
    # (iv): with D the map from deviations to the constrained quantity (K for inputs, I
    # for states), a facet's support over Ω ⊕ E is sqrt(α g'D P⁻¹ D'g) + h_E(D'g).
    in_margin = (float(np.inf) if U_prev is None
                 else _facet_margin(U_prev, u_e, K, Pinv, alpha, E_last, "U", plant.nu))
    st_margin = (float(np.inf) if X_prev is None
                 else _facet_margin(X_prev, x_e, np.eye(n), Pinv, alpha, E_last, "X", n))
    sampled = _direct_samples(plant, terminal, E_last, n_samples, seed)
    reasons = []
    if alpha_needed > alpha:
        reasons.append(f"α = {alpha:.4g} is below the {alpha_needed:.4g} the contraction "
                       f"needs (ε = max ||e||_P = {eps:.4g} against sqrt(α) = "
                       f"{np.sqrt(alpha):.4g}, ρ = {rho:.6f})")
    if not dec_ok:
        reasons.append(f"(ii) fails on Ω_β, β = {beta:.4g} (worst {dec_val:.3g})")
    if in_margin < 0:
        reasons.append(f"κ_f(Ω ⊕ E_(N−1)) leaves U ⊖ K_tube T_(N−1) by {-in_margin:.3g}")
    if st_margin < 0:
        reasons.append(f"Ω ⊕ E_(N−1) leaves X ⊖ T_(N−1) by {-st_margin:.3g}")
    if sampled > SAMPLED_TOL:
        # A point the contraction bound claims is covered, seen leaving Ω: the bound's
        # premise (the decrease on Ω_β) is wrong somewhere, whatever it says.
        reasons.append(f"a direct sample leaves Ω: max V_f(x+)/α − 1 = {sampled:.3g} > 0 "
                       f"over y ∈ ∂Ω, e at vertices of E_(N−1)")
    holds = not reasons
    label = how if holds else "fails: " + reasons[0]
    return RobustTerminalReport(
        holds=holds, label=label, alpha=alpha, beta=beta, epsilon=eps, epsilon_exact=exact,
        rho=rho, alpha_needed=alpha_needed, decrease_holds_at_beta=bool(dec_ok),
        decrease_worst_at_beta=float(dec_val), input_margin=float(in_margin),
        state_margin=float(st_margin), sampled_worst=float(sampled),
        n_samples=int(n_samples))


def _direct_samples(plant, terminal, E: Zonotope, n_samples: int, seed: int) -> float:
    """``max V_f(f(y + e, κ_f(y + e))) / α − 1`` over y on ∂Ω and e at vertices of E."""
    rng = np.random.default_rng(seed)
    n = plant.nx
    P, K, alpha = terminal.P, terminal.K, float(terminal.alpha)
    Y = unit_ball_samples(n, n_samples, rng)
    Y = Y / np.maximum(np.linalg.norm(Y, axis=0, keepdims=True), 1e-300)  # the sphere
    M = np.linalg.inv(np.linalg.cholesky(P)).T
    xs = terminal.x_e[:, None] + np.sqrt(alpha) * (M @ Y)
    signs = np.where(rng.random((E.G.shape[1], Y.shape[1])) < 0.5, -1.0, 1.0)
    xs = xs + E.c[:, None] + E.G @ signs
    x = ca.SX.sym("x", n)
    dx = x - ca.DM(terminal.x_e)
    xn = plant.f_nominal(x, ca.DM(terminal.u_e) + ca.mtimes(ca.DM(K), dx)) - ca.DM(terminal.x_e)
    F = ca.Function("vplus", [x], [ca.bilin(ca.DM(P), xn, xn) / alpha - 1.0])
    return float(np.max(np.asarray(F.map(xs.shape[1])(xs))))


def reference_decrease(plant, terminal, x_ref: NDArray[np.float64],
                       u_ref: NDArray[np.float64], *, n_samples: int = 500, seed: int = 0,
                       vtol: float = 1e-12) -> dict[str, Any]:
    """Condition (ii) along a moving reference, sample by sample (sampled evidence).

    For each k with a successor, on ``Ω(k) = {(x − x_r(k))' P (x − x_r(k)) <= α}``:
    ``V_f(f(x, κ_f(x, k)) − x_r(k+1)) − V_f(x − x_r(k)) + l(x, k) <= vtol α`` with
    ``κ_f(x, k) = u_r(k) + K (x − x_r(k))`` and ``l`` the stage cost around the reference.

    Parameters
    ----------
    plant : Plant
    terminal : TerminalSet
    x_ref : ndarray, shape (T + 1, nx)
    u_ref : ndarray, shape (T + 1, nu) or (T, nu)
    n_samples : int
        Points of Ω(k) per k (the same whitened points for every k).
    seed : int
    vtol : float
        Rounding tolerance relative to α.

    Returns
    -------
    dict
        ``steps`` checked, ``holds`` per step (list of bool), ``fraction`` holding,
        ``first_failure`` (k or None), ``worst`` value / α and ``label`` ("sampled").
    """
    x_ref = np.asarray(x_ref, float)
    u_ref = np.asarray(u_ref, float)
    T = min(x_ref.shape[0] - 1, u_ref.shape[0])
    n = plant.nx
    P, K, alpha = terminal.P, terminal.K, float(terminal.alpha)
    Q, R = terminal.Q, terminal.R
    rng = np.random.default_rng(seed)
    Y = unit_ball_samples(n, n_samples, rng)
    M = np.linalg.inv(np.linalg.cholesky(P)).T
    D = np.sqrt(alpha) * (M @ Y)  # deviations, (n, S)
    x, xr, xr1 = (ca.SX.sym(s, n) for s in ("x", "xr", "xr1"))
    ur = ca.SX.sym("ur", plant.nu)
    dx = x - xr
    du = ca.mtimes(ca.DM(K), dx)
    xn = plant.f_nominal(x, ur + du) - xr1
    Pd = ca.DM(P)
    val = (ca.bilin(Pd, xn, xn) - ca.bilin(Pd, dx, dx) + ca.bilin(ca.DM(Q), dx, dx)
           + ca.bilin(ca.DM(R), du, du)) / alpha
    F = ca.Function("ref_decrease", [x, xr, xr1, ur], [val])
    S = D.shape[1]
    Fm = F.map(S * T)
    xs = (x_ref[:T, :, None] + D[None]).transpose(1, 0, 2).reshape(n, T * S)
    xrs = np.repeat(x_ref[:T].T, S, axis=1)
    xr1s = np.repeat(x_ref[1:T + 1].T, S, axis=1)
    urs = np.repeat(u_ref[:T].T, S, axis=1)
    v = np.asarray(Fm(xs, xrs, xr1s, urs)).reshape(T, S).max(axis=1)
    ok = v <= vtol
    bad = np.flatnonzero(~ok)
    return {"steps": int(T), "holds": ok.tolist(), "fraction": float(ok.mean()) if T else 1.0,
            "first_failure": int(bad[0]) if bad.size else None,
            "worst": float(v.max()) if T else 0.0,
            "label": f"sampled ({S} points per step)"}


__all__ = ["RobustTerminalReport", "max_p_norm", "reference_decrease", "robust_terminal"]
