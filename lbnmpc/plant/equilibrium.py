"""Trim: equilibria ``f(x, u, θ) = x`` with some components fixed, to machine precision.

A design linearizes at ``(x_e, u_e)`` and assumes ``f(x_e, u_e) = x_e`` exactly: the
terminal decrease condition (ii) is checked down to ``1e-14 α``, so a residual of 1e-10
(four digits copied from a table, or ``u_e = 1e-8``) looks like a violation near ``x_e``
at every small level. :func:`trim` finds the equilibrium a user means — a setpoint state,
an input, an output held at a value — and Newton-polishes it until the residual is at the
rounding level of the model; :class:`~lbnmpc.Plant` polishes a user's nearly-right
``x_e``/``u_e`` with the same solver (:func:`polish_equilibrium`).

The solver works in scaled coordinates (each unknown divided by the half-width of X or U
around it, each equation by its state's scale), so a temperature in the hundreds and a
heat input in the thousands converge as well as radians do; it takes damped Gauss–Newton
steps (least squares, minimum norm), and refuses, naming the components, a problem whose
fixed components leave the equilibrium undetermined (a singular Jacobian) or admit none
(an inconsistent residual).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector

if TYPE_CHECKING:  # pragma: no cover
    from .model import Plant

#: Residual per equation accepted as "machine precision": this many ulps of the state's
#: magnitude (the Euler step ``x + Ts·rhs`` rounds at about one ulp of ``|x|``).
ULPS = 64.0


class TrimError(ValueError):
    """No unique equilibrium with the requested fixed components (the message says why)."""


@dataclass(frozen=True)
class Trim:
    """An equilibrium ``f(x, u, θ) = x`` found by :func:`trim`.

    Attributes
    ----------
    x, u : ndarray
        The equilibrium state and input.
    theta : ndarray
        The parameters it holds for.
    residual : ndarray
        ``f(x, u, θ) − x`` (and output errors, if any), per equation.
    tolerance : ndarray
        The machine-precision tolerance each residual entry met.
    iterations : int
        Newton iterations taken.
    free : tuple of str
        Names of the components that were solved for.
    """

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    theta: NDArray[np.float64]
    residual: NDArray[np.float64]
    tolerance: NDArray[np.float64]
    iterations: int
    free: tuple[str, ...]

    def apply(self, plant: Plant) -> Plant:
        """``plant`` with ``x_e, u_e`` set to this equilibrium (θ must be its θ0).

        Parameters
        ----------
        plant : Plant
            A plant whose θ0 is this trim's θ.

        Returns
        -------
        Plant
            ``plant.replace(x_e=..., u_e=...)``.

        Raises
        ------
        ValueError
            If the plant's θ0 differs from this trim's θ.
        """
        if not np.array_equal(self.theta, plant.theta_nominal):
            raise ValueError(f"this trim is for θ = {self.theta}, not the plant's θ0 "
                             f"{plant.theta_nominal}: the design's equilibrium is one of the "
                             "nominal model")
        return plant.replace(x_e=self.x, u_e=self.u)


def _fixed(spec: Mapping[Any, float] | ArrayLike | None, names: Sequence[str], what: str
           ) -> dict[int, float]:
    """``{index: value}`` from a mapping (names or indices) or a full vector."""
    if spec is None:
        return {}
    n = len(names)
    if isinstance(spec, Mapping):
        out: dict[int, float] = {}
        for key, val in spec.items():
            if isinstance(key, str):
                if key not in names:
                    raise ValueError(f"{what}: unknown component {key!r}; the plant's are "
                                     f"{', '.join(names)}")
                i = list(names).index(key)
            elif isinstance(key, int | np.integer) and not isinstance(key, bool) \
                    and 0 <= key < n:
                i = int(key)
            else:
                raise ValueError(f"{what}: component {key!r} is neither a name "
                                 f"({', '.join(names)}) nor an index 0..{n - 1}")
            v = float(val)
            if not np.isfinite(v):
                raise ValueError(f"{what}[{names[i]}] must be finite, got {val!r}")
            out[i] = v
        return out
    vec = as_vector(spec, what, n)
    return {i: float(v) for i, v in enumerate(vec)}


def _scales(S: Any, center: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per-component scale: the half-width of the set's interval hull, else ``max(1, |c|)``."""
    fallback = np.maximum(1.0, np.abs(center))
    if S is None:
        return fallback
    hull = S.interval_hull() if hasattr(S, "interval_hull") else S
    r = 0.5 * (np.asarray(hull.ub, float) - np.asarray(hull.lb, float))
    return np.where(np.isfinite(r) & (r > 0), r, fallback)


