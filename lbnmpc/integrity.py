"""Integrity by recomputation: a design's derived data computed again from its primary data.

A design file is data anyone can edit, and a gzip CRC is recomputed by anyone. So
nothing derived is taken on trust: from the primary data — the plant, ``Q``, ``R``, ``N``,
``W``, the remainder bound, ``K_tube``, the terminal ``K``, ``P``, ``α`` and the region W
was bounded over — :func:`recompute` derives again

* the linearization ``A, B`` at ``(x_e, u_e)`` (CasADi AD, :func:`~lbnmpc.terminal.linearize`);
* the gaps ``E_0 = W``, ``E_{j+1} = A_K E_j ⊕ R`` and the tube ``T_{k+1} = T_k ⊕ E_k``
  (:func:`~lbnmpc.tubes.gap_sets`, :func:`~lbnmpc.tubes.stage_tube`, exact zonotopes);
  for a contraction tube, the metric re-established (the Jacobian hull recomputed from
  the plant, ρ and ``w̄`` at its and W's (or W_poly's) vertices; labelled certified) and
  the ellipsoids ``T_k = {|e|_{P_δ} <= s_k}`` and the gaps from ρ, ``w̄``, ``P_δ`` — or,
  for its difference-inclusion sets, the stored hull's vertices covering the recomputed
  ones and the sets from them (compared by support values). W and W_poly are primary
  data: ``lbnmpc verify`` samples the model error against both;
* the tightened sets ``X ⊖ T_k``, ``U ⊖ K_tube T_k``, their offsets and margins
  (:func:`~lbnmpc.tubes.tighten`, exact);
* condition (i) of the terminal set at the stored α, ``Ω ⊆ X ⊖ T_N`` and
  ``κ_f(Ω) ⊆ U ⊖ K_tube T_N`` (closed form per facet, exact),
* a stored terminal polytope's robust invariance, re-certified from its rows and box
  (:func:`~lbnmpc.terminal.check_terminal_polytope`; labelled certified, not exact),

and checks the primary data itself (``Q ⪰ 0``, ``R ≻ 0``, ``P ≻ 0`` symmetric; the
terminal set's equilibrium and weights those of the design). Every comparison allows
rounding only: ``|a − b| <= RTOL · max(1, |b|)`` entrywise. Every item but the terminal
polytope's is labelled ``exact``: the recomputation is deterministic, no sampling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .sets import Box, Ellipsoid, VPolytope, intersect_box
from .terminal import (
    check_contraction_terminal,
    check_terminal_polytope,
    constraint_level,
    linearize,
)
from .tubes import gap_sets, stage_tube, tighten
from .tubes.contraction import metric_size, recertify_rate
from .tubes.path import path_tightening
from .tubes.tightening import paired_numbers

#: Relative tolerance of a recomputed number against the stored one: rounding only (the
#: same computation on another BLAS differs in the last digits, a tampered file by more).
RTOL = 1e-9


@dataclass(frozen=True)
class IntegrityItem:
    """One recomputed quantity.

    Attributes
    ----------
    name : str
        What was recomputed (``"tube T_k"``).
    holds : bool
        Stored and recomputed agree to rounding.
    label : str
        How it is established: ``"exact (recomputed)"``, or ``"certified (LP duality,
        interval)"`` for a terminal polytope.
    detail : str
        Where they differ first, or what was compared.
    """

    name: str
    holds: bool
    label: str
    detail: str = ""


@dataclass(frozen=True)
class IntegrityReport:
    """The result of :func:`recompute`.

    Attributes
    ----------
    items : tuple of IntegrityItem
    """

    items: tuple[IntegrityItem, ...]

    @property
    def holds(self) -> bool:
        """Every item holds."""
        return all(i.holds for i in self.items)

    @property
    def failed(self) -> tuple[IntegrityItem, ...]:
        """The items that do not hold."""
        return tuple(i for i in self.items if not i.holds)

    def first_failure(self) -> str:
        """One line: the first failed item and where it differs ("" when all hold)."""
        bad = self.failed
        if not bad:
            return ""
        more = f" (and {len(bad) - 1} more: {', '.join(i.name for i in bad[1:])})" \
            if len(bad) > 1 else ""
        return f"{bad[0].name}: {bad[0].detail}{more}"


class _Mismatch(Exception):
    """Stored and recomputed differ (internal to :func:`recompute`)."""


def _same(stored: Any, new: Any, what: str) -> None:
    a, b = np.asarray(stored, float), np.asarray(new, float)
    if a.shape != b.shape:
        raise _Mismatch(f"{what}: shape {a.shape} stored, {b.shape} recomputed")
    both_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
    diff = np.where(both_inf, 0.0, np.abs(a - b))
    tol = RTOL * np.maximum(1.0, np.where(np.isfinite(b), np.abs(b), 0.0))
    bad = ~(diff <= tol)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise _Mismatch(f"{what}{list(idx) if idx else ''}: stored {a[idx]!r}, "
                        f"recomputed {b[idx]!r}")


def _directions(n: int) -> np.ndarray:
    """Fixed directions a vertex set is compared by: the axes both ways and 32 more."""
    rng = np.random.default_rng(0)
    return np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(32, n))])


def _covers(stored: Any, fresh: Any) -> bool:
    """Every recomputed hull vertex in the convex hull of the stored ones (an LP each, to
    a relative 1e-9; equal lists pass at once)."""
    a = np.hstack([stored.A.reshape(len(stored.A), -1), stored.B.reshape(len(stored.B), -1)])
    b = np.hstack([fresh.A.reshape(len(fresh.A), -1), fresh.B.reshape(len(fresh.B), -1)])
    if a.shape == b.shape and np.array_equal(a, b):
        return True
    tol = 1e-9 * max(float(np.abs(a).max(initial=0.0)), 1e-300)
    return bool(np.all(VPolytope(a).contains(b, tol=tol)))


def _item(name: str, fn) -> IntegrityItem:
    try:
        detail = fn() or ""
        return IntegrityItem(name, True, "exact (recomputed)", detail)
    except _Mismatch as exc:
        return IntegrityItem(name, False, "exact (recomputed)", str(exc))
    except ValueError as exc:  # the recomputation itself refuses the primary data
        return IntegrityItem(name, False, "exact (recomputed)",
                             f"cannot be recomputed: {' '.join(str(exc).split())[:200]}")


def recompute(d: Any) -> IntegrityReport:
    """Recompute every derived quantity of ``d`` from its primary data and compare.

    Parameters
    ----------
    d : lbnmpc.Design
        (Typed loosely: :meth:`lbnmpc.Design.load` calls this, so this module cannot
        import :mod:`lbnmpc.design`.)

    Returns
    -------
    IntegrityReport
        One item per quantity; :attr:`IntegrityReport.holds` is the verdict.

    Examples
    --------
    >>> from dataclasses import replace
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design import design
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), Q=np.eye(2), R=0.1, N=5,
    ...            verification=VerifyOptions(verify=False), tube="remainder")
    >>> recompute(d).holds
    True
    >>> from lbnmpc.sets import Zonotope
    >>> T = d.tube[-1]
    >>> bad = replace(d, tube=d.tube[:-1] + (Zonotope(T.c, 0.5 * T.G),))
    >>> recompute(bad).first_failure().split(":")[0]
    'tube T_k'
    """
    plant, term, N = d.plant, d.terminal, d.N
    items = [_item("primary data", lambda: _primary(d))]

    def lin() -> str:
        A, B = linearize(plant)
        _same(term.A, A, "terminal.A")
        _same(term.B, B, "terminal.B")
        return "A, B by AD at (x_e, u_e)"

    items.append(_item("linearization A, B", lin))
    A_K = term.A + term.B @ d.K_tube
    try:
        region = d.W_region
    except ValueError as exc:  # the region is data too: a mangled one fails an item
        region = None
        items.append(IntegrityItem("W's region (diagnostics.W)", False, "exact (recomputed)",
                                   f"cannot be read: {' '.join(str(exc).split())[:200]}"))
    X = intersect_box(plant.X, None if region is None else region[0])
    U = intersect_box(plant.U, None if region is None else region[1])
    metric = getattr(d, "contraction", None)
    init = getattr(d, "initial_set", None)
    if metric is not None:
        items.append(_metric_item(d, X, U))
        tube, gaps = metric.stage_sets(N, d.K_tube)
    elif init is not None:
        items.append(_item("invariant error set E (tube-MPC initial constraint)",
                           lambda: _rpi_check(d, A_K, X, U)))
        tube, gaps = (init,) * (N + 1), (init,) * N
    else:
        gaps = gap_sets(A_K, d.W, d.remainder, N)
        tube = stage_tube(gaps)

    def gap_check() -> str:
        if not d.gaps:  # format 1 stored no gaps: the tube alone is compared
            return "not stored (format 1)"
        for k, (Z, Z2) in enumerate(zip(d.gaps, gaps, strict=True)):
            _same(Z.c, Z2.c, f"gaps[{k}].c")
            _same(Z.G, Z2.G, f"gaps[{k}].G")
        return (f"E_0..E_{N - 1}: the difference inclusion's sets' interval hulls"
                if metric is not None and metric.ldi else
                f"E_0..E_{N - 1} from ρ, w̄ and P_δ" if metric is not None else
                "every E_k is the invariant set E" if init is not None else
                f"E_0..E_{N - 1} from W, A_K = A + B K_tube and the remainder")

    items.append(_item("gaps E_k", gap_check))

    def tube_check() -> str:
        if len(d.tube) != len(tube):
            raise _Mismatch(f"{len(d.tube)} stages stored, N + 1 = {len(tube)} recomputed")
        for k, (Z, Z2) in enumerate(zip(d.tube, tube, strict=True)):
            if type(Z) is not type(Z2):
                raise _Mismatch(f"tube[{k}]: a {type(Z).__name__} stored, a "
                                f"{type(Z2).__name__} recomputed")
            if isinstance(Z2, VPolytope):
                # by support values, not vertex lists: Qhull on another machine may keep
                # or drop a point within rounding of a facet
                D = _directions(Z2.dim)
                _same(Z.support(D), Z2.support(D), f"tube[{k}] (support values)")
                continue
            _same(Z.c, Z2.c, f"tube[{k}].c")
            if isinstance(Z2, Ellipsoid):
                _same(Z.P, Z2.P, f"tube[{k}].P")
                _same(Z.alpha, Z2.alpha, f"tube[{k}].alpha")
            else:
                _same(Z.G, Z2.G, f"tube[{k}].G")
        return ("T_k = G_0 ⊕ … ⊕ G_(k−1), G_(j+1) = conv ∪ M_i G_j (the hull's vertices)"
                if metric is not None and metric.ldi else
                "T_k = {|e|_P <= s_k}, s_(k+1) = s_k + ρ^k w̄" if metric is not None else
                "every T_k is the invariant set E" if init is not None else
                f"T_0..T_{N} = sums of the gaps")

    items.append(_item("tube T_k", tube_check))

    def tightening_check() -> str:
        tg = tighten(X, U, d.K_tube, tube, state_names=plant.state_names,
                     input_names=plant.input_names)
        for which, k, field, a, b in paired_numbers(d.tightening, tg):
            if field == "stages":
                raise _Mismatch(f"tightening.{which}: {a} stages stored, {b} recomputed")
            _same(a, b, f"tightening.{which}" + ("" if k is None else f"[{k}].{field}"))
        return "X ⊖ T_k and U ⊖ K_tube T_k of the plant's sets ∩ W's region"

    items.append(_item("tightened sets and offsets", tightening_check))

    def level_check() -> str:
        try:
            a_i = constraint_level(term.P, term.K, X=d.X_tight[N], U=d.U_tight[N],
                                   x_e=plant.x_e, u_e=plant.u_e)[0]
        except ValueError as exc:  # x_e on or outside a tightened facet
            raise _Mismatch(f"no terminal set fits the stage-N tightened sets "
                            f"({' '.join(str(exc).split())[:160]})") from None
        if not term.alpha <= a_i * (1 + RTOL):
            raise _Mismatch(f"α = {term.alpha!r} exceeds the largest level inside the "
                            f"stage-N tightened sets, {a_i!r}")
        return f"α = {term.alpha:.6g} <= {a_i:.6g}"

    items.append(_item("terminal condition (i) at the stored α", level_check))
    if metric is not None and term.settings.get("method") == "contraction":

        def ct_check() -> str:
            m, what = check_contraction_terminal(term, metric.P, d.K_tube, metric.rho,
                                                 metric.wbar, N, d.X_tight[N], d.U_tight[N],
                                                 d.X_tight[N - 1], d.U_tight[N - 1])
            if not m >= 0:
                raise _Mismatch(f"the contraction terminal set fails {what} (relative "
                                f"margin {m:.3g})")
            return f"smallest relative margin {m:.3g} ({what})"

        items.append(_item("terminal step of Lemma 1 (contraction metric)", ct_check))
    if getattr(d, "terminal_polytope", None) is not None:
        items.append(_polytope_item(d))
    if plant.constraints is not None or getattr(d, "path_tightening", None) is not None:
        items.append(_item("path constraints' offsets c_k",
                           lambda: _path_check(d, X, U, gaps, init is not None)))
    return IntegrityReport(tuple(items))


def _path_check(d: Any, X: Any, U: Any, gaps: Any, constant: bool) -> str:
    """The nonlinear path constraints' tightening recomputed from the plant and the
    tube's gaps, compared bit for bit."""
    pt = d.path_tightening
    if pt is None or d.plant.constraints is None:
        raise _Mismatch("path constraints without their tightening (or the reverse)")
    hx = X if isinstance(X, Box) else X.interval_hull()
    hu = U if isinstance(U, Box) else U.interval_hull()
    new = path_tightening(d.plant, d.K_tube, gaps, hx, hu, constant=constant)
    for name in ("offsets", "J_lo", "J_hi", "box_lb", "box_ub", "g_e", "terminal_scale"):
        _same(getattr(pt, name), getattr(new, name), f"path_tightening.{name}")
    if pt.names != new.names or pt.constant != new.constant:
        raise _Mismatch("path_tightening: names or the constant flag differ")
    term = d.terminal
    rx, ru = pt.terminal_rows(d.plant.constraints.g, d.plant.nx, d.plant.x_e, d.plant.u_e, d.N)
    if getattr(d, "terminal_polytope", None) is None:
        # Ω and κ_f(Ω) inside the rows that imply g(x, κ_f(x)) + c_N <= 0: condition (i)
        a_g = constraint_level(term.P, term.K, X=rx, U=ru, x_e=term.x_e, u_e=term.u_e)[0]
        if not term.alpha <= a_g * (1 + RTOL):
            raise _Mismatch(f"Ω leaves the path constraints' terminal rows (α = "
                            f"{term.alpha!r}, largest level inside them {a_g!r})")
    return (f"c_0..c_{d.N} of {len(pt.names)} rows from the gaps (certified); Ω inside "
            f"their terminal rows")


