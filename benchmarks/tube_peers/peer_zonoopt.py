"""zonoopt (C++ core, sparse generator matrices): ``Zono``, ``affine_map``,
``minkowski_sum``, ``pontry_diff`` and ``support``."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .common import Phases, progress

VARIANTS = {
    "pontry": "affine_map/minkowski_sum tube; pontry_diff(X, C_N, exact=False) (exact here: "
              "X is a box zonotope with invertible G), offsets = support of the result",
    "support": "affine_map/minkowski_sum tube; offsets h_i - C_N.support(H_i)",
    "exact": "affine_map/minkowski_sum tube; pontry_diff(X, C_N, exact=True), offsets = "
             "support of the result",
}


def import_lib() -> None:
    """Import the library (outside the timed region; an ImportError here is reported)."""
    import importlib

    importlib.import_module("zonoopt")


def version() -> str:
    from importlib.metadata import version as v

    return "zonoopt " + v("zonoopt")


def run(prob, N: int, variant: str) -> dict:
    import zonoopt as zo

    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    clock = Phases()
    n = prob["A_K"].shape[0]
    H, h = prob["H"], prob["h"]
    A_K = sp.csc_matrix(prob["A_K"])
    W = zo.Zono(sp.csc_matrix(prob["G_W"]), np.zeros(n))
    X = zo.Zono(sp.csc_matrix(np.diag(0.5 * (prob["X_ub"] - prob["X_lb"]))),
                0.5 * (prob["X_ub"] + prob["X_lb"]))
    clock.mark("setup")
    tube = [zo.Point(np.zeros(n))]
    C, S = W, W
    for k in range(1, N + 1):
        if k > 1:
            S = zo.affine_map(S, A_K)
            C = zo.minkowski_sum(C, S)
        tube.append(C)
    clock.mark("tube")
    info = {"generators_C_N": int(C.get_nG())}
    if variant == "support":
        offsets = h - np.array([C.support(Hi) for Hi in H])
        clock.mark("diff")
    else:
        D = zo.pontry_diff(X, C, variant == "exact")
        clock.mark("diff")
        info.update(result_type=type(D).__name__, result_nG=int(D.get_nG()),
                    result_nC=int(D.get_nC()))
        progress(stage="pontry_diff done", seconds=clock.times["diff"], **info)
        offsets = np.array([D.support(Hi) for Hi in H])
        clock.mark("offsets")
    return {"offsets": offsets.tolist(), "phases": clock.times, "info": info}
