"""Testing helpers for your own design: assertions, hypothesis strategies, a pytest plugin.

* :mod:`lbnmpc.testing.assertions` and :mod:`lbnmpc.testing.tube_check` — in the style of
  :mod:`numpy.testing`: each ``assert_*`` re-checks one premise or property of the
  guarantee on fresh samples and raises :class:`AssertionError` naming what was checked
  and how (exact, certified or sampled), the margin and the violating point;
* :mod:`lbnmpc.testing.strategies` — hypothesis strategies of points in, on the boundary
  of and at the vertices of a :class:`~lbnmpc.sets.Box`, :class:`~lbnmpc.sets.Zonotope`,
  :class:`~lbnmpc.sets.HPolytope` or :class:`~lbnmpc.sets.Ellipsoid` (hypothesis is
  imported when a strategy is built: ``pip install hypothesis``);
* :mod:`lbnmpc.testing.plugin` — the ``lbnmpc_design`` fixture and the
  ``--lbnmpc-design PATH`` option (or ``LBNMPC_DESIGN``); enable it with
  ``pytest -p lbnmpc.testing.plugin`` or ``pytest_plugins = ["lbnmpc.testing.plugin"]``
  in your ``conftest.py``. It is not registered for every pytest run.

A test file of a design::

    from lbnmpc.testing import assert_error_in_W, assert_terminal_invariant

    def test_terminal_set(lbnmpc_design):
        assert_terminal_invariant(lbnmpc_design, seed=1)

    def test_W(lbnmpc_design):
        assert_error_in_W(lbnmpc_design, seed=1)
"""

from .assertions import (
    assert_error_in_W,
    assert_remainder_in_R,
    assert_terminal_invariant,
    assert_tightening_recomputed,
)
from .base import Outcome, as_design
from .strategies import boundary_points, points_in, vertices_of
from .tube_check import assert_tube_contains

__all__ = ["Outcome", "as_design", "assert_error_in_W", "assert_remainder_in_R",
           "assert_terminal_invariant", "assert_tightening_recomputed",
           "assert_tube_contains", "boundary_points", "points_in", "vertices_of"]
