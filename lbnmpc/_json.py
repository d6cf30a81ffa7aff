"""JSON-compatible copies of results (floats stay exact through json's repr round trip)."""

from __future__ import annotations

from typing import Any

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """Arrays and numpy scalars to lists and floats, sets to their dicts, recursively."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    from .tubes import Box, HPolytope, Zonotope, set_to_dict

    if isinstance(obj, Box | HPolytope | Zonotope):
        return set_to_dict(obj)
    return obj
