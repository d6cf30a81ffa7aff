"""The design file (``.lbn``): gzip-compressed JSON that is data only.

``{"format": "lbnmpc-design", "format_version": 4, "package_version": ..., "spec": ...,
"plant": ..., "Q": ..., ...}``. Floats are written with Python's shortest round-trip repr
and the plant's functions as expression graphs (:mod:`lbnmpc.plant.graph`), so
``load(save(d))`` reproduces every number bit for bit — and reading a file never
compiles, imports or executes anything from it.

Trust model: a design file is data. Every field is checked (type, shape, finiteness,
range) before it is used, with a one-line error naming it; the plant's functions are
rebuilt by an interpreter over CasADi's elementary operations, so a jit option, a
compiler command, an external library or an unknown operation cannot be expressed.
Files of formats 1–3 hold CasADi serialized blobs, which *can* run code when loaded
(CasADi's deserializer honours ``jit``/``compiler`` options and
``external``), so they are refused, ``trusted=True`` or not: such a design is re-created
from its spec. What is derived from
the primary data (the gaps, the tube, the tightening, the linearization) is recomputed
by :func:`lbnmpc.integrity.recompute` when loading with ``check=True``.
"""

from __future__ import annotations

import errno
import gzip
import json
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from ._fields import FieldError, read_array, read_int, read_mapping, read_number, read_string
from .plant import Plant
from .plant.graph import function_from_graph
from .sets import set_from_doc, set_to_dict
from .terminal import TerminalSet
from .terminal.level import LevelResult
from .tubes import Tightening
from .tubes.contraction import ContractionMetric
from .tubes.jacobian_hull import JacobianHull, hull_from_bounds, interval_hull
from .tubes.path import PathTightening, path_tightening_from_dict

FORMAT = "lbnmpc-design"
FORMAT_VERSION = 7
#: Versions still read. 1 had no remainder (gaps from W alone); 1 and 2 stored the tube
#: gain of the tightening as "K", 3 as "K_tube"; 1–3 stored the plant's functions as
#: CasADi serialized blobs (such a plant is refused: never deserialized); 4 as expression
#: graphs; 5
#: adds the contraction tube (ellipsoidal T_k and its metric); 6 the plant's nonlinear
#: path constraints and their tightening (a reader of 5 would drop them silently); 7 the
#: contraction tube's difference-inclusion sets (vertex T_k, the hull's vertices and the
#: model error's parallelotope: a reader of 6 would rebuild other sets).
READABLE_VERSIONS = (1, 2, 3, 4, 5, 6, 7)
#: Versions whose plant is stored as CasADi blobs (loading them can run code).
BLOB_VERSIONS = (1, 2, 3)
#: The longest horizon :func:`lbnmpc.design.design` accepts and a file may hold.
MAX_HORIZON = 1000
#: The largest decompressed document read (a gzip bomb is refused, not inflated).
MAX_DOCUMENT_BYTES = 512 * 2**20


class DesignFileError(ValueError):
    """A design file that cannot be read: not gzip, truncated, not JSON, wrong format,
    a field of the wrong type or shape, code where data belongs, or (``check=True``)
    derived data that does not recompute."""


def encode(doc: dict[str, Any]) -> bytes:
    """The bytes of a design document (gzip JSON; ``mtime=0``: they depend on the design
    only)."""
    return gzip.compress(json.dumps(doc).encode("utf-8"), mtime=0)


