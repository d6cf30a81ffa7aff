"""lbnmpc — learning-based nonlinear MPC with convex tubes.

Data flows one way: :class:`Plant` → ``terminal`` / ``tubes`` → :class:`Design` →
:class:`LBNMPC` controller → :func:`simulate` → report.
"""

from importlib.metadata import PackageNotFoundError, version

from .plant import Plant

try:
    __version__ = version("lbnmpc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

from .design import Design, design  # noqa: E402
from .mpc import LBNMPC  # noqa: E402
from .reference import Reference, paper_reference  # noqa: E402
from .simulation import SimulationResult, simulate  # noqa: E402
from .trim import Trim, TrimError, trim  # noqa: E402

__all__ = ["LBNMPC", "Design", "Plant", "Reference", "SimulationResult", "__version__",
           "Trim", "TrimError", "design", "paper_reference", "simulate", "trim"]
