"""Turn an :class:`~lbnmpc.mpc.problem.OCPSpec` into one CasADi NLP, once.

Multiple shooting in the stage-structured layout that OCP solvers (``fatrop``, ``hpipm``)
detect: the decision vector is ``[X_0, U_0, X_1, U_1, …, U_{N−1}, X_N]`` with

* ``X_0 = x_0`` (the measured state, a variable fixed by the equality ``x_0 − x = 0``),
  ``X_k = (x̄_k, x̂_k)`` for 1 ≤ k < N (a variant that does not use a trajectory leaves
  it out) and ``X_N = (x̄_N, x̂_N, σ_N)``;
* ``U_k = (ũ_k, s_k)``: the slack ``s_k`` of the softened state rows of stage k
  (1 ≤ k < N) is a control of that stage, so every constraint touches one stage only.
  The last stage has no controls in fatrop/hpipm, so its slacks σ_N (state rows of
  stage N, terminal ellipsoid) are states, carried from extra controls v of stage
  N − 1 by the gap rows ``σ_N − v = 0``;

and the constraint vector ``[gap_0, c_0, gap_1, c_1, …, gap_{N−1}, c_{N−1}, c_N]`` with
the gaps written as ``X_{k+1} − F(X_k, U_k)`` and ``c_k`` the stage-k rows (the x_0
equality, non-box input rows, the state rows of softened or non-box X_k, the terminal
ellipsoid). Axis-aligned constraint sets of hard constraints become variable bounds.
``BuiltNLP`` also carries the stage dimensions, and ``w_of_z`` — the full decision
vector from the inputs and slacks alone (states simulated), for condensed solvers.
Only the slacks a spec needs exist (``idx_s`` lists them in ``need_fn``'s order).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..design_record import Design
from ..plant import Plant
from ..sets import HPolytope, as_polytope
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
    #: The terminal constraint when it is a polytope (``Design.terminal_polytope``), in
    #: place of the ellipsoid ``{(x − x_r)' P (x − x_r) <= α}``; translated by
    #: ``x_r(N) − x_e`` along a reference, as the ellipsoid is.
    terminal_polytope: HPolytope | None = None
    x_e: NDArray[np.float64] | None = None
    #: The plant's path constraints ``g(x, u) <= 0`` and their offsets ``c_k`` (N + 1, m)
    #: (:mod:`lbnmpc.tubes.path`): stage k's plan meets ``g(x̄_k, ū_k) + c_k <= 0``.
    path_offsets: NDArray[np.float64] | None = None
    #: An extra stage cost ``ℓ(x, u)`` (``Design.stage_cost``) on the cost trajectory.
    stage_cost: ca.Function | None = None


def problem_data(design: Design, backoff: float = 0.0) -> ProblemData:
    """The numbers the OCP needs, taken from a :class:`~lbnmpc.Design`.

    ``backoff`` moves every tightened state facet of stages ``k >= 1`` inward by that
    much (times the row norm): a solver returns points that meet its constraints only
    up to its tolerance, and without a back-off a plan on a tightened bound plus the
    worst model error would leave X by that residual.

    Parameters
    ----------
    design : Design
        The offline design.
    backoff : float, optional
        The inward move of the tightened state facets (see above).

    Returns
    -------
    ProblemData
    """
    plant = design.plant
    X_stages = tuple(design.X_tight)
    T = design.terminal_polytope
    if backoff > 0:
        X_stages = X_stages[:1] + tuple(
            HPolytope(S.H, S.h - backoff * np.linalg.norm(S.H, axis=1)) for S in X_stages[1:])
    return ProblemData(
        plant=plant, Q=np.asarray(design.Q, float), R=np.asarray(design.R, float),
        N=int(design.N), P=np.asarray(design.P, float), alpha=float(design.alpha),
        K=np.asarray(design.K_terminal, float), X_stages=X_stages,
        U_stages=tuple(design.U_tight),
        X=as_polytope(plant.X, "plant.X", plant.nx), U=as_polytope(plant.U, "plant.U", plant.nu),
        terminal_polytope=(None if T is None else
                           HPolytope(T.H, T.h - backoff * np.linalg.norm(T.H, axis=1))),
        x_e=np.asarray(plant.x_e, float),
        path_offsets=(None if design.path_tightening is None
                      else np.asarray(design.path_tightening.offsets, float)),
        stage_cost=getattr(design, "stage_cost", None),
    )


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
    idx_s: NDArray[np.int_]          # slacks, in the order of need_fn's entries
    idx_g_terminal: int | None
    n_w: int
    n_p: int
    need_fn: ca.Function | None      # (w, p) -> slack each soft constraint needs at w
    hess_gn: ca.Function | None = field(default=None)
    #: Index of the variable x_0 (fixed to the measurement by an equality constraint).
    idx_x0: NDArray[np.int_] | None = field(default=None)
    #: Stage structure: state and stage-constraint counts (length N + 1) and control
    #: counts (length N; fatrop/hpipm take ``nu + [0]``), as their ``nx``/``ng``/``nu``.
    stage_nx: list[int] = field(default_factory=list)
    stage_nu: list[int] = field(default_factory=list)
    stage_ng: list[int] = field(default_factory=list)
    #: Indices into g of the gap (dynamics) rows of each stage, and of the x_0 rows.
    idx_g_gap: list[NDArray[np.int_]] = field(default_factory=list)
    idx_g_x0: NDArray[np.int_] | None = None
    #: Objective scale applied to the tracking cost (1 / largest weight):
    #: ``f = scale · cost + Σ slack_weights · slacks``.
    scale: float = 1.0
    #: The last stage's slacks σ_N (states) and the stage-(N−1) controls v that carry
    #: them (gap rows σ_N − v = 0); an initial guess needs v = σ_N.
    idx_sigma: NDArray[np.int_] | None = None
    idx_carry: NDArray[np.int_] | None = None
    #: The free variables of the condensed (single-shooting) problem — inputs, then
    #: slacks — and ``w_of_z: (z, p) -> w`` with the states simulated from x_0 = p[:nx].
    idx_z: NDArray[np.int_] | None = None
    w_of_z: ca.Function | None = None
    #: The entries of ``idx_s`` that are slacks of *state* rows (the rest: the terminal
    #: ellipsoid's); a state slack in use voids the tube guarantee, a terminal one not.
    idx_s_state: NDArray[np.int_] = field(default_factory=lambda: np.zeros(0, int))
    #: The L1 weight of each slack, in the order of ``idx_s``: the spec's ``penalty`` for
    #: state rows, its ``terminal_penalty`` (default the same) for the terminal one.
    slack_weights: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    #: False with an extra stage cost: the Gauss–Newton cores' constant Hessian is wrong
    #: then, and only IPOPT (exact Hessian) solves it.
    quadratic_cost: bool = True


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


class _Layout:
    """Accumulates variables and constraint rows stage by stage."""

    def __init__(self) -> None:
        self.w: list[ca.MX] = []
        self.lbx: list[NDArray] = []
        self.ubx: list[NDArray] = []
        self.g: list[ca.MX] = []
        self.lbg: list[NDArray] = []
        self.ubg: list[NDArray] = []
        self.nw = 0
        self.ng = 0

    def var(self, name: str, n: int, lb: NDArray, ub: NDArray) -> tuple[ca.MX, NDArray]:
        v = ca.MX.sym(name, n)
        self.w.append(v)
        self.lbx.append(np.broadcast_to(np.asarray(lb, float), (n,)).copy())
        self.ubx.append(np.broadcast_to(np.asarray(ub, float), (n,)).copy())
        idx = np.arange(self.nw, self.nw + n)
        self.nw += n
        return v, idx

    def con(self, expr: ca.MX, lb: NDArray, ub: NDArray) -> NDArray:
        n = expr.shape[0]
        self.g.append(expr)
        self.lbg.append(np.broadcast_to(np.asarray(lb, float), (n,)).copy())
        self.ubg.append(np.broadcast_to(np.asarray(ub, float), (n,)).copy())
        idx = np.arange(self.ng, self.ng + n)
        self.ng += n
        return idx

    def _locate(self, idx: NDArray) -> tuple[int, NDArray]:
        start = 0
        for j, b in enumerate(self.lbx):
            if idx[0] < start + b.size:
                return j, idx - start
            start += b.size
        raise IndexError(idx)

    def lbx_set(self, idx: NDArray, values: NDArray) -> None:
        j, loc = self._locate(idx)
        self.lbx[j][loc] = values

    def ubx_set(self, idx: NDArray, values: NDArray) -> None:
        j, loc = self._locate(idx)
        self.ubx[j][loc] = values


def nlp_parameters(x: NDArray, theta: NDArray, xr: NDArray, ur: NDArray,
                   x_term: NDArray) -> NDArray:
    """The NLP's parameter vector (:func:`build_nlp`'s ``p``).

    Parameters
    ----------
    x : ndarray, shape (nx,)
        The measured state.
    theta : ndarray, shape (ntheta,)
        θ̂.
    xr : ndarray, shape (N + 1, nx)
        The reference window (``vec`` of the (nx, N+1) symbol stacks its columns, i.e.
        the rows of ``xr``).
    ur : ndarray, shape (N, nu)
    x_term : ndarray, shape (nx,)
        The terminal set's center.

    Returns
    -------
    ndarray
    """
    return np.concatenate([x, theta, xr.ravel(), ur.ravel(), x_term])


def build_nlp(data: ProblemData, spec: OCPSpec) -> BuiltNLP:
    """Assemble the NLP of ``spec`` on ``data``. Called once per controller."""
    plant = data.plant
    nx, nu, p, N = plant.nx, plant.nu, plant.ntheta, data.N
    use_n, use_l = spec.uses_nominal, spec.uses_learned
    con_nominal = spec.constrained_trajectory == "nominal"
    soft_x = spec.soft_states
    soft_t = spec.soft_terminal and spec.terminal

    xm = ca.MX.sym("x0", nx)
    theta = ca.MX.sym("theta", p)
    xr = ca.MX.sym("x_ref", nx, N + 1)
    ur = ca.MX.sym("u_ref", nu, N)
    # The terminal set's center: x_r(N) for a reference, the nominal-model equilibrium of
    # the target's input for a learned target (LBNMPC supplies it; lbnmpc.mpc.target).
    xt = ca.MX.sym("x_term", nx)
    par = ca.vertcat(xm, theta, ca.vec(xr), ca.vec(ur), xt)

    X_st = data.X_stages if spec.tightened else (data.X,) * (N + 1)
    U_st = data.U_stages if spec.tightened else (data.U,) * N
    f_nom, f_lrn = plant.f_nominal, plant.f_learned
    path_u = None if plant.constraints is None else plant.constraints.depends_on_u
    inf = np.full(nx, np.inf)
    L = _Layout()

    idx_u = np.zeros((N, nu), int)
    idx_xn = np.zeros((N, nx), int) if use_n else None
    idx_xl = np.zeros((N, nx), int) if use_l else None
    s_syms: list[ca.MX] = []
    s_idx: list[NDArray] = []
    s_state: list[bool] = []  # per entry of s_idx: a state row's slack (else terminal)
    need: list[ca.MX] = []
    stage_nx, stage_nu, stage_ng = [nx], [], []
    idx_g_gap: list[NDArray] = []
    idx_g_terminal = None
    idx_g_x0 = np.zeros(0, int)
    term = None

    n_last = int(soft_x) + int(soft_t)
    sigma: ca.MX = ca.MX(0, 1)
    i_sigma: NDArray = np.zeros(0, int)
    v_last: ca.MX = ca.MX(0, 1)
    i_carry: NDArray = np.zeros(0, int)
    x0_sym, idx_x0 = L.var("x_0", nx, -inf, inf)
    xn_syms: list[ca.MX] = [x0_sym]
    xl_syms: list[ca.MX] = [x0_sym]
    u_syms: list[ca.MX] = []
    for k in range(N + 1):
        # ---- U_k: the input (k < N), then the slacks of this stage's rows
        n_before = L.nw
        uk = None
        if k < N:
            Uk = U_st[k]
            ubnd = _axis_bounds(Uk)
            lb, ub = ubnd if ubnd is not None else (np.full(nu, -np.inf), np.full(nu, np.inf))
            uk, idx_u[k] = L.var(f"u_{k}", nu, lb, ub)
            u_syms.append(uk)
        s_k = s_t = None
        if soft_x and 1 <= k < N:
            s_k, i = L.var(f"s_{k}", 1, 0.0, np.inf)
            s_syms.append(s_k)
            s_idx.append(i)
            s_state.append(True)
        if k == N - 1 and n_last:
            # The last stage has no controls in fatrop/hpipm: its slacks are states,
            # carried from controls of stage N−1 by the gap rows σ_N − v_{N−1} = 0.
            v_last, i_carry = L.var("v_carry", n_last, -np.inf, np.inf)
        if k == N and soft_x:
            s_k = sigma[0]
            s_syms.append(s_k)
            s_idx.append(i_sigma[:1])
            s_state.append(True)
        if k == N and soft_t:
            s_t, i_t = sigma[n_last - 1], i_sigma[n_last - 1:]
        if k < N:
            stage_nu.append(L.nw - n_before)
        # ---- c_k: this stage's rows
        rows: list[tuple[ca.MX, NDArray, NDArray, str]] = []
        if k == 0:
            rows.append((x0_sym - xm, np.zeros(nx), np.zeros(nx), "x0"))
        if k < N and _axis_bounds(U_st[k]) is None:
            Uk = U_st[k]
            rows.append((ca.mtimes(ca.DM(Uk.H), uk), np.full(Uk.n_facets, -np.inf), Uk.h,
                         "u"))
        if k >= 1:
            Xk = X_st[k]
            xk = xn_syms[k] if con_nominal else xl_syms[k]
            xbnd = _axis_bounds(Xk)
            if soft_x or xbnd is None:
                row = ca.mtimes(ca.DM(Xk.H), xk)
                if s_k is not None:
                    need.append(ca.fmax(0, ca.mmax(row - ca.DM(Xk.h))))
                    row = row - s_k
                rows.append((row, np.full(Xk.n_facets, -np.inf), Xk.h, "x"))
            else:  # hard box: bounds on the constrained trajectory's variables
                idx = (idx_xn if con_nominal else idx_xl)[k - 1]
                L.lbx_set(idx, xbnd[0])
                L.ubx_set(idx, xbnd[1])
        if k < N and plant.constraints is not None:
            # Path rows of x alone are fixed at the measured stage 0 (the tube keeps
            # them); rows with u are imposed there too.
            keep = np.flatnonzero(np.ones(plant.constraints.m, bool) if k else path_u)
            if keep.size:
                xk = xn_syms[k] if con_nominal else xl_syms[k]
                c = (np.zeros(plant.constraints.m) if data.path_offsets is None
                     or not spec.tightened else data.path_offsets[k])
                row = plant.constraints.g(xk, uk)[keep.tolist()]
                ub = -c[keep]
                if s_k is not None and k >= 1:
                    need[-1] = ca.fmax(need[-1], ca.mmax(row - ca.DM(ub)))
                    row = row - s_k
                rows.append((row, np.full(keep.size, -np.inf), ub, "path"))
        if k == N and spec.terminal:
            xk = xn_syms[N] if con_nominal else xl_syms[N]
            e = xk - xt
            T = data.terminal_polytope
            if T is None:
                # Normalized (level 1) so its multiplier does not scale with 1/α.
                term = ca.bilin(ca.DM(data.P / data.alpha), e, e) - 1.0
                row = term
            else:  # linear rows, scaled to unit norm: H (e + x_e) - h <= 0
                norms = np.linalg.norm(T.H, axis=1)
                x_e = np.zeros(nx) if data.x_e is None else data.x_e
                row = (ca.mtimes(ca.DM(T.H / norms[:, None]), e)
                       - ca.DM((T.h - T.H @ x_e) / norms))
            if s_t is not None:
                need.append(ca.fmax(0, ca.mmax(row)))
                s_syms.append(s_t)
                s_idx.append(i_t)
                s_state.append(False)
                row = row - s_t
            n_t = row.shape[0]
            rows.append((row, np.full(n_t, -np.inf), np.zeros(n_t),
                         "terminal" if T is None else "terminal rows"))
        # ---- X_{k+1} and the gap rows, which precede c_k in g
        if k < N:
            gaps = []
            if use_n:
                xn1, idx_xn[k] = L.var(f"xn_{k + 1}", nx, -inf, inf)
                gaps.append(xn1 - f_nom(xn_syms[k], uk))
                xn_syms.append(xn1)
            if use_l:
                xl1, idx_xl[k] = L.var(f"xl_{k + 1}", nx, -inf, inf)
                gaps.append(xl1 - f_lrn(xl_syms[k], uk, theta))
                xl_syms.append(xl1)
            if k == N - 1 and n_last:
                sigma, i_sigma = L.var("s_N", n_last, 0.0, np.inf)
                gaps.append(sigma - v_last)
            gap = ca.vertcat(*gaps)
            idx_g_gap.append(L.con(gap, np.zeros(gap.shape[0]), np.zeros(gap.shape[0])))
            stage_nx.append(gap.shape[0])
        n_rows = 0
        for expr, lb, ub, what in rows:
            idx = L.con(expr, lb, ub)
            n_rows += expr.shape[0]
            if what == "terminal":
                idx_g_terminal = int(idx[0])
            elif what == "x0":
                idx_g_x0 = idx
        stage_ng.append(n_rows)

    x_cost = xn_syms if spec.variant == "nmpc" else xl_syms
    Q, R, P = ca.DM(data.Q), ca.DM(data.R), ca.DM(data.P)
    cost = 0
    for k in range(N):
        e = x_cost[k] - xr[:, k]
        du = u_syms[k] - ur[:, k] if spec.input_cost == "deviation" else u_syms[k]
        cost = cost + ca.bilin(Q, e, e) + ca.bilin(R, du, du)
    eN = x_cost[N] - xr[:, N]
    cost = cost + ca.bilin(P, eN, eN)
    # The extra stage cost stays out of `cost`, whose Hessian is taken as constant.
    extra = sum((data.stage_cost(x_cost[k], u_syms[k]) for k in range(N)), ca.MX(0)) \
        if data.stage_cost is not None else 0
    w = ca.vertcat(*L.w)
    # The paper's weights (Q = 3000 I, P ~ 1e5) put multipliers near 1e10 in the SQP
    # subproblems; scaling the objective to unit-size weights keeps them O(1) without
    # changing the minimizer.
    scale = 1.0 / max(float(np.max(np.diag(data.Q))), float(np.max(np.diag(data.R))))
    s_all = ca.vertcat(*s_syms) if s_syms else ca.MX(0, 1)
    t_pen = spec.penalty if spec.terminal_penalty is None else spec.terminal_penalty
    s_w = np.array([spec.penalty if st else t_pen for st in s_state], float)
    f = scale * (cost + extra) + (ca.dot(ca.DM(s_w), s_all) if s_syms else 0)
    gg = ca.vertcat(*L.g)
    idx_s = np.concatenate(s_idx) if s_idx else np.zeros(0, int)
    built = BuiltNLP(
        nlp={"x": w, "p": par, "f": f, "g": gg},
        lbx=np.concatenate(L.lbx), ubx=np.concatenate(L.ubx),
        lbg=np.concatenate(L.lbg), ubg=np.concatenate(L.ubg),
        idx_u=idx_u, idx_xn=idx_xn, idx_xl=idx_xl, idx_s=idx_s,
        idx_g_terminal=idx_g_terminal, n_w=L.nw, n_p=par.shape[0],
        need_fn=ca.Function("need", [w, par], [ca.vertcat(*need)]) if need else None,
        idx_x0=idx_x0, stage_nx=stage_nx, stage_nu=stage_nu, stage_ng=stage_ng,
        idx_g_gap=idx_g_gap, idx_g_x0=idx_g_x0, scale=scale,
        idx_sigma=i_sigma if n_last else None, idx_carry=i_carry if n_last else None,
        idx_s_state=np.array([int(i[0]) for i, st in zip(s_idx, s_state, strict=True) if st],
                             int),
        slack_weights=s_w,
        quadratic_cost=data.stage_cost is None,
    )
    built.idx_z, built.w_of_z = _condensing_map(built, data)
    built.hess_gn = _gauss_newton_hessian(built, scale * cost, term, w, par, gg.shape[0])
    return built


def _condensing_map(built: BuiltNLP, data: ProblemData) -> tuple[NDArray, ca.Function]:
    """The free variables z and ``w(z, p)``: the states simulated from the measurement.

    ``z = (ũ_0, …, ũ_{N−1}, slacks)`` (slacks in the order of ``idx_s``). ``w(z, p)``
    satisfies every gap row and the x_0 equality exactly, so an NLP in z alone (single
    shooting, "condensed") has the same minimizers; it has ``N nu + n_s`` variables
    instead of ``n_w``, small enough for a dense QP solver.
    """
    plant = data.plant
    nx, nu, N = plant.nx, plant.nu, data.N
    idx_z = np.concatenate([built.idx_u.ravel(), built.idx_s]).astype(int)
    z = ca.SX.sym("z", idx_z.size)
    par = ca.SX.sym("p", built.n_p)
    x0 = par[:nx]
    theta = par[nx:nx + plant.ntheta]
    out: list[ca.SX] = [ca.SX(0)] * built.n_w
    for i, j in enumerate(idx_z):
        out[int(j)] = z[i]
    assert built.idx_x0 is not None
    for i, j in enumerate(built.idx_x0):
        out[int(j)] = x0[i]
    xn = xl = x0
    for k in range(N):
        uk = z[k * nu:(k + 1) * nu]
        if built.idx_xn is not None:
            xn = plant.f_nominal(xn, uk)
            for i, j in enumerate(built.idx_xn[k]):
                out[int(j)] = xn[i]
        if built.idx_xl is not None:
            xl = plant.f_learned(xl, uk, theta)
            for i, j in enumerate(built.idx_xl[k]):
                out[int(j)] = xl[i]
    if built.idx_carry is not None and built.idx_sigma is not None:
        for jc, js in zip(built.idx_carry, built.idx_sigma, strict=True):
            out[int(jc)] = out[int(js)]
    return idx_z, ca.Function("w_of_z", [z, par], [ca.vertcat(*out)], ["z", "p"], ["w"])


def _gauss_newton_hessian(built: BuiltNLP, cost: ca.MX, term: ca.MX | None, w: ca.MX,
                          par: ca.MX, ng: int, reg: float = 1e-8) -> ca.Function:
    """Hessian of the Lagrangian without the curvature of the dynamics.

    The cost and the terminal ellipsoid are quadratic, so their Hessians are exact and
    constant; the gap constraints' curvature is dropped (Gauss–Newton; with an Euler step
    it is O(Ts) times the multipliers). Variables with no curvature at all (the nominal
    trajectory, which carries no cost, and the slacks) get ``reg`` on the diagonal, since
    QP solvers that need strict convexity fail on a singular Hessian. The sparsity is
    block diagonal by stage, as structure-exploiting QP solvers need.
    """
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", ng)
    zeros_w, zeros_p = np.zeros(w.shape[0]), np.zeros(par.shape[0])
    # Both Hessians are constant: evaluate them once and embed them as sparse constants,
    # so each SQP iteration costs a scaled sparse add, not an MX Hessian evaluation.
    H_cost = ca.sparsify(ca.Function("hc", [w, par], [ca.hessian(cost, w)[0]])(zeros_w, zeros_p))
    diag = np.abs(np.diag(np.asarray(ca.densify(H_cost))))
    reg_vec = np.where(diag > 0, 0.0, reg)
    H = lam_f * (H_cost + ca.diag(ca.DM(reg_vec)))
    if term is not None and built.idx_g_terminal is not None:
        H_term = ca.sparsify(
            ca.Function("ht", [w, par], [ca.hessian(term, w)[0]])(zeros_w, zeros_p))
        # A negative multiplier estimate (possible mid-iteration) would make the
        # Hessian indefinite; the multiplier of an upper-bounded row is >= 0 at a KKT point.
        H = H + ca.fmax(lam_g[built.idx_g_terminal], 0) * H_term
    return ca.Function("hess_gn", [w, par, lam_f, lam_g], [H],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]).expand()