def read_document(path: str | Path) -> dict[str, Any]:
    """The JSON document of a design file, decompressed (at most
    :data:`MAX_DOCUMENT_BYTES`) and parsed.

    Raises
    ------
    FileNotFoundError
        When ``path`` does not exist.
    DesignFileError
        When it is a folder, not gzip, truncated, too large, not JSON or not an object.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "design file does not exist", str(path))
    if path.is_dir():
        raise DesignFileError(f"{path} is a folder, not a design file (.lbn)")
    try:
        with gzip.open(path, "rb") as fh:
            raw = fh.read(MAX_DOCUMENT_BYTES + 1)
        if len(raw) > MAX_DOCUMENT_BYTES:
            raise DesignFileError(f"{path}: decompresses to more than "
                                  f"{MAX_DOCUMENT_BYTES >> 20} MiB; not a design file")
        data = json.loads(raw.decode("utf-8"))
    except PermissionError:
        raise
    except (OSError, EOFError, ValueError, zlib.error, RecursionError) as exc:
        # OSError: not gzip (BadGzipFile) or a bit flip (CRC); EOFError: truncated;
        # ValueError: JSONDecodeError, UnicodeDecodeError; RecursionError: nesting.
        if isinstance(exc, DesignFileError):
            raise
        what = ("truncated (the compressed stream ends early)"
                if isinstance(exc, EOFError) else " ".join(str(exc).split())[:200])
        raise DesignFileError(f"{path} is not a readable lbnmpc design file: "
                              f"{what or type(exc).__name__}") from None
    if not isinstance(data, dict):
        raise DesignFileError(f"{path} is not an lbnmpc design file (a JSON "
                              f"{type(data).__name__}, not a design document)")
    return data


def parse_document(data: dict[str, Any], *, trusted: bool = False) -> dict[str, Any]:
    """The keyword arguments of :class:`~lbnmpc.design.Design` from its document, every
    field checked.

    Parameters
    ----------
    data : dict
        The document (:meth:`lbnmpc.design.Design.to_dict`).
    trusted : bool
        Deprecated, no effect: the CasADi blobs of formats 1–3 are refused either way.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        Naming the field that is missing, of the wrong type, shape or range.
    """
    read_mapping(data, "design")
    if data.get("format") != FORMAT:
        raise FieldError(f"not an lbnmpc design file (format tag {data.get('format')!r})")
    version = data.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise FieldError(f"design file format version {version!r} is not supported "
                           f"(this lbnmpc reads versions {list(READABLE_VERSIONS)})")
    missing = [k for k in ("plant", "Q", "R", "N", "terminal", "K_tube", "W", "tube",
                           "tightening") if k not in data]
    if missing:
        raise FieldError(f"design file is missing the entries {missing}")
    plant = Plant.from_dict(data["plant"], trusted=trusted)
    nx, nu = plant.nx, plant.nu
    N = read_int(data["N"], "N", 1, MAX_HORIZON)
    tube = _list(data["tube"], "tube", N + 1)
    gaps = data.get("gaps", [])
    gaps = _list(gaps, "gaps", N if gaps else 0)
    t = read_mapping(data["tightening"], "tightening")
    need = {"X", "U", "offsets_x", "offsets_u", "margins"}
    if not need <= set(t) or not ({"K_tube", "K"} & set(t)):
        raise FieldError(f"tightening: missing the entries "
                           f"{sorted(need - set(t)) or ['K_tube']}")
    X = tuple(set_from_doc(d, f"tightening.X[{k}]", nx, ("hpolytope",))
              for k, d in enumerate(_list(t["X"], "tightening.X", N + 1)))
    U = tuple(set_from_doc(d, f"tightening.U[{k}]", nu, ("hpolytope",))
              for k, d in enumerate(_list(t["U"], "tightening.U", N + 1)))
    mx, mu = X[0].H.shape[0], U[0].H.shape[0]
    for sets, name, m in ((X, "X", mx), (U, "U", mu)):
        bad = [k for k, S in enumerate(sets) if S.H.shape[0] != m]
        if bad:
            raise FieldError(f"tightening.{name}[{bad[0]}]: {sets[bad[0]].H.shape[0]} "
                               f"rows, stage 0 has {m} (every stage tightens the same rows)")
    tightening = Tightening(
        X=X, U=U,
        offsets_x=read_array(t["offsets_x"], "tightening.offsets_x", (N + 1, mx)),
        offsets_u=read_array(t["offsets_u"], "tightening.offsets_u", (N + 1, mu)),
        margins=read_array(t["margins"], "tightening.margins", (N + 1, 2), finite=False),
        # Files of format versions 1 and 2 call the tube gain "K".
        K_tube=read_array(t["K_tube"] if "K_tube" in t else t["K"], "tightening.K_tube",
                       (nu, nx)))
    remainder = data.get("remainder")
    tpoly = data.get("terminal_polytope")
    metric = data.get("contraction")
    metric = None if metric is None else contraction_from_doc(metric, nx, nu)
    init = data.get("initial_set")
    # A contraction tube's T_k are ellipsoids or vertex sets (T_0 = {0} a point zonotope).
    tube_kinds = (("zonotope",) if metric is None else
                  ("zonotope", "vpolytope") if metric.ldi else ("zonotope", "ellipsoid"))
    return dict(
        plant=plant, Q=read_array(data["Q"], "Q", (nx, nx)), R=read_array(data["R"], "R", (nu, nu)),
        N=N, terminal=_terminal(data["terminal"], nx, nu),
        K_tube=read_array(data["K_tube"], "K_tube", (nu, nx)),
        W=set_from_doc(data["W"], "W", nx, ("box",)),
        tube=tuple(set_from_doc(d, f"tube[{k}]", nx, tube_kinds)
                   for k, d in enumerate(tube)),
        tightening=tightening,
        diagnostics=read_mapping(data.get("diagnostics", {}), "diagnostics"),
        spec=read_mapping(data.get("spec", {}), "spec"),
        package_version=read_string(data.get("package_version", ""), "package_version"),
        remainder=(None if remainder is None
                   else set_from_doc(remainder, "remainder", nx, ("box",))),
        gaps=tuple(set_from_doc(d, f"gaps[{k}]", nx, ("zonotope",))
                   for k, d in enumerate(gaps)),
        terminal_polytope=(None if tpoly is None else
                           set_from_doc(tpoly, "terminal_polytope", nx, ("hpolytope",))),
        contraction=metric,
        initial_set=(None if init is None else
                     set_from_doc(init, "initial_set", nx, ("zonotope",))),
        path_tightening=_path(data.get("path_tightening"), plant, N),
        stage_cost=_stage_cost(data.get("stage_cost"), nx, nu))


def _stage_cost(v: Any, nx: int, nu: int) -> Any:
    """The extra stage cost's expression graph (data), checked."""
    if v is None:
        return None
    fn = function_from_graph(v, "stage_cost")
    if fn.n_in() != 2 or fn.size_in(0) != (nx, 1) or fn.size_in(1) != (nu, 1) \
            or fn.n_out() != 1 or fn.size_out(0) != (1, 1):
        raise FieldError(f"stage_cost: expected a function of (x: {nx}, u: {nu}) returning a "
                         f"scalar")
    return fn


