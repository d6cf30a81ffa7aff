"""Assertions about a design's set invariance, in the style of :mod:`numpy.testing`.

Each ``assert_*`` function takes a :class:`~lbnmpc.Design` (or the path of a ``.lbn``
file), re-checks one premise or property of the guarantee with the design's own machinery
on fresh samples, and either returns a tuple of :class:`Outcome` (what held, how it was
established, with which margin) or raises :class:`AssertionError` whose message names

* what was checked and how — its label starts with ``exact``, ``certified`` or
  ``sampled (n points, seed s)``;
* the margin, with the package's one convention: ``>= 0`` holds (the room left), ``< 0``
  fails (by how much);
* the violating point (the state, input, parameter and the value that left the set).

A test of your own design is then three lines on top of this module (pytest, with the
fixture of :mod:`lbnmpc.testing.plugin`)::

    from lbnmpc.testing import assert_error_in_W

    def test_W_covers_the_model_error(lbnmpc_design):
        assert_error_in_W(lbnmpc_design, samples=5000, seed=1)

The tube's own check, :func:`assert_tube_contains`, lives in
:mod:`lbnmpc.testing.tube_check`.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..design_record import Design
from ..sets import Box, intersect_box
from ..terminal import (
    certify_decrease,
    check_contraction_terminal,
    check_terminal_polytope,
    robust_terminal,
)
from ..terminal.level import check_decrease
from ..tube_rpi import shrunk_box
from ..tubes import gap_hull, remainder_function, tighten
from ..tubes.path import path_tightening
from ..tubes.tightening import paired_numbers
from .base import Outcome, as_design, constraint_region, count, failure, vec


def _raise_failed(failed: list[str], held: list[Outcome]) -> None:
    if failed:
        also = "".join(f"\n(held: {o.name} — {o.label}, margin {o.margin:.3g})" for o in held)
        raise AssertionError("\n".join(failed) + also)


def _box_room(v: NDArray[np.float64], S: Box) -> NDArray[np.float64]:
    """Per sample and coordinate: the room to the nearer face of S (< 0: outside).

    A flat coordinate of S (an Euler model's position row has no model error) has no room
    to report: where the sample sits on it up to rounding it counts as +inf, so the margin
    is the room of the coordinates that have some, and a sample off it still fails.
    """
    room = np.minimum(S.ub - v, v - S.lb)
    flat = (S.ub - S.lb) <= 0
    return np.where(flat & (np.abs(room) <= _tol(S)), np.inf, room)


def _least(room: NDArray[np.float64]) -> tuple[int, int, float]:
    """Sample, coordinate and value of the least room (0 when no coordinate has any)."""
    i, j = np.unravel_index(int(np.argmin(room)), room.shape)
    m = float(room[i, j])
    return int(i), int(j), (m if np.isfinite(m) else 0.0)


def _tol(S: Box) -> float:
    # Affine rows (w or r ≡ 0 in real arithmetic) evaluate to ±1e-16: rounding, not excess.
    return 1e-12 * max(1.0, float(np.abs(np.concatenate([S.lb, S.ub])).max()))


def _input_room(d: Design) -> tuple[float, NDArray[np.float64]]:
    """The least room of ``κ_f(Ω)`` in ``U ⊖ K_tube T_N`` and where (exact: κ_f is affine,
    so each row's largest value on the ellipsoid Ω is its support, in closed form)."""
    term, U = d.terminal, d.U_tight[d.N]
    Pinv = np.linalg.inv(term.P)
    best, where = np.inf, term.x_e
    for Hi, hi in zip(U.H, U.h, strict=True):
        g = term.K.T @ Hi
        s = float(np.sqrt(term.alpha * max(g @ Pinv @ g, 0.0)))
        room = float(hi - Hi @ term.u_e - s)
        if room < best:
            best = room
            where = term.x_e + (term.alpha * (Pinv @ g) / s if s > 0 else 0.0)
    return best, np.asarray(where)


def assert_terminal_invariant(design: Design | str | Path, *, samples: int = 5000,
                              seed: int = 0, certify: bool = True, robust: bool = True
                              ) -> tuple[Outcome, ...]:
    """Ω is invariant under κ_f and the decrease condition (ii) holds on it; with
    ``robust``, also Lemma 1's robust terminal conditions (recursive feasibility).

    Checks, each with its label:

    * nominal invariance, ``x ∈ Ω ⇒ f(x, κ_f(x)) ∈ Ω`` and ``κ_f(x) ∈ U ⊖ K_tube T_N``
      (sampled, plus multistart IPOPT: :meth:`~lbnmpc.terminal.TerminalSet.verify_invariance`);
    * the decrease (ii), ``F(x) <= vtol·α`` on Ω (sampled plus NLP starts:
      :func:`~lbnmpc.terminal.check_decrease`), and with ``certify`` its proof by branch
      and bound (certified: :func:`~lbnmpc.terminal.certify_decrease`);
    * with ``robust`` (a design with a tube): the candidate's terminal state stays in the
      terminal set under every gap ``E_(N−1)`` — the robust invariant polytope's
      certificate (:func:`~lbnmpc.terminal.check_terminal_polytope`) when the design has
      one, the contraction terminal set's own check, else
      :func:`~lbnmpc.terminal.robust_terminal` on Ω.

    Parameters
    ----------
    design : Design, str or Path
    samples : int
        Points of each sampled check (default 5000).
    seed : int
        Seed of the fresh samples.
    certify : bool
        Also prove (ii) by interval arithmetic (seconds for small plants).
    robust : bool
        Also check the robust terminal conditions (they fail on some shipped designs:
        set False to test nominal invariance only).

    Returns
    -------
    tuple of Outcome
        One per check, all holding.

    Raises
    ------
    AssertionError
        Naming each failing check, its label, margin and violating point.

    Examples
    --------
    >>> import numpy as np
    >>> from dataclasses import replace
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> d = design(pendulum(), np.eye(2), 0.1, 5, verification=False)
    >>> [o.label.split(" ")[0] for o in assert_terminal_invariant(d, samples=500)]
    ['sampled', 'sampled', 'certified', 'certified']
    >>> big = replace(d, terminal=d.terminal.with_alpha(50 * d.alpha))
    >>> assert_terminal_invariant(big, samples=500, certify=False, robust=False)
    Traceback (most recent call last):
    ...
    AssertionError: terminal invariance (nominal, under κ_f): FAILS — sampled (...
    """
    d = as_design(design)
    n, seed = count(samples), int(seed)
    plant, term, N = d.plant, d.terminal, d.N
    held: list[Outcome] = []
    failed: list[str] = []
    inv = term.verify_invariance(plant, n_samples=n, seed=seed, U=d.U_tight[N])
    name = "terminal invariance (nominal, under κ_f)"
    label = f"sampled ({inv.n_samples} points, {inv.n_starts} NLP starts, seed {seed})"
    u_room, u_point = _input_room(d)
    if inv.passed and u_room >= 0:
        held.append(Outcome(name, label + "; κ_f(Ω) ⊆ U ⊖ K_tube T_N exact",
                            min(-inv.worst_margin, u_room),
                            "least of 1 − max V_f(x+)/α and the room of κ_f(Ω) in U_N"))
    else:
        x = np.asarray(inv.worst_point)
        failed.append(failure(name, label + "; κ_f(Ω) ⊆ U ⊖ K_tube T_N exact",
                              min(-inv.worst_margin, u_room), [
            f"x = {vec(x)}, κ_f(x) = {vec(term.feedback(x))}: V_f(x+)/α = "
            f"{1 + inv.worst_margin:.6g}",
            f"x = {vec(u_point)}: κ_f(x) = {vec(term.feedback(u_point))}, room in "
            f"U ⊖ K_tube T_N {u_room:.6g} (the least over Ω, exact)",
            f"{inv.n_outside} samples leave Ω, {inv.n_not_decreasing} do not decrease V_f, "
            f"{inv.n_input_violations} have κ_f(x) outside U ⊖ K_tube T_N"],
            "x ∈ Ω ⇒ f(x, κ_f(x)) ∈ Ω (nominal model) and κ_f(x) ∈ U ⊖ K_tube T_N; the "
            "margin is the least of 1 − V_f(x+)/α and the input room"))
    vtol = 1e-14 if term.level is None else float(term.level.settings.get("vtol", 1e-14))
    ok, worst, pt = check_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                   term.x_e, term.u_e, n_samples=min(n, 20000),
                                   seed=seed + 3, vtol=vtol)
    name = "terminal decrease (ii) on Ω"
    label = f"sampled ({min(n, 20000)} points + NLP starts, seed {seed + 3})"
    margin = vtol * term.alpha - worst
    how = "F(x) = V_f(x+) − V_f(x) + ℓ(x, κ_f(x)) <= vtol·α on Ω (nominal model)"
    if ok:
        held.append(Outcome(name, label, margin, "vtol·α − max F"))
    else:
        failed.append(failure(name, label, margin, [f"x = {vec(pt)}: F(x) = {worst:.6g}"],
                              how))
    if certify:
        cert = certify_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                term.x_e, term.u_e)
        name = "terminal decrease (ii) on Ω, proven"
        nb = cert.n_boxes_processed
        label = f"certified (branch and bound, {nb} box{'es' if nb != 1 else ''})"
        if cert.certified:
            held.append(Outcome(name, label, cert.margin, "tol − largest bound of F on Ω"))
        else:
            where = (f"x = {vec(cert.counterexample)}: F(x) = {cert.counterexample_value:.6g}"
                     if cert.counterexample is not None else
                     f"none found; {cert.open_boxes} boxes left open (budget)")
            failed.append(failure(name, cert.label, cert.margin, [where],
                                  how.replace("vtol·α", f"tol = {cert.tol:.3g}")))
    if robust and d.gaps:
        name = "robust terminal conditions of Lemma 1"
        metric = d.contraction
        if d.terminal_polytope is not None:  # the terminal constraint is the polytope O
            info = d.diagnostics.get("terminal_polytope", {}).get("box", {})
            box = Box(np.asarray(info["lower"], float), np.asarray(info["upper"], float))
            m, what = check_terminal_polytope(plant, term, d.gaps[-1], d.X_tight[N],
                                              d.X_tight[N - 1], d.U_tight[N - 1],
                                              d.terminal_polytope, box)
            label = "certified (the terminal polytope: LP duality, interval remainder)"
            point = [f"binding: {what}"]
        elif metric is not None and term.settings.get("method") == "contraction":
            m, what = check_contraction_terminal(term, metric.P, d.K_tube, metric.rho,
                                                 metric.wbar, N, d.X_tight[N], d.U_tight[N],
                                                 d.X_tight[N - 1], d.U_tight[N - 1])
            label = "certified (the contraction metric's terminal set; its facets exact)"
            point = [f"binding: {what}"]
        else:
            rob = robust_terminal(plant, term, d.gaps[-1], d.X_tight[N - 1],
                                  d.U_tight[N - 1], seed=seed)
            m, label = rob.margin, rob.label
            point = [f"α = {rob.alpha:.6g}, α needed {rob.alpha_needed:.6g}; facet margins "
                     f"(state, input) = ({rob.state_margin:.3g}, {rob.input_margin:.3g})"]
        if m >= 0:
            held.append(Outcome(name, label, float(m), "smallest relative margin"))
        else:
            failed.append(failure(name, label, float(m), point,
                                  "x̄_N ∈ Ω and e ∈ E_(N−1) ⇒ the shifted candidate ends in "
                                  "Ω and keeps the tightened sets (recursive feasibility)"))
    _raise_failed(failed, held)
    return tuple(held)


