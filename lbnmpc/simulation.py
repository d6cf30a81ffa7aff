"""Closed-loop simulation of a controller on the true plant, with its metrics."""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validate import as_vector
from .plant import Plant
from .sets import as_polytope


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One closed loop: trajectories, solver statistics and constraint margins.

    Arrays are indexed by the sample ``k``: states have ``T + 1`` rows, inputs ``T``.
    ``state_margin[k] = min_i (h_i − H_i x(k))`` over the facets of the plant's X
    (negative = violated), likewise ``input_margin`` for U. ``guaranteed[k]`` is the
    controller's :attr:`StepInfo.guaranteed <lbnmpc.mpc.StepInfo.guaranteed>` (False:
    no tube guarantee at step k, the reason in ``guarantee_reasons[k]``), ``recovery[k]``
    whether step k solved the controller's recovery problem.

    Attributes
    ----------
    label : str
        The run's name in plots and tables.
    t : ndarray, shape (T + 1,)
        Time [s] (the sample index when the plant has no Ts).
    x : ndarray, shape (T + 1, nx)
        The true state (what the plant did, noise-free).
    u : ndarray, shape (T, nu)
        The applied inputs.
    x_ref, u_ref : ndarray, shapes (T + 1, nx), (T, nu)
        The reference (or the learned target) at each sample.
    theta_hat : ndarray, shape (T + 1, ntheta)
        The estimate after each update.
    theta_true : ndarray, shape (ntheta,)
        The true θ of the simulated plant.
    stage_cost : ndarray, shape (T,)
        ``|x(k) − x_r(k)|²_Q + |u(k) − u_r(k)|²_R`` of the true state.
    optimal_cost : ndarray, shape (T,)
        The controller's optimal value at each step (NaN when it did not solve).
    solve_time : ndarray, shape (T,)
        Wall time of each controller step's solve [s].
    iterations : ndarray of int, shape (T,)
        Solver iterations per step.
    fallback : ndarray of bool, shape (T,)
        The step applied Lemma 1's candidate, the recovery plan or a local feedback
        instead of the main problem's solution.
    slack : ndarray, shape (T,)
        The largest slack the step used (0 when the hard problem was feasible).
    state_margin, input_margin : ndarray, shapes (T + 1,), (T,)
        As above (negative: violated).
    path_margin : ndarray, shape (T,) or (0,)
        ``min_i −g_i(x(k), u(k))`` over the plant's nonlinear path constraints
        (negative: violated); empty for a plant without them.
    x_nominal_pred : ndarray, shape (T, N + 1, nx)
        The nominal plan of each step.
    guaranteed, recovery : ndarray of bool, shape (T,)
        As above.
    statuses, guarantee_reasons : tuple of str
        The solver's status and, where ``guaranteed`` is False, why, per step.
    meta : dict
        The run's settings (variant, solver, noise, integrator, seed) and the realized
        model error against W (``model_error_outside_W``, ``max_w_excess``,
        ``w_utilization``, ``steps_outside_W_region``).
    loop_time : ndarray, shape (T,)
        Wall time of each closed-loop iteration [s]: the controller's whole step (the
        estimator's update, the warm start, the solve, the checks) and the plant's step,
        as a user's loop meets it (empty for results built by hand).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design, simulate
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), np.eye(2), 0.1, 8, verification=VerifyOptions(verify=False))
    >>> r = simulate(LBNMPC(d, jit=False), [0.2, 0.0], 20)
    >>> r.x.shape, r.u.shape, bool(r.guaranteed.all())
    ((21, 2), (20, 1), True)
    """

    label: str
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    x_ref: NDArray[np.float64]
    u_ref: NDArray[np.float64]
    theta_hat: NDArray[np.float64]
    theta_true: NDArray[np.float64]
    stage_cost: NDArray[np.float64]
    optimal_cost: NDArray[np.float64]
    solve_time: NDArray[np.float64]
    iterations: NDArray[np.int_]
    fallback: NDArray[np.bool_]
    slack: NDArray[np.float64]
    state_margin: NDArray[np.float64]
    input_margin: NDArray[np.float64]
    x_nominal_pred: NDArray[np.float64]
    guaranteed: NDArray[np.bool_]
    recovery: NDArray[np.bool_]
    statuses: tuple[str, ...] = ()
    guarantee_reasons: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    loop_time: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    path_margin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    @property
    def n_steps(self) -> int:
        """Number of closed-loop samples T."""
        return int(self.u.shape[0])

    def first_hard_feasible_step(self, tol: float = 1e-6) -> int | None:
        """First k from which every later step needed no slack (None if never).

        Parameters
        ----------
        tol : float, optional
            Largest slack that counts as none.

        Returns
        -------
        int or None
            The step, or None when a slack or fallback step came in the last sample.
        """
        bad = np.flatnonzero((self.slack > tol) | self.fallback)
        if bad.size == 0:
            return 0
        k = int(bad[-1]) + 1
        return k if k < self.n_steps else None

    @property
    def steps_without_guarantee(self) -> int:
        """Number of steps at which the tube guarantee did not hold."""
        return int(np.sum(~self.guaranteed))

    @property
    def first_step_without_guarantee(self) -> int | None:
        """First step at which the tube guarantee did not hold (None if it always did)."""
        bad = np.flatnonzero(~self.guaranteed)
        return int(bad[0]) if bad.size else None

    def _repr_html_(self) -> str:
        """Jupyter's rich display: the key metrics and a figure of the state margin.

        See :func:`lbnmpc.simulation_display.simulation_html`; ``repr`` is unchanged.
        """
        from .simulation_display import simulation_html

        return simulation_html(self)

    def _loop_metrics(self) -> dict[str, float]:
        return _loop_stats(np.asarray(self.loop_time, float))

    def metrics(self) -> dict[str, Any]:
        """Summary numbers (JSON-compatible).

        Returns
        -------
        dict
            ``label``, ``steps`` (T); ``tracking_rmse`` (per state, of ``x − x_r``);
            ``total_cost`` (sum of ``stage_cost``); ``state_violations``,
            ``input_violations`` (samples with a margin below −1e-9) and
            ``min_state_margin``, ``min_input_margin``; ``fallbacks``, ``max_slack``,
            ``first_hard_feasible_step`` (:meth:`first_hard_feasible_step`);
            ``steps_without_guarantee``, ``first_step_without_guarantee`` (see
            :attr:`guaranteed`), ``recovery_steps``; the solve times in ms after the
            first step — ``solve_time_median_ms``, ``_p95_ms``, ``_p99_ms``,
            ``_max_ms`` — and the first (cold) step's ``solve_time_first_ms``; the same
            five of the whole closed-loop iteration (:attr:`loop_time`),
            ``loop_time_median_ms`` … ``loop_time_first_ms``, when it was timed;
            ``final_estimation_error`` (``|θ̂(T) − θ|`` per parameter); and the
            realized model error against W from :attr:`meta`; for a plant with
            path constraints ``path_violations`` and ``min_path_margin``
            (:attr:`path_margin`).

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.design import design
        >>> from lbnmpc.mpc import LBNMPC
        >>> from lbnmpc.plants import pendulum
        >>> from lbnmpc.design_options import VerifyOptions
        >>> d = design(pendulum(), np.eye(2), 0.1, 8, verification=VerifyOptions(verify=False))
        >>> m = simulate(LBNMPC(d), [0.2, 0.0], 20).metrics()
        >>> m["steps"], m["state_violations"], m["steps_without_guarantee"]
        (20, 0, 0)
        """
        e = self.x[: self.n_steps] - self.x_ref[: self.n_steps]
        st = self.solve_time[1:] if self.n_steps > 1 else self.solve_time
        est_err = (np.abs(self.theta_hat[-1] - self.theta_true).tolist()
                   if self.theta_true.size else [])
        return {
            "label": self.label,
            "steps": self.n_steps,
            "tracking_rmse": np.sqrt(np.mean(e ** 2, axis=0)).tolist(),
            "total_cost": float(np.sum(self.stage_cost)),
            "state_violations": int(np.sum(self.state_margin < -1e-9)),
            "input_violations": int(np.sum(self.input_margin < -1e-9)),
            "min_state_margin": float(np.min(self.state_margin)),
            "min_input_margin": float(np.min(self.input_margin)),
            "fallbacks": int(np.sum(self.fallback)),
            "max_slack": float(np.max(self.slack, initial=0.0)),
            "first_hard_feasible_step": self.first_hard_feasible_step(),
            "steps_without_guarantee": self.steps_without_guarantee,
            "first_step_without_guarantee": self.first_step_without_guarantee,
            "recovery_steps": int(np.sum(self.recovery)),
            "solve_time_median_ms": float(1e3 * np.median(st)),
            "solve_time_p95_ms": float(1e3 * np.percentile(st, 95)),
            "solve_time_p99_ms": float(1e3 * np.percentile(st, 99)),
            "solve_time_max_ms": float(1e3 * np.max(st)),
            "solve_time_first_ms": float(1e3 * self.solve_time[0]),
            **self._loop_metrics(),
            "final_estimation_error": est_err,
            "model_error_outside_W": self.meta.get("model_error_outside_W"),
            "max_w_excess": self.meta.get("max_w_excess"),
            "w_utilization": self.meta.get("w_utilization"),
            "steps_outside_W_region": self.meta.get("steps_outside_W_region"),
            **({} if self.path_margin.size == 0 else {
                "path_violations": int(np.sum(self.path_margin < -1e-9)),
                "min_path_margin": float(np.min(self.path_margin))}),
        }


def _loop_stats(t: NDArray) -> dict[str, float]:
    """Median, p95, p99, max of the steps after the first, and the first, in ms."""
    if t.size == 0:
        return {}
    rest = t[1:] if t.size > 1 else t
    return {"loop_time_median_ms": float(1e3 * np.median(rest)),
            "loop_time_p95_ms": float(1e3 * np.percentile(rest, 95)),
            "loop_time_p99_ms": float(1e3 * np.percentile(rest, 99)),
            "loop_time_max_ms": float(1e3 * np.max(rest)),
            "loop_time_first_ms": float(1e3 * t[0])}


def _margin(S, pts: NDArray) -> NDArray:
    return np.min(S.h - pts @ S.H.T, axis=1)


def simulate(controller: Any, x0: ArrayLike, n_steps: int, *, plant: Plant | None = None,
             integrator: str = "model", substeps: int = 10, noise_std: float = 0.0,
             noise_states: ArrayLike | None = None, disturbance: ArrayLike | None = None,
             seed: int = 0, label: str | None = None, progress: bool = False,
             reset: bool = True, meta: dict[str, Any] | None = None) -> SimulationResult:
    """Run ``controller`` in closed loop with the true plant for ``n_steps`` samples.

    Parameters
    ----------
    controller : LBNMPC
        Anything with ``step(x, k) -> u``, ``history`` of StepInfo, ``reference`` and
        ``theta_hat``. A StepInfo without ``guaranteed`` counts as guaranteed.
    x0 : array_like
        Initial true state.
    n_steps : int
    plant : Plant, optional
        The true plant (default: the controller's, simulated at its ``theta_true``).
    integrator : {"model", "rk4", "euler"}
        See :meth:`Plant.simulate_step`.
    noise_std : float
        Standard deviation of zero-mean Gaussian measurement noise.
    noise_states : array_like of int, optional
        Which states are measured with noise (default all; the paper's Fig. 7 uses the
        velocities).
    disturbance : array_like, shape (n_steps, nx), or callable, optional
        Additive disturbance on the true state: a sequence, or a policy
        ``disturbance(k, x, u) -> d`` that sees the true state and the input (e.g.
        :func:`adversarial_disturbance`).
    seed : int
        Seed of the noise generator.
    label : str, optional
        Name of the run in plots and tables.
    progress : bool
        A progress line on stderr.
    reset : bool
        Reset the controller (plan, warm start, estimator) first, so repeated calls give
        identical runs.
    meta : dict, optional
        Extra entries for :attr:`SimulationResult.meta`.
    substeps : int
        Sub-steps of the ``"rk4"`` / ``"euler"`` integrators per sample.

    Returns
    -------
    SimulationResult
        Besides the trajectories, it checks the premise of the tube guarantee: the
        realized one-step model error ``x(k+1) − f(x(k), u(k))`` against the design's W
        and its contraction tube's ``W_poly`` (``model_error_outside_W``) and the true
        state against the region W was bounded over (``steps_outside_W_region``), and
        records the steps without the tube guarantee (``guaranteed``,
        ``metrics()["steps_without_guarantee"]``).

    Raises
    ------
    TypeError
        If ``plant`` is not a Plant or ``n_steps`` not an integer.
    ValueError
        If the true plant's dimensions differ from the design's, ``n_steps < 1``, or
        ``noise_std``, ``noise_states`` or ``disturbance`` are invalid.

    Warns
    -----
    GuaranteeLostWarning
        From the controller, the first time a step of the run has no guarantee.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design, simulate
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), np.eye(2), 0.1, 8, verification=VerifyOptions(verify=False))
    >>> r = simulate(LBNMPC(d, jit=False), [0.2, 0.0], 30, integrator="rk4")
    >>> m = r.metrics()
    >>> m["state_violations"], m["steps_without_guarantee"]
    (0, 0)
    """
    data = controller.data
    plant = data.plant if plant is None else plant
    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be a lbnmpc.Plant, got {type(plant).__name__}")
    if (plant.nx, plant.nu) != (data.plant.nx, data.plant.nu):
        raise ValueError(f"the true plant has (nx, nu) = ({plant.nx}, {plant.nu}) but the "
                         f"controller's design ({data.plant.nx}, {data.plant.nu})")
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
    design = getattr(controller, "design", None)
    w_diag = getattr(design, "diagnostics", {}).get("W", {}) if design is not None else {}
    if integrator != "model" and "discretization" not in w_diag and plant is data.plant:
        # W bounds the error of the model, not of another integration of the dynamics:
        # the premise would fail on every step and only the counts would say so.
        warnings.warn(f"simulating with integrator={integrator!r}, but the design's W covers "
                      f"only the model's own discretization: the model error will leave W; "
                      f"design with design(..., discretization={integrator!r}) to include "
                      f"the integration error", UserWarning, stacklevel=2)
    if reset:
        controller.reset()
    nx, nu = plant.nx, plant.nu
    x = as_vector(x0, "x0", nx)
    if not isinstance(n_steps, int | np.integer):
        raise TypeError(f"n_steps must be an integer, got {n_steps!r}")
    T = int(n_steps)
    if T < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    rng = np.random.default_rng(seed)
    noise_idx = np.arange(nx) if noise_states is None else np.asarray(noise_states, int)
    if noise_idx.size and (noise_idx.min() < 0 or noise_idx.max() >= nx):
        raise ValueError(f"noise_states must be state indices in 0..{nx - 1}, got "
                         f"{noise_idx.tolist()}")
    policy = disturbance if callable(disturbance) else None
    if disturbance is not None and policy is None:
        dist = np.asarray(disturbance, float)
        if dist.shape != (T, nx):
            raise ValueError(f"disturbance must have shape {(T, nx)}, got {dist.shape}")
    X = as_polytope(plant.X, "plant.X", nx)
    U = as_polytope(plant.U, "plant.U", nu)
    theta_true = (plant.theta_true if plant.theta_true is not None else plant.theta_nominal)
    xs, us, th = [x], [], []
    loop = np.zeros(T)
    Q, R = data.Q, data.R
    stage = np.zeros(T)
    ref = controller.reference
    xr_all, ur_all = ref.window(0, T)
    bar = max(T // 20, 1)
    for k in range(T):
        t_start = time.perf_counter()
        y = x.copy()
        if noise_std > 0:
            y[noise_idx] += rng.normal(0.0, noise_std, noise_idx.size)
        u = controller.step(y, k)
        th.append(np.asarray(controller.theta_hat, float).copy())
        e = x - xr_all[k]
        du = u - ur_all[k] if controller.spec.input_cost == "deviation" else u
        stage[k] = e @ Q @ e + du @ R @ du
        if policy is not None:
            dk = np.asarray(policy(k, x, u), float)
        else:
            dk = None if disturbance is None else dist[k]
        x = plant.simulate_step(x, u, theta=theta_true, integrator=integrator,
                                substeps=substeps, d=dk)
        loop[k] = time.perf_counter() - t_start
        xs.append(x)
        us.append(u)
        if progress and (k % bar == 0 or k == T - 1):
            sys.stderr.write(f"\r[simulate] {label or ''} {k + 1}/{T}")
            sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    hist = controller.history[-T:]
    xs_a = np.array(xs)
    us_a = np.array(us)
    premise = _premise(getattr(controller, "design", None), data.plant, xs_a, us_a)
    pc = data.plant.constraints if data.plant.constraints is not None else plant.constraints
    info = {"variant": controller.spec.variant, "solver": controller.solver_name,
            "noise_std": noise_std, "integrator": integrator, "seed": seed,
            "state_names": list(plant.state_names), **premise, **(meta or {})}
    return SimulationResult(
        label=label or controller.spec.variant,
        t=np.arange(T + 1) * (plant.Ts or 1.0), x=xs_a, u=us_a,
        x_ref=ref.window(0, T)[0], u_ref=ur_all,
        theta_hat=np.array(th) if plant.ntheta else np.zeros((T, 0)),
        theta_true=np.asarray(theta_true, float),
        stage_cost=stage,
        optimal_cost=np.array([h.cost for h in hist]),
        solve_time=np.array([h.solve_time for h in hist]),
        iterations=np.array([h.iterations for h in hist]),
        fallback=np.array([h.fallback for h in hist]),
        slack=np.array([h.slack for h in hist]),
        state_margin=_margin(X, xs_a), input_margin=_margin(U, us_a),
        x_nominal_pred=np.array([h.x_nominal for h in hist]),
        guaranteed=np.array([bool(getattr(h, "guaranteed", True)) for h in hist], bool),
        recovery=np.array([bool(getattr(h, "recovery", False)) for h in hist], bool),
        statuses=tuple(h.status for h in hist),
        guarantee_reasons=tuple(str(getattr(h, "guarantee_reason", "")) for h in hist),
        meta=info, loop_time=loop,
        path_margin=(np.zeros(0) if pc is None
                     else -pc.evaluate(xs_a[:-1], us_a).max(axis=1)),
    )


def _premise(design: Any, nominal: Plant, xs: NDArray, us: NDArray) -> dict[str, Any]:
    """Whether the run stayed where the design's W is valid (the tube's premise)."""
    if design is None or not hasattr(design, "W"):
        return {}
    f = nominal.f_nominal.map(us.shape[0])
    w = xs[1:] - np.asarray(f(xs[:-1].T, us.T)).T
    W = design.W
    excess = np.maximum(w - W.ub, W.lb - w)
    rad = np.asarray(W.radius, float)
    used = np.abs(w - W.center)[:, rad > 0] / rad[rad > 0]
    outside = excess.max(axis=1) > 1e-9
    metric = getattr(design, "contraction", None)
    Wp = None if metric is None else metric.W_poly
    if Wp is not None and len(w):
        # the contraction tube rests on the model error's parallelotope, not the box:
        # an error in the box but off W_poly breaks its premise too
        scale = float(np.abs(Wp.G).sum(axis=1).max(initial=0.0)) + 1e-300
        outside |= ~np.asarray(Wp.contains(w, tol=1e-9 * scale), bool).reshape(-1)
    out = {"model_error_outside_W": int(np.sum(outside)),
           "max_w_excess": float(np.max(excess)),
           "w_utilization": float(np.max(used, initial=0.0))}
    region = design.W_region if hasattr(design, "W_region") else None
    if region is not None:
        out["steps_outside_W_region"] = int(np.sum(~region[0].contains(xs, tol=1e-9)))
    return out


def adversarial_disturbance(design: Any, plant: Plant | None = None, *,
                            theta: ArrayLike | None = None):
    """A disturbance policy that spends the whole room W leaves, against the constraints.

    At each step it makes the *total* one-step model error ``x(k+1) − f(x(k), u(k))``
    the vertex of W (``design.W``) that pushes the state towards the facet of X the
    nominal successor is closest to (largest ``H_i x+ − h_i``; the vertex maximizing
    ``H_i (I + A + A²) w``, since a velocity error reaches a position a step later), or
    the plant's path constraint row when it is closer (by ``g_j / |∂g_j/∂x|`` at the
    successor; the direction ``∂g_j/∂x (I + A + A²)``): a
    worst case the guarantee must survive, inside its premise (the total error stays in
    W). With
    ``theta`` (the true θ) the disturbance is ``d = w* − z(x, u)(θ − θ0)``, so that the
    parametric error plus d equals the vertex ``w*`` on the true plant
    (``integrator="model"``).

    Returns
    -------
    callable
        ``policy(k, x, u) -> d`` for :func:`simulate`'s ``disturbance``.
    """
    p = design.plant if plant is None else plant
    W = design.W
    Xh = as_polytope(p.X, "plant.X", p.nx)
    th = p.theta_nominal if theta is None else as_vector(theta, "theta", p.ntheta)
    dth = th - p.theta_nominal

    # An error in a velocity reaches a position only a step later: push along the facet
    # normal propagated three steps through the linearization, H_i (I + A + A²).
    A = np.asarray(design.A, float)
    prop = Xh.H @ (np.eye(p.nx) + A + A @ A)

    pc = p.constraints
    if pc is not None:  # path rows: their x-gradient at the successor is the normal
        import casadi as ca

        xs, us = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu)
        gx = ca.Function("gx", [xs, us], [pc.g(xs, us), ca.jacobian(pc.g(xs, us), xs)])

    def policy(k: int, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        xn = np.asarray(p.f_nominal(x, u), float).ravel()
        act = Xh.H @ xn - Xh.h
        i = int(np.argmax(act))
        direction = prop[i]
        if pc is not None:
            gv, J = (np.asarray(a, float) for a in gx(xn, u))
            gv = gv.ravel()
            jn = np.maximum(np.linalg.norm(J, axis=1), 1e-300)
            j = int(np.argmax(gv / jn))
            if gv[j] / jn[j] > act[i] / np.linalg.norm(Xh.H[i]):
                direction = J[j] @ (np.eye(p.nx) + A + A @ A)
        w = np.where(direction >= 0, W.ub, W.lb)
        param = p.regressor(x, u) @ dth if p.ntheta else np.zeros(p.nx)
        return w - param

    return policy
