"""Shared fixtures: the manipulator and the design most tests run on."""

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

# The controller compiles its solver core by default (issue 26). The suite runs the
# interpreted core unless LBNMPC_JIT is set: on a cold compile cache the README's test
# command took 176 s compiled against 92 s interpreted (2 cores). The compiled default
# is covered by tests/test_compile_default.py and the jit tests of test_solver_review.
os.environ.setdefault("LBNMPC_JIT", "0")

from lbnmpc.design import design
from lbnmpc.plants import two_link_manipulator

#: W is bounded over |q̇| <= 0.5 (and that region becomes part of the constraints).
REGION = ([-np.pi / 2] * 2 + [-0.5] * 2, [np.pi / 2] * 2 + [0.5] * 2)


@pytest.fixture(scope="session")
def arm():
    return two_link_manipulator()


@pytest.fixture(scope="session")
def arm_design(arm):
    # The tube weights of examples/two_link.toml (the README's design), pinned: the
    # default tube weights are now scale-aware and give another (stronger) K_tube.
    return design(arm, 3000 * np.eye(4), np.eye(2), 7, tau=30.0, W_region_x=REGION,
                  Q_tube=np.eye(4), R_tube=10 * np.eye(2), verify=False)


def load_example(name: str):
    """The script ``examples/<name>.py`` as a module (the result generators are tested)."""
    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
