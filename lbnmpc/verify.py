"""Re-check a saved design: recompute what is derived, re-test what is sampled.

:func:`verify_design` is what ``lbnmpc verify`` runs. Its checks, each labelled:

* **integrity** (exact, :func:`lbnmpc.integrity.recompute`): the primary data's own
  conditions, the linearization, the gaps, the tube, the tightened sets and offsets, and
  condition (i) at the stored α — a tampered or damaged file fails here;
* **premises** (sampled with fresh points): invariance of Ω under κ_f, the decrease
  condition (ii) at the stored α, W against model errors drawn over its region, the
  error dynamics against ``W ⊕ remainder`` (a contraction tube: the incremental
  contraction on pairs of the region); and, exact, the tightened sets non-empty and the
  tube nested;
* **property**: the robust terminal conditions of Lemma 1 (recursive feasibility), which
  the shipped designs do not all meet; counted in the last line, printed as ``no``.

The last line counts what holds: ``"10 of 11 hold; failed: robust terminal conditions
of Lemma 1 (property)"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .integrity import recompute
from .sets import Box
from .terminal import check_contraction_terminal, check_terminal_polytope, robust_terminal
from .terminal.level import check_decrease
from .tubes import sample_contraction, sample_error_dynamics, sample_model_errors

if TYPE_CHECKING:  # pragma: no cover
    from .design import Design


@dataclass(frozen=True)
class Check:
    """One check of :func:`verify_design`.

    Attributes
    ----------
    name : str
    holds : bool or None
        None: skipped (``detail`` says why).
    label : str
        ``exact``, ``certified`` or ``sampled (n points)``.
    kind : str
        ``"integrity"``, ``"premise"`` or ``"property"``.
    detail : str
    """

    name: str
    holds: bool | None
    label: str
    kind: str
    detail: str = ""

    def line(self) -> str:
        """``name: pass — label; detail``."""
        verdict = {True: "pass", False: "FAIL" if self.kind != "property" else "no",
                   None: "skipped"}[self.holds]
        extra = f"; {self.detail}" if self.detail else ""
        return f"{self.name}: {verdict} — {self.label}{extra}"


@dataclass(frozen=True)
class VerifyReport:
    """The checks of :func:`verify_design`.

    Attributes
    ----------
    checks : tuple of Check
    """

    checks: tuple[Check, ...]

    @property
    def failed(self) -> tuple[Check, ...]:
        """Checks that ran and do not hold (properties included)."""
        return tuple(c for c in self.checks if c.holds is False)

    @property
    def file_holds(self) -> bool:
        """Every integrity and premise check that ran holds (the file is what it says)."""
        return all(c.holds is not False for c in self.checks if c.kind != "property")

    def last_line(self) -> str:
        """``"k of n hold"`` and what failed, by name and kind."""
        ran = [c for c in self.checks if c.holds is not None]
        ok = sum(c.holds is True for c in ran)
        text = f"{ok} of {len(ran)} hold"
        if self.failed:
            text += "; failed: " + "; ".join(f"{c.name} ({c.kind})" for c in self.failed)
        skipped = len(self.checks) - len(ran)
        if skipped:
            text += f" ({skipped} skipped)"
        return text


def verify_design(d: Design, *, samples: int = 20000, seed: int = 0) -> VerifyReport:
    """Recompute and re-test a design (see the module docstring for the list).

    Parameters
    ----------
    d : Design
    samples : int
        Points per sampled check (>= 1).
    seed : int
        Seed of the fresh samples.

    Returns
    -------
    VerifyReport

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design import design
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), Q=np.eye(2), R=0.1, N=5,
    ...            verification=VerifyOptions(verify=False))
    >>> rep = verify_design(d, samples=200)
    >>> rep.file_holds
    True
    """
    n = int(samples)
    if n < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    checks = [Check(i.name, i.holds, i.label, "integrity", i.detail)
              for i in recompute(d).items]
    plant, term, N = d.plant, d.terminal, d.N

    def add(name: str, holds: bool | None, label: str, detail: str = "",
            kind: str = "premise") -> None:
        checks.append(Check(name, holds, label, kind, detail))

    inv = term.verify_invariance(plant, n_samples=n, seed=seed, U=d.U_tight[N])
    add("terminal invariance (nominal, under κ_f)", bool(inv.passed),
        f"sampled ({inv.n_samples} points, {inv.n_starts} NLP starts)",
        f"smallest margin 1 − V_f(x+)/α = {-inv.worst_margin:.3g} (>= 0 holds)")
    vtol = 1e-14 if term.level is None else float(term.level.settings.get("vtol", 1e-14))
    ok, worst, _ = check_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                  plant.x_e, plant.u_e, n_samples=min(n, 20000), seed=seed,
                                  vtol=vtol)
    add("terminal decrease (ii) on Ω at the stored α", bool(ok),
        f"sampled ({min(n, 20000)} points + NLP starts)",
        f"margin vtol·α − max F = {vtol * term.alpha - worst:.3g} (>= 0 holds)")
    region = d.W_region
    if region is not None and plant.ntheta:
        w = sample_model_errors(plant, region[0], region[1], plant.theta_box, plant.D, n,
                                seed + 1)
        excess = float(max(np.max(np.maximum(w - d.W.ub, d.W.lb - w)), 0.0))
        add("W covers the model error", excess <= 1e-12 * max(1.0, float(
            np.abs(d.W.ub).max())), f"sampled ({n} points)",
            f"largest excess {excess:.3g} (0 holds)")
        Wp = None if d.contraction is None else d.contraction.W_poly
        if Wp is not None:
            # primary data like W: the contraction tube's sets and w̄ rest on it
            scale = float(np.abs(Wp.G).sum(axis=1).max(initial=0.0)) + float(
                np.abs(Wp.c).max(initial=0.0))
            inside = np.asarray(Wp.contains(w, tol=1e-12 * max(scale, 1e-300)), bool)
            add("W_poly covers the model error", bool(inside.all()),
                f"sampled ({n} points)", f"{int((~inside).sum())} outside (0 holds)")
    else:
        add("W covers the model error", None, "skipped",
            "W was given explicitly, or the plant has no θ")
    metric = d.contraction
    if metric is not None:
        Xh = plant.X.interval_hull()
        Uh = plant.U.interval_hull()
        Xr = Xh if region is None else Box(np.maximum(region[0].lb, Xh.lb),
                                           np.minimum(region[0].ub, Xh.ub))
        Ur = Uh if region is None else Box(np.maximum(region[1].lb, Uh.lb),
                                           np.minimum(region[1].ub, Uh.ub))
        ratio = sample_contraction(plant, metric, Xr, Ur, n_samples=n, seed=seed + 2,
                                   K=d.K_tube)
        add("incremental contraction |f(x,u_x) − f(z,u_z)|_P <= ρ |x − z|_P", ratio <= 1.0,
            f"sampled ({n} pairs of the region, half of them close)",
            f"largest ratio {ratio:.6g} (<= 1 holds)")
    elif d.gaps and region is not None:
        Xh = plant.X.interval_hull()
        Xr = Box(np.maximum(region[0].lb, Xh.lb), np.minimum(region[0].ub, Xh.ub))
        H = Box(np.min([Z.interval_hull().lb for Z in d.gaps], axis=0),
                np.max([Z.interval_hull().ub for Z in d.gaps], axis=0))
        e = sample_error_dynamics(plant, d.A + d.B @ d.K_tube, d.K_tube, Xr, region[1], H,
                                  n, seed + 2)
        Wt = d.W_total
        excess = float(max(np.max(np.maximum(e - Wt.ub, Wt.lb - e)), 0.0))
        what = "W ⊕ remainder" if d.remainder is not None else "W (remainder switched off)"
        add(f"error dynamics (model error + remainder) in {what}",
            excess <= 1e-12 * max(1.0, float(np.abs(Wt.ub).max())),
            f"sampled ({n} points, gaps at the vertices of their hull)",
            f"largest excess {excess:.3g} (0 holds)")
    empty = [f"X_{k}" for k, S in enumerate(d.X_tight) if S.is_empty()]
    empty += [f"U_{k}" for k, S in enumerate(d.U_tight) if S.is_empty()]
    add("tightened sets non-empty", not empty, "exact (per facet / LP)",
        f"empty: {', '.join(empty)}" if empty else "")
    if d.gaps:
        # T_{k+1} = T_k ⊕ E_k contains T_k exactly when 0 ∈ E_k.
        nested = all(bool(Z.contains(np.zeros(plant.nx), tol=1e-12)) for Z in d.gaps)
        add("tube nested T_k ⊆ T_(k+1) (0 ∈ E_k)", nested, "exact")
        if metric is not None and term.settings.get("method") == "contraction":
            m, what = check_contraction_terminal(term, metric.P, d.K_tube, metric.rho,
                                                 metric.wbar, N, d.X_tight[N], d.U_tight[N],
                                                 d.X_tight[N - 1], d.U_tight[N - 1])
            add("robust terminal conditions of Lemma 1", m >= 0,
                "certified (the terminal set of the contraction metric; its facets exact)",
                f"smallest relative margin {m:.3g} ({what}; recursive feasibility is "
                "established only when this holds)", kind="property")
        elif d.terminal_polytope is not None:
            # the design's terminal set is its robust polytope: that is what Lemma 1's
            # terminal step rests on (the ellipsoid's conditions are not)
            try:
                info = d.diagnostics["terminal_polytope"]["box"]
                box = Box(np.asarray(info["lower"], float), np.asarray(info["upper"], float))
                m, what = check_terminal_polytope(plant, term, d.gaps[-1], d.X_tight[N],
                                                  d.X_tight[N - 1], d.U_tight[N - 1],
                                                  d.terminal_polytope, box)
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                m, what = -1.0, f"cannot be checked: {' '.join(str(exc).split())[:200]}"
            add("robust terminal conditions of Lemma 1", m >= 0,
                "certified (the robust terminal polytope; LP duality, interval)",
                f"smallest room {m:.3g} ({what}; recursive feasibility is established "
                "only when this holds)", kind="property")
        else:
            rob = robust_terminal(plant, term, d.gaps[-1], d.X_tight[N - 1],
                                  d.U_tight[N - 1], seed=seed)
            add("robust terminal conditions of Lemma 1", bool(rob.holds), rob.label,
                f"α = {rob.alpha:.4g}, α needed {rob.alpha_needed:.4g} (recursive "
                "feasibility is established only when this holds)", kind="property")
    return VerifyReport(tuple(checks))
