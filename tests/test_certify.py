"""The branch-and-bound certificate of the decrease condition (ii) on the terminal set."""

import json

import casadi as ca
import numpy as np
import pytest

from lbnmpc.plant import Plant
from lbnmpc.plants import chen_allgower, two_link_manipulator
from lbnmpc.terminal import (
    DecreaseCertificate,
    certify_decrease,
    certify_terminal,
    decrease_function,
    design_terminal,
)
from lbnmpc.terminal.level import unit_ball_samples


def pendulum() -> Plant:
    return Plant.from_continuous(
        lambda x, u, th: [x[1], -9.81 * ca.sin(x[0]) - th[0] * x[1] + u[0]],
        nx=2, nu=1, Ts=0.05, ntheta=1, theta_nominal=[0.3], theta_box=([0.1], [0.6]),
        X=([-2.5, -3], [2.5, 3]), U=([-10], [10]))


@pytest.fixture(scope="module")
def chen():
    plant = chen_allgower()
    # τ = 0.1: (ii) binds (not the input limit), so α sits at the edge of (ii)
    return plant, design_terminal(plant, 0.5 * np.eye(2), np.eye(1), tau=0.1)


@pytest.fixture(scope="module")
def pend():
    plant = pendulum()
    return plant, design_terminal(plant, np.eye(2), np.eye(1), tau=0.1)


def sampled_max(plant, T, level, n=20_000):
    """Largest F over samples of Ω_level (the search the certificate replaces)."""
    F = decrease_function(plant, T.P, T.K, T.Q, T.R, T.x_e, T.u_e)
    M = np.linalg.inv(np.linalg.cholesky(T.P)).T
    Y = unit_ball_samples(T.nx, n, np.random.default_rng(1))
    X = T.x_e[:, None] + np.sqrt(level) * (M @ Y)
    return float(np.max(np.asarray(F(X))))


def check_certified(c: DecreaseCertificate):
    assert c.certified, c.label
    assert c.label == "certified"
    assert c.open_boxes == 0 and c.counterexample is None and c.counterexample_value is None
    assert c.worst_upper_bound <= c.tol
    # boxes containing the centre can only be certified by the mean-value form around 0
    assert c.n_boxes_certified_by_hessian >= 1
    # a complete bisection tree: every box is a leaf (certified or discarded) or was split
    assert c.n_boxes_processed == c.n_boxes_certified + c.n_discarded + c.n_bisected
    assert c.n_boxes_certified + c.n_discarded == c.n_bisected + 1


# ---------------------------------------------------------------------------- (1)
@pytest.mark.parametrize("fraction", [0.9, 1.0])
def test_chen_allgower_certified_at_and_below_alpha(chen, fraction):
    plant, T = chen
    assert T.level.binding == "decrease"
    level = fraction * T.alpha
    c = certify_terminal(T, plant, level=level)
    check_certified(c)
    assert c.level == pytest.approx(level) and c.tol == pytest.approx(1e-12 * level)
    # not contradicted by dense samples
    assert sampled_max(plant, T, level) <= c.tol


def test_certify_terminal_defaults_to_alpha(chen):
    plant, T = chen
    c = certify_terminal(T, plant)
    d = certify_decrease(plant, T.P, T.K, T.Q, T.R, T.alpha)
    assert c.level == T.alpha == d.level
    assert c.certified and d.certified
    assert c.n_boxes_processed == d.n_boxes_processed  # deterministic


# ---------------------------------------------------------------------------- (2)
def test_counterexample_above_the_violated_level(chen):
    plant, T = chen
    bad = T.level.decrease_violated_at
    assert bad is not None
    level = 2.0 * bad
    c = certify_terminal(T, plant, level=level)
    assert not c.certified
    assert c.counterexample is not None
    assert c.label.startswith("not certified (counterexample at")
    F = decrease_function(plant, T.P, T.K, T.Q, T.R, T.x_e, T.u_e)
    v = float(F(c.counterexample))
    assert v == pytest.approx(c.counterexample_value, rel=1e-12)
    assert v > c.tol
    assert T.value(c.counterexample) <= level  # the point lies in Ω_level


def test_counterexample_just_above_alpha(chen):
    """The sampled search brackets (ii) within 0.1 %: 1.01 α must already be refuted."""
    plant, T = chen
    c = certify_terminal(T, plant, level=1.01 * T.alpha)
    assert not c.certified and c.counterexample is not None
    assert T.value(c.counterexample) <= 1.01 * T.alpha


# ---------------------------------------------------------------------------- (3)
def test_pendulum_certified_at_alpha(pend):
    plant, T = pend
    c = certify_terminal(T, plant)
    check_certified(c)
    assert sampled_max(plant, T, T.alpha) <= c.tol
    # and refuted well above the level where sampling saw violations
    assert certify_terminal(T, plant, level=2 * T.level.decrease_violated_at).counterexample \
        is not None