def _metric_item(d: Any, X: Any, U: Any) -> IntegrityItem:
    """The contraction metric re-established from the plant: the Jacobian hull over the
    region recomputed (certified interval enclosure) inside the stored one, the stored ρ
    at least the rate :func:`~lbnmpc.tubes.contraction.recertify_rate` certifies (the
    P-norm of ``A_i + B_i K_tube`` at every recomputed vertex, or the S-procedure's bound
    with the stored multipliers), and ``w̄`` at least
    ``max_{w ∈ W} |w|_P`` (W's vertices)."""
    name = "contraction metric (ρ, w̄, Jacobian hull)"
    label = "certified (interval hull recomputed; vertex norms or S-procedure multipliers)"
    m = d.contraction
    try:
        Xb = X if isinstance(X, Box) else X.interval_hull()
        Ub = U if isinstance(U, Box) else U.interval_hull()
        _, rate, _, h = recertify_rate(d.plant, m, d.K_tube, Xb, Ub)
        old = m.hull
        for what, lo, hi, lo0, hi0 in (("A", h.A_lo, h.A_hi, old.A_lo, old.A_hi),
                                       ("B", h.B_lo, h.B_hi, old.B_lo, old.B_hi)):
            if np.any(lo < lo0) or np.any(hi > hi0):
                idx = tuple(int(i) for i in np.argwhere((lo < lo0) | (hi > hi0))[0])
                return IntegrityItem(name, False, label,
                                     f"the recomputed hull of {what}{list(idx)} "
                                     f"[{lo[idx]!r}, {hi[idx]!r}] is not inside the stored "
                                     f"[{lo0[idx]!r}, {hi0[idx]!r}]")
        if m.ldi and not _covers(old, h):
            return IntegrityItem(name, False, label, "the stored hull's vertices (which "
                                 "the difference inclusion's tube is computed from) do not "
                                 "cover the recomputed ones")
        if not rate <= m.rho:
            return IntegrityItem(name, False, label, f"ρ = {m.rho!r} stored, the "
                                 f"{'multipliers' if old.form == 'interval' else 'vertices'}"
                                 f" give {rate!r}")
        size = metric_size(d.W if m.W_poly is None else m.W_poly, m.P)
        if size > m.wbar:
            return IntegrityItem(name, False, label, f"w̄ = {m.wbar!r} stored, "
                                 f"{'W' if m.W_poly is None else 'W_poly'}'s vertices give "
                                 f"{size!r}")
    except (ValueError, np.linalg.LinAlgError) as exc:
        return IntegrityItem(name, False, label, f"cannot be checked: "
                             f"{' '.join(str(exc).split())[:200]}")
    how = ("the S-procedure's multipliers over the stored box" if old.form == "interval"
           else f"{h.n_vertices} recomputed vertices")
    return IntegrityItem(name, True, label, f"ρ = {m.rho:.6g} >= {rate:.6g}, w̄ = "
                         f"{m.wbar:.6g} >= {size:.6g}, {how}")