def _model_error_samples(d: Design, X: Box, U: Box, n: int, seed: int):
    """Fresh ``(x, u, θ, w)``: x, u uniform in the boxes, θ uniform in Θ for half the
    samples and at random corners (where the affine error is extreme) for the other half,
    the plant's D added uniformly."""
    plant = d.plant
    rng = np.random.default_rng(seed)
    xs = rng.uniform(X.lb, X.ub, (n, plant.nx))
    us = rng.uniform(U.lb, U.ub, (n, plant.nu))
    p = plant.ntheta
    if p:
        Tb = plant.theta_box
        th = rng.uniform(Tb.lb, Tb.ub, (n, p))
        th[: n // 2] = np.where(rng.random((n // 2, p)) < 0.5, Tb.lb, Tb.ub)
    else:
        th = np.zeros((n, 0))
    x, u, t = ca.SX.sym("x", plant.nx), ca.SX.sym("u", plant.nu), ca.SX.sym("t", p)
    err = ca.Function("w", [x, u, t], [plant.f_learned(x, u, t) - plant.f_nominal(x, u)])
    w = np.asarray(err.map(n)(xs.T, us.T, th.T)).T
    if plant.D is not None:
        w = w + rng.uniform(plant.D.lb, plant.D.ub, (n, plant.nx))
    return xs, us, th, w


def assert_error_in_W(design: Design | str | Path, *, samples: int = 5000, seed: int = 0,
                      region: tuple[Box, Box] | None = None) -> tuple[Outcome, ...]:
    """The premise ``w ∈ W``: the true model error ``w = f(x, u, θ) − f(x, u, θ0) + d``
    lies in W on fresh samples of W's region × Θ × D (sampled).

    θ is uniform in Θ for half the samples and at random corners of Θ for the other half
    (where the model error, affine in θ, is extreme).

    Parameters
    ----------
    design : Design, str or Path
    samples : int
        Fresh samples (default 5000).
    seed : int
    region : (Box, Box), optional
        The state and input boxes to sample; default the region W was bounded over
        (``Design.W_region``).

    Returns
    -------
    tuple of Outcome

    Raises
    ------
    AssertionError
        At the sample with the least room: its x, u, θ, w and the row of W it leaves.
    ValueError
        When the design stores no region (W was given) and ``region`` is not passed.

    Examples
    --------
    >>> import numpy as np
    >>> from dataclasses import replace
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.sets import Box
    >>> d = design(pendulum(), np.eye(2), 0.1, 5, verification=False)
    >>> assert_error_in_W(d, samples=500)[0].label
    'sampled (500 points, seed 0)'
    >>> small = replace(d, W=Box(0.9 * d.W.lb, 0.9 * d.W.ub))
    >>> assert_error_in_W(small, samples=500)
    Traceback (most recent call last):
    ...
    AssertionError: W covers the model error: FAILS — sampled (500 points, seed 0)
      margin: -...
    """
    d = as_design(design)
    n, seed = count(samples), int(seed)
    if region is None:
        region = d.W_region
    if region is None:
        raise ValueError("the design stores no region for W (W was given explicitly "
                         "without WOptions(region_x=...)): pass region=(X box, U box), "
                         "the boxes W is claimed to hold on")
    X, U = region
    xs, us, th, w = _model_error_samples(d, X, U, n, seed)
    i, j, margin = _least(_box_room(w, d.W))
    name = "W covers the model error"
    label = f"sampled ({n} points, seed {seed})"
    if margin >= -_tol(d.W):
        return (Outcome(name, label, max(margin, 0.0),
                        "smallest room of a sample to a face of W (its flat rows aside)"),)
    raise AssertionError(failure(name, label, margin, [
        f"x = {vec(xs[i])}, u = {vec(us[i])}, θ = {vec(th[i])}",
        f"w = {vec(w[i])}: row {j} = {w[i, j]:.6g} outside "
        f"[{d.W.lb[j]:.6g}, {d.W.ub[j]:.6g}]"],
        f"w = f(x, u, θ) − f(x, u, θ0) + d ∈ W for x × u in {vec(X.lb)}..{vec(X.ub)} × "
        f"{vec(U.lb)}..{vec(U.ub)}, θ ∈ Θ (half at its corners), d ∈ D"))


def assert_remainder_in_R(design: Design | str | Path, *, samples: int = 5000,
                          seed: int = 0) -> tuple[Outcome, ...]:
    """The premise ``r ∈ R`` on its own (not ``w + r ∈ W ⊕ R``, where W's room would hide
    a too-small R): the linearization remainder
    ``r = f(x̄ + e, ū + K_tube e) − f(x̄, ū) − A_K e`` of fresh samples lies in the design's
    remainder bound (sampled).

    ``x̄, ū`` in the region the tube bounds the remainder on (X ∩ W's region, U ∩ its input
    region; for ``tube="rpi"`` shrunk by E), a quarter at its corners; ``e`` in the hull of
    the gaps ``E_k``, half at its vertices — as the design's own check.

    Parameters
    ----------
    design : Design, str or Path
        A design with the remainder tube (``Design.remainder`` not None).
    samples : int
    seed : int

    Returns
    -------
    tuple of Outcome

    Raises
    ------
    AssertionError
        At the sample with the least room: its x̄, ū, e, r and the row of R it leaves.
    ValueError
        When the design has no remainder bound (the contraction tube, or the remainder
        switched off).

    Examples
    --------
    >>> import numpy as np
    >>> from dataclasses import replace
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.sets import Box
    >>> d = design(pendulum(), np.eye(2), 0.1, 5, verification=False, tube="remainder")
    >>> assert_remainder_in_R(d, samples=500)[0].name
    'remainder in R'
    >>> small = replace(d, remainder=Box(0.5 * d.remainder.lb, 0.5 * d.remainder.ub))
    >>> assert_remainder_in_R(small, samples=500)
    Traceback (most recent call last):
    ...
    AssertionError: remainder in R: FAILS — sampled (500 points, seed 0)
    ...
    """
    d = as_design(design)
    n, seed = count(samples), int(seed)
    R = d.remainder
    if R is None:
        kind = "the contraction tube" if d.contraction is not None else "switched off"
        raise ValueError(f"this design has no remainder bound R ({kind}): r ∈ R is no "
                         "premise of its tube; test the tube with assert_tube_contains")
    X, U = constraint_region(d)
    if d.initial_set is not None:  # the RPI tube bounds r where the plan may be
        X = shrunk_box(X, d.initial_set) or X
        U = shrunk_box(U, d.K_tube @ d.initial_set) or U
    E = gap_hull(d.gaps)
    rng = np.random.default_rng(seed)
    nx, nu = d.plant.nx, d.plant.nu
    xs = rng.uniform(X.lb, X.ub, (n, nx))
    us = rng.uniform(U.lb, U.ub, (n, nu))
    k = n // 4
    xs[:k] = np.where(rng.random((k, nx)) < 0.5, X.lb, X.ub)
    us[:k] = np.where(rng.random((k, nu)) < 0.5, U.lb, U.ub)
    es = rng.uniform(E.lb, E.ub, (n, nx))
    es[: n // 2] = np.where(rng.random((n // 2, nx)) < 0.5, E.lb, E.ub)
    F = remainder_function(d.plant, d.A + d.B @ d.K_tube, d.K_tube).map(n)
    r = np.asarray(F(xs.T, us.T, es.T)).T
    i, j, margin = _least(_box_room(r, R))
    name = "remainder in R"
    label = f"sampled ({n} points, seed {seed})"
    if margin >= -_tol(R):
        return (Outcome(name, label, max(margin, 0.0),
                        "smallest room of a sample to a face of R (its flat rows aside)"),)
    raise AssertionError(failure(name, label, margin, [
        f"x̄ = {vec(xs[i])}, ū = {vec(us[i])}, e = {vec(es[i])}",
        f"r = {vec(r[i])}: row {j} = {r[i, j]:.6g} outside [{R.lb[j]:.6g}, {R.ub[j]:.6g}]"],
        "r(x̄, ū, e) = f(x̄ + e, ū + K_tube e) − f(x̄, ū) − A_K e ∈ R (nominal f), x̄ × ū in "
        "the tube's region (a quarter at corners), e in the gaps' hull (half at vertices)"))


def assert_tightening_recomputed(design: Design | str | Path, *, rtol: float = 1e-9
                                 ) -> tuple[Outcome, ...]:
    """The tightened sets ``X ⊖ T_k``, ``U ⊖ K_tube T_k`` and their offsets, and the path
    constraints' offsets ``c_k`` where the plant has path constraints, recomputed
    (exactly) from the stored tube, match the stored ones.

    Parameters
    ----------
    design : Design, str or Path
        A path is read without :meth:`Design.load`'s own check, so the difference is
        reported here.
    rtol : float
        Relative tolerance (rounding only; a tampered file differs by more).

    Returns
    -------
    tuple of Outcome

    Raises
    ------
    AssertionError
        Naming the first set, row and stage that differ, stored and recomputed.

    Examples
    --------
    >>> import numpy as np
    >>> from dataclasses import replace
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> d = design(pendulum(), np.eye(2), 0.1, 5, verification=False)
    >>> assert_tightening_recomputed(d)[0].label
    'exact (recomputed from the stored tube)'
    >>> tg = d.tightening
    >>> X = tg.X[:-1] + (type(tg.X[-1])(tg.X[-1].H, tg.X[-1].h + 0.01),)
    >>> assert_tightening_recomputed(replace(d, tightening=replace(tg, X=X)))
    Traceback (most recent call last):
    ...
    AssertionError: tightened sets recomputed from the tube: FAILS — exact (recomputed ...
    """
    d = as_design(design)
    X, U = (intersect_box(S, None if d.W_region is None else r)
            for S, r in zip((d.plant.X, d.plant.U), d.W_region or (None, None), strict=True))
    tg = tighten(X, U, d.K_tube, d.tube, state_names=d.plant.state_names,
                 input_names=d.plant.input_names)
    pairs = [(which if k is None and not field else
              f"{which} stages" if field == "stages" else f"{which}_{k}.{field}", a, b)
             for which, k, field, a, b in paired_numbers(d.tightening, tg)]
    pt = d.path_tightening
    if pt is not None and d.plant.constraints is not None:
        # the path constraints' offsets c_k from the stored tube's gaps (bit for bit)
        init = d.initial_set
        gaps = (d.contraction.stage_sets(d.N, d.K_tube)[1] if d.contraction is not None else
                (init,) * d.N if init is not None else d.gaps)
        new = path_tightening(d.plant, d.K_tube, gaps,
                              X if isinstance(X, Box) else X.interval_hull(),
                              U if isinstance(U, Box) else U.interval_hull(),
                              constant=init is not None)
        pairs += [(f"path_tightening.{f}", getattr(pt, f), getattr(new, f))
                  for f in ("offsets", "J_lo", "J_hi", "box_lb", "box_ub", "g_e",
                            "terminal_scale")]
    name = "tightened sets recomputed from the tube"
    label = "exact (recomputed from the stored tube)"
    worst = 0.0
    for what, a, b in pairs:
        a, b = np.asarray(a, float), np.asarray(b, float)
        if a.shape != b.shape:
            raise AssertionError(failure(name, label, -1.0, [
                f"{what}: shape {a.shape} stored, {b.shape} recomputed"],
                "X ⊖ T_k and U ⊖ K_tube T_k of the plant's sets ∩ W's region"))
        scale = rtol * np.maximum(1.0, np.abs(b))
        rel = np.where(np.isinf(a) & (a == b), 0.0, np.abs(a - b)) / scale
        if rel.size and not np.all(rel <= 1.0):
            idx = np.unravel_index(int(np.nanargmax(np.where(np.isnan(rel), np.inf, rel))),
                                   rel.shape)
            raise AssertionError(failure(name, label, float(1.0 - rel[idx]), [
                f"{what}{list(map(int, idx))}: stored {a[idx]!r}, recomputed {b[idx]!r}"],
                f"every number equal to rtol = {rtol:g} (margin: 1 − difference/tolerance)"))
        worst = max(worst, float(rel.max(initial=0.0)))
    return (Outcome(name, label, 1.0 - worst, "1 − largest difference / tolerance"),)


__all__ = ["assert_error_in_W", "assert_remainder_in_R", "assert_terminal_invariant",
           "assert_tightening_recomputed"]
