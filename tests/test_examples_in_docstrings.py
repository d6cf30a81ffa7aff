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
