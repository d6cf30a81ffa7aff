"""The level α of the terminal set ``Ω_α = {x : (x − x_e)' P (x − x_e) <= α}`` (eq. (9)).

α is the largest level with

(i)  ``Ω_α ⊆ X`` and ``u_e + K (x − x_e) ∈ U`` on ``Ω_α`` — exact, one closed form per
     facet: the support of the ellipsoid along ``H_i`` is ``H_i x_e + sqrt(α H_i P⁻¹ H_i')``;
(ii) the nonlinear decrease condition on ``Ω_α`` (Chen & Allgöwer 1998, the paper's [28])::

         discrete:   V_f(f(x, κ_f(x))) − V_f(x) + l(x, κ_f(x)) <= 0,
         continuous: (x − x_e)' P φ(x) − κ (x − x_e)' P (x − x_e) <= 0 with
                     φ(x) = rhs(x, κ_f(x)) − A_K (x − x_e) the nonlinear remainder.

(ii) is a nonconvex maximization over the ellipsoid. We evaluate it by dense sampling (one
mapped CasADi call for all points) plus a multistart IPOPT maximization, and bisect on α in
log scale. Sampling and local optimization only *search* for violations: the result is a
level at which none was found, with the evidence (points, starts, worst value) reported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix, as_vector, as_weight, positive
from ..sets import Box, as_set
from ..tubes.tightening import row_text
from .decrease import DecreaseBatch, decrease_function
from .linearization import Time, check_time
from .options import ipopt_options
from .sampling import unit_ball_samples


@dataclass(frozen=True, eq=False)
class LevelResult:
    """Outcome of :func:`terminal_level`.

    Attributes
    ----------
    alpha : float
        ``min(alpha_constraints, alpha_decrease)``: the level to use.
    alpha_constraints : float
        Largest level meeting (i) (``inf`` without constraints).
    alpha_decrease : float
        Largest level at which the search found no violation of (ii). When (ii) holds at
        the top of the searched range this is that top (usually ``alpha_constraints``), not
        the level where (ii) would first fail.
    decrease_violated_at : float or None
        Smallest level at which a violation of (ii) was found (None: none found). The true
        (ii) level lies in ``[alpha_decrease, decrease_violated_at)``.
    binding : {"constraints", "decrease"}
        Which condition sets α.
    binding_facet : str or None
        The facet of X or U that sets ``alpha_constraints``.
    facet_alphas : tuple of (str, float)
        The closed-form level of every facet.
    worst_value : float
        Maximum of the decrease function found on ``Ω_alpha`` (<= tolerance).
    worst_point : ndarray
        Where it was found.
    n_points : int
        Sampled points per level checked.
    n_starts : int
        NLP starts per level checked.
    n_levels : int
        Levels checked in the bisection.
    n_nlp_levels : int
        Of those, levels where the multistart NLP ran too (the others: samples only).
    time : str
    kappa : float or None
    settings : dict
        The search settings used.
    """

    alpha: float
    alpha_constraints: float
    alpha_decrease: float
    decrease_violated_at: float | None
    binding: str
    binding_facet: str | None
    facet_alphas: tuple[tuple[str, float], ...]
    worst_value: float
    worst_point: NDArray[np.float64]
    n_points: int
    n_starts: int
    n_levels: int
    n_nlp_levels: int = 0
    time: str = "discrete"
    kappa: float | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and floats (JSON-compatible).

        Returns
        -------
        dict
        """
        d = asdict(self)
        d["worst_point"] = np.asarray(self.worst_point).tolist()
        d["facet_alphas"] = [[name, float(a)] for name, a in self.facet_alphas]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LevelResult:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            A document of :meth:`to_dict`.

        Returns
        -------
        LevelResult
        """
        d = dict(data)
        d["worst_point"] = np.asarray(d["worst_point"], float)
        d["facet_alphas"] = tuple((str(n), float(a)) for n, a in d["facet_alphas"])
        return cls(**d)


# ---------------------------------------------------------------------------- (i)
class OutsideConstraintError(ValueError):
    """x_e (or u_e) lies outside, or on, a facet of X (or U) that restricts Ω: α = 0.

    Attributes
    ----------
    set : {"X", "U"}
        Which constraint set.
    facet : int
        Row of the set's halfspace form ``H v <= h`` (Box rows: upper bounds, then lower).
    facet_name : str
        The row written with the state or input names.
    margin : float
        ``h_i − H_i x_e`` (or ``− H_i u_e``): <= 0.
    message : str
        The explanation (``str(error)``).
    """

    def __init__(self, message: str, set: str, facet: int, facet_name: str,
                 margin: float) -> None:
        super().__init__(message)
        self.set = set
        self.facet = facet
        self.facet_name = facet_name
        self.margin = margin


def _facet_names(S, names: tuple[str, ...], what: str) -> list[str]:
    if isinstance(S, Box):
        n = S.dim
        return ([f"{what}: {names[i]} <= {S.ub[i]:g}" for i in range(n)]
                + [f"{what}: {names[i]} >= {S.lb[i]:g}" for i in range(n)])
    # Rows by the states' / inputs' names (a tightened box is an HPolytope with the
    # box's rows: "q2 <= 133.7", not "H[2] · x <= 133.7").
    return [f"{what}: facet {i} ({row_text(S.H[i], S.h[i], names)})"
            for i in range(S.n_facets)]


#: Relative amount by which :func:`constraint_level` shrinks each facet's level: Ω then
#: lies strictly inside the facet in real arithmetic, by far more than the rounding of
#: the closed form, so a check with outward rounding (the robust terminal conditions'
#: (iv), whose state rows coincide with (i) in real arithmetic) confirms it instead of
#: deciding a touching facet by the last bit.
ROUNDING_ROOM = 1e-9


def constraint_level(P: ArrayLike, K: ArrayLike, X=None, U=None,
                     x_e: ArrayLike | None = None, u_e: ArrayLike | None = None, *,
                     state_names: tuple[str, ...] = (), input_names: tuple[str, ...] = ()
                     ) -> tuple[float, str | None, tuple[tuple[str, float], ...]]:
    """Largest α with ``Ω_α ⊆ X`` and ``u_e + K (Ω_α − x_e) ⊆ U`` — condition (i), exact.

    Per facet ``H_i x <= h_i``: ``α <= (h_i − H_i x_e)² / (H_i P⁻¹ H_i')``, times
    ``1 −`` ``ROUNDING_ROOM``; for U the direction is ``G_i K``. ``K`` is the terminal
    gain (sign convention of :mod:`lbnmpc.terminal`); for the tube MPC, X and U are the
    tightened sets ``X ⊖ C_N`` and ``U ⊖ K_tube C_N``.

    Parameters
    ----------
    P, K : array_like
        Terminal weight and feedback.
    X, U, x_e, u_e : optional
        State and input sets (Box or HPolytope) and the equilibrium (default zeros).
    state_names, input_names : tuple of str
        Names for the facets in messages.

    Returns
    -------
    alpha : float
        ``inf`` when there are no constraints (or none restricts the ellipsoid).
    facet : str or None
        The binding facet.
    facet_alphas : tuple of (name, alpha_i)

    Raises
    ------
    OutsideConstraintError
        (a ValueError) When x_e (or u_e) lies outside or on the boundary of a facet that
        restricts the ellipsoid: α would be 0. The message names the facet by the
        state's or input's name.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> from lbnmpc.terminal import constraint_level
    >>> alpha, facet, _ = constraint_level(np.eye(2), np.zeros((1, 2)),
    ...                                     X=Box([-1, -2], [1, 2]), U=Box([-1], [1]))
    >>> round(float(alpha), 6)      # the largest x'x <= α inside X: 1 (rounded inward)
    1.0
    """
    P = as_matrix(P, "P")
    n = P.shape[0]
    K = as_matrix(K, "K", (None, n))
    m = K.shape[0]
    x_e = np.zeros(n) if x_e is None else as_vector(x_e, "x_e", n)
    u_e = np.zeros(m) if u_e is None else as_vector(u_e, "u_e", m)
    Pinv = np.linalg.inv(P)
    Pinv = 0.5 * (Pinv + Pinv.T)
    out: list[tuple[str, float]] = []
    for S, what, center, D, names, nd in ((X, "X", x_e, np.eye(n), state_names, n),
                                          (U, "U", u_e, K, input_names, m)):
        if S is None:
            continue
        S = as_set(S, what, nd)
        names = tuple(names) or tuple(f"{'x' if what == 'X' else 'u'}{i + 1}"
                                      for i in range(nd))
        Hp = S.to_hpolytope()
        fnames = _facet_names(S, names, what)
        HD = Hp.H @ D  # direction of facet i in x-deviation coordinates
        spread = np.einsum("ij,jk,ik->i", HD, Pinv, HD)
        margin = Hp.h - Hp.H @ center
        scale = np.maximum(1.0, np.abs(Hp.h))
        for i in range(Hp.n_facets):
            flat = spread[i] <= 1e-14 * max(1.0, np.abs(HD[i]).max() ** 2) * np.abs(Pinv).max()
            if margin[i] < 0 or (margin[i] <= 1e-12 * scale[i] and not flat):
                where = "x_e" if what == "X" else "u_e"
                pos = "outside" if margin[i] < 0 else "on the boundary of"
                raise OutsideConstraintError(
                    f"{where} = {center} lies {pos} {what} at facet '{fnames[i]}' "
                    f"(margin h_i − H_i {where} = {margin[i]:.6g}): no ellipsoid around x_e "
                    f"fits, α = 0. Move the equilibrium into the interior or relax {what}",
                    what, i, fnames[i], float(margin[i]))
            out.append((fnames[i], float(np.inf) if flat
                        else float(margin[i] ** 2 / spread[i]) * (1.0 - ROUNDING_ROOM)))
    if not out:
        return float(np.inf), None, ()
    i = int(np.argmin([a for _, a in out]))
    alpha = out[i][1]
    return alpha, (out[i][0] if np.isfinite(alpha) else None), tuple(out)


# ---------------------------------------------------------------------------- (ii)
def _violation_value(v: Any) -> float:
    """The value of (ii) at a point as a float, NaN as +inf (a violation)."""
    v = float(v)
    return np.inf if v != v else v


class _DecreaseSearch:
    """Sampling + multistart NLP maximization of the decrease function over ``Ω_α``.

    The NLP is built once with α as a parameter and reused for every level and start.
    Whitened coordinates ``x = x_e + sqrt(α) L⁻ᵀ y`` (``P = L L'``) turn the ellipsoid
    into the unit ball ``y'y <= 1`` at every α, which keeps IPOPT well scaled.
    """

    def __init__(self, F: ca.Function, batch: DecreaseBatch, P, x_e, n_samples: int,
                 n_starts: int, seed: int, vtol: float):
        n = P.shape[0]
        self.n = n
        self.x_e = np.asarray(x_e, float)
        L = np.linalg.cholesky(P)
        self.M = np.linalg.inv(L).T
        self.F = F
        self.rng = np.random.default_rng(seed)
        self.Y = unit_ball_samples(n, n_samples, self.rng)
        # all samples at once, built once for every level: the model mapped on numpy
        # buffers, the quadratic forms by numpy (DecreaseBatch)
        self.batch = batch
        self.n_starts = int(n_starts)
        self.vtol = vtol
        y = ca.SX.sym("y", n)
        a = ca.SX.sym("alpha")
        scale = ca.SX.sym("scale")
        xs = ca.DM(self.x_e) + ca.sqrt(a) * ca.mtimes(ca.DM(self.M), y)
        # The objective is divided by the spread of the sampled values at this level: with
        # a tiny τ the decrease function is ~1e-11 α, far below IPOPT's absolute tolerances,
        # and unscaled IPOPT would stop at its starting point.
        self.solver = ca.nlpsol("decrease_search", "ipopt",
                                {"x": y, "p": ca.vertcat(a, scale), "f": -F(xs) / scale,
                                 "g": ca.dot(y, y)}, ipopt_options())
        self.last_best: NDArray[np.float64] | None = None
        self.MY: NDArray[np.float64] | None = None
        # Directions (unit-ball coordinates) where the NLP found (ii) violated: checked with
        # the samples at every later level, so a bisection need not run the NLP per level.
        self.bad_dirs: list[NDArray[np.float64]] = []

    def points(self, alpha: float, Y: NDArray[np.float64],
               MY: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """``x_e + sqrt(alpha) M Y`` (``MY``: ``M @ Y`` if already known)."""
        return self.x_e[:, None] + np.sqrt(alpha) * (self.M @ Y if MY is None else MY)

    def check(self, alpha: float, use_nlp: bool = True
              ) -> tuple[float, NDArray[np.float64]]:
        """Worst value found on ``Ω_alpha`` and where."""
        if self.MY is None:
            # M @ Y does not depend on α: one product for every level, not one per level
            # (a (n, n) x (n, 2000) product wakes all of OpenBLAS's threads, which then
            # spin beside the IPOPT solves that follow on a loaded 2-core machine).
            self.MY = self.M @ self.Y
        vals = self.batch(self.points(alpha, self.Y, self.MY).T)
        # A point where the condition is not a number (the model undefined there) is a
        # violation: ``v > best`` is False for NaN, which would accept the level.
        vals = np.where(np.isnan(vals), np.inf, vals)
        j = int(np.argmax(vals))
        best_val, best_y = float(vals[j]), self.Y[:, j]
        for y in self.bad_dirs:
            v = _violation_value(self.F(self.points(alpha, y[:, None]).ravel()))
            if v > best_val:
                best_val, best_y = v, y
        spread = float(np.max(np.abs(vals)))
        if not np.isfinite(spread) or spread <= 0:
            spread = 1.0
        if use_nlp and self.n_starts > 0:
            n_top = max(1, self.n_starts // 2)
            starts = [self.Y[:, i] for i in np.argsort(vals)[::-1][:n_top]]
            if self.last_best is not None:
                starts[-1] = self.last_best
            while len(starts) < self.n_starts:
                g = self.rng.standard_normal(self.n)
                starts.append(g / np.linalg.norm(g) * self.rng.random() ** (1 / self.n))
            for y0 in starts:
                sol = self.solver(x0=y0, p=[alpha, spread], lbg=-np.inf, ubg=1.0)
                y = np.asarray(sol["x"]).ravel()
                r = np.linalg.norm(y)
                if r > 1:  # IPOPT may end a hair outside the ball: project back
                    y = y / r
                v = _violation_value(self.F(self.points(alpha, y[:, None]).ravel()))
                if v > best_val:
                    best_val, best_y = v, y
        self.last_best = best_y
        return best_val, self.points(alpha, best_y[:, None]).ravel()

    def violated(self, alpha: float, value: float) -> bool:
        return value > self.vtol * alpha


def check_decrease(plant, P: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike,
                   level: float, x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
                   *, n_samples: int = 2000, n_starts: int = 6, seed: int = 0,
                   vtol: float = 1e-14, extra_cost: ca.Function | None = None
                   ) -> tuple[bool, float, NDArray[np.float64]]:
    """Search for a violation of the decrease condition (ii) on ``Ω_level`` (discrete).

    Sampled and optimized (the same search :func:`terminal_level` runs per level), so a
    ``True`` is evidence — no violation found among ``n_samples`` points and
    ``n_starts`` IPOPT starts —, not a certificate (see
    :func:`lbnmpc.terminal.certify_decrease` for that).

    Parameters
    ----------
    plant, P, K, Q, R, x_e, u_e, extra_cost
        As in :func:`decrease_function`.
    level : float
        The level α of ``Ω_level``.
    n_samples, n_starts, seed, vtol
        Sampled points, IPOPT starts, random seed, relative tolerance on the value.

    Returns
    -------
    holds : bool
        No value above ``vtol · level`` was found.
    worst_value : float
        Largest value of the decrease function found.
    worst_point : ndarray
        Where.
    """
    n = plant.nx
    P = as_weight(P, "P", n, definite=True)
    level = positive(level, "level")
    x_e = plant.x_e if x_e is None else as_vector(x_e, "x_e", n)
    F = decrease_function(plant, P, K, Q, R, x_e, u_e, extra_cost=extra_cost)
    batch = DecreaseBatch(plant, P, K, Q, R, x_e, u_e, extra_cost=extra_cost,
                          chunk=int(n_samples))
    search = _DecreaseSearch(F, batch, P, x_e, int(n_samples), int(n_starts), seed, vtol)
    v, xw = search.check(level, use_nlp=True)
    return not search.violated(level, v), float(v), xw


def terminal_level(plant, P: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike,
                   X=None, U=None, x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
                   time: Time = "discrete", kappa: float | None = None, *,
                   n_samples: int = 2000, n_starts: int = 6, seed: int = 0,
                   rtol: float = 1e-3, vtol: float = 1e-14, alpha_max: float | None = None,
                   ) -> LevelResult:
    """The largest level α of ``Ω_α`` (eq. (9)) meeting conditions (i) and (ii).

    Parameters
    ----------
    plant : Plant
        Supplies the nominal model ``f`` (discrete) or ``rhs`` (continuous), names, and
        the default ``X``, ``U``, ``x_e``, ``u_e``.
    P, K : array_like
        Terminal weight (eq. (8)) and the terminal gain
        (``κ_f(x) = u_e + K (x − x_e)``, sign convention of :mod:`lbnmpc.terminal`).
    Q, R : array_like
        Stage weights of ``l`` in (ii) (discrete time).
    X, U : Box or HPolytope, optional
        State and input sets for (i) — pass the *tightened* sets ``X ⊖ C_N``,
        ``U ⊖ K_tube C_N`` for the tube MPC. Default: the plant's own.
    x_e, u_e : array_like, optional
        Equilibrium; default the plant's.
    time : {"discrete", "continuous"}
    kappa : float, optional
        Continuous time: the Chen–Allgöwer margin used for P (required there).
    n_samples : int
        Points sampled per level (sphere and interior of the ellipsoid).
    n_starts : int
        IPOPT starts per level: the best sampled points, the previous level's worst point,
        and random points.
    seed : int
        Seed of the sampler.
    rtol : float
        Bisection stops when ``hi / lo <= 1 + rtol`` (log-scale bisection).
    vtol : float
        (ii) counts as violated when the decrease function exceeds ``vtol · α`` (rounding
        in ``V_f(x+) − V_f(x)`` is of order 1e-16 α; a looser tolerance would hide real
        violations when τ is tiny, since the decrease margin is then only τ |x − x_e|²).
    alpha_max : float, optional
        Top of the (ii) search. Default ``alpha_constraints``; a larger value also brackets
        the level where (ii) alone would fail (reported in ``alpha_decrease``).

    Returns
    -------
    LevelResult

    Raises
    ------
    ValueError
        x_e/u_e outside or on a facet of X/U (names it), or (ii) violated at every level
        down to 1e-14 of the start (α = 0: τ too small or a bad linearization).
    """
    check_time(time)
    n, m = plant.nx, plant.nu
    P = as_weight(P, "P", n, definite=True)
    K = as_matrix(K, "K", (m, n))
    x_e = plant.x_e if x_e is None else as_vector(x_e, "x_e", n)
    u_e = plant.u_e if u_e is None else as_vector(u_e, "u_e", m)
    X = plant.X if X is None else as_set(X, "X", n)
    U = plant.U if U is None else as_set(U, "U", m)
    rtol = positive(rtol, "rtol")
    alpha_c, facet, facet_alphas = constraint_level(
        P, K, X, U, x_e, u_e, state_names=plant.state_names, input_names=plant.input_names)
    F = decrease_function(plant, P, K, Q, R, x_e, u_e, time, kappa)
    batch = DecreaseBatch(plant, P, K, Q, R, x_e, u_e, time, kappa, chunk=int(n_samples))
    search = _DecreaseSearch(F, batch, P, x_e, int(n_samples), int(n_starts), seed, vtol)
    counts = {"levels": 0, "nlp": 0}

    def check(a, full):
        counts["levels"] += 1
        counts["nlp"] += int(full)
        v, xw = search.check(a, use_nlp=full)
        return search.violated(a, v), v, xw

    def bracket(top, full, step=10.0, known_bad=False):
        """Log-scale bisection below ``top``: (lo verified, hi violated or None, value, x).

        Steps down by ``step``, squaring it after each failure (capped at 10), so a level
        known to be close costs few checks. ``known_bad`` skips the check at ``top`` (the
        caller has just seen it violated with the same ``full``).
        """
        if not known_bad:
            bad, v, xw = check(top, full)
            if not bad:
                return top, None, v, xw
        hi, lo = top, top / step
        while True:
            lbad, lv, lx = check(lo, full)
            if not lbad:
                break
            step = min(10.0, step * step)
            hi, lo = lo, lo / step
            if lo < 1e-14 * top:
                raise ValueError(
                    f"the nonlinear decrease condition (ii) fails at every level down to "
                    f"α = {lo:.3g} (worst value {lv:.3g} at x = {lx}): α = 0. Increase τ (it "
                    f"sets the room left for the nonlinear remainder) or check that (x_e, u_e) "
                    f"is the equilibrium the linearization used")
        while hi / lo > 1.0 + rtol:
            mid = float(np.sqrt(lo * hi))
            mbad, mv, mx = check(mid, full)
            if mbad:
                hi = mid
            else:
                lo, lv, lx = mid, mv, mx
        return lo, hi, lv, lx

    top = alpha_c if alpha_max is None else positive(alpha_max, "alpha_max")
    top_bad = False
    if not np.isfinite(top):
        # no finite constraint level: grow from 1 until samples show a violation (or 1e12)
        top = 1.0
        while not (top_bad := check(top, False)[0]) and top < 1e12:
            top *= 10.0
    # Phase 1, samples only (one mapped call per level): any violation a sample shows is
    # real, so the bracket's upper end is final. Phase 2 lets the NLP confirm the lower end
    # and, only if it finds a violation the samples missed, bisects again below it.
    lo, hi, lo_v, lo_x = bracket(top, False, known_bad=top_bad)
    bad, v, xw = check(lo, True)
    while bad:
        # The NLP found a violation the samples missed: its direction joins the samples
        # (search.bad_dirs) and the bisection below runs on samples again; the NLP only
        # confirms its result. The level returned is NLP-checked as before (the chain
        # nx = 48, N = 20: 4 NLP levels instead of 22; the search 4.4 → 2.8 s, profiled).
        search.bad_dirs.append(np.array(search.last_best, float))
        lo, hi, lo_v, lo_x = bracket(lo, False, step=1.0 + 10 * rtol, known_bad=True)
        bad, v, xw = check(lo, True)
    lo_v, lo_x = v, xw
    violated_at = hi
    alpha_d = float(lo)
    if alpha_d >= alpha_c:
        alpha, binding = float(alpha_c), "constraints"
        if alpha_d > alpha_c:  # searched beyond alpha_c: report the value at alpha itself
            _, lo_v, lo_x = check(alpha, True)
    else:
        alpha, binding = alpha_d, "decrease"
    return LevelResult(
        alpha=alpha, alpha_constraints=float(alpha_c), alpha_decrease=alpha_d,
        decrease_violated_at=None if violated_at is None else float(violated_at),
        binding=binding, binding_facet=facet if binding == "constraints" else None,
        facet_alphas=facet_alphas, worst_value=float(lo_v), worst_point=np.asarray(lo_x),
        n_points=int(search.Y.shape[1]), n_starts=int(n_starts), n_levels=counts["levels"],
        n_nlp_levels=counts["nlp"],
        time=time, kappa=None if kappa is None else float(kappa),
        settings={"n_samples": int(n_samples), "n_starts": int(n_starts), "seed": int(seed),
                  "rtol": float(rtol), "vtol": float(vtol),
                  "alpha_max": None if alpha_max is None else float(alpha_max)})


__all__ = ["LevelResult", "OutsideConstraintError", "check_decrease", "constraint_level",
           "terminal_level", "unit_ball_samples"]
