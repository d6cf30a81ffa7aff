"""Loss of the tube guarantee is reported, warned about once, and handled by recovery.

The paper's x0 = (0.5, 0.2, 0.05, 0.1) is outside the feasible set of the problem with
the *hard* terminal constraint (N = 7 samples of 10 ms cannot reach Ω). Before the
recovery problem existed, every step fell back on the local feedback / Lemma 1's
(infeasible) candidate, q̇2 reached −1.13 (outside X: |q̇| ≤ 1) and nothing was said.
"""

import json
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

import lbnmpc.mpc.controller as controller_mod
import lbnmpc.mpc.recovery as recovery_mod
from lbnmpc.cli import EXIT_VIOLATED, main
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC, GuaranteeLostWarning
from lbnmpc.reference import Reference
from lbnmpc.simulation import simulate
from lbnmpc.spec import design_from_spec, parse_spec

#: Run by .ci/run in its second step; the README's test command skips them.
pytestmark = pytest.mark.slow

X0 = np.array([0.5, 0.2, 0.05, 0.1])
T = 60
SPEC = Path(__file__).resolve().parents[1] / "examples" / "two_link.toml"


def _stabilize(d, **kw):
    """The stabilization controller of ``spec.simulate_from_spec``: hard terminal set."""
    plant = d.plant
    return LBNMPC(d, estimator=ConcurrentLearningEstimator(plant),
                  reference=Reference.constant(plant.x_e, plant.u_e), soft=False, **kw)


def _run(ctrl):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # count every emission, no deduplication
        r = simulate(ctrl, X0, T, meta={"X_tight": ctrl.design.X_tight})
    lost = [w for w in caught if issubclass(w.category, GuaranteeLostWarning)]
    return r, lost


@pytest.fixture(scope="module")
def runs(arm_design):
    """The paper's x0 stabilization, with the recovery problem and without (the old way)."""
    new = _run(_stabilize(arm_design))
    old = _run(_stabilize(arm_design, recovery=False))
    return new, old


def test_infeasible_start_is_reported_and_warned_once(runs):
    (r, lost), _ = runs
    m = r.metrics()
    # The hard problem is infeasible at every step of this short run: no step has the
    # guarantee, each used the recovery problem, and the first one says why.
    assert m["steps_without_guarantee"] == T and m["first_step_without_guarantee"] == 0
    assert m["recovery_steps"] == T and not r.guaranteed.any()
    assert "no previous plan" in r.guarantee_reasons[0]
    assert "Lemma 1 candidate infeasible" in r.guarantee_reasons[1]
    assert len(lost) == 1
    assert "k = 0" in str(lost[0].message) and "no previous plan" in str(lost[0].message)


def test_recovery_keeps_X_where_the_old_fallback_left_it(runs):
    (r, _), (old, old_lost) = runs
    q2dot = 3
    # Old behaviour (local feedback, then the infeasible shifted plans): q̇2 reaches
    # −1.13, two samples outside X.
    mo = old.metrics()
    assert mo["state_violations"] == 2 and old.x[:, q2dot].min() < -1.1
    # ...and is now at least reported (the guarantee never held) and warned about.
    assert mo["steps_without_guarantee"] == T and mo["recovery_steps"] == 0
    assert len(old_lost) == 1 and "disabled" in old.guarantee_reasons[0]
    # The recovery problem keeps the state slack at zero — every plan it returned has its
    # nominal prediction in the tightened X ⊖ C_k (only Ω is missed) — and the true state
    # stays in X with a margin of ~0.56 (measured: min q̇2 = −0.44; max |u| = 5, U's limit).
    m = r.metrics()
    assert m["state_violations"] == 0 and m["input_violations"] == 0
    assert m["min_state_margin"] > 0.5 and r.x[:, q2dot].min() > -0.5
    X_tight = r.meta["X_tight"]
    for k, S in enumerate(X_tight[1:], start=1):
        assert np.all(S.contains(r.x_nominal_pred[:, k], tol=1e-6)), k


def test_warning_once_per_reset(arm_design):
    c = _stabilize(arm_design)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(3):
            c.step(X0, k)
        c.reset()
        c.step(X0, 0)
    lost = [w for w in caught if issubclass(w.category, GuaranteeLostWarning)]
    assert len(lost) == 2  # steps 0..2: one; after reset(): one more
    assert [h.guaranteed for h in c.history] == [False]


def test_injected_failure_with_a_plan_is_a_guaranteed_lemma1_fallback(arm_design):
    x = np.array([0.01, -0.01, 0.0, 0.02])  # the hard problem is feasible here
    c = LBNMPC(arm_design)
    plant = arm_design.plant
    with warnings.catch_warnings():
        warnings.simplefilter("error", GuaranteeLostWarning)  # none may be emitted
        for k in range(8):
            if k == 3:
                c.inject_failure(2)
            x = plant.simulate_step(x, c.step(x, k))
    h = c.history
    assert [s.fallback for s in h] == [False] * 3 + [True] * 2 + [False] * 3
    assert all(s.guaranteed for s in h)
    assert "fallback: shifted plan" in h[3].status and not h[3].recovery
    assert c.recovery_solver is None  # never needed, never built


