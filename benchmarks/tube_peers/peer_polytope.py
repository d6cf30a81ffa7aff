"""polytope (tulip-control): H-polytopes, vertices by ``extreme``, hulls by its own
``qhull`` (pure Python quickhull). It has no Minkowski sum or Pontryagin difference:
``C_{k+1} = qhull(vertices(C_k) ⊕ vertices(A_K^k W))`` (pairwise vertex sums), and
``X ⊖ C_N = {x : A x <= b - max_v A v}`` over the vertices of ``C_N``."""

from __future__ import annotations

import numpy as np

from .common import Phases, box_vertices, progress

VARIANTS = {
    "vertex": "C_k by pairwise vertex sums + polytope.qhull; X ⊖ C_N by max over vertices",
}


def import_lib() -> None:
    """Import the library (outside the timed region; an ImportError here is reported)."""
    import importlib

    importlib.import_module("polytope")


def version() -> str:
    from importlib.metadata import version as v

    return "polytope " + v("polytope")


def run(prob, N: int, variant: str) -> dict:
    import polytope as pc

    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    clock = Phases()
    A_K = prob["A_K"]
    X = pc.Polytope(prob["H"], prob["h"])  # rows are unit vectors: normalization is a no-op
    VW = box_vertices(prob["W_half"])
    clock.mark("setup")
    VS = VW
    C = pc.qhull(VW)
    nverts = [len(pc.extreme(C))]
    for k in range(2, N + 1):
        VS = VS @ A_K.T  # vertices of A_K^{k-1} W
        V = pc.extreme(C)
        C = pc.qhull((V[:, None, :] + VS[None, :, :]).reshape(-1, V.shape[1]))
        if len(C.b) == 0:
            raise RuntimeError(f"polytope.qhull returned an empty polytope at k={k}")
        nverts.append(len(pc.extreme(C)))
        progress(k=k, vertices=nverts[-1], facets=len(C.b),
                 seconds=clock.elapsed())
    clock.mark("tube")
    progress(stage="tube done", k=N, vertices=nverts[-1], seconds=clock.elapsed())
    V = pc.extreme(C)
    off = X.b - np.max(X.A @ V.T, axis=1)
    XN = pc.Polytope(X.A, off)
    clock.mark("diff")
    return {"offsets": np.asarray(XN.b, dtype=float).tolist(), "phases": clock.times,
            "info": {"vertices_C_N": int(V.shape[0]), "facets_C_N": int(len(C.b)),
                     "vertices_per_k": nverts}}
