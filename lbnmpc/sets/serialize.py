"""Sets to and from JSON-compatible dictionaries (exact: floats round-trip via repr)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._json import register
from .box import Box
from .hpolytope import HPolytope
from .zonotope import Zonotope


def set_to_dict(S: Box | HPolytope | Zonotope | None) -> dict[str, Any] | None:
    """``{"kind": "box"|"hpolytope"|"zonotope", ...}`` for a set (None stays None)."""
    if S is None:
        return None
    if isinstance(S, Box):
        return {"kind": "box", "lb": S.lb.tolist(), "ub": S.ub.tolist()}
    if isinstance(S, HPolytope):
        return {"kind": "hpolytope", "H": S.H.tolist(), "h": S.h.tolist()}
    if isinstance(S, Zonotope):
        G = np.asarray(S.G)
        return {"kind": "zonotope", "c": S.c.tolist(), "G": G.tolist(), "m": int(G.shape[1])}
    raise TypeError(f"cannot serialize a {type(S).__name__}")


def set_from_dict(d: dict[str, Any] | None) -> Box | HPolytope | Zonotope | None:
    """Inverse of :func:`set_to_dict`."""
    if d is None:
        return None
    kind = d.get("kind")
    if kind == "box":
        return Box(np.asarray(d["lb"], float), np.asarray(d["ub"], float))
    if kind == "hpolytope":
        return HPolytope(np.asarray(d["H"], float), np.asarray(d["h"], float))
    if kind == "zonotope":
        c = np.asarray(d["c"], float)
        return Zonotope(c, np.asarray(d["G"], float).reshape(c.shape[0], int(d["m"])))
    raise ValueError(f"unknown set kind {kind!r}")


# to_jsonable (lbnmpc._json, a leaf module that must not import the sets) encodes the
# serializable set types through this registration.
for _cls in (Box, HPolytope, Zonotope):
    register(_cls, set_to_dict)
del _cls
