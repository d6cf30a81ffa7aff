"""Merging a user's solver options over the defaults."""

from __future__ import annotations

from typing import Any


def merge_options(opts: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``opts`` with ``extra`` over it (plugin option dicts merged, not replaced)."""
    out = dict(opts)
    for key, val in extra.items():
        # Plugin option dicts merge; a replaced QP solver takes its own options whole.
        if key == "ipopt" and isinstance(val, dict) and key in out:
            out[key] = dict(out[key], **val)
        elif key == "qpsol_options" and isinstance(val, dict) and "qpsol" not in extra:
            out[key] = dict(out.get(key, {}), **val)
        else:
            out[key] = val
    return out
