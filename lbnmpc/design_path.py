"""The design's handling of nonlinear path constraints ``g(x, u) <= 0``
(:class:`~lbnmpc.plant.path.PathConstraints`).

Three steps, between the tube and the terminal ingredients of :func:`lbnmpc.design`:

1. :func:`tighten_path` — the certified offsets ``c_k`` over the tube's gaps
   (:func:`lbnmpc.tubes.path.path_tightening`);
2. :func:`with_terminal_rows` — the tube result the terminal design sees: the stage-N and
   stage-(N−1) tightened state sets with the linear rows that imply the path
   constraints there for the terminal controller, so condition (i) and Lemma 1's
   terminal step (the ellipsoid's check, the robust polytope's recursion) cover them;
3. :func:`path_checks` — the design's checks: the enclosure (certified), the increments
   against fresh samples (sampled), the room left at stage N (exact).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .checks import labelled_check
from .plant import Plant
from .sets import Box, HPolytope
from .tube_choice import TubeResult
from .tubes.path import PathTightening, path_tightening, sample_path_increments


def tighten_path(plant: Plant, tr: TubeResult, X: Box, U: Box) -> PathTightening | None:
    """The path constraints' tightening over the tube ``tr``, or None without any.

    Parameters
    ----------
    plant : Plant
    tr : TubeResult
        The tube (its gain and gaps; ``kind == "rpi"`` tightens every stage by E).
    X, U : Box
        The hulls of the constraint sets (the plant's sets ∩ W's region).

    Returns
    -------
    PathTightening or None

    Raises
    ------
    lbnmpc.tubes.path.PathTighteningError
        When a row has no room left at stage N.
    """
    if plant.constraints is None:
        return None
    return path_tightening(plant, tr.K_tube, tr.gaps, X, U, constant=tr.kind == "rpi")


def with_terminal_rows(plant: Plant, tr: TubeResult, pt: PathTightening | None
                       ) -> TubeResult:
    """``tr`` with the path constraints' terminal rows added to the tightened state sets
    of stages N − 1 and N (for the terminal design only; the design keeps ``tr``)."""
    if pt is None:
        return tr
    tg = tr.tightening
    N = len(tg.X) - 1
    X = list(tg.X)
    for k in (N - 1, N):
        rows = pt.terminal_rows(plant.nx, plant.x_e, plant.u_e, k)
        X[k] = HPolytope(np.vstack([tg.X[k].H, rows.H]), np.concatenate([tg.X[k].h, rows.h]))
    off = np.hstack([tg.offsets_x, pt.offsets])  # the rows' "offsets": c_k (messages)
    return replace(tr, tightening=replace(tg, X=tuple(X), offsets_x=off))


def path_checks(plant: Plant, pt: PathTightening, tr: TubeResult, n: int, seed: int
                ) -> dict[str, Any]:
    """The design's checks of the path constraints' tightening, each labelled."""
    share = pt.left_share()
    i = int(np.argmin(share))
    out = {"path_tightening": labelled_check(
        True, pt.label, float(share[i]),
        meaning=f"share of −g(x_e, u_e) left at stage N (row {pt.names[i]})")}
    excess = sample_path_increments(plant, pt, tr.K_tube, tr.gaps, n, seed)
    out["path_increments_sampled"] = labelled_check(
        excess <= 0, f"sampled ({n} points, gaps at vertices)", -excess,
        meaning="−(largest excess of an increment of g over its bound)")
    return out


__all__ = ["path_checks", "tighten_path", "with_terminal_rows"]
