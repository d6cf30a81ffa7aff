"""What the peers share: the problem data, a phase clock and progress lines."""

from __future__ import annotations

import itertools
import json
import sys
import time
from typing import Any

import numpy as np


def load_problem(path: str) -> dict[str, Any]:
    """The problem written by the parent: ``A_K`` (n x n), ``K``, ``G_W`` (n x m, the
    generators of the box W), ``W_half`` (its half-widths), ``H``, ``h`` (X as
    ``H x <= h``, rows ``[I; -I]``), ``X_lb``, ``X_ub``, ``U_lb``, ``U_ub``."""
    with open(path) as f:
        raw = json.load(f)
    return {k: (np.asarray(v, dtype=float) if isinstance(v, list) else v)
            for k, v in raw.items()}


def box_vertices(half: np.ndarray) -> np.ndarray:
    """The ``2^n`` corners of the centered box with half-widths ``half`` (one per row);
    coordinates with zero half-width are collapsed (the box is then flat)."""
    half = np.asarray(half, dtype=float)
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=half.size)))
    return np.unique(signs * half, axis=0)


def progress(**fields: Any) -> None:
    """One ``PROGRESS {json}`` line on stdout, flushed: the parent keeps the last ones when
    it has to kill the worker at its time limit, so a timeout still says how far it got."""
    print("PROGRESS " + json.dumps(fields, default=float), flush=True)


class Phases:
    """Wall time per named phase: ``clock.mark("tube")`` ends the phase begun at the
    previous mark (or at construction)."""

    def __init__(self) -> None:
        self.t0 = self.t = time.perf_counter()
        self.times: dict[str, float] = {}

    def elapsed(self) -> float:
        """Seconds since construction."""
        return time.perf_counter() - self.t0

    def mark(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = self.times.get(name, 0.0) + now - self.t
        self.t = now


def eprint(*args: Any) -> None:
    print(*args, file=sys.stderr, flush=True)
