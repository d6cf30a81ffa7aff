"""JSON-compatible copies of results (floats stay exact through json's repr round trip)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: Encoders of library types, by class: filled by the modules defining them (the sets
#: register :func:`lbnmpc.sets.set_to_dict`), so this leaf module imports nothing of
#: lbnmpc and the packages above it stay free to import it.
_ENCODERS: dict[type, Callable[[Any], Any]] = {}


def register(cls: type, encoder: Callable[[Any], Any]) -> None:
    """Make :func:`to_jsonable` turn instances of ``cls`` (and subclasses) into ``encoder(obj)``."""
    _ENCODERS[cls] = encoder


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
    for cls, encoder in _ENCODERS.items():
        if isinstance(obj, cls):
            return encoder(obj)
    return obj
