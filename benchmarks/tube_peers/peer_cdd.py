"""pycddlib (cddlib's double description, floating point): V <-> H conversion by
``polyhedron_from_matrix`` + ``copy_inequalities`` / ``copy_generators``.

Minkowski sum by pairwise vertex sums + convex hull: variant ``vhv`` takes the hull as
V -> H (facets of the sum), then H -> V (its vertices, for the next sum); variant
``redund`` prunes the summed points by cddlib's LP redundancy removal
(``matrix_redundancy_remove``) instead. ``X ⊖ C_N = {x : H x <= h - max_v H v}`` over the
vertices of ``C_N``. Variant ``vhv-gmp`` is ``vhv`` in cddlib's exact rational
arithmetic (``cdd.gmp``, the floats converted exactly to fractions), which is what cddlib's
floating-point DD asks for when it reports a numerical inconsistency.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from .common import Phases, box_vertices, progress

VARIANTS = {
    "vhv": "C_k by vertex sums, hull by V->H->V (polyhedron_from_matrix, copy_inequalities, "
           "copy_generators); X ⊖ C_N by max over vertices",
    "vhv-gmp": "vhv in exact rational arithmetic (cdd.gmp)",
    "redund": "C_k by vertex sums, pruned by matrix_redundancy_remove; X ⊖ C_N by max over "
              "vertices",
}


def import_lib() -> None:
    """Import the library (outside the timed region; an ImportError here is reported).

    pycddlib is optional (the ``cdd`` extra: it builds against libcdd and GMP); when it is
    missing the benchmark skips this peer and says so in one line.
    """
    import importlib

    try:
        importlib.import_module("cdd")
        importlib.import_module("cdd.gmp")
    except ImportError as exc:
        raise ImportError(f"pycddlib is not installed ({exc}); it is optional: apt-get "
                          "install libcdd-dev libgmp-dev, then pip install -e '.[cdd]'") from exc


def version() -> str:
    from importlib.metadata import version as v

    return "pycddlib " + v("pycddlib")


def _vmat(cdd, V):
    return cdd.matrix_from_array(np.hstack([np.ones((V.shape[0], 1)), V]).tolist(),
                                 rep_type=cdd.RepType.GENERATOR)


def _hull_vhv(cdd, V):
    P = cdd.polyhedron_from_matrix(_vmat(cdd, V))
    Hm = cdd.copy_inequalities(P)
    nfac = len(Hm.array)
    Q = cdd.polyhedron_from_matrix(Hm)
    G = np.array(cdd.copy_generators(Q).array, dtype=float)
    if G.size == 0 or np.any(G[:, 0] != 1):
        raise RuntimeError("cdd H->V returned rays or nothing for a bounded polytope")
    return G[:, 1:], nfac


def _hull_vhv_gmp(gmp, V):
    rows = [[1, *(x if isinstance(x, Fraction) else Fraction(x) for x in v)] for v in V]
    P = gmp.polyhedron_from_matrix(gmp.matrix_from_array(rows, rep_type=gmp.RepType.GENERATOR))
    Hm = gmp.copy_inequalities(P)
    nfac = len(Hm.array)
    G = np.array(gmp.copy_generators(gmp.polyhedron_from_matrix(Hm)).array, dtype=object)
    if G.size == 0 or np.any(G[:, 0] != 1):
        raise RuntimeError("cdd H->V returned rays or nothing for a bounded polytope")
    return G[:, 1:], nfac


def _hull_redund(cdd, V):
    M = _vmat(cdd, V)
    cdd.matrix_redundancy_remove(M)
    return np.array(M.array, dtype=float)[:, 1:], None


def run(prob, N: int, variant: str) -> dict:
    import cdd
    import cdd.gmp

    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    hull = {"vhv": _hull_vhv, "redund": _hull_redund, "vhv-gmp": _hull_vhv_gmp}[variant]
    lib = cdd.gmp if variant == "vhv-gmp" else cdd
    clock = Phases()
    A_K = prob["A_K"]
    H, h = prob["H"], prob["h"]
    VW = box_vertices(prob["W_half"])
    clock.mark("setup")
    V, nfac = hull(lib, VW)
    VS = VW
    nverts = [V.shape[0]]
    for k in range(2, N + 1):
        VS = VS @ A_K.T  # vertices of A_K^{k-1} W
        if variant == "vhv-gmp":  # exact sums of the fractions and the float vertices
            VSf = np.array([[Fraction(x) for x in v] for v in VS], dtype=object)
            sums = (V[:, None, :] + VSf[None, :, :]).reshape(-1, V.shape[1])
        else:
            sums = (V[:, None, :] + VS[None, :, :]).reshape(-1, V.shape[1])
        V, nfac = hull(lib, sums)
        nverts.append(int(V.shape[0]))
        progress(k=k, vertices=nverts[-1], facets=nfac, seconds=clock.elapsed())
    clock.mark("tube")
    progress(stage="tube done", k=N, vertices=nverts[-1], seconds=clock.elapsed())
    if variant == "vhv-gmp":  # exact support over the vertices, rounded once
        Hf = [[Fraction(x) for x in r] for r in H]
        supp = [max(sum(a * b for a, b in zip(r, v, strict=True)) for v in V) for r in Hf]
        offsets = h - np.array([float(s) for s in supp])
    else:
        offsets = h - np.max(H @ V.T, axis=1)
    clock.mark("diff")
    return {"offsets": offsets.tolist(), "phases": clock.times,
            "info": {"vertices_C_N": int(V.shape[0]), "facets_C_N": nfac,
                     "vertices_per_k": nverts}}
