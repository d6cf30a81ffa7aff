"""The uncertain plant and its equilibria.

* :class:`Plant` (:mod:`lbnmpc.plant.model`) — ``x+ = f0(x, u) + z(x, u) θ + d``, built
  from continuous or discrete dynamics, with its constraint sets, the nominal, learned and
  true models, Jacobians by AD and exact serialization;
* :func:`trim` (:mod:`lbnmpc.plant.equilibrium`) — equilibria ``f(x, u, θ) = x`` with
  some components fixed, polished to machine precision (the Plant polishes a user's
  nearly-right ``x_e``/``u_e`` with the same solver);
* :class:`PathConstraints` (:mod:`lbnmpc.plant.path`) — nonlinear constraints
  ``g(x, u) <= 0`` beside X and U.

This package sits on :mod:`lbnmpc.sets` only; the library of ready-made plants is
:mod:`lbnmpc.plants`.
"""

from .equilibrium import Trim, TrimError, polish_equilibrium, residual, trim
from .model import Plant
from .path import PathConstraints

__all__ = ["PathConstraints", "Plant", "Trim", "TrimError", "polish_equilibrium", "residual",
           "trim"]
