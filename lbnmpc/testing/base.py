"""What every assertion of :mod:`lbnmpc.testing` shares: its result, the design it reads,
the message of a failure."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..design_record import Design
from ..sets import Box, intersect_box


@dataclass(frozen=True)
class Outcome:
    """One check that held.

    Attributes
    ----------
    name : str
        What was checked (``"W covers the model error"``).
    label : str
        How: ``exact …``, ``certified …`` or ``sampled (n points, seed s)``.
    margin : float
        The room left (``>= 0``; the package's convention, see :mod:`lbnmpc.checks`).
    detail : str
        What the margin measures.
    """

    name: str
    label: str
    margin: float
    detail: str = ""


def as_design(design: Design | str | Path) -> Design:
    """The design itself, or the design read from a ``.lbn`` file.

    The file is read without the integrity check of :meth:`Design.load` (``check=False``;
    nothing in it is executed either way), so a damaged tightening is reported by
    :func:`assert_tightening_recomputed` with its first difference instead of refusing
    the file.

    Parameters
    ----------
    design : Design, str or Path

    Returns
    -------
    Design

    Raises
    ------
    TypeError
        When ``design`` is neither a Design nor a path.
    FileNotFoundError
        When the file does not exist.

    Examples
    --------
    >>> as_design(3)
    Traceback (most recent call last):
    ...
    TypeError: design must be a lbnmpc Design or the path of a .lbn file, got int
    """
    if isinstance(design, Design):
        return design
    if isinstance(design, str | Path):
        return Design.load(design, check=False)
    raise TypeError(f"design must be a lbnmpc Design or the path of a .lbn file, got "
                    f"{type(design).__name__}")


def vec(v: Any) -> str:
    """A vector as ``[a, b, c]`` with 6 significant digits (for messages).

    Parameters
    ----------
    v : array_like

    Returns
    -------
    str

    Examples
    --------
    >>> vec([1.0, 2.0 / 3.0])
    '[1, 0.666667]'
    """
    return "[" + ", ".join(f"{float(x):.6g}" for x in np.ravel(v)) + "]"


def count(samples: Any, name: str = "samples") -> int:
    """A sample count, ``>= 1`` (a bool is refused).

    Parameters
    ----------
    samples : int
    name : str
        The argument's name, for the message.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        When it is not an integer >= 1.

    Examples
    --------
    >>> count(0)
    Traceback (most recent call last):
    ...
    ValueError: samples must be an integer >= 1, got 0
    """
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {samples!r}")
    return int(samples)


def failure(name: str, label: str, margin: float, point: list[str], how: str) -> str:
    """The message of a failed check: what, how, the margin, the point, what was checked.

    Parameters
    ----------
    name : str
    label : str
    margin : float
    point : list of str
        Lines naming the violating point.
    how : str

    Returns
    -------
    str

    Examples
    --------
    >>> print(failure("W covers the model error", "sampled (10 points, seed 0)", -0.5,
    ...               ["x = [1]"], "w in W"))
    W covers the model error: FAILS — sampled (10 points, seed 0)
      margin: -0.5 (>= 0 holds)
      violating point: x = [1]
      checked: w in W
    """
    lines = [f"{name}: FAILS — {label}", f"  margin: {margin:.6g} (>= 0 holds)"]
    lines += [("  violating point: " if i == 0 else "    ") + p for i, p in enumerate(point)]
    lines.append(f"  checked: {how}")
    return "\n".join(lines)


def constraint_region(d: Design) -> tuple[Box, Box]:
    """The boxes the design's premises hold on: the interval hulls of X ∩ W's region and
    U ∩ W's input region (the plant's X, U without a region).

    Parameters
    ----------
    d : Design

    Returns
    -------
    (Box, Box)

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> Xr, Ur = constraint_region(design(pendulum(), np.eye(2), 0.1, 5, verification=False))
    >>> Xr.dim, Ur.dim
    (2, 1)
    """
    region = d.W_region
    X = intersect_box(d.plant.X, None if region is None else region[0])
    U = intersect_box(d.plant.U, None if region is None else region[1])
    return X.interval_hull(), U.interval_hull()


__all__ = ["Outcome", "as_design", "constraint_region", "count", "failure", "vec"]
