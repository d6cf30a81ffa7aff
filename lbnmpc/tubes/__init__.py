"""Convex sets and tubes: boxes, zonotopes, H-polytopes, ellipsoids; W, C_k, tightening."""

from .box import Box
from .hpolytope import HPolytope, as_polytope, as_set

__all__ = ["Box", "HPolytope", "as_polytope", "as_set"]
