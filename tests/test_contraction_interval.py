"""The contraction tube's S-procedure over the Jacobian hull's interval box (one LMI of
size 2 nx + m instead of 2^m vertex LMIs): the rate it certifies is an upper bound of
the vertex rate (never below), exact for one varying entry, and its multipliers are the
certificate the design, the file and the integrity check carry. Its premise test can
fail: ρ understated by 10 % is seen by the sampled incremental contraction, and perturbed
multipliers are refused by the closed-form check."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbnmpc.design import Design, design
from lbnmpc.integrity import recompute
from lbnmpc.plants import pendulum
from lbnmpc.plants.chain import pendulum_chain
from lbnmpc.sets import Box
from lbnmpc.tubes import bound_disturbance
from lbnmpc.tubes.contraction import (
    certified_rate,
    contraction_tube,
    jacobian_hull,
    recertify_rate,
    sample_contraction,
    vertex_rate,
)
from lbnmpc.tubes.contraction_lmi import interval_rate, lft_data
from lbnmpc.tubes.jacobian_hull import interval_hull

WIDE = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))


@pytest.fixture(scope="module")
def chain3():
    """Three coupled pendula, |q| <= 1: 3 varying entries, 8 vertices (both forms)."""
    return pendulum_chain(3)


def _interval(h):
    return interval_hull(h.A_lo, h.A_hi, h.B_lo, h.B_hi, "test")


def test_lft_reproduces_every_vertex(chain3):
    h = jacobian_hull(chain3, chain3.X, chain3.U)
    A0, B0, L, Cx, Cu = lft_data(_interval(h))
    K = np.random.default_rng(1).normal(size=(chain3.nu, chain3.nx))
    lo = A0 + B0 @ K - np.abs(L) @ np.abs(Cx + Cu @ K)
    hi = A0 + B0 @ K + np.abs(L) @ np.abs(Cx + Cu @ K)
    for A, B in zip(h.A, h.B, strict=True):
        M = A + B @ K
        assert np.all(M >= lo - 1e-12) and np.all(M <= hi + 1e-12)


def test_interval_rate_bounds_the_vertex_rate_from_above(chain3):
    X, U = chain3.X, chain3.U
    W = bound_disturbance(chain3, X, U).W
    hv = jacobian_hull(chain3, X, U)
    ti = contraction_tube(chain3, W, 10, X, U, hull=_interval(hv))
    assert ti.multipliers is not None and ti.multipliers.shape == (hv.varying,)
    vr = vertex_rate(hv, ti.P, ti.K)
    assert vr <= ti.rho and ti.rho < 1, (vr, ti.rho)
    assert certified_rate(ti.hull, ti.P, ti.K, ti.multipliers) <= ti.rho
    # the vertex LMIs are exact for the hull: never a worse optimum than the S-procedure
    tv = contraction_tube(chain3, W, 10, X, U, hull=hv)
    assert tv.share <= ti.share * (1 + 1e-6), (tv.share, ti.share)


def test_one_varying_entry_is_exact():
    p = pendulum()
    W = bound_disturbance(p, WIDE, p.U).W
    hv = jacobian_hull(p, WIDE, p.U)
    assert hv.varying == 1
    # the ellipsoids of both (the difference-inclusion sets need the vertices)
    tv = contraction_tube(p, W, 10, WIDE, p.U, hull=hv, ldi=False)
    ti = contraction_tube(p, W, 10, WIDE, p.U, hull=_interval(hv))
    assert abs(ti.share - tv.share) <= 1e-4 * tv.share, (ti.share, tv.share)


def test_mutants_fail(chain3):
    X, U = chain3.X, chain3.U
    W = bound_disturbance(chain3, X, U).W
    ti = contraction_tube(chain3, W, 10, X, U, hull=_interval(jacobian_hull(chain3, X, U)))
    assert sample_contraction(chain3, ti, X, U) <= 1.0
    # ρ understated by 10 %: the sampled incremental contraction sees it
    low = dataclasses.replace(ti, rho=0.9 * ti.rho)
    assert sample_contraction(chain3, low, X, U) > 1.0
    # multipliers that are not the certificate: the closed form refuses or loosens
    for lam in (ti.multipliers * 1e3, ti.multipliers * 1e-3, -ti.multipliers,
                ti.multipliers[:-1]):
        assert not interval_rate(ti.hull, ti.P, ti.K, lam) <= ti.rho
    # the metric without its multipliers certifies nothing
    assert certified_rate(ti.hull, ti.P, ti.K, None) == float("inf")
    # an entry dropped from the box (its interval made a point): the metric solved for
    # the cut box claims a rate the full box does not give
    h = _interval(jacobian_hull(chain3, X, U))
    r, c = map(int, np.argwhere(h.A_hi > h.A_lo)[0])
    A_lo, A_hi = h.A_lo.copy(), h.A_hi.copy()
    A_lo[r, c] = A_hi[r, c] = 0.5 * (h.A_lo[r, c] + h.A_hi[r, c])
    cut = interval_hull(A_lo, A_hi, h.B_lo, h.B_hi, "cut")
    tc = contraction_tube(chain3, W, 10, X, U, hull=cut)
    full = vertex_rate(jacobian_hull(chain3, X, U), tc.P, tc.K)
    assert full > tc.rho * (1 + 1e-4), (full, tc.rho)


def test_design_file_and_integrity_carry_the_multipliers(tmp_path, chain3):
    d = design(chain3, 10 * np.eye(chain3.nx), np.eye(chain3.nu), 8, verify=False,
               tube="contraction", contraction_options={"form": "interval"})
    m = d.contraction
    assert m.hull.form == "interval" and m.multipliers is not None
    assert "S-procedure" in d.diagnostics["contraction"]["label"]
    d2 = Design.load(d.save(tmp_path / "chain.lbn"))
    assert d2.contraction.hull.form == "interval"
    np.testing.assert_array_equal(d2.contraction.multipliers, m.multipliers)
    items = {i.name: i for i in recompute(d2).items}
    item = items["contraction metric (ρ, w̄, Jacobian hull)"]
    assert item.holds, item
    # tampered multipliers: the file loads, integrity refuses the metric
    bad = dataclasses.replace(d2, contraction=dataclasses.replace(
        d2.contraction, multipliers=d2.contraction.multipliers * 1e-3))
    items = {i.name: i for i in recompute(bad).items}
    assert not items["contraction metric (ρ, w̄, Jacobian hull)"].holds
    Xb, Ub = chain3.X, chain3.U
    inside, rate, detail, _ = recertify_rate(chain3, m, d.K_tube, Xb, Ub)
    assert inside and rate <= m.rho and "multipliers" in detail


def test_contraction_exists_where_the_vertices_are_too_many():
    """nx = 12 chain: 2^6 vertex LMIs of size 24 were refused by "auto" (over its size
    limit); the S-procedure LMI (size 30) designs it."""
    p = pendulum_chain(6)
    d = design(p, 10 * np.eye(p.nx), np.eye(p.nu), 10, verify=False, tube="auto")
    cand = d.diagnostics["tube"]["candidates"]["contraction"]
    assert cand["exists"], cand
