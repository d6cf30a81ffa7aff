"""Convex sets and tubes: boxes, zonotopes, H-polytopes, ellipsoids; W, C_k, tightening.

* sets: :class:`Box`, :class:`Zonotope`, :class:`HPolytope`, :class:`Ellipsoid` with
  ``M @ S``, ``S1 + S2``, ``P - Z``, ``support``, ``contains``, ``is_subset``;
* :func:`bound_disturbance` — the model-error box W;
* :func:`reachable_tube` — ``C_k = ⊕_{j<k} A_K^j W``; :func:`mrpi_outer` — ``C_∞``;
* :func:`error_tube` — the linearization remainder R of the error dynamics (fixed point)
  and the sound tube ``T_k`` of a nonlinear plant;
* :func:`tighten` — ``X ⊖ C_k`` and ``U ⊖ K_tube C_k`` per stage.
"""

from .box import Box
from .disturbance import (
    DisturbanceBound,
    DisturbanceValidation,
    bound_disturbance,
    sample_model_errors,
)
from .ellipsoid import Ellipsoid
from .hpolytope import HPolytope, as_polytope, as_set
from .mrpi import MRPIBound, mrpi_outer
from .operations import (
    is_subset,
    linear_map,
    minkowski_sum,
    pontryagin_difference,
    scale,
)
from .reachability import reachable_tube
from .remainder import (
    ErrorTube,
    RemainderBound,
    RemainderDivergenceError,
    bound_remainder,
    error_tube,
    gap_hull,
    gap_sets,
    remainder_function,
    sample_error_dynamics,
    stage_tube,
)
from .serialize import set_from_dict, set_to_dict
from .tightening import EmptyTighteningError, Tightening, tighten
from .zonotope import Zonotope

__all__ = [
    "Box",
    "DisturbanceBound",
    "DisturbanceValidation",
    "Ellipsoid",
    "EmptyTighteningError",
    "ErrorTube",
    "HPolytope",
    "MRPIBound",
    "RemainderBound",
    "RemainderDivergenceError",
    "Tightening",
    "Zonotope",
    "as_polytope",
    "as_set",
    "bound_disturbance",
    "bound_remainder",
    "error_tube",
    "gap_hull",
    "gap_sets",
    "is_subset",
    "linear_map",
    "minkowski_sum",
    "mrpi_outer",
    "pontryagin_difference",
    "reachable_tube",
    "remainder_function",
    "sample_error_dynamics",
    "sample_model_errors",
    "scale",
    "set_from_dict",
    "set_to_dict",
    "stage_tube",
    "tighten",
]
