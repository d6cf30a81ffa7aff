"""Outward-rounded interval arithmetic over a CasADi SX graph, vectorized over many boxes.

Used to certify bounds — the model-error set W of ``bound_disturbance(method="interval")``,
linearization remainders, decrease conditions by branch and bound. Every instruction of
the graph is replayed on intervals (the natural interval extension, whose overestimation
shrinks as the boxes are bisected), with the rounding of every floating-point result
directed outward.

What is certified
-----------------
For each box, every output interval ``[lo, hi]`` encloses the exact real-number range of
the function over the box: the real value of the expression the graph denotes (its
constants being the doubles stored in it) at every real point of the box where it is
defined. Points where it is not — ``sqrt``, ``log`` or a non-integer power of a negative
number — are left out, as in IEEE 1788; a box lying wholly outside such a domain gets a
vacuous interval at the domain's edge, not NaN. Division by an interval containing 0
gives ``[-inf, inf]``. Infinite bounds mean "unbounded", so ``0 * inf`` in an endpoint
product is 0, the product of reals.

This holds under three assumptions:

* IEEE-754 binary64 in round-to-nearest without flush-to-zero: checked at every call
  (a ``RuntimeError`` otherwise).
* NumPy's float64 ``tanh, exp, log, cos, sin, atan, sinh, cosh, power`` are within
  ``LIBM_ULPS = 4`` ulps of the exact result. These are not correctly rounded: glibc's
  manual lists known maximum errors of 1–2 ulps for them on x86_64, and NumPy's own
  AVX-512 (SVML) kernels state at most 4 ulps. ``tests/test_interval.py`` measures the
  error on sample points against 80-digit references.
* The bounds passed in are numbers (no NaN) with ``lo <= hi``.

Exact, rounded and widened operations
-------------------------------------
* Exact (no widening): negation, ``ASSIGN``, ``fabs``, ``fmin``/``fmax``, constants and
  inputs, multiplication by 2 (``TWICE``, exact but for overflow, which clamps to the
  largest double).
* Correctly rounded by IEEE-754, so moved outward by one ulp (two in rare cases, see
  ``_down``): ``+ - * /``, ``1/x``, ``sqrt``, ``sq``.
* libm functions (``tanh, exp, log, cos, sin, atan, sinh, cosh, pow``): moved outward by
  ``(LIBM_ULPS + 2) * 2**-52`` relative plus ``LIBM_ULPS + 1`` subnormal quanta — at
  least ``LIBM_ULPS`` ulps of the exact value in every binade, at most about
  ``3 * LIBM_ULPS``. Near 0 this gives tiny subnormal ends, e.g. tanh([0, 0]) is
  ±2.5e-323.
* Results are then clipped to the true range where one exists (``tanh, cos, sin`` in
  [-1, 1]; ``exp, sqrt, sq`` and even powers >= 0; ``cosh`` >= 1; ``atan`` inside ±π/2),
  so exactly known ends stay exact. Where ``cos``/``sin`` reach an extremum inside the
  box, the bound is the exact ±1; the search for an extremum is widened by a few dozen
  ulps of the arguments, so it may include one just outside but never misses one inside.
* ``pow``/``constpow``: integer exponents for any base; other exponents for the
  non-negative part of the base (and ``[-inf, inf]`` for a box where an exponent that
  varies over the box meets a negative base).

Other operations raise ``NotImplementedError``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

Interval = tuple[NDArray[np.float64], NDArray[np.float64]]

#: Assumed maximum error of NumPy's float64 transcendental functions, in ulps.
LIBM_ULPS = 4

_MAX = float(np.finfo(np.float64).max)
# Rump, Zimmermann, Boldo & Melquiond, "Computing predecessor and successor in rounding to
# nearest" (BIT 2009): in round-to-nearest, c ± (φ|c| + η) with φ = u(1 + 2u), u = 2^-53,
# η = 2^-1074 is at least one ulp beyond c and at most two (the tests check it against
# np.nextafter) — the effect of np.nextafter, which is not vectorized, at 1/7 of its cost.
_PHI = 2.0**-53 * (1 + 2.0**-52)
_ETA = 2.0**-1074
_LIBM_REL = (LIBM_ULPS + 2) * 2.0**-52
_LIBM_ABS = (LIBM_ULPS + 1) * 2.0**-1074
_TWO_PI = 2 * np.pi
_HALF_PI_UP = float(np.nextafter(np.pi / 2, np.inf))  # np.pi / 2 is below the real π/2
# Relative widening of the search for cos/sin extrema (see _meets_grid).
_TRIG_SLACK = 2.0**-48


def _down(x: NDArray, rel: float = _PHI, tiny: float = _ETA) -> NDArray:
    """A lower bound one ulp (at most two) below ``x`` (+inf becomes the largest double)."""
    t = np.minimum(x, _MAX)
    e = np.abs(t)
    e *= rel
    e += tiny
    return np.subtract(t, e, out=e)


def _up(x: NDArray, rel: float = _PHI, tiny: float = _ETA) -> NDArray:
    """An upper bound one ulp (at most two) above ``x`` (-inf becomes minus the largest)."""
    t = np.maximum(x, -_MAX)
    e = np.abs(t)
    e *= rel
    e += tiny
    e += t
    return e


def _libm_down(x: NDArray) -> NDArray:
    return _down(x, _LIBM_REL, _LIBM_ABS)


def _libm_up(x: NDArray) -> NDArray:
    return _up(x, _LIBM_REL, _LIBM_ABS)


def _check_fp_environment() -> None:
    # Outward rounding by _down/_up is sound only in round-to-nearest with subnormals.
    r = np.array([1.0, -1.0]) + np.array([0.75, -0.75]) * 2.0**-52
    s = np.array([2.0**-1022, 2.0**-1074]) * np.array([0.5, 2.0])
    if not (r[0] == 1 + 2.0**-52 and r[1] == -1 - 2.0**-52 and s[0] > 0 and s[1] > 0):
        raise RuntimeError("interval_eval needs IEEE-754 round-to-nearest without "
                           "flush-to-zero; the floating-point environment has been changed")


def _hull4(p, q, r, s):
    # fmin/fmax skip NaN, which here is a corner 0·inf (or inf/inf): see _mul, _div.
    return (np.fmin(np.fmin(p, q), np.fmin(r, s)), np.fmax(np.fmax(p, q), np.fmax(r, s)))


def _scale(a: Interval, c: float) -> Interval:
    """``c * a`` for a constant ``c``: two products instead of four."""
    if c == 0:
        z = np.zeros_like(a[0])
        return z, z.copy()  # 0 times any real is exactly 0
    if c > 0:
        return _down(c * a[0]), _up(c * a[1])
    return _down(c * a[1]), _up(c * a[0])


def _mul(a: Interval, b: Interval, ka: float | None, kb: float | None) -> Interval:
    if ka is not None:
        return _scale(b, ka)
    if kb is not None:
        return _scale(a, kb)
    (al, ah), (bl, bh) = a, b
    lo, hi = _hull4(al * bl, al * bh, ah * bl, ah * bh)
    # A corner 0·inf stands for 0 times unbounded reals, i.e. 0. Skipping it loses
    # nothing: the zero end times the other end of the other factor gives 0 too, or if
    # that is infinite as well, the other end of the zero's factor gives ±inf — unless it
    # is 0 too: then all four corners are NaN, and the product of the point 0 is 0.
    nan = np.isnan(lo)
    if nan.any():
        lo, hi = np.where(nan, 0.0, lo), np.where(nan, 0.0, hi)
    return _down(lo), _up(hi)


def _div(a: Interval, b: Interval, ka: float | None, kb: float | None) -> Interval:
    (al, ah), (bl, bh) = a, b
    if kb is not None:
        if kb == 0:
            return np.full_like(al, -np.inf), np.full_like(al, np.inf)
        if kb > 0:
            return _down(al / kb), _up(ah / kb)
        return _down(ah / kb), _up(al / kb)
    # Where b excludes 0, a NaN corner is inf/inf, and the corner with b's finite end
    # bounds the quotient on that side; where b contains 0 the corners do not matter.
    lo, hi = _hull4(al / bl, al / bh, ah / bl, ah / bh)
    zero = (bl <= 0) & (bh >= 0)
    return np.where(zero, -np.inf, _down(lo)), np.where(zero, np.inf, _up(hi))


def _inv(a: Interval) -> Interval:
    lo, hi = a
    zero = (lo <= 0) & (hi >= 0)
    return np.where(zero, -np.inf, _down(1.0 / hi)), np.where(zero, np.inf, _up(1.0 / lo))


def _add(a: Interval, b: Interval, ka, kb) -> Interval:
    return _down(a[0] + b[0]), _up(a[1] + b[1])


def _sub(a: Interval, b: Interval, ka, kb) -> Interval:
    return _down(a[0] - b[1]), _up(a[1] - b[0])


def _magnitude(a: Interval) -> Interval:
    """The exact range of ``|x|``."""
    lo, hi = a
    alo, ahi = np.abs(lo), np.abs(hi)
    mixed = (lo < 0) & (hi > 0)
    return np.where(mixed, 0.0, np.minimum(alo, ahi)), np.maximum(alo, ahi)


def _sq(a: Interval) -> Interval:
    mlo, mhi = _magnitude(a)
    # Squares are >= 0: the rounded lower end is clipped there (0 stays exact).
    return np.maximum(_down(mlo * mlo), 0.0), _up(mhi * mhi)


def _twice(a: Interval) -> Interval:
    # Doubling is exact in binary64; only an overflow to ±inf needs the largest double.
    return np.minimum(2 * a[0], _MAX), np.maximum(2 * a[1], -_MAX)


def _sqrt(a: Interval) -> Interval:
    lo, hi = np.maximum(a[0], 0.0), np.maximum(a[1], 0.0)
    return np.maximum(_down(np.sqrt(lo)), 0.0), _up(np.sqrt(hi))


def _log(a: Interval) -> Interval:
    # log(0) = -inf: an interval touching 0 (or reaching below it) is unbounded below.
    lo, hi = np.maximum(a[0], 0.0), np.maximum(a[1], 0.0)
    return _libm_down(np.log(lo)), _libm_up(np.log(hi))


def _monotone(fn, lower: float = -np.inf, upper: float = np.inf):
    """An increasing libm function, clipped to its range ``[lower, upper]``."""
    def ext(a: Interval) -> Interval:
        return (np.maximum(_libm_down(fn(a[0])), lower), np.minimum(_libm_up(fn(a[1])), upper))
    return ext


def _cosh(a: Interval) -> Interval:
    mlo, mhi = _magnitude(a)
    return np.maximum(_libm_down(np.cosh(mlo)), 1.0), _libm_up(np.cosh(mhi))


def _meets_grid(lo: NDArray, hi: NDArray, phase: float) -> NDArray:
    """Whether ``[lo, hi]`` may contain ``phase + 2πk`` for an integer k.

    True whenever it does: the interval is first widened by a few dozen ulps of its ends,
    far more than the rounding of the test below and of the constants 2π and ``phase``,
    so a point just outside may count but one inside is never missed. Also true for
    infinite or NaN bounds, and for widths of 2π or more.
    """
    s = (np.abs(lo) + np.abs(hi) + 8.0) * _TRIG_SLACK
    lo, hi = lo - s, hi + s
    return ~(hi - lo < _TWO_PI) | (np.floor((hi - phase) / _TWO_PI) * _TWO_PI + phase >= lo)


def _trig(fn, peak: float):
    """cos (``peak = 0``) or sin (``peak = π/2``): maxima at ``peak + 2πk``, minima at
    ``peak + π + 2πk``, where the bound is the exact ±1."""
    def ext(a: Interval) -> Interval:
        lo, hi = a
        flo, fhi = fn(lo), fn(hi)
        vlo = np.maximum(_libm_down(np.minimum(flo, fhi)), -1.0)
        vhi = np.minimum(_libm_up(np.maximum(flo, fhi)), 1.0)
        return (np.where(_meets_grid(lo, hi, peak + np.pi), -1.0, vlo),
                np.where(_meets_grid(lo, hi, peak), 1.0, vhi))
    return ext


def _integer_power(a: Interval, n: float) -> Interval:
    if n == 0:
        return np.ones_like(a[0]), np.ones_like(a[0])  # CasADi's pow(x, 0) is 1, also at 0
    m = abs(n)  # kept a float: doubles beyond 2^53 are all even integers
    if m % 2 == 1:
        lo, hi = _libm_down(np.power(a[0], m)), _libm_up(np.power(a[1], m))
    else:
        mlo, mhi = _magnitude(a)
        lo, hi = np.maximum(_libm_down(np.power(mlo, m)), 0.0), _libm_up(np.power(mhi, m))
    return (lo, hi) if n > 0 else _inv((lo, hi))


def _pow(a: Interval, b: Interval, ka: float | None, kb: float | None) -> Interval:
    if kb is not None and float(kb).is_integer():
        return _integer_power(a, kb)
    # x^y for x >= 0 is monotone in x for fixed y and in y for fixed x (also at x = 0 with
    # 0^y = 0, 1, inf for y > 0, = 0, < 0), so the range over the box is at its corners.
    xl, xh = np.maximum(a[0], 0.0), np.maximum(a[1], 0.0)
    yl, yh = b
    lo, hi = _hull4(np.power(xl, yl), np.power(xl, yh), np.power(xh, yl), np.power(xh, yh))
    lo, hi = np.maximum(_libm_down(lo), 0.0), _libm_up(hi)
    if kb is None:
        # A varying exponent may hit integers, where a negative base is defined too.
        neg = a[0] < 0
        lo, hi = np.where(neg, -np.inf, lo), np.where(neg, np.inf, hi)
    return lo, hi


def _fmin(a: Interval, b: Interval, ka, kb) -> Interval:
    return np.fmin(a[0], b[0]), np.fmin(a[1], b[1])


def _fmax(a: Interval, b: Interval, ka, kb) -> Interval:
    return np.fmax(a[0], b[0]), np.fmax(a[1], b[1])


_UNARY = {
    ca.OP_NEG: lambda a: (-a[1], -a[0]),
    ca.OP_SQ: _sq,
    ca.OP_TWICE: _twice,
    ca.OP_INV: _inv,
    ca.OP_COS: _trig(np.cos, 0.0),
    ca.OP_SIN: _trig(np.sin, np.pi / 2),
    ca.OP_TANH: _monotone(np.tanh, -1.0, 1.0),
    ca.OP_EXP: _monotone(np.exp, 0.0),
    ca.OP_ATAN: _monotone(np.arctan, -_HALF_PI_UP, _HALF_PI_UP),
    ca.OP_SINH: _monotone(np.sinh),
    ca.OP_COSH: _cosh,
    ca.OP_SQRT: _sqrt,
    ca.OP_LOG: _log,
    ca.OP_FABS: _magnitude,
    ca.OP_ASSIGN: lambda a: a,
}

_BINARY = {
    ca.OP_ADD: _add,
    ca.OP_SUB: _sub,
    ca.OP_MUL: _mul,
    ca.OP_DIV: _div,
    ca.OP_CONSTPOW: _pow,
    ca.OP_POW: _pow,
    ca.OP_FMIN: _fmin,
    ca.OP_FMAX: _fmax,
}

_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def sx_function(fn: ca.Function) -> ca.Function:
    """``fn`` as an SX function (MX functions are expanded)."""
    return fn if fn.is_a("SXFunction") else fn.expand()


def interval_eval(fn: ca.Function, lo: list[NDArray[np.float64]],
                  hi: list[NDArray[np.float64]]) -> list[Interval]:
    """Certified enclosures of every output nonzero of ``fn`` over boxes.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (MX is expanded).
    lo, hi : list of ndarray
        Per input, arrays of shape ``(nnz_in, B)``: the bounds of ``B`` boxes.

    Returns
    -------
    list of (lo, hi)
        Per output, arrays of shape ``(nnz_out, B)`` enclosing the exact range of that
        output over each box (see the module docstring for the assumptions).

    Raises
    ------
    NotImplementedError
        For a CasADi operation without an interval extension here.
    RuntimeError
        If the floating-point environment is not round-to-nearest with subnormals.
    """
    _check_fp_environment()
    fn = sx_function(fn)
    lo = [np.asarray(v, dtype=np.float64) for v in lo]
    hi = [np.asarray(v, dtype=np.float64) for v in hi]
    B = lo[0].shape[1] if lo else 1
    work: list[Interval | None] = [None] * fn.sz_w()
    const: dict[int, float] = {}  # work slots holding a constant, for the cheap products
    outs = [(np.zeros((fn.nnz_out(i), B)), np.zeros((fn.nnz_out(i), B)))
            for i in range(fn.n_out())]
    # Overflow to ±inf and 0·inf are expected and handled.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            ins = fn.instruction_input(k)
            out = fn.instruction_output(k)
            if op == ca.OP_CONST:
                c = float(fn.instruction_constant(k))
                work[out[0]] = (np.full(B, c), np.full(B, c))
                const[out[0]] = c
            elif op == ca.OP_OUTPUT:
                a = work[ins[0]]
                outs[out[0]][0][out[1]] = a[0]
                outs[out[0]][1][out[1]] = a[1]
            else:
                if op == ca.OP_INPUT:
                    r = (lo[ins[0]][ins[1]], hi[ins[0]][ins[1]])
                elif op in _BINARY:
                    r = _BINARY[op](work[ins[0]], work[ins[1]],
                                    const.get(ins[0]), const.get(ins[1]))
                elif op in _UNARY:
                    r = _UNARY[op](work[ins[0]])
                else:
                    raise NotImplementedError(
                        f"interval arithmetic does not cover CasADi operation "
                        f"{_NAMES.get(op, op)}; use method='optimize'")
                work[out[0]] = r
                const.pop(out[0], None)  # work slots are reused
    return outs


# ------------------------------------------------------------------ public building blocks
def round_down(x: NDArray) -> NDArray:
    """A lower bound of the real number each entry of ``x`` rounds (one ulp, at most two,
    below; ``+inf`` becomes the largest double): for sums and products computed outside
    :func:`interval_eval` that must stay enclosures."""
    return _down(np.asarray(x, float))


def round_up(x: NDArray) -> NDArray:
    """An upper bound one ulp (at most two) above each entry of ``x``; see
    :func:`round_down`."""
    return _up(np.asarray(x, float))


def interval_mul(a: Interval, b: Interval) -> Interval:
    """The outward-rounded enclosure of the products of two intervals (0·inf counts as 0)."""
    return _mul(a, b, None, None)


def interval_square(a: Interval) -> Interval:
    """The outward-rounded enclosure of the squares of an interval (>= 0)."""
    return _sq(a)
