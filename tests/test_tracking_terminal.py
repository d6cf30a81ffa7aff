"""Tracking the proof covers (issue 23): the contraction metric's terminal set translated
along a reference, ``Ω_j = {|x − x_r(j)|_{P_δ} <= r}``, is Lemma 1's terminal set at every
reference sample when (a) ``ρ (r + ρ^{N−1} w̄) + d_j <= r`` (d_j the reference's
inconsistency with the nominal model) and (b), (c) the balls fit the tightened facets —
certified by :meth:`Design.tracking_check`. Criteria fixed before the runs: a reference
the check certifies keeps the guarantee at every step of a 200-step closed loop from a
feasible start, with the terminal constraint binding and the input near its bound; one it
refuses loses it; a jump in the reference fails (a)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_example

from lbnmpc.design import design
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import pendulum
from lbnmpc.reference import Reference
from lbnmpc.simulation import simulate

T = 200


@pytest.fixture(scope="module")
def mod():
    return load_example("guarantee_table")


@pytest.fixture(scope="module")
def d0(mod):
    """The README pendulum with the smallest robust terminal radius (room to move)."""
    d = mod.readme_pendulum(contraction_options={"terminal_radius": 0.0})
    assert d.terminal.settings["method"] == "contraction"
    return d


def _reference(d, amp: float) -> Reference:
    """A reference the nominal model follows exactly: its response to a sine input."""
    p = d.plant
    x, u = [p.x_e.copy()], []
    for k in range(T + d.N + 2):
        uk = p.u_e + amp * np.sin(np.pi * k * p.Ts) * np.ones(p.nu)
        u.append(uk)
        x.append(np.asarray(p.f_nominal(x[-1], uk), float).ravel())
    return Reference(np.array(x), np.array(u))


def _levels(c, d, ref) -> np.ndarray:
    P, a = d.terminal.P, d.terminal.alpha
    out = []
    for h in c.history:
        e = h.x_nominal[-1] - ref.x[min(h.k + d.N, len(ref.x) - 1)]
        out.append(float(e @ P @ e / a))
    return np.array(out)


def test_a_consistent_reference_is_certified_and_the_loop_keeps_the_guarantee(d0):
    ref = _reference(d0, 0.5)
    chk = d0.tracking_check(ref, T)
    assert chk["holds"], chk
    assert chk["label"].startswith("certified") and chk["d_max"] == 0.0
    assert chk["exact_decrease_steps"] == chk["steps"] == T + 1
    c = LBNMPC(d0, reference=ref)
    r = simulate(c, [0.3, 0.0], T)
    assert r.guaranteed.all(), [h.guarantee_reason for h in c.history if not h.guaranteed]
    X = d0.plant.X
    assert all(X.contains(x, tol=1e-9) for x in r.x)
    # something binds: the terminal constraint, and the input near its bound
    assert np.max(_levels(c, d0, ref)) > 0.99
    assert np.abs(r.u).max() > 0.95 * d0.plant.U.ub[0]


def test_mutant_a_reference_the_check_refuses_loses_the_guarantee(d0):
    ref = _reference(d0, 3.0)
    chk = d0.tracking_check(ref, T)
    assert not chk["holds"] and chk["margin"] < 0, chk
    c = LBNMPC(d0, reference=ref)
    r = simulate(c, d0.plant.x_e, T)
    assert not r.guaranteed.all()


def test_mutant_a_jump_in_the_reference_fails_the_robust_step(d0):
    ref = _reference(d0, 0.5)
    x = ref.x.copy()
    x[60:, 0] += 0.02   # a jump the nominal model cannot make: d_j > 0 from sample 59
    chk = d0.tracking_check(Reference(x, ref.u), T)
    assert not chk["holds"] and chk["binding"].startswith("(a)"), chk
    # exact before the jump (terminal stages j = N .. 58), not after
    assert chk["d_max"] > 0 and chk["exact_decrease_steps"] == 59 - d0.N


def test_the_regulation_radius_leaves_a_reference_no_room(mod):
    d = mod.readme_pendulum()   # r = r_max: the ball touches a facet at x_e
    assert d.tracking_check(Reference.constant(d.plant.x_e, d.plant.u_e), 5)["holds"]
    chk = d.tracking_check(_reference(d, 0.5), T)
    assert not chk["holds"] and "facets" in chk["binding"], chk


def test_bad_use_is_refused(mod):
    with pytest.raises(ValueError, match="radius must be in"):
        mod.readme_pendulum(contraction_options={"terminal_radius": 1.5})
    d = design(pendulum(), np.eye(2), 0.1, 6, verify=False, tube="remainder")
    with pytest.raises(ValueError, match="contraction tube's terminal set"):
        d.tracking_check(Reference.constant(d.plant.x_e, d.plant.u_e), 5)
