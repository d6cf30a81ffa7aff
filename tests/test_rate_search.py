"""The walk over ρ (lbnmpc.tubes.rate_search): it picks what a scan of the whole grid
picks, with fewer SDPs, and the SDP's slope it steers by is the optimal value's derivative
(a finite difference agrees; a wrong sign would send the walk the wrong way)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lbnmpc.plants import cstr, pendulum
from lbnmpc.sets import Box, as_polytope
from lbnmpc.tubes import bound_disturbance
from lbnmpc.tubes.contraction import RHO_GRID, TERMINAL_SHARE, contraction_tube, jacobian_hull
from lbnmpc.tubes.contraction_lmi import contraction_lmi
from lbnmpc.tubes.rate_search import search_rate, share_slopes

WIDE = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))


def _lmi(plant, X, U, N):
    W = bound_disturbance(plant, X, U).W
    hull = jacobian_hull(plant, X, U)
    sx, su = 0.5 * (X.ub - X.lb), 0.5 * (U.ub - U.lb)
    Xp, Up = as_polytope(X, "X", plant.nx), as_polytope(U, "U", plant.nu)
    solve = contraction_lmi(hull, W, np.diag(sx), np.diag(su), Xp.H @ np.diag(sx),
                            Xp.h - Xp.H @ plant.x_e, Up.H @ np.diag(su),
                            Up.h - Up.H @ plant.u_e)
    return W, hull, solve


@pytest.mark.parametrize("case", ["pendulum wide", "cstr"])
def test_walk_picks_what_the_whole_grid_picks(case):
    if case == "cstr":
        plant, N = cstr(), 15
        X, U = plant.X, plant.U
    else:
        plant, N = pendulum(), 10
        X, U = WIDE, plant.U
    W, hull, solve = _lmi(plant, X, U, N)
    want = _scan(solve, RHO_GRID, N=N)
    t = contraction_tube(plant, W, N, X, U, hull=hull)
    assert t.rho_lmi == want
    assert len(t.tried) < len(RHO_GRID)


def test_slope_is_the_derivative_of_the_optimal_value():
    plant = pendulum()
    _, _, solve = _lmi(plant, WIDE, plant.U, 10)
    rho, h = 0.9, 1e-3
    slope = solve(rho)[4]
    fd = (solve(rho + h)[2] - solve(rho - h)[2]) / ((rho + h) ** 2 - (rho - h) ** 2)
    assert slope < 0 and fd < 0
    assert math.isclose(slope, fd, rel_tol=0.1), (slope, fd)


def _toy(c=5e-4, floor=0.6, slopes=True):
    calls = []

    def solve(rho):
        calls.append(rho)
        if rho <= floor:
            return None
        dg = -c / (rho - floor) ** 2 / (2 * rho) if slopes else float("nan")
        return None, None, c / (rho - floor), None, dg
    return solve, calls


GRID = (0.5, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)


def _brute(c, floor, N=10, share=TERMINAL_SHARE):
    rows = [(r, *share_slopes(r, c / (r - floor), 0.0, N)[::2]) for r in GRID if r > floor]
    pool = [r for r in rows if r[2] <= share] or rows
    return min(pool, key=lambda r: r[1])[0]


@pytest.mark.parametrize("c", [1e-5, 5e-4, 1e-2, 0.2, 5.0])
@pytest.mark.parametrize("floor", [0.3, 0.6, 0.92, 0.975])
@pytest.mark.parametrize("slopes", [True, False])
def test_walk_matches_brute_force_on_unimodal_stand_ins(c, floor, slopes):
    solve, calls = _toy(c, floor, slopes)
    pick, tried = search_rate(solve, GRID, 10, terminal_share=TERMINAL_SHARE)
    assert pick is not None and pick["rho"] == _brute(c, floor)
    assert len(calls) == len(set(calls))         # no rate solved twice
    assert [t["rho"] for t in tried] == sorted({t["rho"] for t in tried}, reverse=True)


def test_no_feasible_rate_gives_none():
    solve, calls = _toy(floor=0.999)
    pick, tried = search_rate(solve, GRID, 10, terminal_share=TERMINAL_SHARE)
    assert pick is None and not any(t["feasible"] for t in tried)
    # from the start upward only: below an infeasible rate all are infeasible
    assert min(calls) == 0.95


def test_a_failed_solve_above_a_feasible_rate_is_stepped_over():
    """The two-link arm's case: Clarabel fails at 0.97, the best rate is above it."""
    def solve(rho):
        if rho == 0.97 or rho <= 0.93:
            return None
        g = 1e-6 / (rho - 0.93) ** 4      # share_N falls with ρ: the best is the top
        return None, None, g, None, -4e-6 / (rho - 0.93) ** 5 / (2 * rho)
    pick, tried = search_rate(solve, GRID, 10, terminal_share=TERMINAL_SHARE)
    assert pick["rho"] == 0.99
    assert {"rho": 0.97, "feasible": False} in tried


def _exp_family(c, a):
    """γ = (c e^{−aρ})²: share_N falls with ρ while share_∞ has one minimum — where a walk
    judged by share_N outside the pool but steered by share_∞ stopped outside it."""
    def solve(rho):
        g = (c * math.exp(-a * rho)) ** 2
        return None, None, g, None, -a * g / rho
    return solve


