"""The terminal ingredients as one frozen object, and the nonlinear invariance check."""

from __future__ import annotations

import time as _time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector, as_weight
from ..sets import as_set, set_to_dict
from .level import LevelResult, terminal_level, unit_ball_samples
from .linearization import Time, check_time, linearize
from .lmi import lmi_terminal
from .lqr import lqr_gain
from .options import default_tau, ipopt_options
from .penalty import terminal_penalty


@dataclass(frozen=True, eq=False)
class InvarianceReport:
    """Outcome of :meth:`TerminalSet.verify_invariance`.

    Attributes
    ----------
    passed : bool
        No sampled or optimized point leaves Ω, no sampled point fails to decrease V_f,
        and κ_f respects U on every sample.
    worst_margin : float
        Largest ``V_f(x+)/α − 1`` found (discrete; <= 0 means x+ ∈ Ω), or largest
        ``V̇_f(x)/α`` (continuous; <= 0 means the flow points into Ω).
    worst_point : ndarray
        Where ``worst_margin`` was found.
    worst_decrease : float
        Largest ``(V_f(x+) − V_f(x))/α`` over the samples (continuous: ``V̇_f/α``).
    n_samples, n_outside, n_not_decreasing, n_input_violations : int
        Samples checked and those failing each test.
    n_starts : int
        NLP starts (0 with ``optimize=False``).
    optimized_margin : float or None
        Best value the NLP found (included in ``worst_margin``).
    seconds : float
        Wall time of the check.
    """

    passed: bool
    worst_margin: float
    worst_point: NDArray[np.float64]
    worst_decrease: float
    n_samples: int
    n_outside: int
    n_not_decreasing: int
    n_input_violations: int
    n_starts: int
    optimized_margin: float | None
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and floats.

        Returns
        -------
        dict
        """
        d = asdict(self)
        d["worst_point"] = np.asarray(self.worst_point).tolist()
        return d


def _mat(a) -> list:
    return np.asarray(a, float).tolist()


@dataclass(frozen=True, eq=False)
class TerminalSet:
    """Terminal cost ``V_f = (x − x_e)' P (x − x_e)``, set ``Ω = {V_f <= α}``, feedback
    ``κ_f(x) = u_e + K (x − x_e)`` (paper eqs. (5), (8), (9)).

    Build with :func:`design_terminal`. Read-only; ``dataclasses.replace`` makes variants.

    Attributes
    ----------
    A, B : ndarray
        The linearization the set is designed on.
    K, P : ndarray
        Terminal feedback and cost weight.
    alpha : float
        The level α of Ω.
    x_e, u_e : ndarray
        The equilibrium.
    Q, R : ndarray
        Stage weights.
    time : str
        "discrete" or "continuous": which Lyapunov equation gave P.
    tau, kappa : float
        The Lyapunov scaling τ and (continuous) decay κ.
    level : LevelResult or None
        How α was found.
    settings : dict
        The design settings used.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    K: NDArray[np.float64]
    P: NDArray[np.float64]
    alpha: float
    x_e: NDArray[np.float64]
    u_e: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    time: str
    tau: float
    kappa: float | None
    level: LevelResult | None
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("A", "B", "K", "P", "x_e", "u_e", "Q", "R"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "alpha", float(self.alpha))

    @property
    def nx(self) -> int:
        """State dimension."""
        return int(self.P.shape[0])

    def value(self, x: ArrayLike) -> NDArray[np.float64] | float:
        """``V_f(x)`` for one point ``(n,)`` or many ``(k, n)``.

        Parameters
        ----------
        x : array_like
            One point ``(n,)`` or many as rows.

        Returns
        -------
        float or ndarray

        Raises
        ------
        ValueError
            If ``x`` has the wrong number of columns.
        """
        p = np.asarray(x, dtype=float)
        single = p.ndim == 1
        d = np.atleast_2d(p) - self.x_e
        if d.shape[1] != self.nx:
            raise ValueError(f"x must have {self.nx} columns, got shape {p.shape}")
        v = np.einsum("ij,jk,ik->i", d, self.P, d)
        return float(v[0]) if single else v

    def contains(self, x: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """``V_f(x) <= α (1 + tol)`` for one point or many (rows).

        Parameters
        ----------
        x : array_like
            One point ``(n,)`` or many as rows.
        tol : float, optional
            Relative slack on α.

        Returns
        -------
        bool or ndarray of bool
        """
        v = self.value(x)
        return v <= self.alpha * (1.0 + tol)

    def feedback(self, x: ArrayLike) -> NDArray[np.float64]:
        """``κ_f(x) = u_e + K (x − x_e)`` (rows for many points).

        Parameters
        ----------
        x : array_like
            One point ``(n,)`` or many as rows.

        Returns
        -------
        ndarray
        """
        p = np.asarray(x, dtype=float)
        return self.u_e + (p - self.x_e) @ self.K.T

    def ellipsoid_halfwidths(self) -> NDArray[np.float64]:
        """Per-coordinate extent of Ω around x_e: ``sqrt(α (P⁻¹)_ii)``.

        Returns
        -------
        ndarray
        """
        return np.sqrt(self.alpha * np.diag(np.linalg.inv(self.P)))

    def volume(self) -> float:
        """``det(α P⁻¹)^½``: Ω's volume up to the unit-ball constant.

        Returns
        -------
        float
        """
        sign, ld = np.linalg.slogdet(self.P)
        return float(np.exp(0.5 * (self.nx * np.log(self.alpha) - ld)))

    # -------------------------------------------------------------- invariance
    def verify_invariance(self, plant, n_samples: int = 10_000, seed: int = 0,
                          optimize: bool = True, n_starts: int = 8,
                          tol: float = 1e-13, U=None) -> InvarianceReport:
        """Check that Ω is invariant for the *nonlinear* nominal closed loop under κ_f.

        Discrete: for sampled x ∈ Ω (sphere and interior), ``x+ = f(x, κ_f(x))`` must lie
        in Ω and ``V_f(x+) <= V_f(x)``; then a multistart IPOPT maximization of
        ``V_f(x+)/α − 1`` over Ω looks for the worst point the samples missed.
        Continuous: ``V̇_f(x) = 2 (x − x_e)' P rhs(x, κ_f(x)) <= 0`` on Ω (the flow cannot
        leave a sublevel set of V_f), sampled and maximized the same way.
        Also counts samples where κ_f(x) ∉ U (U defaults to the plant's).

        Parameters
        ----------
        plant : Plant
        n_samples : int
        seed : int
        optimize : bool
            Run the NLP after sampling.
        n_starts : int
            NLP starts (best samples and random points).
        tol : float
            Margins up to ``tol`` (relative to α) count as satisfied — rounding only.
        U : Box or HPolytope, optional
            Input set for the input check.

        Returns
        -------
        InvarianceReport

        Raises
        ------
        ValueError
            If the plant's dimension differs from the set's.
        """
        t0 = _time.perf_counter()
        n = self.nx
        if plant.nx != n:
            raise ValueError(f"plant has nx = {plant.nx}, the terminal set {n}")
        rng = np.random.default_rng(seed)
        Yb = unit_ball_samples(n, int(n_samples), rng)
        M = np.linalg.inv(np.linalg.cholesky(self.P)).T
        sa = np.sqrt(self.alpha)
        x = ca.SX.sym("x", n)
        dx = x - ca.DM(self.x_e)
        u = ca.DM(self.u_e) + ca.mtimes(ca.DM(self.K), dx)
        Pd = ca.DM(self.P)
        if self.time == "discrete":
            dxn = plant.f_nominal(x, u) - ca.DM(self.x_e)
            vn = ca.bilin(Pd, dxn, dxn)
            margin = vn / self.alpha - 1.0
            decrease = (vn - ca.bilin(Pd, dx, dx)) / self.alpha
        else:
            vdot = 2 * ca.dot(dx, ca.mtimes(Pd, plant.rhs(x, u, ca.DM(plant.theta_nominal))))
            margin = decrease = vdot / self.alpha
        G = ca.Function("inv", [x], [margin, decrease])
        Xs = self.x_e[:, None] + sa * (M @ Yb)
        mg, dec = (np.asarray(v).ravel() for v in G.map(Xs.shape[1])(Xs))
        j = int(np.argmax(mg))
        worst, worst_x = float(mg[j]), Xs[:, j]
        Uset = plant.U if U is None else as_set(U, "U", plant.nu)
        n_u = 0
        if Uset is not None:
            n_u = int(np.count_nonzero(~Uset.contains(self.feedback(Xs.T), tol=1e-12)))
        opt_val = None
        if optimize and n_starts > 0:
            y = ca.SX.sym("y", n)
            xs = ca.DM(self.x_e) + sa * ca.mtimes(ca.DM(M), y)
            solver = ca.nlpsol("invariance", "ipopt",
                               {"x": y, "f": -G(xs)[0], "g": ca.dot(y, y)}, ipopt_options())
            order = np.argsort(mg)[::-1]
            starts = [Yb[:, i] for i in order[: max(1, n_starts // 2)]]
            while len(starts) < n_starts:
                g = rng.standard_normal(n)
                starts.append(g / np.linalg.norm(g))
            opt_val = -np.inf
            for y0 in starts:
                yo = np.asarray(solver(x0=y0, lbg=-np.inf, ubg=1.0)["x"]).ravel()
                r = np.linalg.norm(yo)
                if r > 1:
                    yo = yo / r
                xo = self.x_e + sa * (M @ yo)
                v = float(G(xo)[0])
                opt_val = max(opt_val, v)
                if v > worst:
                    worst, worst_x = v, xo
        n_out = int(np.count_nonzero(mg > tol))
        n_dec = int(np.count_nonzero(dec > tol))
        passed = worst <= tol and n_out == 0 and n_dec == 0 and n_u == 0
        return InvarianceReport(
            passed=bool(passed), worst_margin=worst, worst_point=np.asarray(worst_x),
            worst_decrease=float(dec.max()), n_samples=int(Xs.shape[1]), n_outside=n_out,
            n_not_decreasing=n_dec, n_input_violations=n_u,
            n_starts=int(n_starts) if optimize else 0,
            optimized_margin=None if opt_val is None else float(opt_val),
            seconds=_time.perf_counter() - t0)

    # -------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        """Plain lists and floats (JSON-compatible); :meth:`from_dict` inverts it.

        Returns
        -------
        dict
        """
        return {"A": _mat(self.A), "B": _mat(self.B), "K": _mat(self.K), "P": _mat(self.P),
                "alpha": float(self.alpha), "x_e": _mat(self.x_e), "u_e": _mat(self.u_e),
                "Q": _mat(self.Q), "R": _mat(self.R), "time": self.time,
                "tau": float(self.tau), "kappa": None if self.kappa is None else float(self.kappa),
                "level": None if self.level is None else self.level.to_dict(),
                "settings": dict(self.settings)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TerminalSet:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            A document of :meth:`to_dict`.

        Returns
        -------
        TerminalSet
        """
        d = dict(data)
        for k in ("A", "B", "K", "P", "x_e", "u_e", "Q", "R"):
            d[k] = np.asarray(d[k], float)
        d["level"] = None if d["level"] is None else LevelResult.from_dict(d["level"])
        return cls(**d)

    def with_alpha(self, alpha: float) -> TerminalSet:
        """A copy with another level (e.g. to probe a deliberately too large α).

        Parameters
        ----------
        alpha : float
            The new level.

        Returns
        -------
        TerminalSet
        """
        return replace(self, alpha=float(alpha), level=None,
                       settings={**self.settings, "alpha_overridden": True})


def design_terminal(plant, Q: ArrayLike, R: ArrayLike, *, X=None, U=None,
                    K: ArrayLike | None = None, tau: float | None = None,
                    kappa: float | None = None,
                    time: Time = "discrete", method: str = "lqr",
                    theta: ArrayLike | None = None, lmi_options: dict[str, Any] | None = None,
                    **level_options: Any) -> TerminalSet:
    """Full terminal design: linearize (eq. (7)), K, P (eq. (8)), α (eq. (9)).

    Parameters
    ----------
    plant : Plant
    Q, R : array_like
        Stage weights.
    X, U : Box or HPolytope, optional
        (Tightened) sets for condition (i); default the plant's.
    K : array_like, optional
        Use this gain instead of computing one.
    tau : float, optional
        Margin of eq. (8) (discrete time). Default :func:`~lbnmpc.terminal.default_tau`
        ``(Q)``, the same as :func:`~lbnmpc.design`'s.
    kappa : float, optional
        Chen–Allgöwer margin (continuous time, required there).
    time : {"discrete", "continuous"}
    method : {"lqr", "lmi"}
        ``"lqr"``: ``dlqr``/``lqr`` gain and the Lyapunov P. ``"lmi"``: K and P from
        :func:`lmi_terminal` (discrete time; ignored when K is given).
    theta : array_like, optional
        Parameters for the linearization (default θ0). (ii) always uses the nominal model.
    lmi_options : dict, optional
        Extra keywords for :func:`lmi_terminal` (decay, volume_slack, gamma, solver).
    **level_options
        Passed to :func:`terminal_level` (n_samples, n_starts, seed, rtol, vtol,
        alpha_max).

    Returns
    -------
    TerminalSet

    Raises
    ------
    ValueError
        If ``method`` is unknown, or ``"lmi"`` with continuous time.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.terminal import design_terminal
    >>> p = pendulum()
    >>> term = design_terminal(p, np.eye(2), 0.1 * np.eye(1), X=p.X, U=p.U)
    >>> term.P.shape, term.alpha > 0
    ((2, 2), True)
    """
    check_time(time)
    t0 = _time.perf_counter()
    n, m = plant.nx, plant.nu
    Q = as_weight(Q, "Q", n, definite=False)
    R = as_weight(R, "R", m, definite=True)
    tau = default_tau(Q) if tau is None else float(tau)
    Xs = plant.X if X is None else as_set(X, "X", n)
    Us = plant.U if U is None else as_set(U, "U", m)
    if method not in ("lqr", "lmi"):
        raise ValueError(f"method must be 'lqr' or 'lmi', got {method!r}")
    A, B = linearize(plant, theta=theta, time=time)
    lmi_info = None
    if K is not None:
        K = np.asarray(K, float)
        P = terminal_penalty(A, B, K, Q, R, tau=tau, kappa=kappa, time=time)
        source = "given"
    elif method == "lmi":
        if time != "discrete":
            raise ValueError("method='lmi' is implemented for time='discrete' only")
        res = lmi_terminal(A, B, Q, R, Xs, Us, plant.x_e, plant.u_e, tau=tau,
                           **(lmi_options or {}))
        K, P = res.K, res.P
        lmi_info = {"alpha_linear": res.alpha, "volume": res.volume,
                    "volume_contractive": res.volume_contractive, "status": res.status,
                    "polish": res.polish, **{k: v for k, v in res.settings.items()
                                             if k != "tau"}}
        source = "lmi"
    else:
        K = lqr_gain(A, B, Q, R, time=time)
        P = terminal_penalty(A, B, K, Q, R, tau=tau, kappa=kappa, time=time)
        source = "lqr"
    level = terminal_level(plant, P, K, Q, R, Xs, Us, time=time, kappa=kappa,
                           **level_options)
    settings = {"method": source, "plant": plant.name, "Ts": plant.Ts,
                "theta": (plant.theta_nominal if theta is None
                          else as_vector(theta, "theta", plant.ntheta)).tolist(),
                "X": set_to_dict(Xs), "U": set_to_dict(Us), "level_options": dict(level_options),
                "lmi": lmi_info, "seconds": _time.perf_counter() - t0}
    return TerminalSet(A=A, B=B, K=K, P=P, alpha=level.alpha, x_e=plant.x_e, u_e=plant.u_e,
                       Q=Q, R=R, time=time, tau=float(tau),
                       kappa=None if kappa is None else float(kappa), level=level,
                       settings=settings)


__all__ = ["InvarianceReport", "TerminalSet", "design_terminal"]
