"""Deprecated alias of :mod:`lbnmpc.sets.zonotope` (moved in 0.2; removed in the next release)."""

import warnings

from ..sets import zonotope as _new

warnings.warn("lbnmpc.tubes.zonotope moved to lbnmpc.sets.zonotope; import from lbnmpc.sets",
              DeprecationWarning, stacklevel=2)


def __getattr__(name: str):
    # Every name of the new module, looked up there (PEP 562), so the alias never drifts.
    return getattr(_new, name)
