"""Turn an :class:`~lbnmpc.mpc.problem.OCPSpec` into one CasADi NLP, once.

Multiple shooting with the decision vector in stage order
``[ũ_0, x̄_1, x̂_1, ũ_1, x̄_2, x̂_2, …, ũ_{N−1}, x̄_N, x̂_N, slacks]`` (a variant that
does not use a trajectory leaves it out). Gap constraints are written as
``x_{k+1} − F(x_k, u_k)`` in stage order, the form structure-exploiting solvers want.
Axis-aligned constraint sets become variable bounds (cheap for every QP solver); other
polytopes become linear rows of ``g``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..plant import Plant
from ..tubes import HPolytope
from .problem import OCPSpec


@dataclass(frozen=True)
class ProblemData:
    """The numbers an OCP needs (taken from a :class:`~lbnmpc.Design`)."""

    plant: Plant
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    N: int
    P: NDArray[np.float64]
    alpha: float
    K: NDArray[np.float64]
    X_stages: tuple[HPolytope, ...]  # k = 0..N, used for k = 1..N
    U_stages: tuple[HPolytope, ...]  # k = 0..N-1
    X: HPolytope
    U: HPolytope


@dataclass
class BuiltNLP:
    """The NLP pieces and the index maps into the decision and constraint vectors."""

    nlp: dict
    lbx: NDArray[np.float64]
    ubx: NDArray[np.float64]
    lbg: NDArray[np.float64]
    ubg: NDArray[np.float64]
    idx_u: NDArray[np.int_]          # (N, nu)
    idx_xn: NDArray[np.int_] | None  # (N, nx) for x̄_1..x̄_N
    idx_xl: NDArray[np.int_] | None  # (N, nx) for x̂_1..x̂_N
    idx_s: NDArray[np.int_]          # slacks
    idx_g_terminal: int | None
    n_w: int
    n_p: int
    cost_fn: ca.Function             # (w, p) -> tracking cost without slack penalty
    need_fn: ca.Function | None      # (w, p) -> slack each soft stage needs at w
    hess_gn: ca.Function | None = field(default=None)


def _axis_bounds(poly: HPolytope) -> tuple[NDArray, NDArray] | None:
    """Variable bounds when every row of ``H`` is a multiple of a unit vector, else None."""
    H, h = poly.H, poly.h
    nnz = (H != 0).sum(axis=1)
    if np.any(nnz != 1):
        return None
    lb = np.full(poly.dim, -np.inf)
    ub = np.full(poly.dim, np.inf)
    for row, hi in zip(H, h, strict=True):
        j = int(np.flatnonzero(row)[0])
        a = row[j]
        if a > 0:
            ub[j] = min(ub[j], hi / a)
        else:
            lb[j] = max(lb[j], hi / a)
    return lb, ub


def build_nlp(data: ProblemData, spec: OCPSpec) -> BuiltNLP:
    """Assemble the NLP of ``spec`` on ``data``. Called once per controller."""
    plant = data.plant
    nx, nu, p, N = plant.nx, plant.nu, plant.ntheta, data.N
    use_n, use_l = spec.uses_nominal, spec.uses_learned

    x0 = ca.MX.sym("x0", nx)
    theta = ca.MX.sym("theta", p)
    xr = ca.MX.sym("x_ref", nx, N + 1)
    ur = ca.MX.sym("u_ref", nu, N)
    par = ca.vertcat(x0, theta, ca.vec(xr), ca.vec(ur))

    blocks: list[ca.MX] = []
    lbx: list[NDArray] = []
    ubx: list[NDArray] = []
    g: list[ca.MX] = []
    lbg: list[NDArray] = []
    ubg: list[NDArray] = []
    counter = 0

    def new_var(name: str, n: int, lb: NDArray, ub: NDArray) -> tuple[ca.MX, NDArray]:
        nonlocal counter
        v = ca.MX.sym(name, n)
        blocks.append(v)
        lbx.append(np.asarray(lb, float))
        ubx.append(np.asarray(ub, float))
        idx = np.arange(counter, counter + n)
        counter += n
        return v, idx

    n_slack = (N + 1) if spec.soft_any else 0
    f_nom = plant.f_nominal
    f_lrn = plant.f_learned
    X_st = data.X_stages if spec.tightened else (data.X,) * (N + 1)
    U_st = data.U_stages if spec.tightened else (data.U,) * N

    idx_u = np.zeros((N, nu), int)
    idx_xn = np.zeros((N, nx), int) if use_n else None
    idx_xl = np.zeros((N, nx), int) if use_l else None
    u_syms: list[ca.MX] = []
    xn_syms: list[ca.MX] = [x0]
    xl_syms: list[ca.MX] = [x0]
    state_rows: list[tuple[int, ca.MX, HPolytope]] = []  # deferred: need slack symbols
    inf = np.full(nx, np.inf)
    for k in range(N):
        Uk = U_st[k]
        bnd = _axis_bounds(Uk)
        lb, ub = bnd if bnd is not None else (np.full(nu, -np.inf), np.full(nu, np.inf))
        uk, idx_u[k] = new_var(f"u_{k}", nu, lb, ub)
        u_syms.append(uk)
        if bnd is None:
            g.append(ca.mtimes(ca.DM(Uk.H), uk))
            lbg.append(np.full(Uk.n_facets, -np.inf))
            ubg.append(Uk.h)
        Xk = X_st[k + 1]
        for traj, syms, idx_arr, fn in (("n", xn_syms, idx_xn, f_nom), ("l", xl_syms, idx_xl,
                                                                           f_lrn)):
            if (traj == "n" and not use_n) or (traj == "l" and not use_l):
                continue
            constrained = (traj == "n") == (spec.constrained_trajectory == "nominal")
            xb = _axis_bounds(Xk) if (constrained and not spec.soft_states) else None
            lb, ub = xb if xb is not None else (-inf, inf)
            xk1, idx_arr[k] = new_var(f"x{traj}_{k + 1}", nx, lb, ub)
            prev = syms[-1]
            step = fn(prev, uk) if traj == "n" else fn(prev, uk, theta)
            g.append(xk1 - step)
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            syms.append(xk1)
            if constrained and xb is None:
                state_rows.append((k + 1, xk1, Xk))

    s_sym, idx_s = new_var("slack", n_slack, np.zeros(n_slack), np.full(n_slack, np.inf))
    need = [ca.MX(0)] * n_slack
    for k, xk, Xk in state_rows:
        row = ca.mtimes(ca.DM(Xk.H), xk)
        if spec.soft_states:
            need[k - 1] = ca.fmax(need[k - 1], ca.mmax(row - ca.DM(Xk.h)))
            row = row - s_sym[k - 1]
        g.append(row)
        lbg.append(np.full(Xk.n_facets, -np.inf))
        ubg.append(Xk.h)

    x_con = xn_syms if spec.constrained_trajectory == "nominal" else xl_syms
    idx_g_terminal = None
    term = None
    if spec.terminal:
        e = x_con[N] - xr[:, N]
        # Normalized (level 1) so its multiplier does not scale with 1/α.
        term = ca.bilin(ca.DM(data.P / data.alpha), e, e) - 1.0
        if spec.soft_terminal:
            need[N] = ca.fmax(0, term)
            term = term - s_sym[N]
        idx_g_terminal = int(sum(np.size(b) for b in lbg))
        g.append(term)
        lbg.append(np.array([-np.inf]))
        ubg.append(np.array([0.0]))

    x_cost = xl_syms if spec.variant in ("lbnmpc", "ampc") else xn_syms
    Q, R, P = ca.DM(data.Q), ca.DM(data.R), ca.DM(data.P)
    cost = 0
    for k in range(N):
        e = x_cost[k] - xr[:, k]
        du = u_syms[k] - ur[:, k] if spec.input_cost == "deviation" else u_syms[k]
        cost = cost + ca.bilin(Q, e, e) + ca.bilin(R, du, du)
    eN = x_cost[N] - xr[:, N]
    cost = cost + ca.bilin(P, eN, eN)
    w = ca.vertcat(*blocks)
    # The paper's weights (Q = 3000 I, P ~ 1e5) put multipliers near 1e10 in the SQP
    # subproblems; scaling the objective to unit-size weights keeps them O(1) without
    # changing the minimizer.
    scale = 1.0 / max(float(np.max(np.diag(data.Q))), float(np.max(np.diag(data.R))))
    f = scale * cost + (spec.penalty * ca.sum1(s_sym) if spec.soft_any else 0)
    gg = ca.vertcat(*g)
    built = BuiltNLP(
        nlp={"x": w, "p": par, "f": f, "g": gg},
        lbx=np.concatenate(lbx), ubx=np.concatenate(ubx),
        lbg=np.concatenate(lbg), ubg=np.concatenate(ubg),
        idx_u=idx_u, idx_xn=idx_xn, idx_xl=idx_xl, idx_s=idx_s,
        idx_g_terminal=idx_g_terminal, n_w=counter, n_p=par.shape[0],
        cost_fn=ca.Function("cost", [w, par], [cost]),
        need_fn=ca.Function("need", [w, par], [ca.vertcat(*need)]) if spec.soft_any else None,
    )
    built.hess_gn = _gauss_newton_hessian(built, scale * cost, term, w, par, gg.shape[0])
    return built


def _gauss_newton_hessian(built: BuiltNLP, cost: ca.MX, term: ca.MX | None, w: ca.MX,
                          par: ca.MX, ng: int, reg: float = 1e-8) -> ca.Function:
    """Hessian of the Lagrangian without the curvature of the dynamics.

    The cost and the terminal ellipsoid are quadratic, so their Hessians are exact and
    constant; the gap constraints' curvature is dropped (Gauss–Newton). Variables with
    no curvature at all (the nominal trajectory, which carries no cost, and the slacks)
    get ``reg`` on the diagonal, since QP solvers that need strict convexity fail on a
    singular Hessian.
    """
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", ng)
    zeros_w, zeros_p = np.zeros(w.shape[0]), np.zeros(par.shape[0])
    # Both Hessians are constant: evaluate them once and embed them as sparse constants,
    # so each SQP iteration costs a scaled sparse add, not an MX Hessian evaluation.
    H_cost = ca.sparsify(ca.Function("hc", [w, par], [ca.hessian(cost, w)[0]])(zeros_w, zeros_p))
    H = lam_f * H_cost
    if term is not None and built.idx_g_terminal is not None:
        H_term = ca.sparsify(
            ca.Function("ht", [w, par], [ca.hessian(term, w)[0]])(zeros_w, zeros_p))
        H = H + lam_g[built.idx_g_terminal] * H_term
    diag = np.abs(np.diag(np.asarray(ca.densify(H_cost))))
    reg_vec = np.where(diag > 0, 0.0, reg)
    H = H + ca.diag(ca.DM(reg_vec))
    return ca.Function("hess_gn", [w, par, lam_f, lam_g], [H],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