def _solve(plant: Plant, theta: NDArray[np.float64], z0: NDArray[np.float64],
           free: list[int], output: tuple[Callable[..., Any], NDArray[np.float64]] | None,
           max_iter: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                   NDArray[np.float64], NDArray[np.float64], int]:
    """Damped Gauss–Newton on the free components of ``z = (x, u)``.

    Returns ``(z, residual, tolerance, scaled free Jacobian, iterations)``.
    """
    nx, nu = plant.nx, plant.nu
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    eqs = [plant.f_learned(x, u, ca.DM(theta)) - x]
    if output is not None:
        fn, target = output
        y = fn(x, u)
        y = ca.vertcat(*y) if isinstance(y, list | tuple) else ca.SX(y)
        if y.shape != (target.size, 1):
            raise ValueError(f"output: the function returns {y.shape[0]} values, the target "
                             f"has {target.size}")
        eqs.append(y - ca.DM(target))
    r_expr = ca.vertcat(*eqs)
    zs = ca.vertcat(x, u)
    F = ca.Function("trim_r", [x, u], [r_expr, ca.jacobian(r_expr, zs)])
    s_var = np.concatenate([_scales(plant.X, z0[:nx]), _scales(plant.U, z0[nx:])])
    tgt = output[1] if output is not None else np.zeros(0)
    s_eq = np.concatenate([s_var[:nx], np.maximum(1.0, np.abs(tgt))])

    def evaluate(z):
        r, J = F(z[:nx], z[nx:])
        return np.asarray(r, float).ravel(), np.asarray(J, float)

    def tolerance(z):
        # Rounding level: an ulp of the state (or output target) magnitude per equation.
        mag = np.concatenate([np.maximum(np.abs(z[:nx]), s_var[:nx]),
                              np.maximum(1.0, np.abs(tgt))])
        return ULPS * np.finfo(float).eps * mag

    z = z0.copy()
    r, J = evaluate(z)
    best = (np.max(np.abs(r) / s_eq), z.copy(), r, J)
    it = polished = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - it is returned
        if not np.all(np.isfinite(r)):
            break
        converged = bool(np.all(np.abs(r) <= tolerance(z)))
        if converged:
            # A full step or two more often removes the last ulps; keep the best point.
            polished += 1
            if polished > 2:
                break
        Js = J[:, free] * s_var[free] / s_eq[:, None]
        step = np.linalg.lstsq(Js, -r / s_eq, rcond=None)[0] * s_var[free]
        t, norm0 = 1.0, np.max(np.abs(r) / s_eq)
        while True:  # backtracking on the scaled max-norm of the residual
            zt = z.copy()
            zt[free] += t * step
            rt, Jt = evaluate(zt)
            nt = np.max(np.abs(rt) / s_eq) if np.all(np.isfinite(rt)) else np.inf
            if nt < norm0 or t < 1e-8 or converged:
                break
            t *= 0.5
        if nt < best[0]:
            best = (nt, zt.copy(), rt, Jt)
        elif converged or t < 1e-8:
            break  # no progress: the best point is final
        z, r, J = zt, rt, Jt
    _, z, r, J = best
    Js = J[:, free] * s_var[free] / s_eq[:, None]
    return z, r, tolerance(z), Js, it


