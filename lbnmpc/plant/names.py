"""How the coordinates of a plant are named on figures and in tables.

A plant names its states, inputs and parameters (``state_names`` / ``state_units``,
``input_*``, ``theta_*``); a :class:`~lbnmpc.simulation.SimulationResult` carries the
names in its ``meta``. :func:`coordinates` gathers ``(name, unit)`` pairs from either
(with ``x1..``/``u1..``/``theta1..`` for the rest), :func:`display_name` shows a name with
its symbols (``q1_dot`` as q̇1, ``tau1`` as τ1) and :func:`axis_label` adds the unit,
"name [unit]". The figures (:mod:`lbnmpc.plotting`) and the HTML displays
(:mod:`lbnmpc.display`) label their axes and rows with these, so both read the same.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

#: Spelled-out Greek letters that :func:`display_name` renders as symbols.
_GREEK = {
    "alpha": "α", "beta": "β", "gamma": "γ", "delta": "δ", "epsilon": "ε", "zeta": "ζ",
    "eta": "η", "theta": "θ", "kappa": "κ", "lambda": "λ", "mu": "μ", "nu": "ν",
    "xi": "ξ", "pi": "π", "rho": "ρ", "sigma": "σ", "tau": "τ", "phi": "φ", "chi": "χ",
    "psi": "ψ", "omega": "ω",
}
_NAME = re.compile(r"(?P<base>[A-Za-z]+)(?P<sep>_?)(?P<index>\d*)(?:_(?P<dots>d{1,2})ot)?")


def display_name(name: str) -> str:
    """A coordinate name as it is shown on a figure.

    ``"q1_dot"`` → "q̇1", ``"q_ddot"`` → "q̈", ``"tau1"`` → "τ1", ``"mu"`` → "μ"; a name
    of another form (e.g. ``"damping"``, ``"x1"``) is returned unchanged.

    Parameters
    ----------
    name : str
        A plant's state, input or parameter name.

    Returns
    -------
    str
    """
    m = _NAME.fullmatch(str(name))
    if m is None:
        return str(name)
    base = _GREEK.get(m["base"], m["base"])
    if m["dots"]:
        base += "\u0307" if m["dots"] == "d" else "\u0308"  # combining dot / diaeresis
    return base + m["index"]


def axis_label(name: str, unit: str = "") -> str:
    """``"name [unit]"`` with the display name; no bracket for an empty unit.

    Parameters
    ----------
    name : str
        Coordinate name (shown with :func:`display_name`).
    unit : str
        Its unit, "" for unitless.

    Returns
    -------
    str
    """
    return f"{display_name(name)} [{unit}]" if unit else display_name(name)


def coordinates(kind: str, n: int, plant: Any = None, results: Sequence[Any] = (),
                names: Sequence[str] = ()) -> list[tuple[str, str]]:
    """``(name, unit)`` of the ``n`` states / inputs / parameters (``kind``).

    Names come from ``names``, then the plant, then the first result's ``meta`` (its
    ``{kind}_names`` / ``{kind}_units``), then ``x1..``/``u1..``/``theta1..``.

    Parameters
    ----------
    kind : {"state", "input", "theta"}
        Which coordinates.
    n : int
        How many.
    plant : Plant, optional
        Supplies the names and units.
    results : sequence, optional
        Results whose first ``meta`` supplies names and units the plant has not.
    names : sequence of str, optional
        Names that override the plant's.

    Returns
    -------
    list of tuple of str
        ``(name, unit)`` per coordinate.
    """
    prefix = {"state": "x", "input": "u", "theta": "theta"}[kind]
    meta = results[0].meta if results else {}
    nm = list(names) or list(getattr(plant, f"{kind}_names", ()) or ()) \
        or list(meta.get(f"{kind}_names", ()))
    un = list(getattr(plant, f"{kind}_units", ()) or ()) or list(meta.get(f"{kind}_units", ()))
    return [(str(nm[i]) if i < len(nm) else f"{prefix}{i + 1}",
             str(un[i]) if i < len(un) else "") for i in range(n)]


__all__ = ["axis_label", "coordinates", "display_name"]
