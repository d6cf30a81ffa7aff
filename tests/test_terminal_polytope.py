"""The robust terminal polytope (Lemma 1's terminal step by set computation).

Invariance is tested independently of the module's LPs: points of O (hit-and-run) plus
gaps e at vertices of E_(N−1) are stepped with the nominal model under κ_f, and the
successor must lie in O while the candidate's stage N−1 meets its tightened constraints.
Three mutants — the perturbation dropped, O enlarged by 10 %, the finite-determination
index cut by one — are each caught by the same sampled test (seen failing); the last
also by the certified invariance margin."""

from __future__ import annotations

import numpy as np
import pytest

from lbnmpc import Design
from lbnmpc.design import design
from lbnmpc.mpc import LBNMPC
from lbnmpc.sets import Zonotope
from lbnmpc.terminal import (
    invariance_margin,
    maximal_rpi,
    robust_terminal_polytope,
    terminal_remainder,
)


@pytest.fixture(scope="module")
def pend():
    """The README's pendulum (examples/guarantee_table.readme_pendulum): its ellipsoid
    fails the robust terminal step (α 2.74 vs the 6.07 the contraction bound needs), so
    ``terminal_set="auto"`` takes the polytope."""
    from conftest import load_example

    return load_example("guarantee_table").readme_pendulum(tube="remainder")


def _points(H, h, n, seed=0):
    rng = np.random.default_rng(seed)
    from lbnmpc.sets import HPolytope

    y = HPolytope(H, h).chebyshev_center()[0]
    out = []
    for _ in range(n):
        d = rng.standard_normal(y.size)
        d /= np.linalg.norm(d)
        Hd, s = H @ d, h - H @ y
        with np.errstate(divide="ignore"):
            t = s / Hd
        y = y + rng.uniform(np.max(t[Hd < 0]), np.min(t[Hd > 0])) * d
        out.append(y.copy())
    return np.array(out)


def _vertices(E: Zonotope, n, seed=1):
    rng = np.random.default_rng(seed)
    signs = rng.choice([-1.0, 1.0], size=(n, E.G.shape[1]))
    return E.c + signs @ E.G.T


def _worst_step(d, H, h, n=3000) -> float:
    """Largest violation of Lemma 1's terminal step over sampled y ∈ O and e ∈ vert E:
    ``H x+ − h`` of the successor and the stage-(N−1) tightened rows of x = y + e."""
    N, plant, term = d.N, d.plant, d.terminal
    from lbnmpc.sets import HPolytope

    # Interior points and every vertex of O, each with gaps at vertices of E_(N−1):
    # the linear part's worst case is at a vertex of O ⊕ E.
    V = HPolytope(H, h).vertices()
    Y = np.vstack([_points(H, h, n), np.repeat(V, 200, axis=0)])
    Ev = _vertices(d.gaps[-1], Y.shape[0])
    X = Y + Ev
    U = np.array([term.feedback(x) for x in X])
    Xn = np.asarray(plant.f_nominal(X.T, U.T)).T
    Xp, Up = d.X_tight[N - 1], d.U_tight[N - 1]
    return float(max(np.max(Xn @ H.T - h), np.max(X @ Xp.H.T - Xp.h),
                     np.max(U @ Up.H.T - Up.h), np.max(Xn @ d.X_tight[N].H.T - d.X_tight[N].h)))


def test_auto_takes_the_polytope_when_the_ellipsoid_fails(pend):
    rob = pend.diagnostics["checks"]["robust_terminal"]
    assert rob["holds"] and rob["terminal_set"] == "polytope", rob
    assert rob["label"].startswith("certified (maximal RPI polytope")
    assert "the contraction needs" in rob["ellipsoid_label"]
    assert pend.terminal_polytope is not None
    assert pend.diagnostics["checks"]["terminal_decrease_polytope"]["holds"]
    info = pend.diagnostics["terminal_polytope"]
    assert info["index"] >= 1 and info["n_rows"] == pend.terminal_polytope.n_facets


def test_the_terminal_step_holds_on_samples(pend):
    T = pend.terminal_polytope
    assert _worst_step(pend, T.H, T.h) <= 1e-12