def _path(v: Any, plant: Plant, N: int) -> PathTightening | None:
    """The path constraints' tightening, present exactly when the plant has some."""
    pc = plant.constraints
    if (v is None) != (pc is None):
        raise FieldError("path_tightening: present without the plant's constraints, or "
                         "missing although the plant has constraints")
    if v is None:
        return None
    return path_tightening_from_dict(v, N, pc.m, plant.nx + plant.nu)


def contraction_to_doc(m: ContractionMetric) -> dict[str, Any]:
    """The document of a contraction metric (the hull as its entrywise bounds, and its
    vertices when the tube is the difference inclusion's: they define its sets)."""
    h = m.hull
    return {"P": m.P.tolist(), "rho": float(m.rho), "wbar": float(m.wbar),
            "multipliers": None if m.multipliers is None else m.multipliers.tolist(),
            "hull": {"A_lo": h.A_lo.tolist(), "A_hi": h.A_hi.tolist(),
                     "B_lo": h.B_lo.tolist(), "B_hi": h.B_hi.tolist(), "label": h.label,
                     "form": h.form},
            "W_poly": set_to_dict(m.W_poly), "ldi": bool(m.ldi),
            "vertices": ({"A": h.A.tolist(), "B": h.B.tolist()} if m.ldi else None)}


def contraction_from_doc(v: Any, nx: int, nu: int) -> ContractionMetric:
    """Inverse of :func:`contraction_to_doc`, every field checked (the hull's vertices
    are rebuilt from the bounds, at most :data:`~lbnmpc.tubes.jacobian_hull.MAX_VERTICES`;
    integrity re-establishes the rate at the vertices recomputed from the plant, or over
    the interval box with the stored multipliers).
    """
    d = read_mapping(v, "contraction")
    keys = {"P", "rho", "wbar", "hull", "multipliers"}
    new = {"W_poly", "ldi", "vertices"}     # format 7
    if set(d) not in (keys, keys | new):
        raise FieldError(f"contraction: expected the entries {sorted(keys | new)}, got "
                         f"{sorted(d)}")
    P = read_array(d["P"], "contraction.P", (nx, nx))
    rho = read_number(d["rho"], "contraction.rho", positive=True)
    wbar = read_number(d["wbar"], "contraction.wbar")
    if not rho < 1 or wbar < 0:
        raise FieldError(f"contraction: expected 0 < rho < 1 and wbar >= 0, got rho = "
                         f"{rho!r}, wbar = {wbar!r}")
    h = read_mapping(d["hull"], "contraction.hull")
    hk = {"A_lo", "A_hi", "B_lo", "B_hi", "label", "form"}
    if set(h) != hk:
        raise FieldError(f"contraction.hull: expected the entries {sorted(hk)}, got "
                         f"{sorted(h)}")
    b = {k: read_array(h[k], f"contraction.hull.{k}", (nx, nx) if k[0] == "A" else (nx, nu))
         for k in ("A_lo", "A_hi", "B_lo", "B_hi")}
    if np.any(b["A_lo"] > b["A_hi"]) or np.any(b["B_lo"] > b["B_hi"]):
        raise FieldError("contraction.hull: a lower bound above its upper bound")
    form = read_string(h["form"], "contraction.hull.form")
    if form not in ("vertices", "interval"):
        raise FieldError(f"contraction.hull.form: expected 'vertices' or 'interval', got "
                         f"{form!r}")
    n_var = int(np.count_nonzero(b["A_hi"] > b["A_lo"])
                + np.count_nonzero(b["B_hi"] > b["B_lo"]))
    lam = None
    if form == "interval":
        lam = read_array(d["multipliers"], "contraction.multipliers", (n_var,))
        if not np.all(lam > 0):
            raise FieldError("contraction.multipliers: expected positive numbers")
    elif d["multipliers"] is not None:
        raise FieldError("contraction.multipliers: expected null for a hull given by its "
                         "vertices")
    label = read_string(h["label"], "contraction.hull.label")
    try:
        hull = (interval_hull(b["A_lo"], b["A_hi"], b["B_lo"], b["B_hi"], label)
                if form == "interval" else
                hull_from_bounds(b["A_lo"], b["A_hi"], b["B_lo"], b["B_hi"], label))
    except ValueError as exc:
        raise FieldError(f"contraction.hull: {exc}") from None
    W_poly, ldi = None, False
    if "ldi" in d:
        W_poly = (None if d["W_poly"] is None else
                  set_from_doc(d["W_poly"], "contraction.W_poly", nx, ("zonotope",)))
        ldi = d["ldi"]
        if not isinstance(ldi, bool):
            raise FieldError(f"contraction.ldi: expected true or false, got {ldi!r}")
        if ldi:
            hull = _stored_vertices(d["vertices"], hull, form, W_poly, nx, nu)
        elif d["vertices"] is not None:
            raise FieldError("contraction.vertices: expected null without ldi")
    return ContractionMetric(P, rho, wbar, hull, lam, W_poly, ldi)


