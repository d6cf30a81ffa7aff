"""Convex sets: the geometry, and nothing of plants or tubes.

* :class:`Box`, :class:`Zonotope`, :class:`HPolytope`, :class:`Ellipsoid` (all frozen;
  and :class:`VPolytope`, a polytope by its vertices, with support, membership and plots;
  constructors copy their inputs) with ``M @ S``, ``S1 + S2``, ``S ± v`` (a translation,
  same type), ``P - S`` (the Pontryagin difference), ``a * S``, ``support``,
  ``contains``, ``interval_hull``, ``vertices`` and ``plot``;
* :func:`linear_map`, :func:`minkowski_sum`, :func:`translate`,
  :func:`pontryagin_difference`, :func:`is_subset`, :func:`scale` — each with its
  exactness stated per pair of representations;
* :func:`as_set` / :func:`as_polytope` — constraint sets given as a set or a
  ``(lower, upper)`` pair; :func:`set_to_dict` / :func:`set_from_dict` — exact JSON form;
* :mod:`lbnmpc.sets.html` — the Jupyter display of a set (tables and inline SVG).

This package imports nothing of lbnmpc but the leaf utilities ``_validate`` and
``_json`` (checked by ``tests/test_layout.py``); the tubes, the plant and everything
above build on it. In 0.1 the same names lived in :mod:`lbnmpc.tubes`; there they still
resolve, with a DeprecationWarning, for one release.
"""

from .base import ConvexSet
from .box import Box
from .ellipsoid import Ellipsoid
from .hpolytope import HPolytope, as_polytope, as_set
from .operations import (
    intersect_box,
    is_subset,
    linear_map,
    minkowski_sum,
    pontryagin_difference,
    scale,
    translate,
)
from .serialize import set_from_dict, set_from_doc, set_to_dict
from .vpolytope import VPolytope, extreme_points
from .zonotope import Zonotope

__all__ = [
    "Box",
    "ConvexSet",
    "Ellipsoid",
    "HPolytope",
    "VPolytope",
    "Zonotope",
    "as_polytope",
    "as_set",
    "extreme_points",
    "intersect_box",
    "is_subset",
    "linear_map",
    "minkowski_sum",
    "pontryagin_difference",
    "scale",
    "set_from_dict",
    "set_from_doc",
    "set_to_dict",
    "translate",
]
