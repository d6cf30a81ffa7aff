"""A plant's CasADi functions as data: the SX expression graph as a list of operations.

A design file is shared (with a colleague, a reviewer, a paper's artifact), so reading
one must never run code. CasADi's own deserializer does not promise that: a blob
may carry ``jit``/``compiler`` options (the compiler command goes to the shell) or name
an external library (``dlopen`` runs its constructor). Here a function is written as
its SX algorithm — the sequence of elementary operations CasADi itself evaluates — and
read back by a small interpreter that applies CasADi's own ``SX.unary``/``SX.binary``
to symbols, after checking every field: an operation outside :data:`UNARY` and
:data:`BINARY` (a call of another function, a jit option, anything foreign), an index
out of range, a register read before it is written, a non-integer, a size past the
caps — each is refused with one line naming the field, before any CasADi object exists.

The document of one function::

    {"kind": "sx-graph", "name": "f0",
     "inputs":  [{"name": "x", "nrow": 2, "ncol": 1, "colind": [0, 2], "row": [0, 1]}, ...],
     "outputs": [{"name": "x_next", ...}],
     "n_work": 5,
     "ops": [["input", w, i, nz], ["const", w, value], ["sin", w, a],
             ["add", w, a, b], ["output", w, o, nz], ...]}

Operations are stored by name, not by CasADi's numeric code, so a file does not depend
on the CasADi version. Rebuilding gives the same operations in the same order, so the
loaded function evaluates to the same floats, bit for bit.
"""

from __future__ import annotations

import math
import re
from typing import Any

import casadi as ca

#: Marks a function document of this module.
KIND = "sx-graph"
#: One-argument operations the interpreter applies (CasADi's ``OP_<NAME>``).
UNARY = frozenset({
    "assign", "neg", "not", "sq", "twice", "inv", "sqrt", "exp", "log", "log1p", "expm1",
    "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "asinh", "acosh",
    "atanh", "fabs", "sign", "floor", "ceil", "erf", "erfinv",
})
#: Two-argument operations (``if_else_zero(c, x)`` is ``x`` where ``c`` holds, else 0).
BINARY = frozenset({
    "add", "sub", "mul", "div", "pow", "constpow", "atan2", "fmin", "fmax", "fmod",
    "remainder", "copysign", "hypot", "lt", "le", "eq", "ne", "and", "or", "if_else_zero",
})
#: Caps on what a file may ask the interpreter to build (a crafted file must not make
#: loading take hours or gigabytes): the built-in quadrotor's largest function has
#: a few thousand operations.
MAX_OPS = 2_000_000
MAX_DIM = 100_000
MAX_NNZ = 1_000_000
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
_CODE = {name: getattr(ca, f"OP_{name.upper()}") for name in UNARY | BINARY}
_OP_NAME = {code: name for name, code in _CODE.items()}


class GraphError(ValueError):
    """A function document that is not a valid expression graph (the message names the
    field and what is wrong with it)."""


