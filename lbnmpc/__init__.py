"""lbnmpc — learning-based nonlinear MPC with convex tubes.

Data flows one way: :class:`Plant` → ``terminal`` / ``tubes`` → :class:`Design` →
:class:`LBNMPC` controller → :func:`simulate` → report.
"""

from ._version import __version__
from .design import Design, design
from .gains import from_control_gain
from .mpc import LBNMPC
from .plant import PathConstraints, Plant, Trim, TrimError, trim
from .reference import Reference, paper_reference
from .simulation import SimulationResult, simulate

__all__ = ["LBNMPC", "Design", "PathConstraints", "Plant", "Reference", "SimulationResult",
           "__version__", "Trim", "TrimError", "design", "from_control_gain", "paper_reference",
           "simulate", "trim"]
