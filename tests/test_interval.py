"""Outward-rounded interval arithmetic (lbnmpc.tubes.interval) against exact arithmetic.

The reference replays the same CasADi instructions on exact rationals (``Fraction``) and,
for the transcendental functions, on 80-digit ``decimal`` values (mpmath is not in the
test environment); its error, about 1e-75 relative, is far below the ulps being checked.
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from lbnmpc.tubes.interval import LIBM_ULPS, interval_eval, sx_function

_DIGITS = 80


def _compute_pi() -> Decimal:
    # The series of the decimal module's documentation, to 120 digits.
    with localcontext() as ctx:
        ctx.prec = 122
        lasts, t, s, n, na, d, da = 0, Decimal(3), Decimal(3), 1, 0, 0, 24
        while s != lasts:
            lasts = s
            n, na = n + na, na + 8
            d, da = d + da, da + 32
            t = (t * n) / d
            s += t
        ctx.prec = 120
        return +s


PI = _compute_pi()


def _dec(q: Fraction) -> Decimal:
    return Decimal(q.numerator) / Decimal(q.denominator)


def _series(x: Decimal, first: Decimal, k0: int) -> Decimal:
    """``sum_k (-1)^k x^(2k) first / ((k0+1)(k0+2)...)``: the sin/cos Taylor tails."""
    tol = Decimal(10) ** (-_DIGITS - 10)
    total, term, k = first, first, k0
    while abs(term) > tol * abs(total) and term != 0:
        term = -term * x * x / ((k + 1) * (k + 2))
        total += term
        k += 2
    return total


def _transcendental(fn):
    """A reference function on Fractions, computed on Decimals at ``_DIGITS`` digits."""
    def ref(q: Fraction) -> Fraction:
        with localcontext() as ctx:
            ctx.prec = _DIGITS + 40
            return Fraction(fn(_dec(q)))
    return ref


def _cos(x: Decimal) -> Decimal:
    r = x - 2 * PI * (x / (2 * PI)).to_integral_value()
    return _series(r, Decimal(1), 0)


def _sin(x: Decimal) -> Decimal:
    r = x - 2 * PI * (x / (2 * PI)).to_integral_value()
    return _series(r, r, 1)


def _sinh(x: Decimal) -> Decimal:
    if abs(x) < 1:  # the series, free of the cancellation in (e^x - e^-x) / 2
        tol = Decimal(10) ** (-_DIGITS - 10)
        total, term, k = x, x, 1
        while abs(term) > tol * abs(total) and term != 0:
            term = term * x * x / ((k + 1) * (k + 2))
            total += term
            k += 2
        return total
    return (x.exp() - (-x).exp()) / 2


def _cosh(x: Decimal) -> Decimal:
    return (x.exp() + (-x).exp()) / 2


def _tanh(x: Decimal) -> Decimal:
    if abs(x) < 1:
        return _sinh(x) / _cosh(x)
    e = (2 * x).exp()
    return (e - 1) / (e + 1)


def _atan(x: Decimal) -> Decimal:
    if abs(x) > 1:
        return (1 if x > 0 else -1) * PI / 2 - _atan(1 / x)
    halvings = 0
    while abs(x) > Decimal("0.01"):  # atan(x) = 2 atan(x / (1 + sqrt(1 + x²)))
        x = x / (1 + (1 + x * x).sqrt())
        halvings += 1
    tol = Decimal(10) ** (-_DIGITS - 10)
    total, power, k = x, x, 1
    while abs(power) > tol * abs(total) and power != 0:
        power = -power * x * x
        k += 2
        total += power / k
    return total * 2**halvings


def _pow(a: Fraction, b: Fraction) -> Fraction:
    if b.denominator == 1:
        return a ** int(b)  # exact, also for negative a
    assert a >= 0
    if a == 0:
        return Fraction(0)
    with localcontext() as ctx:
        ctx.prec = _DIGITS + 40
        return Fraction((_dec(b) * _dec(a).ln()).exp())


_EXACT_UNARY = {
    ca.OP_NEG: lambda a: -a,
    ca.OP_SQ: lambda a: a * a,
    ca.OP_TWICE: lambda a: 2 * a,
    ca.OP_INV: lambda a: 1 / a,
    ca.OP_FABS: abs,
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_COS: _transcendental(_cos),
    ca.OP_SIN: _transcendental(_sin),
    ca.OP_TANH: _transcendental(_tanh),
    ca.OP_EXP: _transcendental(lambda x: x.exp()),
    ca.OP_LOG: _transcendental(lambda x: x.ln()),
    ca.OP_SQRT: _transcendental(lambda x: x.sqrt()),
    ca.OP_ATAN: _transcendental(_atan),
    ca.OP_SINH: _transcendental(_sinh),
    ca.OP_COSH: _transcendental(_cosh),
}

_EXACT_BINARY = {
    ca.OP_ADD: lambda a, b: a + b,
    ca.OP_SUB: lambda a, b: a - b,
    ca.OP_MUL: lambda a, b: a * b,
    ca.OP_DIV: lambda a, b: a / b,
    ca.OP_CONSTPOW: _pow,
    ca.OP_POW: _pow,
    ca.OP_FMIN: min,
    ca.OP_FMAX: max,
}


def exact_eval(fn: ca.Function, args: list) -> list[list[Fraction]]:
    """The instructions of ``fn`` replayed at a point, per output its nonzeros."""
    fn = sx_function(fn)
    w: list = [None] * fn.sz_w()
    outs = [[None] * fn.nnz_out(i) for i in range(fn.n_out())]
    for k in range(fn.n_instructions()):
        op, ins, out = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_CONST:
            w[out[0]] = Fraction(float(fn.instruction_constant(k)))
        elif op == ca.OP_INPUT:
            w[out[0]] = Fraction(float(args[ins[0]][ins[1]]))
        elif op == ca.OP_OUTPUT:
            outs[out[0]][out[1]] = w[ins[0]]
        elif op in _EXACT_BINARY:
            w[out[0]] = _EXACT_BINARY[op](w[ins[0]], w[ins[1]])
        else:
            w[out[0]] = _EXACT_UNARY[op](w[ins[0]])
    return outs


def _random_boxes(rng, center, n: int, dim: int, scale: float):
    """``n`` boxes around centers drawn by ``center``, radii from 0 to ``scale`` over
    16 decades (a sixth of them points), so the ends are tight and rounding shows."""
    c = center(rng, (dim, n))
    r = scale * 10.0 ** rng.uniform(-16, 0, (dim, n)) * np.maximum(np.abs(c), 1.0)
    r[:, rng.random(n) < 1 / 6] = 0.0
    return c - r, c + r


def _points(rng, lo, hi, n_inner: int = 3):
    """Corners (where the extremes of a monotone expression are) and inner points."""
    dim = lo.shape[0]
    corners = [np.where(rng.random(dim) < 0.5, lo, hi) for _ in range(min(2**dim, 6))]
    inner = [np.clip(rng.uniform(lo, hi), lo, hi) for _ in range(n_inner)]
    return [lo, hi, *corners, *inner]


def _assert_encloses(f, lo, hi, rng):
    (ilo, ihi), = interval_eval(f, [lo], [hi])
    assert np.all(ilo <= ihi)
    for b in range(lo.shape[1]):
        for p in _points(rng, lo[:, b], hi[:, b]):
            exact, = exact_eval(f, [p])
            for i, v in enumerate(exact):
                assert ilo[i, b] <= v <= ihi[i, b], (b, i, p.tolist(), float(v))


def _uniform(a, b):
    return lambda rng, shape: rng.uniform(a, b, shape)


def _signed(a, b):
    """Magnitudes in [a, b], either sign: keeps divisors away from 0."""
    return lambda rng, shape: rng.uniform(a, b, shape) * rng.choice([-1.0, 1.0], shape)


x = ca.SX.sym("x", 3)
EXPRESSIONS = {
    "add": (x[0] + x[1], _uniform(-3, 3)),
    "sub": (x[0] - x[1], _uniform(-3, 3)),
    "mul": (x[0] * x[1] * x[2], _uniform(-3, 3)),
    "div": (x[0] / x[1], _signed(0.3, 3)),
    "inv": (-1 / x[0] + x[1] / 3, _signed(0.1, 5)),
    "sq_twice": (x[0] * x[0] + (x[1] + x[1]), _uniform(-3, 3)),
    "tanh": (ca.tanh(x[0]) + ca.tanh(x[1] * x[2]), _uniform(-4, 4)),
    "cos": (ca.cos(x[0]), _uniform(-20, 20)),
    "sin": (ca.sin(x[0]), _uniform(-20, 20)),
    "exp": (ca.exp(x[0]) - ca.exp(-x[1] * x[1]), _uniform(-30, 30)),
    "sqrt": (ca.sqrt(x[0] * x[0] + x[1] * x[1]) + ca.sqrt(ca.fabs(x[2])), _uniform(-3, 3)),
    "log": (ca.log(x[0] * x[0] + 1e-3) + ca.log(ca.fabs(x[1]) + 2), _uniform(-3, 3)),
    "atan": (ca.atan(x[0] * 7), _uniform(-3, 3)),
    "sinh_cosh": (ca.sinh(x[0]) * ca.cosh(x[1]), _uniform(-5, 5)),
    "constpow_int": (x[0] ** 1001 - x[1] ** 1000, _signed(0.995, 1.005)),
    "constpow_real": (ca.fabs(x[0]) ** 2.5 + (x[1] * x[1] + 0.5) ** -0.5, _uniform(-3, 3)),
    "pow": ((x[0] * x[0] + 0.1) ** x[1], _uniform(-2, 2)),
    "fmin_fmax": (ca.fmax(x[0], x[1]) - ca.fmin(x[0] * x[1], x[2]), _uniform(-3, 3)),
    "composite": (ca.vertcat(
        ca.sin(x[0]) * ca.cos(x[1]) / (2 + x[2] ** 2) - ca.tanh(x[0] * x[2]),
        ca.exp(0.3 * x[1]) + ca.sqrt(1 + ca.fabs(x[0])) - ca.log(3 + x[2]) * ca.atan(x[1]),
        2 * x[0] - 1 / (5 + x[1]) + ca.sin(4 * x[2]) ** 2), _uniform(-1.5, 1.5)),
}


@pytest.mark.parametrize("name", sorted(EXPRESSIONS))
def test_enclosures_contain_the_exact_value(name):
    expr, center = EXPRESSIONS[name]
    f = ca.Function(name, [x], [expr])
    rng = np.random.default_rng(sorted(EXPRESSIONS).index(name))
    for scale in (1.0, 1e-3):
        lo, hi = _random_boxes(rng, center, 12, 3, scale)
        if name == "composite":  # keep 3 + x2 > 0
            lo[2] = np.maximum(lo[2], -2.5)
            hi[2] = np.maximum(hi[2], lo[2])
        _assert_encloses(f, lo, hi, rng)


def test_manipulator_regressor_is_enclosed():
    from lbnmpc.plants import two_link_manipulator

    p = two_link_manipulator()
    f = sx_function(p.z)
    rng = np.random.default_rng(7)
    lb = np.concatenate([p.X.lb, p.U.lb])[:, None]
    ub = np.concatenate([p.X.ub, p.U.ub])[:, None]
    for scale in (0.3, 1e-6, 0.0):
        c = rng.uniform(lb, ub, (6, 10))
        r = scale * (ub - lb) * rng.random((6, 10))
        lo, hi = np.maximum(c - r, lb), np.minimum(c + r, ub)
        (zlo, zhi), = interval_eval(f, [lo[:4], lo[4:]], [hi[:4], hi[4:]])
        assert np.all(zlo <= zhi)
        for b in range(10):
            for pt in _points(rng, lo[:, b], hi[:, b], n_inner=2):
                exact, = exact_eval(f, [pt[:4], pt[4:]])
                for i, v in enumerate(exact):
                    assert zlo[i, b] <= v <= zhi[i, b], (b, i, pt.tolist())


@pytest.mark.parametrize("op, a, b", [
    (lambda u, v: u + v, 0.1, 0.2),
    (lambda u, v: u - v, 1.0, 0.1),
    (lambda u, v: u * v, 0.1, 0.3),
    (lambda u, v: u / v, 1.0, 3.0),
])
def test_rounding_is_what_makes_point_intervals_enclose(op, a, b):
    # The plain floating-point result differs from the exact one of the two doubles, so
    # an unrounded point interval [fl(a ∘ b), fl(a ∘ b)] would not contain it.
    u = ca.SX.sym("u", 2)
    f = ca.Function("f", [u], [op(u[0], u[1])])
    exact = op(Fraction(a), Fraction(b))
    plain = op(a, b)
    assert Fraction(plain) != exact
    (lo, hi), = interval_eval(f, [np.array([[a], [b]])], [np.array([[a], [b]])])
    assert lo[0, 0] <= exact <= hi[0, 0]
    assert lo[0, 0] < plain < hi[0, 0]


def _extrema(name: str, lo: float, hi: float) -> list[int]:
    """The exact extrema (+1/-1) of cos or sin on [lo, hi], found with 120-digit π."""
    shift = Decimal(0) if name == "cos" else PI / 2
    with localcontext() as ctx:
        ctx.prec = 120
        dlo, dhi = Decimal(lo), Decimal(hi)
        first = int(((dlo - shift) / PI).to_integral_value()) - 2
        return [(-1) ** (j % 2) for j in range(first, first + int((hi - lo) / math.pi) + 5)
                if dlo <= shift + j * PI <= dhi]


@pytest.mark.parametrize("name", ["cos", "sin"])
def test_trig_straddling_extrema_and_zeros_at_large_arguments(name):
    # Around 1000π the old sin(x) = cos(x - π/2) lost ~1e-13 absolute to the shift, and
    # the extremum test ran on shifted, rounded arguments.
    u = ca.SX.sym("u")
    f = ca.Function("f", [u], [getattr(ca, name)(u)])
    ref = _EXACT_UNARY[ca.OP_COS if name == "cos" else ca.OP_SIN]
    rng = np.random.default_rng(3)
    los, his = [], []
    for m in range(1996, 2006):
        for special in (m * PI / 2, m * PI / 2 + PI / 4):  # extrema and zeros, and between
            c = float(special)
            for w in (0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-3, 0.1, 2.0):
                for a, b in ((c - w, c + w), (c, c + w), (c - w, c)):
                    los.append(a)
                    his.append(b)
    lo, hi = np.array(los), np.array(his)
    (ilo, ihi), = interval_eval(f, [lo[None]], [hi[None]])
    for b in range(lo.size):
        ext = _extrema(name, lo[b], hi[b])
        vals = [ref(Fraction(lo[b])), ref(Fraction(hi[b])), *ext]
        vals += [ref(Fraction(t)) for t in rng.uniform(lo[b], hi[b], 3)]
        assert ilo[0, b] <= min(vals) and max(vals) <= ihi[0, b], (lo[b], hi[b])
        if 1 in ext:
            assert ihi[0, b] == 1.0  # the exact peak, not a rounded one
        if -1 in ext:
            assert ilo[0, b] == -1.0
        dense = getattr(np, name)(np.linspace(lo[b], hi[b], 200))
        assert np.all((ilo[0, b] <= dense) & (dense <= ihi[0, b]))


@pytest.mark.parametrize("phase_name", ["cos max", "cos min", "sin max", "sin min"])
def test_extremum_search_never_misses_an_extremum_inside(phase_name):
    # On intervals [pred, succ] around the exact extremum, i.e. containing it by less than
    # an ulp on each side. (Near an extremum cos is flat to 1e-8, so a miss would not yet
    # change the bound; the search must be sound regardless.)
    from lbnmpc.tubes.interval import _meets_grid

    phase = {"cos max": (0.0, 0), "cos min": (np.pi, 1), "sin max": (np.pi / 2, 0.5),
             "sin min": (np.pi / 2 + np.pi, 1.5)}[phase_name]
    ms = np.concatenate([np.arange(-300, 300), np.geomspace(1e3, 1e9, 3000).astype(np.int64)])
    with localcontext() as ctx:
        ctx.prec = 120
        exact = [PI * (Decimal(phase[1]) + 2 * int(m)) for m in ms]
        near = np.array([float(e) for e in exact])
        below = np.array([n if Decimal(n) < e else np.nextafter(n, -np.inf)
                          for n, e in zip(near, exact, strict=True)])
        above = np.array([n if Decimal(n) > e else np.nextafter(n, np.inf)
                          for n, e in zip(near, exact, strict=True)])
    assert np.all(_meets_grid(below, above, phase[0]))


SINGLE = {  # one instruction each (after CasADi's simplification); True: a libm function
    "add": (x[0] + x[1], False), "sub": (x[0] - x[1], False), "mul": (x[0] * x[1], False),
    "div": (x[0] / x[1], False), "inv": (1 / x[0], False), "sq": (x[0] * x[0], False),
    "twice": (2 * x[0], False), "neg": (-x[0], False), "fabs": (ca.fabs(x[0]), False),
    "fmin": (ca.fmin(x[0], x[1]), False), "sqrt": (ca.sqrt(x[0]), False),
    "tanh": (ca.tanh(x[0]), True), "exp": (ca.exp(x[0]), True), "log": (ca.log(x[0]), True),
    "cos": (ca.cos(x[0]), True), "sin": (ca.sin(x[0]), True), "atan": (ca.atan(x[0]), True),
    "sinh": (ca.sinh(x[0]), True), "cosh": (ca.cosh(x[0]), True),
    "constpow": (x[0] ** 2.5, True), "pow": (x[0] ** x[1], True),
}


@pytest.mark.parametrize("name", sorted(SINGLE))
def test_point_intervals_stay_tight_and_ordered(name):
    expr, libm = SINGLE[name]
    rng = np.random.default_rng(11)
    pts = rng.uniform(0.01, 3, (3, 300)) * rng.choice([-1.0, 1.0], (3, 300))
    if name in ("sqrt", "log", "constpow", "pow"):
        pts = np.abs(pts)
    f = ca.Function(name, [x], [expr])
    (lo, hi), = interval_eval(f, [pts], [pts])
    mid = np.asarray(f.map(pts.shape[1])(pts)).reshape(lo.shape)
    ulp = np.spacing(np.abs(mid)) + 2.0**-1070
    assert np.all((lo <= mid) & (mid <= hi))
    # Rounded operations: at most 2 ulps out per side; libm ones: about LIBM_ULPS + 2.
    # Exact ones: not at all.
    width = 4 * (LIBM_ULPS + 2) if libm else 4
    if name in ("twice", "neg", "fabs", "fmin"):
        width = 0
    assert np.all(hi - lo <= width * ulp)


def test_ordered_and_nan_free_on_hard_boxes():
    # Unbounded, zero-touching, point and out-of-domain boxes.
    vals = np.array([-np.inf, -1e308, -2.0, -1e-310, -0.0, 0.0, 1e-310, 0.5, 2.0, 1e308,
                     np.inf])
    i, j = np.triu_indices(vals.size)
    keep = ~((i == j) & np.isinf(vals[i]))  # [inf, inf] holds no real number
    lo1, hi1 = vals[i[keep]], vals[j[keep]]
    n = lo1.size
    lo = np.stack([np.tile(lo1, n), np.repeat(lo1, n), np.tile(lo1, n)])
    hi = np.stack([np.tile(hi1, n), np.repeat(hi1, n), np.tile(hi1, n)])
    exprs = [x[0] * x[1], x[0] / x[1], 1 / x[0], x[0] + x[1], x[0] - x[1], x[0] * x[0],
             2 * x[0], ca.sqrt(x[0]), ca.log(x[0]), ca.exp(x[0]), ca.tanh(x[0]),
             ca.cos(x[0]), ca.sin(x[0]), ca.atan(x[0]), ca.sinh(x[0]), ca.cosh(x[0]),
             x[0] ** 1001, x[0] ** 1000, x[0] ** -1000, ca.fabs(x[0]) ** 0.5,
             (ca.fabs(x[0]) + 1) ** x[1], ca.fmin(x[0], x[1])]
    f = ca.Function("f", [x], [ca.vertcat(*exprs)])
    (ilo, ihi), = interval_eval(f, [lo], [hi])
    assert not np.isnan(ilo).any() and not np.isnan(ihi).any()
    assert np.all(ilo <= ihi)
    assert np.all(ilo < np.inf) and np.all(ihi > -np.inf)
    # 0 * unbounded is 0; division by an interval containing 0 is the whole line.
    zero = (lo[0] == 0) & (hi[0] == 0) & (lo[1] == -np.inf) & (hi[1] == np.inf)
    assert np.all(ilo[0, zero] <= 0) and np.all(ihi[0, zero] >= 0)
    assert np.all(np.abs(ilo[0, zero]) < 1e-300) and np.all(np.abs(ihi[0, zero]) < 1e-300)
    across = (lo[1] <= 0) & (hi[1] >= 0)
    assert np.all(ilo[1, across] == -np.inf) and np.all(ihi[1, across] == np.inf)
    touches = (lo[0] <= 0) & (hi[0] > 0)
    assert np.all(ilo[8, touches] == -np.inf)  # log of an interval reaching 0


def test_outward_steps_bracket_nextafter():
    from lbnmpc.tubes.interval import _down, _up

    rng = np.random.default_rng(5)
    big = np.finfo(float).max
    with np.errstate(over="ignore"):
        v = rng.standard_normal(20000) * 10.0 ** rng.integers(-320, 309, 20000)
        powers = 2.0 ** np.arange(-1074, 1024)
        v = np.concatenate([v, powers, -powers, [0.0, -0.0, big, -big, 5e-324, -5e-324]])
        v = np.concatenate([v, np.nextafter(v, np.inf), np.nextafter(v, -np.inf)])
        v = v[np.isfinite(v)]
        up1, dn1 = np.nextafter(v, np.inf), np.nextafter(v, -np.inf)
        up, dn = _up(v), _down(v)
        assert np.all((up >= up1) & (up <= np.nextafter(up1, np.inf)))
        assert np.all((dn <= dn1) & (dn >= np.nextafter(dn1, -np.inf)))
        assert np.mean(up == up1) > 0.99  # usually exactly one ulp
        # -inf as an upper end stands for a real below -big: the bound must be finite.
        assert -big <= _up(np.array([-np.inf]))[0] < -1e308
        assert 1e308 < _down(np.array([np.inf]))[0] <= big


def _ulp_errors(fn, ref, xs):
    xs = np.asarray(xs, float)
    out = np.concatenate([fn(xs), fn(xs[::-1].copy()[::2])])  # contiguous and strided
    xs = np.concatenate([xs, xs[::-1][::2]])
    errs = []
    for xv, yv in zip(xs, out, strict=True):
        e = ref(Fraction(float(xv)))
        ulp = max(math.ulp(float(e)), 2.0**-1074)
        errs.append(float(abs(Fraction(float(yv)) - e) / Fraction(ulp)))
    return max(errs)


def _log_uniform(a, b):
    """Either sign, magnitudes 10^U(a, b)."""
    return lambda r: r.choice([-1.0, 1.0], 300) * 10 ** r.uniform(a, b, 300)


def _trig_arguments(r):
    return np.concatenate([r.uniform(-10, 10, 150), r.uniform(-1e6, 1e6, 150)])


LIBM = {
    "tanh": (np.tanh, ca.OP_TANH, _log_uniform(-300, 1.3)),
    "exp": (np.exp, ca.OP_EXP, lambda r: r.uniform(-700, 700, 300)),
    "log": (np.log, ca.OP_LOG, lambda r: np.abs(_log_uniform(-300, 300)(r))),
    "cos": (np.cos, ca.OP_COS, _trig_arguments),
    "sin": (np.sin, ca.OP_SIN, _trig_arguments),
    "atan": (np.arctan, ca.OP_ATAN, _log_uniform(-300, 300)),
    "sinh": (np.sinh, ca.OP_SINH, _log_uniform(-300, 2.8)),
    "cosh": (np.cosh, ca.OP_COSH, lambda r: r.uniform(-700, 700, 300)),
}


@pytest.mark.parametrize("name", sorted(LIBM))
def test_libm_error_is_within_the_assumption(name):
    fn, op, sample = LIBM[name]
    assert _ulp_errors(fn, _EXACT_UNARY[op], sample(np.random.default_rng(1))) <= LIBM_ULPS


def test_libm_power_error_is_within_the_assumption():
    rng = np.random.default_rng(2)
    for c in (1000.0, 1001.0, 2.5, -0.5):
        xs = rng.uniform(0.5, 1.5, 200)
        err = _ulp_errors(lambda v, c=c: np.power(v, c),
                          lambda q, c=c: _pow(q, Fraction(c)), xs)
        assert err <= LIBM_ULPS, c


def test_unknown_operations_are_refused():
    u = ca.SX.sym("u", 2)
    with pytest.raises(NotImplementedError, match="OP_ATAN2"):
        interval_eval(ca.Function("f", [u], [ca.atan2(u[0], u[1])]), [np.zeros((2, 1))],
                      [np.ones((2, 1))])