def _polytope_item(d: Any) -> IntegrityItem:
    """The stored terminal polytope re-certified from its rows and box alone."""
    name, label = "terminal polytope (robust invariance)", "certified (LP duality, interval)"
    N = d.N
    try:
        info = d.diagnostics["terminal_polytope"]["box"]
        box = Box(np.asarray(info["lower"], float), np.asarray(info["upper"], float))
        if box.dim != d.plant.nx:
            raise ValueError(f"its box has dimension {box.dim}, the plant {d.plant.nx}")
        m, what = check_terminal_polytope(d.plant, d.terminal, d.gaps[-1], d.X_tight[N],
                                          d.X_tight[N - 1], d.U_tight[N - 1],
                                          d.terminal_polytope, box)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        return IntegrityItem(name, False, label, f"cannot be checked: "
                             f"{' '.join(str(exc).split())[:200]}")
    detail = f"smallest room {m:.3g} ({what})"
    return IntegrityItem(name, bool(m >= 0), label, detail)


def _primary(d: Any) -> str:
    """The primary data's own conditions (what nothing recomputes)."""
    plant, term = d.plant, d.terminal
    for name, M, strict in (("Q", d.Q, False), ("R", d.R, True), ("terminal.P", term.P, True)):
        _same(M, M.T, f"{name} (symmetric)")
        lam = float(np.linalg.eigvalsh(0.5 * (M + M.T)).min())
        if lam < 0 or (strict and lam <= 0):
            raise _Mismatch(f"{name}: smallest eigenvalue {lam:.3g}, must be "
                            f"{'> 0' if strict else '>= 0'}")
    _same(term.Q, d.Q, "terminal.Q (the design's Q)")
    _same(term.R, d.R, "terminal.R (the design's R)")
    _same(term.x_e, plant.x_e, "terminal.x_e (the plant's x_e)")
    _same(term.u_e, plant.u_e, "terminal.u_e (the plant's u_e)")
    if plant.X is None or plant.U is None:
        raise _Mismatch("the plant has no X or U")
    if term.time != "discrete":
        raise _Mismatch(f"terminal.time is {term.time!r}; a design's terminal set is "
                        "discrete")
    return "Q ⪰ 0, R ≻ 0, P ≻ 0 symmetric; terminal weights and equilibrium the design's"


def _rpi_check(d: Any, A_K: Any, X: Any, U: Any) -> str:
    """E recomputed from A_K, W ⊕ remainder and K_tube (bit for bit), and its invariance."""
    from .tubes.rpi import rpi_set

    hull = [S if isinstance(S, Box) else S.interval_hull() for S in (X, U)]
    rs = rpi_set(A_K, d.W_total, d.K_tube, hull[0], hull[1], d.plant.x_e, d.plant.u_e)
    E = d.initial_set
    if E.G.shape != rs.set.G.shape:
        raise _Mismatch(f"initial_set: {E.G.shape[1]} generators stored, "
                        f"{rs.set.G.shape[1]} recomputed")
    _same(E.c, rs.set.c, "initial_set.c")
    _same(E.G, rs.set.G, "initial_set.G")
    if not rs.margin >= 0:
        raise _Mismatch(f"E is not invariant (margin {rs.margin:.3g})")
    return (f"A_K E ⊕ W ⊕ R ⊆ E, exact (closed-form supports), margin {rs.margin:.3g}")