def _scan(solve, grid, share=TERMINAL_SHARE, N=10):
    """The pick rule applied to every rate of the grid."""
    rows = []
    for r in grid:
        sol = solve(r)
        if isinstance(sol, tuple):
            s_n, _, s_i, _ = share_slopes(r, sol[2], sol[4], N)
            rows.append((r, s_n, s_i))
    pool = [x for x in rows if x[2] <= share] or rows
    return min(pool, key=lambda x: x[1])[0]


@pytest.mark.parametrize("a", [2, 4, 6, 10, 20])
def test_walk_matches_the_scan_when_the_pool_is_reached_by_share_inf(a):
    bad = []
    for k in range(1, 120):
        c = k * 0.02 / math.exp(-a * 0.9)
        solve = _exp_family(c, a)
        pick, _ = search_rate(solve, RHO_GRID, 10, terminal_share=TERMINAL_SHARE)
        if pick["rho"] != _scan(solve, RHO_GRID):
            bad.append((c, pick["rho"], _scan(solve, RHO_GRID)))
    assert not bad, bad[:3]


@pytest.mark.parametrize("failed_at", [0.95, 0.9, 0.85])
def test_a_failed_solve_at_or_below_the_start_is_stepped_over(failed_at):
    from lbnmpc.tubes.rate_search import FAILED

    base, _ = _toy()

    def solve(rho):
        return FAILED if rho == failed_at else base(rho)
    pick, tried = search_rate(solve, GRID, 10, terminal_share=TERMINAL_SHARE)
    want = _scan(lambda r: None if r == failed_at else base(r), GRID)
    assert pick["rho"] == want == 0.8
    assert {"rho": failed_at, "feasible": False, "failed": True} in tried


def test_a_wrong_slope_costs_an_sdp_not_the_pick():
    base, calls = _toy()

    def solve(rho):
        sol = base(rho)
        if rho == 0.95 and sol is not None:   # the slope at the start points the wrong way
            sol = (*sol[:4], 20 * sol[4])
        return sol
    pick, _ = search_rate(solve, GRID, 10, terminal_share=TERMINAL_SHARE)
    assert pick["rho"] == _brute(5e-4, 0.6) == 0.8


@pytest.mark.parametrize("grid", [(), (0.5, 1.0), (0.0, 0.9), (1.2,)])
def test_a_bad_grid_is_refused(grid):
    with pytest.raises(ValueError, match="in \\(0, 1\\)"):
        search_rate(_toy()[0], grid, 10, terminal_share=TERMINAL_SHARE)


def test_one_rate_and_a_negative_gamma():
    def solve(rho):
        return None, None, -1e-14, None, float("nan")   # a solver's round-off below 0
    pick, tried = search_rate(solve, (0.9,), 10, terminal_share=TERMINAL_SHARE)
    assert pick["rho"] == 0.9 and pick["share"] == 0.0 and len(tried) == 1


def test_prefetch_is_told_the_rate_below_the_start_and_the_walk_is_unchanged():
    calls, hints = [], []
    c = 5e-4

    def solve(rho):
        calls.append(rho)
        return None if rho <= 0.6 else (None, None, c / (rho - 0.6), None,
                                         -c / (rho - 0.6) ** 2 / (2 * rho))

    grid = (0.5, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)
    plain = search_rate(solve, grid, 10, terminal_share=0.9)
    n = len(calls)
    hinted = search_rate(solve, grid, 10, terminal_share=0.9, prefetch=hints.append)
    assert hints == [0.93] and plain[0]["rho"] == hinted[0]["rho"]
    assert calls[n:] == calls[:n]


def test_contraction_tube_with_a_second_core_picks_the_same(monkeypatch):
    """The speculative second SDP (on its own copy of the problem, another thread) gives
    the same metric as the sequential walk; forced on the pendulum (its LMI is small)."""
    import lbnmpc.tubes.contraction as C
    from lbnmpc.plants import pendulum
    from lbnmpc.sets import Box
    from lbnmpc.tubes import bound_disturbance

    p = pendulum()
    X = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))
    W = bound_disturbance(p, X, p.U).W
    monkeypatch.setattr(C, "worker_count", lambda a, b: 1)
    seq = C.contraction_tube(p, W, 10, X, p.U, ldi=False)
    monkeypatch.setattr(C, "worker_count", lambda a, b: 2)
    monkeypatch.setattr(C, "LOOSE_SIZE", 2)
    par = C.contraction_tube(p, W, 10, X, p.U, ldi=False)
    assert par.rho == seq.rho and np.array_equal(par.P, seq.P)
    assert [t["rho"] for t in par.tried] == [t["rho"] for t in seq.tried]


def test_loose_settings_without_refinement_still_certify(monkeypatch):
    """The large LMIs' settings (loose tolerances, no iterative refinement), forced on the
    pendulum: the rate is recertified from P and K (so soundness does not rest on the
    solver), below 1, and the share within 1e-3 of Clarabel's defaults."""
    import lbnmpc.tubes.contraction_lmi as CL

    p = pendulum()
    X = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))
    W = bound_disturbance(p, X, p.U).W
    ref = contraction_tube(p, W, 10, X, p.U, ldi=False)
    assert CL.TOLERANCES["iterative_refinement_enable"] is False
    monkeypatch.setattr(CL, "LOOSE_SIZE", 2)
    loose = contraction_tube(p, W, 10, X, p.U, ldi=False)
    assert loose.rho < 1 and loose.rho >= 0.5
    assert abs(loose.share - ref.share) <= 1e-3 * ref.share, (loose.share, ref.share)
