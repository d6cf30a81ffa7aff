"""design()'s grouped options (issue 28): the simple call stays, the knobs are four frozen
option objects validated when made, shown in the summary and stored in the file; the old
flat keywords give the same design with one DeprecationWarning naming the new form."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from lbnmpc import Design, design
from lbnmpc.design_options import (
    LEGACY,
    TerminalOptions,
    TubeOptions,
    VerifyOptions,
    WOptions,
    resolve,
)
from lbnmpc.plants import pendulum
from lbnmpc.sets import Box


@pytest.fixture(scope="module")
def plant():
    return pendulum()


def test_the_simple_call_needs_no_options(plant):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        d = design(plant, np.eye(2), 0.1, 6, verification=False)
    assert d.diagnostics["options"]["W"]["margin"] == 0.05
    assert d.diagnostics["options_summary"][-1] == "VerifyOptions(verify=False)"


def test_old_keywords_give_the_same_design_and_warn_once(plant):
    new = design(plant, np.eye(2), 0.1, 6, W=WOptions(margin=0.1, samples=5000),
                 tube=TubeOptions(kind="remainder", R_tube=1.0),
                 terminal=TerminalOptions(tau=0.05), verification=VerifyOptions(verify=False))
    with pytest.warns(DeprecationWarning) as rec:
        old = design(plant, np.eye(2), 0.1, 6, W_margin=0.1, W_samples=5000,
                     tube="remainder", R_tube=1.0, tau=0.05, verify=False)
    assert len(rec) == 1
    msg = str(rec[0].message)
    assert "W=WOptions(margin=..., samples=...)" in msg and "tube=TubeOptions(R_tube=...)" in msg
    assert "terminal=TerminalOptions(tau=...)" in msg
    assert old.alpha == new.alpha
    np.testing.assert_array_equal(old.K_tube, new.K_tube)
    np.testing.assert_array_equal(old.W.ub, new.W.ub)
    assert old.diagnostics["options"] == new.diagnostics["options"]


def test_every_legacy_keyword_maps_to_a_field():
    classes = {"W": WOptions, "tube": TubeOptions, "terminal": TerminalOptions,
               "verification": VerifyOptions}
    for key, (group, field) in LEGACY.items():
        assert field in {f.name for f in dataclasses.fields(classes[group])}, key


def test_bad_values_fail_where_they_are_made():
    with pytest.raises(ValueError, match="WOptions.margin must be a finite number >= 0"):
        WOptions(margin=float("nan"))
    with pytest.raises(ValueError, match="TubeOptions.kind must be one of"):
        TubeOptions(kind="tubular")
    with pytest.raises(ValueError, match="TerminalOptions.set must be one of"):
        TerminalOptions(set="sphere")
    with pytest.raises(ValueError, match="VerifyOptions.samples must be an integer >= 1"):
        VerifyOptions(samples=0)
    with pytest.raises(ValueError, match="tube must be one of"):
        resolve(tube="contracting")
    with pytest.raises(ValueError, match="W_margin must be a finite number"):
        resolve(legacy={"W_margin": -1.0})


def test_conflicts_and_unknown_keywords_are_refused(plant):
    with pytest.raises(ValueError, match="both given"):
        resolve(W=WOptions(margin=0.2), legacy={"W_margin": 0.1})
    with pytest.raises(TypeError, match="unexpected keyword argument 'W_marign'"):
        design(plant, np.eye(2), 0.1, 6, W_marign=0.1)
    with pytest.raises(TypeError, match="terminal= must be a TerminalOptions"):
        resolve(terminal="lqr")


def test_shorthands_stay(plant):
    o = resolve(W=Box(-np.ones(2), np.ones(2)), tube="contraction", verification=False)
    assert o.W.bound is not None and o.tube.kind == "contraction" and not o.verification.verify


def test_options_are_in_the_summary_and_the_file(plant, tmp_path):
    d = design(plant, np.eye(2), 0.1, 6, W=WOptions(margin=0.08),
               tube=TubeOptions(kind="remainder"), verification=False)
    assert "WOptions(margin=0.08)" in d.summary()
    back = Design.load(d.save(tmp_path / "d.lbn"))
    assert back.diagnostics["options"] == d.diagnostics["options"]
    assert back.diagnostics["options"]["tube"]["kind"] == "remainder"
