"""lbnmpc.tubes itself, through its public set classes and functions only."""

from __future__ import annotations

import numpy as np

from .common import Phases

VARIANTS = {
    "tube": "reachable_tube(A_K, W, N) then X - C_N (HPolytope - Zonotope)",
    "ops": "loop with the operators: S = A_K @ S, C = C + S; then X - C_N",
    "tighten": "reachable_tube(A_K, W, N) then tighten(X, U, K, tube) with X, U Boxes "
               "(all stages 0..N, states and inputs)",
}


def import_lib() -> None:
    """Import the library (outside the timed region; an ImportError here is reported)."""
    import importlib

    importlib.import_module("lbnmpc.tubes")


def version() -> str:
    from importlib.metadata import version as v

    return "lbnmpc " + v("lbnmpc")


def _sets(prob):
    from lbnmpc.sets import Box, HPolytope

    W = Box(-prob["W_half"], prob["W_half"])
    X = HPolytope(prob["H"], prob["h"])
    return W, X


def run(prob, N: int, variant: str) -> dict:
    from lbnmpc.sets import Box, Zonotope
    from lbnmpc.tubes import reachable_tube, tighten

    clock = Phases()
    W, X = _sets(prob)
    A_K = prob["A_K"]
    clock.mark("setup")
    if variant == "tube":
        tube = reachable_tube(A_K, W, N)
        clock.mark("tube")
        XN = X - tube[N]
        clock.mark("diff")
        offsets = XN.h
    elif variant == "ops":
        Wz = Zonotope(np.zeros(A_K.shape[0]), np.diag(prob["W_half"]))
        C = Zonotope.point(np.zeros(A_K.shape[0]))
        tube = [C]
        S = Wz
        for _ in range(N):
            C = C + S
            S = A_K @ S
            tube.append(C)
        clock.mark("tube")
        XN = X - tube[N]
        clock.mark("diff")
        offsets = XN.h
    elif variant == "tighten":
        tube = reachable_tube(A_K, W, N)
        clock.mark("tube")
        U = Box(prob["U_lb"], prob["U_ub"])
        Xb = Box(prob["X_lb"], prob["X_ub"])  # the plant's X is a Box: per-coordinate checks
        T = tighten(Xb, U, prob["K"], tube)
        clock.mark("diff")
        offsets = T.X[N].h
    else:
        raise ValueError(f"unknown variant {variant!r}")
    return {"offsets": np.asarray(offsets, dtype=float).tolist(), "phases": clock.times,
            "info": {"generators_C_N": int(tube[N].n_generators),
                     "tube_len": len(tube)}}


def run_mrpi(prob, eps: float) -> dict:
    from lbnmpc.sets import Box
    from lbnmpc.tubes import mrpi_outer

    W = Box(-prob["W_half"], prob["W_half"])
    res = mrpi_outer(prob["A_K"], W, eps)
    return {"info": {"s": int(res.s), "k": int(res.k), "eps": float(res.eps),
                     "error_bound": float(res.error_bound),
                     "certified_rpi": bool(res.certified_rpi),
                     "spectral_radius": float(res.spectral_radius),
                     "generators": int(res.set.n_generators),
                     "reduced_generators": int(res.reduced.n_generators),
                     "reduce_order": float(res.reduce_order),
                     "seconds_reported": float(res.seconds)}}