def _stored_vertices(v: Any, hull: JacobianHull, form: str, W_poly: Any, nx: int,
                     nu: int) -> JacobianHull:
    """The hull with the stored vertices (each inside the stored bounds, to a relative
    1e-12): a difference-inclusion tube's sets are computed from them."""
    if form != "vertices" or W_poly is None:
        raise FieldError("contraction.ldi: needs a hull given by its vertices and W_poly")
    v = read_mapping(v, "contraction.vertices")
    if set(v) != {"A", "B"}:
        raise FieldError(f"contraction.vertices: expected the entries ['A', 'B'], got "
                         f"{sorted(v)}")
    A = read_array(v["A"], "contraction.vertices.A", (None, nx, nx))
    B = read_array(v["B"], "contraction.vertices.B", (A.shape[0], nx, nu))
    for M, lo, hi, what in ((A, hull.A_lo, hull.A_hi, "A"), (B, hull.B_lo, hull.B_hi, "B")):
        tol = 1e-12 * np.maximum(np.abs(lo), np.abs(hi))
        if A.shape[0] == 0 or np.any(M < lo - tol) or np.any(M > hi + tol):
            raise FieldError(f"contraction.vertices.{what}: a vertex outside the stored "
                             f"bounds (or none)")
    return JacobianHull(A, B, hull.A_lo, hull.A_hi, hull.B_lo, hull.B_hi, hull.varying,
                        hull.label, "vertices")


def _list(v: Any, field: str, n: int) -> list[Any]:
    if not isinstance(v, list):
        raise FieldError(f"{field}: expected a list, got a JSON {type(v).__name__}")
    if len(v) != n:
        raise FieldError(f"{field}: expected {n} entries (from N), got {len(v)}")
    return v


def _terminal(v: Any, nx: int, nu: int) -> TerminalSet:
    d = read_mapping(v, "terminal")
    keys = {"A", "B", "K", "P", "alpha", "x_e", "u_e", "Q", "R", "time", "tau", "kappa",
            "level", "settings"}
    if set(d) != keys:
        raise FieldError(f"terminal: expected the entries {sorted(keys)}; missing "
                           f"{sorted(keys - set(d))}, unknown {sorted(set(d) - keys)}")
    shapes = {"A": (nx, nx), "B": (nx, nu), "K": (nu, nx), "P": (nx, nx), "x_e": (nx,),
              "u_e": (nu,), "Q": (nx, nx), "R": (nu, nu)}
    kw: dict[str, Any] = {k: read_array(d[k], f"terminal.{k}", s) for k, s in shapes.items()}
    kw["alpha"] = read_number(d["alpha"], "terminal.alpha", positive=True)
    kw["time"] = read_string(d["time"], "terminal.time", ("discrete", "continuous"))
    kw["tau"] = read_number(d["tau"], "terminal.tau")
    kw["kappa"] = None if d["kappa"] is None else read_number(d["kappa"], "terminal.kappa")
    kw["settings"] = read_mapping(d["settings"], "terminal.settings")
    level = d["level"]
    if level is not None:
        read_mapping(level, "terminal.level")
        try:
            level = LevelResult.from_dict(level)
        except (TypeError, ValueError, KeyError) as exc:
            raise FieldError(f"terminal.level: not a level report ({type(exc).__name__}: "
                               f"{' '.join(str(exc).split())[:120]})") from None
        if np.asarray(level.worst_point).shape not in ((nx,), (0,)):
            raise FieldError("terminal.level.worst_point: wrong dimension")
    kw["level"] = level
    return TerminalSet(**kw)