# --------------------------------------------------------------------------- writing
def function_to_graph(fn: ca.Function) -> dict[str, Any]:
    """The expression graph of ``fn`` as a JSON-compatible document.

    Parameters
    ----------
    fn : casadi.Function
        An SX function, or an MX function CasADi can expand to one (``fn.expand()``).

    Returns
    -------
    dict
        The document read back by :func:`function_from_graph`.

    Raises
    ------
    ValueError
        When ``fn`` cannot be written as elementary operations: it calls another
        function (an integrator, an external library, a nested call node), has free
        symbols, or uses an operation outside :data:`UNARY`/:data:`BINARY`.

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> doc = function_to_graph(ca.Function("f", [x], [ca.sin(x) + 2 * x]))
    >>> [op[0] for op in doc["ops"]]
    ['input', 'sin', 'twice', 'add', 'output']
    >>> float(function_from_graph(doc)(0.5)) == float(ca.sin(0.5) + 1.0)
    True
    """
    if not isinstance(fn, ca.Function):
        raise TypeError(f"expected a casadi.Function, got {type(fn).__name__}")
    if not fn.is_a("SXFunction"):
        try:
            fn = fn.expand()
        except RuntimeError as exc:
            raise ValueError(
                f"the plant function {fn.name()!r} is not made of elementary operations "
                f"(CasADi could not expand it to SX: {str(exc).splitlines()[-1][:200]}); "
                "a design file stores the plant as data, so build the plant's dynamics "
                "from CasADi SX expressions (Plant.from_continuous/from_discrete do)"
            ) from None
    if fn.has_free():
        raise ValueError(f"the plant function {fn.name()!r} has free symbols "
                         f"{fn.get_free()}; make them inputs or constants")
    ops: list[list[Any]] = []
    n_work = 0
    for k in range(fn.n_instructions()):
        code = fn.instruction_id(k)
        ins, outs = list(fn.instruction_input(k)), list(fn.instruction_output(k))
        if code == ca.OP_INPUT:
            ops.append(["input", outs[0], ins[0], ins[1]])
            n_work = max(n_work, outs[0] + 1)
        elif code == ca.OP_OUTPUT:
            ops.append(["output", ins[0], outs[0], outs[1]])
        elif code == ca.OP_CONST:
            ops.append(["const", outs[0], float(fn.instruction_constant(k))])
            n_work = max(n_work, outs[0] + 1)
        elif code in _OP_NAME:
            name = _OP_NAME[code]
            arity = 1 if name in UNARY else 2
            ops.append([name, outs[0], *ins[:arity]])
            n_work = max(n_work, outs[0] + 1)
        else:
            raise ValueError(f"the plant function {fn.name()!r} uses the operation "
                             f"{_op_label(code)}, which a design file cannot store as data "
                             "(a call of another function, e.g. an integrator or an "
                             "external library; only elementary operations are stored)")
    return {"kind": KIND, "name": fn.name(),
            "inputs": [_sparsity_doc(fn.name_in(i), fn.sparsity_in(i))
                       for i in range(fn.n_in())],
            "outputs": [_sparsity_doc(fn.name_out(i), fn.sparsity_out(i))
                        for i in range(fn.n_out())],
            "n_work": n_work, "ops": ops}


def _op_label(code: int) -> str:
    names = [n for n in dir(ca) if n.startswith("OP_") and getattr(ca, n) == code]
    return names[0] if names else f"#{code}"


def _sparsity_doc(name: str, sp: ca.Sparsity) -> dict[str, Any]:
    return {"name": name, "nrow": sp.size1(), "ncol": sp.size2(),
            "colind": list(sp.colind()), "row": list(sp.row())}