def _names(plant: Plant) -> list[str]:
    return [f"x[{n}]" for n in plant.state_names] + [f"u[{n}]" for n in plant.input_names]


def trim(plant: Plant, x: Mapping[Any, float] | ArrayLike | None = None,
         u: Mapping[Any, float] | ArrayLike | None = None, *,
         theta: ArrayLike | None = None,
         output: tuple[Callable[..., Any], ArrayLike] | None = None,
         x_guess: ArrayLike | None = None, u_guess: ArrayLike | None = None,
         max_iter: int = 100, min_norm: bool = False) -> Trim:
    """Solve ``f(x, u, θ) = x`` with some components of ``x`` and ``u`` fixed.

    Parameters
    ----------
    plant : Plant
    x, u : mapping or array_like, optional
        The fixed components: ``{"T": 350.0}`` (by name) or ``{1: 350.0}`` (by index), or a
        full vector (every component fixed). The others are solved for.
    theta : array_like, optional
        Parameters of the model (default θ0, the nominal model a design uses; pass θ̂ for
        the learned model's equilibrium).
    output : (callable, array_like), optional
        ``(y, y_target)``: extra equations ``y(x, u) = y_target`` with ``y`` on CasADi
        symbols (a setpoint on an output rather than on a state).
    x_guess, u_guess : array_like, optional
        Starting point of the free components (default the plant's ``x_e``, ``u_e``).
    max_iter : int
        Newton iterations at most.
    min_norm : bool
        Accept an underdetermined problem and return the equilibrium nearest the
        starting point (minimum-norm Newton steps in scaled coordinates) instead of
        refusing it; used to polish a given, nearly-right equilibrium.

    Returns
    -------
    Trim
        The equilibrium, every residual entry within :data:`ULPS` ulps of its state.

    Raises
    ------
    TrimError
        When more components are free than there are equations (fix more), when the
        Jacobian is singular at the solution (the equilibrium is not unique: the message
        names the components to fix), or when no equilibrium has the fixed values (the
        residual stays above the rounding level: free another component or change them).

    Examples
    --------
    >>> from lbnmpc import trim
    >>> from lbnmpc.plants import pendulum
    >>> t = trim(pendulum(), x={0: 0.3})           # hold q = 0.3 rad: solve for q̇ and u
    >>> round(float(t.x[1]), 9), bool(abs(t.u[0]) > 0)
    (0.0, True)
    """
    nx, nu = plant.nx, plant.nu
    th = plant.theta_nominal if theta is None else as_vector(theta, "theta", plant.ntheta)
    fx = _fixed(x, plant.state_names, "x")
    fu = _fixed(u, plant.input_names, "u")
    z0 = np.concatenate([plant.x_e if x_guess is None else as_vector(x_guess, "x_guess", nx),
                         plant.u_e if u_guess is None else as_vector(u_guess, "u_guess", nu)])
    z0 = z0.astype(float).copy()
    for i, v in fx.items():
        z0[i] = v
    for i, v in fu.items():
        z0[nx + i] = v
    tgt = None
    if output is not None:
        fn, val = output
        if not callable(fn):
            raise TypeError("output must be a pair (y(x, u) on CasADi symbols, y_target)")
        tgt = (fn, np.atleast_1d(np.asarray(val, float)))
    fixed = set(fx) | {nx + i for i in fu}
    free = [i for i in range(nx + nu) if i not in fixed]
    names = _names(plant)
    n_eq = nx + (0 if tgt is None else tgt[1].size)
    if len(free) > n_eq and not min_norm:
        raise TrimError(
            f"trim is underdetermined: {len(free)} free components "
            f"({', '.join(names[i] for i in free)}) for {n_eq} equations; fix "
            f"{len(free) - n_eq} more (e.g. the setpoint state with x={{name: value}} or an "
            f"input with u={{name: value}})")
    if not free:
        raise TrimError("trim has nothing to solve for: every state and input is fixed; "
                        "leave the components to solve for out of x= / u=")
    z, r, tol, Js, it = _solve(plant, th, z0, free, tgt, int(max_iter))
    sv = np.linalg.svd(Js, compute_uv=False)
    if not min_norm and (sv.size < len(free) or sv[-1] <= 1e-10 * max(sv[0], 1e-300)):
        _, sv_all, Vt = np.linalg.svd(Js)
        sv_all = np.concatenate([sv_all, np.zeros(len(free) - sv_all.size)])
        basis = Vt[sv_all <= 1e-10 * max(sv_all[0], 1e-300)]
        # The components a null direction moves: fixing them removes the family.
        weight = np.sqrt((basis ** 2).sum(axis=0))
        who = [names[free[j]] for j in np.argsort(-weight) if weight[j] > 0.1][:4]
        raise TrimError(
            f"trim is underdetermined: the equilibrium is not unique along "
            f"{', '.join(who)} (the Jacobian of f(x, u) − x is singular there: a family "
            f"of equilibria of dimension {len(basis)}); fix {len(basis)} of them with x={{...}} / "
            f"u={{...}}")
    bad = np.abs(r) > tol
    if np.any(bad) or not np.all(np.isfinite(r)):
        eq_names = [f"f({n}) − {n}" for n in plant.state_names] + \
            [f"output[{j}]" for j in range(n_eq - nx)]
        worst = int(np.nanargmax(np.abs(r) / np.maximum(tol, 1e-300)))
        raise TrimError(
            f"trim found no equilibrium with the fixed components: the residual "
            f"{eq_names[worst]} = {r[worst]:.3g} stays above the rounding level "
            f"{tol[worst]:.2g} after {it} Newton iterations (max |residual| "
            f"{np.nanmax(np.abs(r)):.3g}); the fixed values admit no steady state of the "
            f"model: free another component, change the fixed values, or start closer "
            f"(x_guess=, u_guess=)")
    return Trim(x=z[:nx].copy(), u=z[nx:].copy(), theta=np.asarray(th, float).copy(),
                residual=r, tolerance=tol, iterations=it,
                free=tuple(names[i] for i in free))


