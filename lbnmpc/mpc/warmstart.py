"""The controller's warm start: the rollouts, Lemma 1's candidate from the previous plan,
and the solver's start vector, as CasADi functions built once.

Python loops over ``plant.step`` pay CasADi's argument conversion per call, which
dominated a step (``benchmarks/bench_mpc.py`` times the step); one expanded SX call does a
whole horizon.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..plant import Plant
from .builder import BuiltNLP
from .solvers import Buffered
from .solvers.compile import jit_options, sx

#: Largest candidate function (SX instructions) that is compiled: the chain nx = 16,
#: N = 10 has 8303 (13.4 µs interpreted, 2.5 µs compiled, 188 KB of C); nx = 48,
#: N = 20 has 84175 (134 µs against 25 µs, but 2 MB of C that a cold cache spends tens
#: of seconds compiling, for 1 % of its step).
GUESS_COMPILE_MAX = 20_000


class Candidate:
    """The rollouts of both models and Lemma 1's candidate, each one buffered call.

    Parameters
    ----------
    built : BuiltNLP
        The main NLP (for the start vector's layout).
    plant : Plant
    N : int
    K_tube, K_terminal : ndarray
        The tube gain (the candidate's correction) and the terminal gain (its last input).
    jit : bool
        Compile the candidate's function as generated C
        (:func:`~lbnmpc.mpc.solvers.compile.sx`, cached on disk; interpreted on a failed
        build) when it has at most :data:`GUESS_COMPILE_MAX` instructions: it runs on
        every step. The rollouts and the feedback start (first steps and fallbacks) stay
        interpreted.
    """

    def __init__(self, built: BuiltNLP, plant: Plant, N: int, K_tube: NDArray,
                 K_terminal: NDArray, jit: bool = False) -> None:
        import casadi as ca

        nx, nu = plant.nx, plant.nu
        self.N, self.nx, self.nu = N, nx, nu
        x = ca.SX.sym("x", nx)
        U = ca.SX.sym("U", nu, N)
        th = ca.SX.sym("theta", plant.ntheta)
        xn, xl = [x], [x]
        for j in range(N):
            xn.append(plant.f_nominal(xn[-1], U[:, j]))
            xl.append(plant.f_learned(xl[-1], U[:, j], th))
        roll = ca.Function("rollout", [x, U, th],
                           [ca.horzcat(*xn), ca.horzcat(*xl)]).expand()
        Up = ca.SX.sym("U_prev", nu, N)
        Xp = ca.SX.sym("X_prev", nx, N + 1)
        xr = ca.SX.sym("x_ref", nx)
        ur = ca.SX.sym("u_ref", nu)
        cols, xb = [], x
        for j in range(N - 1):
            uj = Up[:, j + 1] + ca.mtimes(ca.DM(K_tube), xb - Xp[:, j + 1])
            cols.append(uj)
            xb = plant.f_nominal(xb, uj)
        cols.append(ur + ca.mtimes(ca.DM(K_terminal), xb - xr))
        # Lemma 1's candidate clipped to the input bounds [lo, hi] (a no-op when it is
        # inside, as Lemma 1 says it is), both rollouts of it and the solver's start made
        # of them (start_vector, as the fill function makes it) in one buffered call.
        lo, hi = ca.SX.sym("lo", nu, N), ca.SX.sym("hi", nu, N)
        Uc = ca.fmin(ca.fmax(ca.horzcat(*cols), lo), hi)
        rn, rl = roll(x, Uc, th)
        par = ca.SX.sym("p", built.n_p)
        guess = ca.Function("guess", [x, Up, Xp, xr, ur, th, par, lo, hi], [
            Uc, rn, rl, start_vector(built, x, Uc, rn, rl, par)]).expand()
        self.guess_buf = Buffered(sx(guess, jit_options(bool(jit)),
                                     max_instructions=GUESS_COMPILE_MAX))
        self.roll_buf = Buffered(roll)
        # Without a previous plan: the terminal controller's closed loop on the nominal
        # model about the centers (x_c, u_c), clipped to the input bounds.
        Xc, Ucs = ca.SX.sym("Xc", nx, N), ca.SX.sym("Uc", nu, N)
        cols, xb = [], x
        for j in range(N):
            uj = ca.fmin(ca.fmax(Ucs[:, j] + ca.mtimes(ca.DM(K_terminal), xb - Xc[:, j]),
                                 lo[:, j]), hi[:, j])
            cols.append(uj)
            xb = plant.f_nominal(xb, uj)
        self.feedback_buf = Buffered(ca.Function("feedback", [x, Xc, Ucs, lo, hi],
                                                 [ca.horzcat(*cols)]).expand())

    def violation(self, built: BuiltNLP, w0: NDArray, par: NDArray) -> float:
        """How far Lemma 1's candidate (the start vector ``w0``) is from being feasible.

        The NLP's constraint function is evaluated at ``w0`` with the *state* slacks set
        to zero (the terminal slack, when the main problem has one, keeps the value it
        needs), so the tightened state rows, the input rows and bounds, the hard terminal
        constraint and the gap rows are all checked as hard constraints, with the
        residual measure of :func:`violation` (the module's). The constraint function is
        built on first need.
        """
        gb = self.__dict__.get("g_buf")
        if gb is None:
            nlp = built.nlp
            gb = self.g_buf = Buffered(expanded_function("g", [nlp["x"], nlp["p"]],
                                                         [nlp["g"]]))
        w = w0.copy()
        w[built.idx_s_state] = 0.0
        if built.idx_carry is not None:
            w[built.idx_carry] = w[built.idx_sigma]
        gb.arg[0][:] = w
        gb.arg[1][:] = par
        gb()
        return violation(w, gb.res[0], built)

    def rollouts(self, x: NDArray, U: NDArray, theta: NDArray) -> tuple[NDArray, NDArray]:
        """The nominal and learned rollouts (N + 1, nx) of the inputs ``U`` (N, nu)."""
        rb = self.roll_buf
        rb.arg[0][:] = x
        rb.arg[1][:] = U.ravel()
        rb.arg[2][:] = theta
        rb()
        return (rb.res[0].reshape(-1, self.nx).copy(), rb.res[1].reshape(-1, self.nx).copy())

    def feedback(self, x: NDArray, xc: NDArray, uc: NDArray, lo: NDArray, hi: NDArray
                 ) -> NDArray:
        """The inputs (N, nu) of the terminal controller ``u_c + K (x̄ − x_c)`` along the
        nominal model from ``x``, each clipped to ``[lo, hi]`` (N, nu): the warm start
        when there is no previous plan."""
        fb = self.feedback_buf
        fb.arg[0][:] = x
        fb.arg[1][:] = xc[:self.N].ravel()
        fb.arg[2][:] = uc[:self.N].ravel()
        fb.arg[3][:] = lo.ravel()
        fb.arg[4][:] = hi.ravel()
        fb()
        return fb.res[0].reshape(self.N, self.nu).copy()

    def guess(self, x: NDArray, plan: NDArray, xbar_plan: NDArray, xc: NDArray, uc: NDArray,
              theta: NDArray, par: NDArray, lo: NDArray, hi: NDArray
              ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Lemma 1's feasible candidate clipped to ``[lo, hi]`` (N, nu), its nominal and
        learned rollouts and the solver's start made of them (:func:`start_vector`), in
        one call.

        ``ũ_j = ũ*_{j+1} + K_tube (x̄_j − x̄*_{j+1})`` for ``j < N − 1`` along the nominal
        rollout from ``x`` (the correction the tightening ``U ⊖ K_tube C_k`` was built to
        absorb), and the terminal feedback ``ũ_{N−1} = u_c + K (x̄_{N−1} − x_c)`` about
        the terminal set's center ``(x_c, u_c)`` at stage N − 1; the rollouts are of the
        clipped inputs.
        """
        gb = self.guess_buf
        N, nx, nu = self.N, self.nx, self.nu
        gb.arg[0][:] = x
        gb.arg[1][:] = plan.ravel()
        gb.arg[2][:] = xbar_plan.ravel()
        gb.arg[3][:] = xc
        gb.arg[4][:] = uc
        gb.arg[5][:] = theta
        gb.arg[6][:] = par
        gb.arg[7][:] = lo.ravel()
        gb.arg[8][:] = hi.ravel()
        gb()
        return (gb.res[0].reshape(N, nu).copy(), gb.res[1].reshape(N + 1, nx).copy(),
                gb.res[2].reshape(N + 1, nx).copy(), gb.res[3].copy())


def tube_starts(x: NDArray, E: Any, zero_in_E: bool, prev: NDArray | None,
                reasons: list[str]) -> Iterator[NDArray]:
    """Where the nominal plan may start, in the order to try: ``x̄(0) = x`` (the paper's;
    with the tube-MPC initial constraint ``E``, only when ``0 ∈ E``), then the previous
    plan's ``x̄*(1)`` when ``x − x̄*(1) ∈ E`` — the start Lemma 1's candidate (the shifted
    plan) is feasible from. ``E`` None: ``x`` alone. A generator, so the membership LP
    runs only when the start at ``x`` was not enough; why no start is admissible goes to
    ``reasons``."""
    if E is None:
        yield x
        return
    if zero_in_E:
        yield x
    if prev is not None and bool(E.contains(x - prev, tol=1e-9)):
        yield prev
    elif not zero_in_E:
        reasons.append("x − x̄*(1) outside the invariant error set E (the model error "
                       "exceeded W ⊕ R)" if prev is not None else
                       "0 is not in E: the tube-MPC start needs a previous plan")
        yield x


def violation(w: NDArray, g: NDArray, b: BuiltNLP) -> float:
    """Largest violation of the bounds and constraint rows of ``b`` at ``(w, g)``."""
    # A NaN entry makes its difference NaN, and a ±inf one makes it +inf or NaN
    # (inf − inf): no separate finiteness test of w and g is needed. (-inf is an
    # unbounded side.)
    parts = ((g - b.ubg).max(initial=-np.inf), (b.lbg - g).max(initial=-np.inf),
             (w - b.ubx).max(initial=-np.inf), (b.lbx - w).max(initial=-np.inf))
    v = max(parts)
    if v == np.inf or any(t != t for t in parts):
        return np.inf
    return max(0.0, float(v))


def expanded_function(name: str, inputs: list, outputs: list) -> Any:
    """An expanded (SX) CasADi Function of MX expressions."""
    import casadi as ca

    return ca.Function(name, inputs, outputs).expand()


def start_vector(b: BuiltNLP, x: Any, U: Any, Xn: Any, Xl: Any, par: Any) -> Any:
    """The decision vector of ``b`` for the inputs ``U`` and their rollouts (SX).

    ``U`` is nu × N, the rollouts ``Xn``, ``Xl`` nx × (N + 1) (columns are stages). The
    slacks start at 1.01 times what the point needs — interior-point methods otherwise see
    a huge initial infeasibility and may declare the (always feasible) soft problem
    infeasible — and the last stage's slack carries equal the slacks they carry.
    """
    import casadi as ca

    w = ca.SX.zeros(b.n_w)

    def cols(M: Any, idx: NDArray) -> list[tuple[int, Any]]:
        # stage k's variables idx[k] take column k of M
        return [(int(j), M[i, k]) for k in range(idx.shape[0]) for i, j in enumerate(idx[k])]

    for j, v in cols(U, b.idx_u):
        w[j] = v
    if b.idx_xn is not None:
        for j, v in cols(Xn[:, 1:], b.idx_xn):
            w[j] = v
    if b.idx_xl is not None:
        for j, v in cols(Xl[:, 1:], b.idx_xl):
            w[j] = v
    if b.idx_x0 is not None:
        for i, j in enumerate(b.idx_x0):
            w[int(j)] = x[i]
    if b.need_fn is not None:
        need = b.need_fn(w, par)
        for i, j in enumerate(b.idx_s):
            w[int(j)] = 1.01 * need[i]
    if b.idx_carry is not None:
        for jc, js in zip(b.idx_carry, b.idx_sigma, strict=True):
            w[int(jc)] = w[int(js)]
    return w


def fill_function(b: BuiltNLP, nx: int, nu: int, N: int) -> Buffered:
    """:func:`start_vector` of ``b`` as a buffered function of ``(x, U, Xn, Xl, p)``."""
    import casadi as ca

    x, par = ca.SX.sym("x", nx), ca.SX.sym("p", b.n_p)
    U, Xn, Xl = ca.SX.sym("U", nu, N), ca.SX.sym("Xn", nx, N + 1), ca.SX.sym("Xl", nx, N + 1)
    return Buffered(ca.Function("fill", [x, U, Xn, Xl, par],
                                [start_vector(b, x, U, Xn, Xl, par)]).expand())


def fill_guess(fill: Buffered, x: NDArray, U: NDArray, Xn: NDArray, Xl: NDArray,
                par: NDArray) -> NDArray:
    """The start vector (:func:`start_vector`) for ``U`` (N, nu) and the rollouts
    (N + 1, nx), by ``fill`` (:func:`fill_function`): their rows are its columns."""
    a = fill.arg
    a[0][:], a[1][:], a[2][:], a[3][:], a[4][:] = x, U.ravel(), Xn.ravel(), Xl.ravel(), par
    fill()
    return fill.res[0].copy()