# --------------------------------------------------------------------------- reading
def function_from_graph(doc: Any, field: str = "function") -> ca.Function:
    """Rebuild the function of a :func:`function_to_graph` document, checking it first.

    Nothing in the document is executed: it is validated field by field, then its
    operations are applied with ``casadi.SX.unary``/``SX.binary`` to fresh symbols, and
    the result is an SX function created without options.

    Parameters
    ----------
    doc : dict
        The document.
    field : str
        Where the document sits in the file (e.g. ``"plant.f0"``), for the messages.

    Returns
    -------
    casadi.Function

    Raises
    ------
    GraphError
        When any field is missing, of the wrong type or out of range, or an operation
        is not an elementary one (the message names the field).

    Examples
    --------
    >>> function_from_graph({"kind": "sx-graph", "name": "f", "n_work": 1,
    ...                      "inputs": [], "outputs": [], "ops": [["call", 0, 0]]},
    ...                     "plant.f0")
    Traceback (most recent call last):
    ...
    lbnmpc.plant.graph.GraphError: plant.f0.ops[0]: unknown operation 'call' ...
    """
    if not isinstance(doc, dict):
        raise GraphError(f"{field}: expected an expression graph (a JSON object with "
                         f"kind {KIND!r}), got a JSON {_json_type(doc)}")
    extra = set(doc) - {"kind", "name", "inputs", "outputs", "n_work", "ops"}
    if extra:
        raise GraphError(f"{field}: unknown entries {sorted(extra)} (an expression graph "
                         "has kind, name, inputs, outputs, n_work, ops; options such as "
                         "jit or compiler are never read)")
    if doc.get("kind") != KIND:
        raise GraphError(f"{field}.kind: expected {KIND!r}, got {doc.get('kind')!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise GraphError(f"{field}.name: expected an identifier of at most 64 characters, "
                         f"got {name!r}")
    inputs = _sparsities(doc.get("inputs"), f"{field}.inputs")
    outputs = _sparsities(doc.get("outputs"), f"{field}.outputs")
    n_work = _int(doc.get("n_work"), f"{field}.n_work", 0, MAX_OPS)
    ops = doc.get("ops")
    if not isinstance(ops, list):
        raise GraphError(f"{field}.ops: expected a list of operations, got a JSON "
                         f"{_json_type(ops)}")
    if len(ops) > MAX_OPS:
        raise GraphError(f"{field}.ops: {len(ops)} operations, more than the cap {MAX_OPS}")
    syms = [ca.SX.sym(nm, sp) for nm, sp in inputs]
    in_nz = [s.nz for s in syms]
    out_nz: list[list[ca.SX | None]] = [[None] * sp.nnz() for _, sp in outputs]
    work: list[ca.SX | None] = [None] * n_work
    for k, op in enumerate(ops):
        where = f"{field}.ops[{k}]"
        if not isinstance(op, list) or not op or not isinstance(op[0], str):
            raise GraphError(f"{where}: expected [name, ...], got {_short(op)}")
        kind = op[0]
        if kind == "input":
            w, i, j = _args(op, 3, where)
            _in_range(w, n_work, f"{where}: register")
            _in_range(i, len(syms), f"{where}: input")
            _in_range(j, inputs[i][1].nnz(), f"{where}: nonzero of input {i}")
            work[w] = in_nz[i][j]
        elif kind == "const":
            if len(op) != 3:
                raise GraphError(f"{where}: 'const' takes [const, register, value], got "
                                 f"{_short(op)}")
            w = _int(op[1], f"{where}: register", 0, n_work - 1)
            v = op[2]
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise GraphError(f"{where}: a constant must be a number, got {_short(v)}")
            work[w] = ca.SX(float(v))
        elif kind == "output":
            w, o, j = _args(op, 3, where)
            _read(work, w, n_work, where)
            _in_range(o, len(outputs), f"{where}: output")
            _in_range(j, outputs[o][1].nnz(), f"{where}: nonzero of output {o}")
            out_nz[o][j] = work[w]
        elif kind in UNARY:
            w, a = _args(op, 2, where)
            _in_range(w, n_work, f"{where}: register")
            work[w] = ca.SX.unary(_CODE[kind], _read(work, a, n_work, where))
        elif kind in BINARY:
            w, a, b = _args(op, 3, where)
            _in_range(w, n_work, f"{where}: register")
            work[w] = ca.SX.binary(_CODE[kind], _read(work, a, n_work, where),
                                   _read(work, b, n_work, where))
        else:
            raise GraphError(f"{where}: unknown operation {kind!r} (a design file holds "
                             "only elementary operations; calls, external libraries and "
                             "compiled code are refused)")
    results = []
    for o, (_, sp) in enumerate(outputs):
        missing = [j for j, e in enumerate(out_nz[o]) if e is None]
        if missing:
            raise GraphError(f"{field}.outputs[{o}]: nonzeros {missing[:5]} are never "
                             "written by an 'output' operation")
        nz = ca.vertcat(*out_nz[o]) if out_nz[o] else ca.SX(0, 1)
        results.append(ca.SX(sp, nz))
    names_in = [nm for nm, _ in inputs]
    names_out = [nm for nm, _ in outputs]
    if len(set(names_in + names_out)) != len(names_in) + len(names_out):
        raise GraphError(f"{field}: input and output names must be distinct, got "
                         f"{names_in} and {names_out}")
    return ca.Function(name, syms, results, names_in, names_out)


