"""The sign convention of gains, and the check that catches the other one.

lbnmpc writes every feedback as ``u = u_e + K (x − x_e)`` (the terminal gain, the tube
gain); python-control's ``dlqr``/``lqr`` return K for ``u = −K x``. A gain in the other
convention is not an error numpy can see — the shapes agree — so every gain a user hands
in is checked: when ``A + B K`` is not Schur but ``A − B K`` is, it is refused with the
fix. ``convention="control"`` (where a function takes it) or :func:`from_control_gain`
converts.

Examples
--------
>>> import numpy as np
>>> import control
>>> A, B = np.array([[1.1]]), np.array([[1.0]])
>>> K_ctrl, _, _ = control.dlqr(A, B, np.eye(1), np.eye(1))
>>> K = from_control_gain(K_ctrl)             # lbnmpc's u = K x
>>> bool(abs(A + B @ K)[0, 0] < 1)
True
>>> as_gain(K_ctrl, "K", A, B)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ValueError: K: A + B K is not Schur (spectral radius 1.8) but A − B K is (0.397): ...
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validate import as_matrix

#: ``"lbnmpc"``: ``u = u_e + K (x − x_e)``; ``"control"``: python-control's ``u = −K x``.
GAIN_CONVENTIONS = ("lbnmpc", "control")


def from_control_gain(K: ArrayLike) -> NDArray[np.float64]:
    """python-control's gain (``u = −K x``) in lbnmpc's convention: ``−K``.

    Parameters
    ----------
    K : array_like
        A gain of python-control (``lqr``, ``dlqr``, ``place``), shape ``(nu, nx)``.

    Returns
    -------
    ndarray
        ``−K``, for ``u = u_e + K (x − x_e)``.

    Examples
    --------
    >>> from_control_gain([[1.0, 2.0]]).tolist()
    [[-1.0, -2.0]]
    """
    return -np.asarray(K, float)


def as_gain(K: ArrayLike, name: str, A: NDArray[np.float64], B: NDArray[np.float64], *,
            convention: str = "lbnmpc") -> NDArray[np.float64]:
    """A user's gain in lbnmpc's convention, checked.

    Parameters
    ----------
    K : array_like, shape (nu, nx)
    name : str
        For the messages (``"tube_gain"``).
    A, B : ndarray
        The discrete-time linearization the gain acts on.
    convention : {"lbnmpc", "control"}
        The convention K is given in (``"control"`` is negated).

    Returns
    -------
    ndarray

    Raises
    ------
    ValueError
        On a wrong shape, an unknown convention, or a gain that stabilizes ``A − B K``
        but not ``A + B K`` (the other convention).
    """
    if convention not in GAIN_CONVENTIONS:
        raise ValueError(f"convention must be one of {', '.join(GAIN_CONVENTIONS)}, got "
                         f"{convention!r}")
    nu, nx = B.shape[1], A.shape[0]
    Km = as_matrix(K, name, (nu, nx))
    if convention == "control":
        return -Km
    plus = float(np.max(np.abs(np.linalg.eigvals(A + B @ Km))))
    minus = float(np.max(np.abs(np.linalg.eigvals(A - B @ Km))))
    if plus >= 1.0 and minus < 1.0:
        raise ValueError(
            f"{name}: A + B K is not Schur (spectral radius {plus:.3g}) but A − B K is "
            f"({minus:.3g}): this is python-control's u = −K x (control.dlqr); lbnmpc's "
            f"gains are u = u_e + K (x − x_e). Pass −K (lbnmpc.from_control_gain(K)) or "
            f"convention='control'")
    return Km