@pytest.fixture(scope="module")
def maximal(pend):
    """O in the whole constraint set (box scale 1): its rows touch the stage-(N−1)
    constraints, so a larger set cannot be invariant (the design's pick, box scale
    0.35, is smaller because (ii) fails on this one)."""
    d, N = pend, pend.N
    O = robust_terminal_polytope(d.plant, d.terminal, d.gaps[-1], d.X_tight[N],
                                 d.X_tight[N - 1], d.U_tight[N - 1], scales=(1.0,))
    assert O.holds and not O.decrease_holds
    return O


def test_the_maximal_set_holds_on_samples(pend, maximal):
    assert _worst_step(pend, maximal.H, maximal.h) <= 1e-12


def test_mutant_enlarged_by_ten_percent_fails(pend, maximal):
    O, x_e = maximal, pend.plant.x_e
    h_big = O.h + 0.1 * (O.h - O.H @ x_e)
    assert _worst_step(pend, O.H, h_big) > 1e-6


def test_mutant_without_the_perturbation_fails(pend):
    d, N = pend, pend.N
    zero = Zonotope(np.zeros(2), np.zeros((2, 0)))
    O = robust_terminal_polytope(d.plant, d.terminal, zero, d.X_tight[N], d.X_tight[N - 1],
                                 d.U_tight[N - 1])
    assert O.holds  # a set exists for w = 0 ...
    assert _worst_step(d, O.H, O.h) > 1e-6  # ... but the candidate's last step leaves it


def test_mutant_with_the_index_cut_by_one_fails(pend, maximal):
    d, N, O = pend, pend.N, maximal
    assert O.index >= 2
    cut = robust_terminal_polytope(d.plant, d.terminal, d.gaps[-1], d.X_tight[N],
                                   d.X_tight[N - 1], d.U_tight[N - 1], max_index=O.index - 1,
                                   scales=(1.0,))
    assert not cut.holds and "not determined" in cut.label
    # The rows of O_(k*-1) themselves (the same recursion, stopped one step early).
    x_e, E, Phi = d.plant.x_e, d.gaps[-1], O.remainder
    A_K = d.A + d.B @ d.K_terminal
    D = Zonotope(A_K @ E.c + 0.5 * (Phi.lb + Phi.ub),
                 np.hstack([A_K @ E.G, np.diag(0.5 * (Phi.ub - Phi.lb))]))
    Hu = d.U_tight[N - 1].H @ d.K_terminal
    supp = lambda Z, A: A @ Z.c + np.abs(A @ Z.G).sum(1)  # noqa: E731
    Hz = np.vstack([d.X_tight[N].H, d.X_tight[N - 1].H, Hu, np.eye(2), -np.eye(2)])
    hz = np.concatenate([
        d.X_tight[N].h - d.X_tight[N].H @ x_e,
        d.X_tight[N - 1].h - d.X_tight[N - 1].H @ x_e - supp(E, d.X_tight[N - 1].H),
        d.U_tight[N - 1].h - d.U_tight[N - 1].H @ d.plant.u_e - supp(E, Hu),
        O.box.ub - x_e, x_e - O.box.lb])
    status, H, h, k = maximal_rpi(Hz, hz, A_K, D, max_index=O.index + 1)
    assert status == "ok" and k == O.index and h.size == O.n_rows  # the same recursion
    status, H, h, k = maximal_rpi(Hz, hz, A_K, D, max_index=O.index - 1)
    assert status.startswith("not determined") and k == O.index - 1
    # Caught by both: the samples of the true dynamics (measured worst +1.3e-3) and the
    # certified margin.
    assert _worst_step(d, H, h + H @ x_e) > 1e-6
    bound = np.maximum(np.abs(O.box.lb - x_e), np.abs(O.box.ub - x_e))
    assert invariance_margin(O.H, O.h - O.H @ x_e, A_K, D, bound) >= 0
    assert invariance_margin(H, h, A_K, D, bound) < 0


