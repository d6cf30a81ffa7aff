"""Sets to and from JSON-compatible dictionaries (exact: floats round-trip via repr)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._fields import FieldError, read_array, read_int, read_mapping, read_number
from .._json import register
from .box import Box
from .ellipsoid import Ellipsoid
from .hpolytope import HPolytope
from .vpolytope import VPolytope
from .zonotope import Zonotope


def set_to_dict(S: Box | HPolytope | Zonotope | Ellipsoid | None) -> dict[str, Any] | None:
    """``{"kind": "box"|"hpolytope"|"zonotope"|"ellipsoid"|"vpolytope", ...}`` for a set
    (None stays None).

    Parameters
    ----------
    S : Box, HPolytope, Zonotope, Ellipsoid or None
        The set.

    Returns
    -------
    dict or None
        The JSON-compatible document.

    Raises
    ------
    TypeError
        If ``S`` is not one of these sets.
    """
    if S is None:
        return None
    if isinstance(S, Box):
        return {"kind": "box", "lb": S.lb.tolist(), "ub": S.ub.tolist()}
    if isinstance(S, HPolytope):
        return {"kind": "hpolytope", "H": S.H.tolist(), "h": S.h.tolist()}
    if isinstance(S, Zonotope):
        G = np.asarray(S.G)
        return {"kind": "zonotope", "c": S.c.tolist(), "G": G.tolist(), "m": int(G.shape[1])}
    if isinstance(S, Ellipsoid):
        return {"kind": "ellipsoid", "P": S.P.tolist(), "alpha": float(S.alpha),
                "c": S.c.tolist()}
    if isinstance(S, VPolytope):
        return {"kind": "vpolytope", "V": S.V.tolist()}
    raise TypeError(f"cannot serialize a {type(S).__name__}")


def set_from_dict(d: dict[str, Any] | None) -> Box | HPolytope | Zonotope | None:
    """Inverse of :func:`set_to_dict`.

    Parameters
    ----------
    d : dict or None
        A document of :func:`set_to_dict`.

    Returns
    -------
    Box, HPolytope, Zonotope, Ellipsoid or None
        The set.

    Raises
    ------
    ValueError
        If the kind is unknown.
    """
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
    if kind == "ellipsoid":
        return Ellipsoid(np.asarray(d["P"], float), float(d["alpha"]),
                         np.asarray(d["c"], float))
    if kind == "vpolytope":
        return VPolytope(np.asarray(d["V"], float))
    raise ValueError(f"unknown set kind {kind!r}")


def set_from_doc(d: Any, field: str, dim: int | None = None,
                 kinds: tuple[str, ...] = ("box", "hpolytope", "zonotope")
                 ) -> Box | HPolytope | Zonotope:
    """:func:`set_from_dict` for a document from a file: every entry checked, the
    messages naming ``field`` (e.g. ``"tube[3].G: expected shape (4, *), got (3, 2)"``).

    Parameters
    ----------
    d : dict
        The set's document.
    field : str
        Where it sits in the file.
    dim : int, optional
        The dimension the set must have.
    kinds : tuple of str
        The kinds accepted here.

    Returns
    -------
    Box or HPolytope or Zonotope

    Raises
    ------
    lbnmpc._fields.FieldError
        A missing entry, a wrong kind, type, shape or a non-finite number.

    Examples
    --------
    >>> set_from_doc({"kind": "box", "lb": [0.0], "ub": [1.0]}, "W", 1).ub.tolist()
    [1.0]
    """
    read_mapping(d, field)
    kind = d.get("kind")
    if kind not in kinds:
        raise FieldError(f"{field}.kind: expected one of {list(kinds)}, got {kind!r}")
    want = {"box": {"kind", "lb", "ub"}, "hpolytope": {"kind", "H", "h"},
            "zonotope": {"kind", "c", "G", "m"}, "ellipsoid": {"kind", "P", "alpha", "c"},
            "vpolytope": {"kind", "V"}}[kind]
    if set(d) != want:
        raise FieldError(f"{field}: a {kind} has the entries {sorted(want)}, got "
                           f"{sorted(d)}")
    try:
        if kind == "box":
            lb = read_array(d["lb"], f"{field}.lb", (dim,))
            return Box(lb, read_array(d["ub"], f"{field}.ub", (lb.shape[0],)))
        if kind == "hpolytope":
            H = read_array(d["H"], f"{field}.H", (None, dim))
            return HPolytope(H, read_array(d["h"], f"{field}.h", (H.shape[0],)))
        if kind == "ellipsoid":
            c = read_array(d["c"], f"{field}.c", (dim,))
            n = c.shape[0]
            P = read_array(d["P"], f"{field}.P", (n, n))
            alpha = read_number(d["alpha"], f"{field}.alpha", positive=True)
            return Ellipsoid(P, alpha, c)
        if kind == "vpolytope":
            return VPolytope(read_array(d["V"], f"{field}.V", (None, dim)))
        c = read_array(d["c"], f"{field}.c", (dim,))
        m = read_int(d["m"], f"{field}.m", 0, 10_000_000)
        G = read_array(d["G"], f"{field}.G", (c.shape[0], m)) if m else np.zeros((c.shape[0], 0))
        return Zonotope(c, G)
    except FieldError:
        raise
    except ValueError as exc:  # the set's own checks (lb > ub, a zero row of H)
        raise FieldError(f"{field}: {exc}") from None


# to_jsonable (lbnmpc._json, a leaf module that must not import the sets) encodes the
# serializable set types through this registration.
for _cls in (Box, HPolytope, Zonotope, Ellipsoid, VPolytope):
    register(_cls, set_to_dict)
del _cls
