"""The feasibility report: its numbers against the design's Tightening and against
re-designs with the knob turned (the knobs are measured, so they must agree)."""

import numpy as np
import pytest

from lbnmpc.design import Design, design
from lbnmpc.plants.pendulum import pendulum
from lbnmpc.sets import Box

FAST = {"W_samples": 300, "verify_samples": 300, "verify": False}
QT, RT = np.diag([4.0, 1.0]), np.array([[0.5]])


@pytest.fixture(scope="module")
def plant():
    return pendulum(angle_limit=0.6, theta_box=(0.3, 0.4), theta_true=0.38)


@pytest.fixture(scope="module")
def linear(plant):
    """The paper's tube (no remainder): the report's linear part is then the offset."""
    return design(plant, 1.0, 0.1, 8, remainder=False, Q_tube=QT, R_tube=RT, **FAST)


@pytest.fixture(scope="module")
def sound(plant):
    return design(plant, 1.0, 0.1, 8, Q_tube=QT, R_tube=RT, **FAST)


def test_rows_match_the_tightening_and_the_sets(linear, plant):
    rep = linear.feasibility
    tg = linear.tightening
    offs = np.hstack([tg.offsets_x, tg.offsets_u])
    assert len(rep.rows) == offs.shape[1] == 2 * plant.nx + 2 * plant.nu
    for g, row in enumerate(rep.rows):
        np.testing.assert_allclose(row.offsets, offs[:, g], rtol=0, atol=0)
        # Without the remainder the linear tube is the design's tube: same numbers.
        assert row.linear_offset == pytest.approx(row.offsets[-1], rel=1e-10, abs=1e-14)
    by_label = {r.label: r for r in rep.rows}
    q_hi, u_lo = by_label["q ≤ 0.6"], by_label["u ≥ -10"]
    assert (q_hi.kind, q_hi.component, q_hi.unit) == ("state", "q", "rad")
    assert q_hi.room == pytest.approx(0.6 - plant.x_e[0])
    assert u_lo.room == pytest.approx(plant.u_e[0] + 10.0) and u_lo.unit == "rad/s²"
    assert q_hi.left == pytest.approx(0.6 - plant.x_e[0] - tg.offsets_x[-1, 0])
    # The pendulum's Euler model has θ only in the q_dot row: all of W is q_dot's.
    assert q_hi.w_shares == pytest.approx((0.0, 1.0))


def test_binding_row_has_the_least_share_of_room_left(sound):
    rep = sound.feasibility
    shares = [r.left_share for r in rep.rows]
    assert rep.binding is rep.rows[int(np.argmin(shares))]
    assert all(rep.binding.left_share <= s for s in shares)
    text = rep.to_text()
    assert text.count("<- binding") == 1
    assert f"binding: {rep.binding.label}" in text


@pytest.mark.slow
def test_knobs_agree_with_redesigns(plant, linear):
    rep = linear.feasibility
    tg = linear.tightening
    knob = {k: np.array([dict(r.knobs)[k] for r in rep.rows]) for k, _ in rep.rows[0].knobs}
    offs_N = np.hstack([tg.offsets_x[-1], tg.offsets_u[-1]])
    # One stage less: the design at N = 7 has exactly the offsets of stage 7.
    d7 = design(plant, 1.0, 0.1, 7, remainder=False, Q_tube=QT, R_tube=RT, **FAST)
    offs_7 = np.hstack([d7.tightening.offsets_x[-1], d7.tightening.offsets_u[-1]])
    np.testing.assert_allclose(knob["N-1"], offs_N - offs_7, atol=1e-12)
    # W 10 % smaller around its center, same gain.
    W = linear.W
    W9 = Box(W.center - 0.9 * W.radius, W.center + 0.9 * W.radius)
    d9 = design(plant, 1.0, 0.1, 8, remainder=False, W=W9, tube_gain=linear.K_tube, **FAST)
    offs_9 = np.hstack([d9.tightening.offsets_x[-1], d9.tightening.offsets_u[-1]])
    np.testing.assert_allclose(knob["W x0.9"], offs_N - offs_9, atol=1e-12)
    # A gentler tube gain: R_tube x10.
    dr = design(plant, 1.0, 0.1, 8, remainder=False, W=W, Q_tube=QT, R_tube=10 * RT, **FAST)
    offs_r = np.hstack([dr.tightening.offsets_x[-1], dr.tightening.offsets_u[-1]])
    np.testing.assert_allclose(knob["R_tube x10"], offs_N - offs_r, atol=1e-12)
    # ... which costs state room and gives input room back.
    assert np.all(knob["R_tube x10"][:4] < 0) and np.all(knob["R_tube x10"][4:] > 0)


def test_report_survives_save_and_load_and_old_files_have_none(sound, tmp_path):
    d = Design.load(sound.save(tmp_path / "d.lbn"))
    assert d.feasibility == sound.feasibility
    old = sound.to_dict()
    del old["diagnostics"]["feasibility"]
    assert Design.from_dict(old).feasibility is None


def test_no_tube_weight_knobs_for_a_given_gain(plant, linear):
    d = design(plant, 1.0, 0.1, 8, remainder=False, tube_gain=linear.K_tube, **FAST)
    assert [k for k, _ in d.feasibility.rows[0].knobs] == ["N-1", "W x0.9"]