def test_remainder_bound_covers_samples(pend):
    d = pend
    A_K = d.A + d.B @ d.K_terminal
    x_e, u_e = d.plant.x_e, d.plant.u_e
    from lbnmpc.sets import Box

    region = Box(x_e - 0.8, x_e + 0.8)
    Phi = terminal_remainder(d.plant, d.K_terminal, x_e, u_e, A_K, region)
    X = np.random.default_rng(3).uniform(region.lb, region.ub, size=(5000, 2))
    U = (u_e + (X - x_e) @ d.K_terminal.T)
    phi = np.asarray(d.plant.f_nominal(X.T, U.T)).T - x_e - (X - x_e) @ A_K.T
    assert np.all(phi >= Phi.lb) and np.all(phi <= Phi.ub)
    assert np.max(Phi.ub - Phi.lb) < 4 * np.max(phi.max(0) - phi.min(0)) + 1e-9


def test_the_polytope_is_saved_and_the_controller_uses_it(pend, tmp_path):
    path = tmp_path / "p.lbn"
    pend.save(path)
    d = Design.load(path)
    assert np.array_equal(d.terminal_polytope.H, pend.terminal_polytope.H)
    ctrl = LBNMPC(d, solver="ipopt")
    ctrl.step(np.array([0.4, -0.3]), 0)
    assert ctrl.last.success
    xN = ctrl.last.x_nominal[-1]
    T = d.terminal_polytope
    assert np.max(T.H @ xN - T.h) <= 1e-6


@pytest.mark.slow
def test_recursive_feasibility_in_closed_loop_under_adversarial_theta(pend):
    """θ picked each step at the end of Θ that pushes q toward its bound, from starts
    near the edge of the feasible set: every step solves the hard-constrained problem,
    keeps the guarantee, and the state stays in X."""
    d = pend
    rng = np.random.default_rng(7)
    starts = [rng.uniform([-1.0, -1.0], [1.0, 1.0]) for _ in range(40)]
    lo, hi = d.plant.theta_box.lb, d.plant.theta_box.ub
    n_steps = n_runs = 0
    for x0 in starts:
        ctrl = LBNMPC(d, solver="ipopt", learning=False)
        ctrl.step(x0, 0)
        if not ctrl.last.success:
            continue  # not a feasible start
        n_runs += 1
        x = x0.copy()
        for k in range(30):
            u = ctrl.step(x, k)
            assert ctrl.last.success and ctrl.last.guaranteed, (x0, k, ctrl.last.status)
            n_steps += 1
            # -th * q̇ pushes q̇ (hence q) outward when q̇ has the sign of q.
            th = hi if x[1] * np.sign(x[0] or 1) > 0 else lo
            x = np.asarray(d.plant.f_learned(x, u, th)).ravel()
            assert np.all(x >= d.plant.X.lb - 1e-9) and np.all(x <= d.plant.X.ub + 1e-9)
    assert n_runs >= 5, n_runs
    assert n_steps == 30 * n_runs


def test_a_tampered_polytope_is_caught_by_the_integrity_check(pend):
    from lbnmpc.integrity import recompute

    ok = recompute(pend)
    item = [i for i in ok.items if i.name.startswith("terminal polytope")]
    assert len(item) == 1 and item[0].holds, item
    doc = pend.to_dict()
    x_e = pend.plant.x_e
    T = pend.terminal_polytope
    doc["terminal_polytope"]["h"] = (T.h + 0.1 * (T.h - T.H @ x_e)).tolist()
    bad = recompute(Design.from_dict(doc))
    item = [i for i in bad.items if i.name.startswith("terminal polytope")][0]
    assert not item.holds and "room" in item.detail, item