def test_upright_pendulum_away_from_the_origin():
    """x_e = (π, 0): G(0) and ∇G(0) are only ≈ 0 (sin π ≠ 0 in floating point)."""
    plant = Plant.from_continuous(
        lambda x, u, th: [x[1], -9.81 * ca.sin(x[0]) - th[0] * x[1] + u[0]],
        nx=2, nu=1, Ts=0.05, ntheta=1, theta_nominal=[0.3], X=([0.5, -3], [5.5, 3]),
        U=([-10], [10]), x_e=[np.pi, 0.0], u_e=[0.0])
    T = design_terminal(plant, np.eye(2), np.eye(1), tau=0.1)
    check_certified(certify_terminal(T, plant))
    c = certify_terminal(T, plant, level=1.01 * T.alpha)
    assert c.counterexample is not None and T.value(c.counterexample) <= 1.01 * T.alpha
    assert np.abs(c.counterexample - T.x_e).max() > 0.1  # a point of Ω, not of a box at 0


# ---------------------------------------------------------------------------- (4)
def test_budget_exhausted_is_never_certified(chen):
    plant, T = chen
    c = certify_terminal(T, plant, max_boxes=5)
    assert not c.certified
    assert c.n_boxes_processed == 5
    assert c.open_boxes > 0 and c.counterexample is None
    assert c.label == f"not certified (budget: {c.open_boxes} boxes open)"
    assert c.worst_open_bound is not None and c.worst_open_bound > c.tol


def test_time_and_depth_limits_are_never_certified(chen):
    plant, T = chen
    c = certify_terminal(T, plant, time_limit=1e-9)
    assert not c.certified and c.open_boxes >= 1 and c.n_boxes_processed == 0
    d = certify_terminal(T, plant, max_depth=4)
    assert not d.certified and d.n_depth_limited > 0 and d.open_boxes >= d.n_depth_limited
    assert d.counterexample is None and "budget" in d.label


def test_without_mean_value_forms_the_centre_stays_open():
    """A plant with |x| in its model: no Hessian form, and boxes holding x_e never certify."""
    plant = Plant.from_continuous(lambda x, u: [x[1], -x[0] + u[0] + 0.1 * ca.fabs(x[0]) * x[0]],
                                  nx=2, nu=1, Ts=0.1, X=([-2, -2], [2, 2]), U=([-5], [5]))
    T = design_terminal(plant, np.eye(2), np.eye(1), tau=0.1)
    c = certify_terminal(T, plant, max_depth=12)
    assert c.settings["mean_value"] is False
    assert c.n_boxes_certified_by_hessian == 0 and c.n_boxes_certified_by_taylor == 0
    assert not c.certified and c.open_boxes > 0


# ---------------------------------------------------------------------------- (5)
def test_manipulator_certified_at_alpha():
    plant = two_link_manipulator()
    T = design_terminal(plant, 3000 * np.eye(4), np.eye(2), tau=30)
    c = certify_terminal(T, plant)
    # measured: certified in about 6e4 boxes, 2-3 s (benchmarks/bench_certify.py)
    check_certified(c)
    assert c.n_boxes_certified_by_taylor > c.n_boxes_certified_by_hessian
    assert c.seconds > 0


# ---------------------------------------------------------------------------- misc
def test_result_is_json_and_frozen(chen):
    plant, T = chen
    c = certify_terminal(T, plant, level=1.5 * T.level.decrease_violated_at)
    d = json.loads(json.dumps(c.to_dict()))
    assert d["certified"] is False and len(d["counterexample"]) == 2
    assert d["label"] == c.label
    with pytest.raises(AttributeError):
        c.certified = True  # type: ignore[misc]


@pytest.mark.parametrize("kw, match", [({"level": 0.0}, "level"), ({"level": np.inf}, "level"),
                                       ({"tol": -1.0}, "tol"), ({"max_boxes": 0}, "max_boxes")])
def test_bad_arguments(chen, kw, match):
    plant, T = chen
    args = {"level": T.alpha, **kw}
    with pytest.raises(ValueError, match=match):
        certify_decrease(plant, T.P, T.K, T.Q, T.R, **args)


def test_helper_sums_bound_the_exact_reals():
    """The bound of test (c) and ``|y|²`` in test (a) are rounded outward, not to nearest."""
    from fractions import Fraction

    from lbnmpc.terminal.certify import _dist2, _sum_up

    rng = np.random.default_rng(0)
    # terms of mixed sign and magnitude, where round-to-nearest loses the small ones
    terms = [rng.standard_normal(500) * 10.0 ** rng.integers(-20, 5, 500) for _ in range(5)]
    up = _sum_up(*terms)
    for j in range(500):
        assert Fraction(float(up[j])) >= sum(Fraction(float(t[j])) for t in terms)
    lo = rng.uniform(-1, 1, (500, 3)) / 3
    hi = lo + rng.uniform(0, 1, (500, 3)) / 3
    dmin, dmax = _dist2(lo, hi)
    for j in range(500):
        near = [0 if a <= 0 <= b else min(abs(Fraction(a)), abs(Fraction(b)))
                for a, b in zip(lo[j], hi[j], strict=True)]
        far = [max(abs(Fraction(a)), abs(Fraction(b))) for a, b in zip(lo[j], hi[j], strict=True)]
        assert Fraction(float(dmin[j])) <= sum(v * v for v in near)
        assert Fraction(float(dmax[j])) >= sum(v * v for v in far)
