"""Every ``Examples`` section of the package runs and prints what it says (doctest over
every module; about 5 s). Examples that had drifted were found by it: a line
continuation inside a docstring, names the example never imported, a default that
changed under an example (tube="auto")."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import lbnmpc

MODULES = sorted(info.name for info in pkgutil.walk_packages(lbnmpc.__path__, "lbnmpc."))


@pytest.mark.parametrize("name", MODULES)
def test_the_examples_run(name):
    module = importlib.import_module(name)
    res = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                          report=False)
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples of {name} fail"


def test_the_new_modules_have_examples():
    for name in ("lbnmpc.gains", "lbnmpc.tubes.contraction_lmi", "lbnmpc.design",
                 "lbnmpc.plant.model", "lbnmpc.terminal.contraction_terminal"):
        res = doctest.testmod(importlib.import_module(name), report=False,
                              optionflags=doctest.ELLIPSIS)
        assert res.attempted > 0, name
