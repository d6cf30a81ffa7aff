"""Interval arithmetic over a CasADi SX graph, vectorized over many boxes.

Used by ``bound_disturbance(method="interval")`` to turn the sampled/optimized W into a
certificate: every instruction of ``z(x, u)`` is replayed on intervals, so the result
encloses the range of ``z`` over each box (natural interval extension; overestimation
shrinks as the boxes are bisected). Floating-point rounding is not directed, so the
enclosure holds up to a few ulps — far inside the stated safety margin.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

Interval = tuple[NDArray[np.float64], NDArray[np.float64]]

_TWO_PI = 2 * np.pi


def _mul(a: Interval, b: Interval) -> Interval:
    p = np.stack([a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]])
    p = np.where(np.isnan(p), 0.0, p)  # 0 * inf inside an interval product is 0
    return p.min(axis=0), p.max(axis=0)


def _inv(a: Interval) -> Interval:
    lo, hi = a
    zero = (lo <= 0) & (hi >= 0)
    with np.errstate(divide="ignore"):
        return np.where(zero, -np.inf, 1.0 / hi), np.where(zero, np.inf, 1.0 / lo)


def _cos(a: Interval) -> Interval:
    lo, hi = a
    clo, chi = np.cos(lo), np.cos(hi)
    vlo, vhi = np.minimum(clo, chi), np.maximum(clo, chi)
    # cos peaks at 2πk and bottoms at π + 2πk: include them if inside [lo, hi].
    has_max = np.floor(hi / _TWO_PI) * _TWO_PI >= lo
    has_min = np.floor((hi - np.pi) / _TWO_PI) * _TWO_PI + np.pi >= lo
    wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= _TWO_PI)
    vhi = np.where(has_max | wide, 1.0, vhi)
    vlo = np.where(has_min | wide, -1.0, vlo)
    return vlo, vhi


def _sq(a: Interval) -> Interval:
    lo, hi = a
    l2, h2 = lo * lo, hi * hi
    mixed = (lo < 0) & (hi > 0)
    return np.where(mixed, 0.0, np.minimum(l2, h2)), np.maximum(l2, h2)


def _abs(a: Interval) -> Interval:
    lo, hi = a
    mixed = (lo < 0) & (hi > 0)
    return (np.where(mixed, 0.0, np.minimum(np.abs(lo), np.abs(hi))),
            np.maximum(np.abs(lo), np.abs(hi)))


def _monotone(fn):
    return lambda a: (fn(a[0]), fn(a[1]))


_UNARY = {
    ca.OP_NEG: lambda a: (-a[1], -a[0]),
    ca.OP_SQ: _sq,
    ca.OP_TWICE: lambda a: (2 * a[0], 2 * a[1]),
    ca.OP_INV: _inv,
    ca.OP_COS: _cos,
    ca.OP_SIN: lambda a: _cos((a[0] - np.pi / 2, a[1] - np.pi / 2)),
    ca.OP_TANH: _monotone(np.tanh),
    ca.OP_EXP: _monotone(np.exp),
    ca.OP_ATAN: _monotone(np.arctan),
    ca.OP_SQRT: lambda a: (np.sqrt(np.maximum(a[0], 0)), np.sqrt(np.maximum(a[1], 0))),
    ca.OP_LOG: lambda a: (np.log(np.maximum(a[0], 0)), np.log(np.maximum(a[1], 0))),
    ca.OP_FABS: _abs,
    ca.OP_ASSIGN: lambda a: a,
}

_BINARY = {
    ca.OP_ADD: lambda a, b: (a[0] + b[0], a[1] + b[1]),
    ca.OP_SUB: lambda a, b: (a[0] - b[1], a[1] - b[0]),
    ca.OP_MUL: _mul,
    ca.OP_DIV: lambda a, b: _mul(a, _inv(b)),
}

_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def sx_function(fn: ca.Function) -> ca.Function:
    """``fn`` as an SX function (MX functions are expanded)."""
    return fn if fn.is_a("SXFunction") else fn.expand()


def interval_eval(fn: ca.Function, lo: list[NDArray[np.float64]],
                  hi: list[NDArray[np.float64]]) -> list[Interval]:
    """Enclosures of every output nonzero of ``fn`` over boxes.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (MX is expanded).
    lo, hi : list of ndarray
        Per input, arrays of shape ``(nnz_in, B)``: the bounds of ``B`` boxes.

    Returns
    -------
    list of (lo, hi)
        Per output, arrays of shape ``(nnz_out, B)``.
    """
    fn = sx_function(fn)
    B = lo[0].shape[1] if lo else 1
    work: list[Interval | None] = [None] * fn.sz_w()
    outs = [(np.zeros((fn.nnz_out(i), B)), np.zeros((fn.nnz_out(i), B)))
            for i in range(fn.n_out())]
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins = fn.instruction_input(k)
        out = fn.instruction_output(k)
        if op == ca.OP_CONST:
            v = np.full(B, float(fn.instruction_constant(k)))
            work[out[0]] = (v, v)
        elif op == ca.OP_INPUT:
            work[out[0]] = (lo[ins[0]][ins[1]], hi[ins[0]][ins[1]])
        elif op == ca.OP_OUTPUT:
            a = work[ins[0]]
            outs[out[0]][0][out[1]] = a[0]
            outs[out[0]][1][out[1]] = a[1]
        elif op in _BINARY:
            work[out[0]] = _BINARY[op](work[ins[0]], work[ins[1]])
        elif op in _UNARY:
            work[out[0]] = _UNARY[op](work[ins[0]])
        else:
            raise NotImplementedError(
                f"interval arithmetic does not cover CasADi operation "
                f"{_NAMES.get(op, op)}; use method='optimize'")
    return outs
