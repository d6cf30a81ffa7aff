"""Every ``Examples`` section of the package runs and prints what it says (doctest over
every module; about 5 s). Examples that had drifted were found by it: a line
continuation inside a docstring, names the example never imported, a default that
changed under an example (tube="auto")."""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import tomllib
from pathlib import Path

import pytest

import lbnmpc

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
MODULES = sorted(info.name for info in pkgutil.walk_packages(lbnmpc.__path__, "lbnmpc."))


@pytest.mark.parametrize("name", MODULES)
def test_the_examples_run(name):
    module = importlib.import_module(name)
    res = doctest.testmod(module, optionflags=FLAGS, report=False)
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples of {name} fail"


def test_the_new_modules_have_examples():
    for name in ("lbnmpc.gains", "lbnmpc.tubes.contraction_lmi", "lbnmpc.design",
                 "lbnmpc.plant.model", "lbnmpc.terminal.contraction_terminal"):
        res = doctest.testmod(importlib.import_module(name), report=False,
                              optionflags=doctest.ELLIPSIS)
        assert res.attempted > 0, name


def test_pytest_doctest_modules_reads_the_examples_with_the_same_flags():
    """``pytest --doctest-modules lbnmpc`` (issue 27) must accept what this file accepts:
    an example relying on ``...`` would otherwise pass here and fail there."""
    ini = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    flags = ini["tool"]["pytest"]["ini_options"]["doctest_optionflags"]
    assert sum(doctest.OPTIONFLAGS_BY_NAME[f] for f in flags) == FLAGS


#: What a user calls first (issue 27); each has an Examples section, or — for a method —
#: its class's Example calls it. The regression machinery of lbnmpc.estimator
#: (FusedRegression, NumpyRegression, RegressionFilter, ModelEvaluator) is not called by
#: users: the estimators build it.
FIRST_CALLS = [
    "lbnmpc.design", "lbnmpc.simulate", "lbnmpc.trim", "lbnmpc.campaign.campaign",
    "lbnmpc.Plant", "lbnmpc.Plant.from_continuous", "lbnmpc.Plant.from_discrete",
    "lbnmpc.Plant.from_dict", "lbnmpc.Plant.from_statespace", "lbnmpc.Plant.from_iosys",
    "lbnmpc.LBNMPC", "lbnmpc.LBNMPC.step", "lbnmpc.LBNMPC.reset",
    *(f"lbnmpc.sets.{c}{m}" for c in ("Box", "Zonotope", "HPolytope", "Ellipsoid")
      for m in ("", ".contains", ".support", ".interval_hull", ".vertices", ".is_subset",
                ".is_empty", ".plot")),
    "lbnmpc.sets.Box.to_hpolytope", "lbnmpc.sets.Zonotope.to_hpolytope",
    "lbnmpc.sets.Zonotope.reduce",
    *(f"lbnmpc.estimator.{c}" for c in (
        "ConcurrentLearningEstimator", "GradientEstimator", "RLSEstimator", "EstimatorBase",
        "NormalizedGradientEstimator", "HistoryStack")),
]


def _resolve(path: str):
    """The object a user reaches by ``path`` (``lbnmpc.design`` is the function)."""
    obj = importlib.import_module("lbnmpc")
    for i, part in enumerate(path.split(".")[1:], 2):
        obj = getattr(obj, part, None) or importlib.import_module(
            ".".join(path.split(".")[:i]))
    return obj


def test_the_first_calls_have_examples():
    """Deleting the Examples section of any of them (or the class Example's call of a
    method) makes this fail."""
    missing = []
    for path in FIRST_CALLS:
        doc = _resolve(path).__doc__ or ""
        if "Examples\n" in doc and ">>>" in doc.split("Examples\n", 1)[1]:
            continue
        owner, _, name = path.rpartition(".")
        if f".{name}(" in (_resolve(owner).__doc__ or "").split("Examples\n")[-1]:
            continue  # a method the class's Example calls
        missing.append(path)
    assert not missing, missing
