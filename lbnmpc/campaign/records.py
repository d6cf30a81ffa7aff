"""The record of one run, as stored in ``runs.jsonl``: its seed, a failure, the timing key."""

from __future__ import annotations

import math
import os
import traceback
from typing import Any

import numpy as np

from .._json import to_jsonable

__all__ = ["TIMING_KEY", "failure_record", "is_failed", "seed_json"]

#: Keys of a record that depend on the machine (excluded from determinism comparisons).
TIMING_KEY = "timing"


def seed_json(seed_seq: np.random.SeedSequence) -> dict[str, Any]:
    """A run's seed as stored in its record (success or failure alike).

    Parameters
    ----------
    seed_seq : numpy.random.SeedSequence
        The run's seed.

    Returns
    -------
    dict
    """
    return {"entropy": to_jsonable(seed_seq.entropy), "spawn_key": list(seed_seq.spawn_key)}


def failure_record(index: int, seed_seq: np.random.SeedSequence, config: dict[str, Any],
                    exc: BaseException, wall_s: float = math.nan) -> dict[str, Any]:
    """The record of run ``index`` that raised ``exc`` (no metrics; retried on resume).

    Parameters
    ----------
    index : int
        The run's index.
    seed_seq : numpy.random.SeedSequence
        Its seed.
    config : dict
        The campaign's settings.
    exc : BaseException
        What the run raised.
    wall_s : float, optional
        Wall time until it raised.

    Returns
    -------
    dict
    """
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return to_jsonable({
        "index": int(index),
        "seed": seed_json(seed_seq),
        "variant": config["variant"],
        "failed": True,
        "error_type": type(exc).__name__,
        "error_message": str(exc)[:2000],
        "traceback": tb[-4000:],
        TIMING_KEY: {"wall_s": wall_s, "pid": os.getpid()},
    })


def is_failed(rec: dict[str, Any]) -> bool:
    """Is ``rec`` the record of a run that raised (``"failed": true``)?

    Parameters
    ----------
    rec : dict
        A run record.

    Returns
    -------
    bool
    """
    return bool(rec.get("failed", False))
