"""lbnmpc — learning-based nonlinear MPC with convex tubes.

Data flows one way: :class:`Plant` → ``terminal`` / ``tubes`` → ``Design`` →
controller → simulation → report.
"""

from importlib.metadata import PackageNotFoundError, version

from .plant import Plant

try:
    __version__ = version("lbnmpc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

__all__ = ["Plant", "__version__"]
