"""Tubes: what the plant's model error and nonlinearity add to the nominal prediction.

Built on :mod:`lbnmpc.plant` and the geometry of :mod:`lbnmpc.sets`:

* :func:`bound_disturbance` — the model-error box W; :func:`bound_discretization` — the
  Euler model's discretization error, added to W by ``design(..., discretization=...)``;
* :func:`reachable_tube` — ``C_k = ⊕_{j<k} A_K^j W``; :func:`mrpi_outer` — ``C_∞``;
* :func:`error_tube` — the linearization remainder R of the error dynamics (fixed point)
  and the sound tube ``T_k`` of a nonlinear plant; :func:`bound_remainder` — the bound of
  R over one region (:mod:`lbnmpc.tubes.remainder_bound`);
* :func:`tighten` — ``X ⊖ C_k`` and ``U ⊖ K_tube C_k`` per stage;
* :func:`contraction_tube` — a contraction (incremental-Lyapunov) metric ``P_δ, K_δ, ρ``
  from the plant's certified Jacobian hull (:func:`jacobian_hull`) and the scalar tube it
  gives, with its sampled premise test :func:`sample_contraction` (the design's
  ``tube="contraction"``, chosen by ``tube="auto"``: :mod:`lbnmpc.tube_choice`);
* :mod:`lbnmpc.tubes.interval` — outward-rounded interval arithmetic for certificates.

The set classes and operations (``Box``, ``Zonotope``, ``HPolytope``, ``Ellipsoid``,
``linear_map``, ``set_to_dict``, ...) moved to :mod:`lbnmpc.sets`. Importing them from
here, or from the old modules ``lbnmpc.tubes.box`` etc., still works for one release and
emits a DeprecationWarning.
"""

import warnings as _warnings

from .. import sets as _sets
from .contraction import (
    ContractionMetric,
    ContractionTube,
    contraction_tube,
    metric_size,
    sample_contraction,
    vertex_rate,
)
from .discretization import DiscretizationBound, bound_discretization, integration_error
from .disturbance import (
    DisturbanceBound,
    DisturbanceValidation,
    bound_disturbance,
    sample_model_errors,
)
from .jacobian_hull import ContractionInfeasibleError, JacobianHull, hull_from_bounds, jacobian_hull
from .mrpi import MRPIBound, mrpi_outer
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
    sample_remainder,
    stage_tube,
)
from .tightening import EmptyTighteningError, Tightening, tighten

#: Names that moved to lbnmpc.sets in 0.2; resolved by __getattr__ with a warning.
_MOVED = frozenset({
    "Box", "Ellipsoid", "HPolytope", "Zonotope", "as_polytope", "as_set", "is_subset",
    "linear_map", "minkowski_sum", "pontryagin_difference", "scale", "set_from_dict",
    "set_to_dict",
})


def __getattr__(name: str):
    # Only called for names not found above (PEP 562): the moved set names.
    if name in _MOVED:
        _warnings.warn(f"lbnmpc.tubes.{name} moved to lbnmpc.sets.{name}; import it from "
                       f"lbnmpc.sets (the old path goes away in the next release)",
                       DeprecationWarning, stacklevel=2)
        return getattr(_sets, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ContractionInfeasibleError",
    "ContractionTube",
    "JacobianHull",
    "contraction_tube",
    "jacobian_hull",
    "sample_contraction",
    "vertex_rate",
    "ContractionMetric",
    "metric_size",
    "hull_from_bounds",
    "DiscretizationBound",
    "bound_discretization",
    "integration_error",
    "DisturbanceBound",
    "DisturbanceValidation",
    "EmptyTighteningError",
    "ErrorTube",
    "MRPIBound",
    "RemainderBound",
    "RemainderDivergenceError",
    "Tightening",
    "bound_disturbance",
    "bound_remainder",
    "error_tube",
    "gap_hull",
    "gap_sets",
    "mrpi_outer",
    "reachable_tube",
    "remainder_function",
    "sample_error_dynamics",
    "sample_remainder",
    "sample_model_errors",
    "stage_tube",
    "tighten",
]
