"""The design's handling of nonlinear path constraints ``g(x, u) <= 0``
(:class:`~lbnmpc.plant.path.PathConstraints`).

Three steps, between the tube and the terminal ingredients of :func:`lbnmpc.design`:

1. :func:`tighten_path` — the certified offsets ``c_k`` over the tube's gaps
   (:func:`lbnmpc.tubes.path.path_tightening`);
2. :func:`with_terminal_rows` — the tube result the terminal design sees: the stage-N and
   stage-(N−1) tightened state and input sets with the linear rows that imply the path
   constraints there, so condition (i) and Lemma 1's terminal step (the ellipsoid's
   check, the robust polytope's recursion) cover them for any terminal gain;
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
from .tubes.path import (
    PathTightening,
    path_tightening,
    sample_path_increments,
)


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
    """``tr`` with the path constraints' terminal rows (state rows and input rows,
    :meth:`~lbnmpc.tubes.path.PathTightening.terminal_rows`) added to the tightened sets
    of stages N − 1 and N, for the terminal design only (the design keeps ``tr``).

    Parameters
    ----------
    plant : Plant
    tr : TubeResult
    pt : PathTightening or None
        None: ``tr`` unchanged.

    Returns
    -------
    TubeResult
    """
    if pt is None:
        return tr
    tg = tr.tightening
    N = len(tg.X) - 1
    X, U = list(tg.X), list(tg.U)
    for k in (N - 1, N):
        rx, ru = pt.terminal_rows(plant.constraints.g, plant.nx, plant.x_e, plant.u_e, k)
        X[k] = HPolytope(np.vstack([tg.X[k].H, rx.H]), np.concatenate([tg.X[k].h, rx.h]))
        U[k] = HPolytope(np.vstack([tg.U[k].H, ru.H]), np.concatenate([tg.U[k].h, ru.h]))
    # the added rows' "offsets" (the terminal design's messages quote them): 0 here
    nx_add, nu_add = X[N].H.shape[0] - tg.X[N].H.shape[0], U[N].H.shape[0] - tg.U[N].H.shape[0]
    return replace(tr, tightening=replace(
        tg, X=tuple(X), U=tuple(U),
        offsets_x=np.hstack([tg.offsets_x, np.zeros((N + 1, nx_add))]),
        offsets_u=np.hstack([tg.offsets_u, np.zeros((N + 1, nu_add))])))


def path_checks(plant: Plant, pt: PathTightening, tr: TubeResult, n: int, seed: int
                ) -> dict[str, Any]:
    """The design's checks of the path constraints' tightening, each labelled.

    Parameters
    ----------
    plant : Plant
    pt : PathTightening
    tr : TubeResult
        The tube (its gain and gaps).
    n : int
        Samples of the sampled check.
    seed : int

    Returns
    -------
    dict
        ``path_tightening`` (certified: the share of the room left at stage N) and
        ``path_increments_sampled``.
    """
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
