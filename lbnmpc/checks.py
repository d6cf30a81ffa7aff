"""One labelled check: the record every design check is stored as.

``{"holds": bool, "label": str, "margin": float | None, ...}``; the label starts with how
the check is established (exact, certified or sampled), and the margin follows the one
convention of the package: ``>= 0`` holds (the room left), ``< 0`` fails (by how much).
"""

from __future__ import annotations

from typing import Any


def labelled_check(holds: bool, label: str, margin: float | None = None, **extra: Any
                   ) -> dict[str, Any]:
    """One labelled check; a negative margin never goes with "holds".

    Examples
    --------
    >>> labelled_check(True, "exact", -1e-3)["holds"]
    False
    """
    holds = bool(holds) and (margin is None or float(margin) >= 0)
    return {"holds": holds, "label": label,
            "margin": None if margin is None else float(margin), **extra}
