"""The installed version of lbnmpc (a leaf module: the design file records it, and
``lbnmpc/__init__.py`` re-exports it, without either importing the other)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lbnmpc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"