def residual(plant: Plant, x: ArrayLike, u: ArrayLike) -> tuple[NDArray[np.float64],
                                                                  NDArray[np.float64]]:
    """``f(x, u, θ0) − x`` and the machine-precision tolerance of each entry.

    Parameters
    ----------
    plant : Plant
        The plant (its θ0 is used).
    x, u : array_like
        The candidate equilibrium.

    Returns
    -------
    residual : ndarray
        ``f(x, u, θ0) − x``.
    tolerance : ndarray
        The machine-precision tolerance of each entry.
    """
    xv = np.asarray(x, float)
    r = np.asarray(plant.f_nominal(xv, np.asarray(u, float)), float).ravel() - xv
    s = _scales(plant.X, xv)
    return r, ULPS * np.finfo(float).eps * np.maximum(np.abs(xv), s)


def polish_equilibrium(plant: Plant) -> Trim:
    """Newton-polish the plant's nearly-right ``(x_e, u_e)`` to machine precision.

    First ``u_e`` alone with ``x_e`` held (the user's setpoint stays exactly as written);
    when no input holds that ``x_e`` exactly, ``x_e`` and ``u_e`` together, by the
    smallest (scaled) correction.

    Parameters
    ----------
    plant : Plant
        A plant whose ``(x_e, u_e)`` is nearly an equilibrium at θ0.

    Returns
    -------
    Trim
        The polished equilibrium.

    Raises
    ------
    TrimError
        When neither reaches machine precision.
    """
    try:
        return trim(plant, x=plant.x_e)
    except TrimError as first:
        try:
            return trim(plant, min_norm=True)
        except TrimError:
            raise first from None
