"""A pytest plugin for the tests of your own design: the ``lbnmpc_design`` fixture.

Enable it for one run, ``pytest -p lbnmpc.testing.plugin --lbnmpc-design my.lbn``, or
for a folder, with ``pytest_plugins = ["lbnmpc.testing.plugin"]`` in its ``conftest.py``.
It is deliberately not registered as an entry point (which would load it into every
pytest run of every user of lbnmpc).

The design file is named by ``--lbnmpc-design PATH`` or, failing that, the environment
variable ``LBNMPC_DESIGN``; the fixture (session scope: the file is read once) is the
:class:`~lbnmpc.Design`, read without :meth:`~lbnmpc.Design.load`'s integrity check so
that :func:`~lbnmpc.testing.assert_tightening_recomputed` reports a damaged file's first
difference (nothing in a design file is executed either way). Without a design, a test
using the fixture errors with the two ways to give one.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ..design_record import Design

#: The environment variable read when ``--lbnmpc-design`` is not given.
ENV = "LBNMPC_DESIGN"


def pytest_addoption(parser: pytest.Parser) -> None:
    """Add ``--lbnmpc-design PATH`` (pytest's hook).

    Parameters
    ----------
    parser : pytest.Parser

    Examples
    --------
    >>> import pytest
    >>> pytest_addoption.__name__
    'pytest_addoption'
    """
    group = parser.getgroup("lbnmpc", "lbnmpc design tests")
    group.addoption("--lbnmpc-design", action="store", default=None, metavar="PATH",
                    help=f"the .lbn design file of the lbnmpc_design fixture (default: "
                         f"the environment variable {ENV})")


def design_path(option: str | None, environ: dict[str, str] | None = None) -> Path:
    """The design file named by the option, else by ``LBNMPC_DESIGN``.

    Parameters
    ----------
    option : str or None
        The value of ``--lbnmpc-design``.
    environ : dict, optional
        The environment (default ``os.environ``).

    Returns
    -------
    Path

    Raises
    ------
    pytest.UsageError
        When neither names a file, or the file does not exist.

    Examples
    --------
    >>> design_path(None, {})
    Traceback (most recent call last):
    ...
    pytest.UsageError: no lbnmpc design given: ...
    """
    env = os.environ if environ is None else environ
    value = option or env.get(ENV)
    if not value:
        raise pytest.UsageError(
            f"no lbnmpc design given: the lbnmpc_design fixture needs a .lbn file — run "
            f"pytest -p lbnmpc.testing.plugin --lbnmpc-design PATH, or set {ENV}=PATH")
    path = Path(value)
    if not path.is_file():
        where = "--lbnmpc-design" if option else ENV
        raise pytest.UsageError(f"the lbnmpc design {str(path)!r} (from {where}) is not a "
                                f"file; write one with Design.save or lbnmpc design")
    return path


@pytest.fixture(scope="session")
def lbnmpc_design(request: pytest.FixtureRequest) -> Design:
    """The design named by ``--lbnmpc-design`` or ``LBNMPC_DESIGN``, read once per run.

    Parameters
    ----------
    request : pytest.FixtureRequest

    Returns
    -------
    Design

    Examples
    --------
    >>> lbnmpc_design.__name__
    'lbnmpc_design'
    """
    path = design_path(request.config.getoption("--lbnmpc-design"))
    return Design.load(path, check=False)


__all__ = ["ENV", "design_path", "lbnmpc_design", "pytest_addoption"]