def test_injected_failure_without_plan_uses_recovery(arm_design):
    c = LBNMPC(arm_design)
    with pytest.warns(GuaranteeLostWarning, match="no previous plan"):
        c.inject_failure(1)
        u = c.step(np.array([0.01, 0.0, 0.0, 0.0]), 0)
    h = c.last
    assert h.fallback and h.recovery and not h.guaranteed
    assert h.status.startswith("recovery (no previous plan)")
    assert "no previous plan" in h.guarantee_reason
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 5.0)
    # From there the main problem is solved again and the guarantee is back.
    c.step(np.array([0.01, 0.0, 0.0, 0.0]), 1)
    assert c.last.success and c.last.guaranteed


def test_recovery_solver_is_built_once(arm_design, monkeypatch):
    builds = []
    real = controller_mod.build_nlp

    def spy(data, spec):
        builds.append(spec)
        return real(data, spec)

    # the main NLP is built by the controller, the recovery NLP by lbnmpc.mpc.recovery
    monkeypatch.setattr(controller_mod, "build_nlp", spy)
    monkeypatch.setattr(recovery_mod, "build_nlp", spy)
    c = _stabilize(arm_design)
    assert len(builds) == 1 and c.recovery_solver is None  # only the main NLP so far
    solvers = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuaranteeLostWarning)
        for k in range(4):
            c.step(X0, k)
            solvers.append(c.recovery_solver)
        c.reset()
        c.step(X0, 0)
        solvers.append(c.recovery_solver)
    assert all(h.recovery for h in c.history)
    assert len(builds) == 2 and builds[1].soft == "all"
    assert all(s is solvers[0] for s in solvers) and solvers[0].name == "ipopt"


def test_failed_recovery_never_crashes(arm_design, monkeypatch):
    c = _stabilize(arm_design)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuaranteeLostWarning)
        c.step(X0, 0)
        rb = c._recovery_parts()[0]
        rb.ubx[rb.idx_u] = -10.0  # recovery inputs now have an empty box: it must fail
        for k in range(1, 3):
            u = c.step(X0, k)
    h = c.last
    assert h.recovery and not h.guaranteed and "no feasible plan" in h.status
    assert "Lemma 1 candidate clipped to U" in h.status
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 5.0 + 1e-12)


def test_campaign_aggregates_steps_without_guarantee(arm_design, recwarn):
    from lbnmpc.campaign import campaign

    res = campaign(arm_design, 2, seed=0, n_steps=5, scenario="regulation",
                   x0_spread=[0.5, 0.2, 0.05, 0.1], controller_options={"soft": False},
                   backend="sequential", progress=False)
    s = res.summary
    per_run = [r["steps_without_guarantee"] for r in res.records]
    assert s["steps_without_guarantee"] == sum(per_run) > 0
    assert s["runs_without_guarantee"] == sum(v > 0 for v in per_run)
    assert "steps without the tube guarantee (steps / runs)" in res.to_markdown()
    # The runs count it instead of warning (one warning per run would flood stderr).
    assert not [w for w in recwarn if issubclass(w.category, GuaranteeLostWarning)]


# --------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def cli_design(tmp_path_factory):
    """The example spec with a stabilization start outside X (q̇2 = 1.05 > 1)."""
    data = tomllib.loads(SPEC.read_text())
    data["design"]["verify"] = False
    data["simulation"]["stabilize_x0"] = [0.5, 0.2, 0.05, 1.05]
    path = tmp_path_factory.mktemp("gl") / "d.lbn"
    design_from_spec(parse_spec(data)).save(path)
    return path


def _warning_lines(err):
    return [ln for ln in err.splitlines() if "warning" in ln.lower()]


def test_cli_simulate_exits_3_on_violation(cli_design, tmp_path, capsys):
    rc = main(["simulate", str(cli_design), "--scenario", "stabilize", "--steps", "10",
               "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err
    assert rc == EXIT_VIOLATED == 3
    lines = _warning_lines(err)
    assert len(lines) == 1, err
    assert lines[0].startswith("warning: no tube guarantee on 10 of 10 steps")
    assert "outside X at 1 samples" in lines[0] and "exit code 3" in lines[0]
    m = json.loads((tmp_path / "bad" / "metrics.json").read_text())
    assert m["steps_without_guarantee"] == 10 and m["state_violations"] == 1


def test_cli_simulate_normal_run_exits_0(cli_design, tmp_path, capsys):
    rc = main(["simulate", str(cli_design), "--steps", "10", "--out", str(tmp_path / "ok")])
    captured = capsys.readouterr()
    assert rc == 0 and not _warning_lines(captured.err), captured.err
    assert "| steps_without_guarantee | 0 |" in captured.out


def test_cli_simulate_help_documents_exit_codes():
    from lbnmpc.cli import build_parser

    sub = build_parser()._subparsers._group_actions[0].choices["simulate"]
    assert "3 the true state or input violated X or U" in sub.format_help().replace("\n", " ")