def _json_type(v: Any) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", int: "number",
            float: "number", type(None): "null"}.get(type(v), type(v).__name__)


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _int(v: Any, where: str, low: int, high: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise GraphError(f"{where}: expected an integer, got {_short(v)}")
    if not low <= v <= high:
        raise GraphError(f"{where}: {v} is outside [{low}, {high}]")
    return v


def _in_range(v: int, n: int, where: str) -> None:
    if not 0 <= v < n:
        raise GraphError(f"{where} {v} is out of range (0..{n - 1})")


def _args(op: list[Any], n: int, where: str) -> list[int]:
    if len(op) != n + 1:
        raise GraphError(f"{where}: {op[0]!r} takes {n} integer arguments, got "
                         f"{_short(op[1:])}")
    for v in op[1:]:
        if isinstance(v, bool) or not isinstance(v, int):
            raise GraphError(f"{where}: arguments must be integers, got {_short(op[1:])}")
    return op[1:]


def _read(work: list[ca.SX | None], a: int, n_work: int, where: str) -> ca.SX:
    _in_range(a, n_work, f"{where}: register")
    value = work[a]
    if value is None:
        raise GraphError(f"{where}: register {a} is read before it is written")
    return value


def _sparsities(docs: Any, where: str) -> list[tuple[str, ca.Sparsity]]:
    if not isinstance(docs, list):
        raise GraphError(f"{where}: expected a list, got a JSON {_json_type(docs)}")
    if len(docs) > 64:
        raise GraphError(f"{where}: {len(docs)} entries, more than 64")
    out = []
    for i, d in enumerate(docs):
        at = f"{where}[{i}]"
        if not isinstance(d, dict) or set(d) != {"name", "nrow", "ncol", "colind", "row"}:
            raise GraphError(f"{at}: expected {{name, nrow, ncol, colind, row}}, got "
                             f"{_short(d)}")
        name = d["name"]
        if not isinstance(name, str) or not _NAME.match(name):
            raise GraphError(f"{at}.name: expected an identifier, got {_short(name)}")
        nrow = _int(d["nrow"], f"{at}.nrow", 0, MAX_DIM)
        ncol = _int(d["ncol"], f"{at}.ncol", 0, MAX_DIM)
        colind, row = d["colind"], d["row"]
        if not isinstance(colind, list) or len(colind) != ncol + 1:
            raise GraphError(f"{at}.colind: expected ncol + 1 = {ncol + 1} integers")
        if not isinstance(row, list) or len(row) > min(MAX_NNZ, nrow * ncol):
            raise GraphError(f"{at}.row: expected at most nrow·ncol = {nrow * ncol} "
                             "integers")
        for k, v in enumerate(colind):
            _int(v, f"{at}.colind[{k}]", 0, len(row))
        if colind[0] != 0 or colind[-1] != len(row) or any(
                colind[k] > colind[k + 1] for k in range(ncol)):
            raise GraphError(f"{at}.colind: must start at 0, not decrease, and end at "
                             f"len(row) = {len(row)}")
        for k, v in enumerate(row):
            _int(v, f"{at}.row[{k}]", 0, max(nrow - 1, 0))
        for c in range(ncol):
            rows = row[colind[c]:colind[c + 1]]
            if any(rows[k] >= rows[k + 1] for k in range(len(rows) - 1)):
                raise GraphError(f"{at}.row: the rows of column {c} must increase")
        out.append((name, ca.Sparsity(nrow, ncol, colind, row)))
    return out


def graphs_equal(a: ca.Function, b: ca.Function) -> bool:
    """Whether two SX functions have the same operations, registers and constants
    (exact: constants compared as floats, NaN equal to NaN).

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> f = ca.Function("f", [x], [x * x + 1])
    >>> graphs_equal(f, function_from_graph(function_to_graph(f)))
    True
    """
    da, db = function_to_graph(a), function_to_graph(b)
    if {k: v for k, v in da.items() if k != "ops"} != \
            {k: v for k, v in db.items() if k != "ops"} or len(da["ops"]) != len(db["ops"]):
        return False
    for x, y in zip(da["ops"], db["ops"], strict=True):
        if x[0] == "const" and y[0] == "const" and x[1] == y[1]:
            if not (x[2] == y[2] or (math.isnan(x[2]) and math.isnan(y[2]))):
                return False
        elif x != y:
            return False
    return True
