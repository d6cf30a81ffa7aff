"""pytope: ``Polytope`` with ``M * P`` (linear map via vertices), ``P + Q`` (Minkowski
sum: pairwise vertex sums, then scipy ``ConvexHull`` to drop interior points) and
``P - Q`` (Pontryagin difference: ``Q.support`` by one LP per row of ``P``, ``Q``'s
facets from ``ConvexHull(Q.V).equations``, then an LP redundancy test per row).

W is built from its vertices: pytope's H->V conversion calls ``cdd.Matrix``, which
pycddlib 3 no longer has. Variant ``highs`` swaps pytope's ``solve_lp`` (scipy
``linprog(method='revised simplex')``, a pure-Python dense simplex whose own
DeprecationWarning announces its removal for SciPy 1.11, yet still accepted by the SciPy
installed here) for HiGHS and
computes ``X ⊖ C_N`` by the formula of ``pontryagin_difference`` (``b_i - Q.support(A_i)``)
because that function, as shipped, fails on NumPy 2 (it assigns the 1-element array
``P.b[i] - ...`` to a float slot).
"""

from __future__ import annotations

import warnings

import numpy as np

from .common import Phases, box_vertices, progress

VARIANTS = {
    "shipped": "pytope as shipped: A_K * S, C + S, X - C_N (LPs by 'revised simplex')",
    "highs": "the same with pytope.polytope.solve_lp using linprog(method='highs'), and "
             "X ⊖ C_N as h_i - C_N.support(H_i) (pontryagin_difference's own formula: as "
             "shipped it fails on NumPy 2, assigning a 1-element array to a scalar)",
}


def import_lib() -> None:
    """Import the library (outside the timed region; an ImportError here is reported)."""
    import importlib

    importlib.import_module("pytope")


def version() -> str:
    from importlib.metadata import version as v

    return "pytope " + v("pytope")


def _highs_solve_lp(c, solver="linprog", *args, **kwargs):
    from scipy.optimize import linprog

    kwargs["method"] = "highs"
    return linprog(c, *args, **kwargs)


def run(prob, N: int, variant: str) -> dict:
    import pytope
    import pytope.polytope as pp

    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    if variant == "highs":
        pp.solve_lp = _highs_solve_lp
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    clock = Phases()
    A_K = prob["A_K"]
    H, h = prob["H"], prob["h"]
    X = pytope.Polytope(H, h)
    W = pytope.Polytope(box_vertices(prob["W_half"]))
    clock.mark("setup")
    C, S = W, W
    nverts = [W.nV]
    for k in range(2, N + 1):
        S = A_K * S
        C = C + S
        nverts.append(int(C.nV))
        progress(k=k, vertices=nverts[-1], seconds=clock.elapsed())
    clock.mark("tube")
    progress(stage="tube done", k=N, vertices=nverts[-1], seconds=clock.elapsed())
    if variant == "shipped":
        XN = X - C
        clock.mark("diff")
        # Rows of XN are X's rows minus the redundant ones; map them back to H's order.
        A, b = np.asarray(XN.A), np.asarray(XN.b).ravel()
        offsets = np.full(H.shape[0], np.nan)
        for i, Hi in enumerate(H):
            hit = np.flatnonzero(np.all(np.isclose(A, Hi, rtol=0, atol=1e-12), axis=1))
            if hit.size:
                offsets[i] = b[hit[0]]
        rows_kept = int(A.shape[0])
    else:
        # pontryagin_difference itself, minus its numpy-2 failure: b_i - Q.support(A_i).
        offsets = np.array([h[i] - C.support(H[i])[0] for i in range(H.shape[0])])
        clock.mark("diff")
        rows_kept = int(H.shape[0])
    clock.mark("offsets")
    return {"offsets": offsets.tolist(), "phases": clock.times,
            "info": {"vertices_C_N": int(C.nV), "facets_C_N": int(C.A.shape[0]),
                     "rows_kept": rows_kept, "vertices_per_k": nverts}}