def test_the_published_adversarial_campaign_meets_its_criteria_and_reruns(tmp_path):
    """docs/results/adversarial_terminal.json (python examples/adversarial_terminal.py):
    ≥ 1000 runs, 0 violations, 0 steps without the guarantee, constraints binding; and
    the script still runs and reaches the same verdict on a few runs."""
    import json
    from pathlib import Path

    from conftest import load_example

    root = Path(__file__).resolve().parents[1]
    doc = json.loads((root / "docs" / "results" / "adversarial_terminal.json").read_text())
    assert doc["holds"] and doc["total_runs"] >= 1000, doc["criteria"]
    for r in doc["rows"]:
        assert r["robust_terminal"] and r["terminal_set"] in ("polytope", "contraction"), \
            r["design"]
        assert r["state_violations"] == r["input_violations"] == 0
        assert r["steps_without_guarantee"] == r["failed_solves"] == 0
        assert r["model_error_outside_W"] == 0
        assert r["binding_steps"] > 0
    mod = load_example("adversarial_terminal")
    d = mod.readme_pendulum(tube="remainder")
    small = mod.campaign(d, "W-vertex", runs=3, steps=10, seed=1)
    assert small["runs"] == 3 and small["state_violations"] == 0
    assert small["steps_without_guarantee"] == 0


@pytest.mark.slow
def test_the_adversarial_campaign_catches_a_W_computed_too_small():
    """The mutant: the README pendulum designed with W x 0.2. Its closed loops stay in X
    and keep the controller's guarantee flag (measured: 0 and 0 over 40 runs), so only
    the campaign's premise count catches it: realized model errors outside W (40 steps
    in 40 runs measured; with W x 0.5 none — the closed loops use under half of W, which
    the design's sampled W_covers_samples check, not a closed loop, catches)."""
    from conftest import load_example

    from lbnmpc.sets import Box

    mod = load_example("adversarial_terminal")
    d0 = mod.readme_pendulum(tube="remainder")
    d = design(d0.plant, Q=np.eye(2), R=0.1, N=10, W=Box(0.2 * d0.W.lb, 0.2 * d0.W.ub),
               W_region_x=([-1, -1], [1, 1]))
    r = mod.campaign(d, "theta", runs=40, steps=30, seed=0)
    assert r["model_error_outside_W"] > 0
    good = mod.campaign(d0, "theta", runs=10, steps=30, seed=0)
    assert good["model_error_outside_W"] == 0


def test_the_polytope_budget_is_an_option_and_its_label_names_it(pend):
    """TerminalOptions.polytope_seconds reaches the search: a budget spent before the
    first scale ends says so, with the knob that gives it more."""
    from lbnmpc.design_options import TerminalOptions

    with pytest.raises(ValueError, match="polytope_seconds must be a finite number"):
        TerminalOptions(polytope_seconds=0.0)
    d = load_pendulum(terminal=TerminalOptions(set="polytope", polytope_seconds=1e-3))
    poly = d.diagnostics["terminal_polytope"]
    assert not poly["holds"]
    assert "time budget spent (0.001 s; more: TerminalOptions(polytope_seconds=...))" \
        in poly["label"]


def load_pendulum(**options):
    from conftest import load_example

    return load_example("guarantee_table").readme_pendulum(tube="remainder", **options)


@pytest.mark.slow
def test_the_cart_pole_knob_of_the_guarantee_table_holds_when_re_designed():
    """The published claim for the cart-pole (docs/results/terminal_knobs.json, quoted by
    the guarantee table): Lemma 1's terminal step holds (a certified polytope) with Θ
    shrunk to the published factor around θ0, and not at the factor before it —
    re-designed here from the spec, not read from the file."""
    import json
    from pathlib import Path

    from conftest import load_example

    tk = load_example("terminal_knobs")
    rows = json.loads((Path(tk.__file__).parents[1] / "docs" / "results" /
                       "terminal_knobs.json").read_text())["rows"]
    row = next(r for r in rows if "cart_pole" in r["design"])
    widths = [t for t in row["tries"] if t["knob"] == "Theta_width"]
    assert widths[-1]["holds"] and not any(t["holds"] for t in widths[:-1])
    assert row["first_that_holds"] == {"knob": "Theta_width", "value": widths[-1]["value"]}
    gt = load_example("guarantee_table")
    assert [k["holds"] for k in gt.knobs_of("`examples/cart_pole.toml`")] == \
        [t["holds"] for t in widths]
    case = dict(tk.cases())["examples/cart_pole.toml"]
    before, ok = (tk.redesign(case, "Theta_width", t["value"]) for t in widths[-2:])
    assert (before["holds"], ok["holds"]) == (False, True)
    assert ok["label"].startswith("certified (maximal RPI polytope")
