"""The uncertain plant ``x+ = f0(x, u) + z(x, u) θ + d``.

A user writes the dynamics once, with the uncertain parameters θ inside, as CasADi
expressions; the toolkit extracts ``f0`` (the part without θ) and the regressor
``z = ∂f/∂θ`` by algorithmic differentiation and checks that the model is affine
in θ. Every other module consumes a :class:`Plant`:

* the nominal model ``f(x, u) = f0 + z θ0`` (the designer's guess θ0) carries the
  safety guarantees (tubes, terminal set);
* the learned model ``f0 + z θ̂`` carries the cost (θ̂ from an estimator);
* the true model ``f0 + z θ_true (+ d)`` is used only by simulation.

Reading the user's function as ``f0 + z θ`` is :mod:`lbnmpc.plant.affine`; the plant as
data (:meth:`Plant.to_dict`, :meth:`Plant.from_dict`) is :mod:`lbnmpc.plant.persistence`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector, positive
from ..sets import Box, HPolytope, as_set
from . import constructors as _constructors
from . import control_io as _control_io
from .path import PathConstraints, as_path_constraints
from .persistence import TrustedCodeWarning, UntrustedCodeError, plant_fields, plant_to_dict

Time = Literal["discrete", "continuous"]

_EQ_TOL = 1e-8


@dataclass(frozen=True, eq=False)
class Plant:
    """An uncertain discrete-time model affine in its parameters.

    Build one with :meth:`from_continuous` or :meth:`from_discrete` rather than
    directly. Attributes are read-only; :meth:`replace` makes a modified copy.

    Attributes
    ----------
    nx, nu, ntheta : int
        State, input and parameter dimensions.
    Ts : float or None
        Sampling period in seconds (None for a purely discrete model without one).
    f0, z : casadi.Function
        ``f0(x, u) -> (nx,)`` and ``z(x, u) -> (nx, ntheta)`` with
        ``x+ = f0 + z θ``.
    rhs : casadi.Function or None
        Continuous-time dynamics ``rhs(x, u, θ) -> dx/dt`` when the plant was built
        from them.
    theta_nominal : ndarray
        The designer's guess θ0.
    theta_box : Box or None
        Where the true θ may lie (required for the uncertainty bound W).
    theta_true : ndarray or None
        The true θ, used only when simulating.
    X, U : Box or HPolytope or None
        State and input constraint sets; the constructors also take a ``(lower, upper)``
        pair of sequences for a box (``X=([-1, -2], [1, 2])``).
    D : Box or None
        Additive disturbance set for ``d``, beyond the parametric error.
    x_e, u_e : ndarray
        The equilibrium the terminal ingredients are designed around.
    discretization : str
        "euler" or "exact" (from_discrete) — how the model's step was formed.
    name : str
        A label for reports.
    state_names, input_names, theta_names : tuple of str
        Names of the coordinates (default ``x1..``, ``u1..``, ``theta1..``).
    state_units, input_units, theta_units : tuple of str
        Units of the coordinates, e.g. ``("rad", "rad/s")``, used by the plots' axis
        labels as "name [unit]". Empty (the default) means unitless; otherwise one entry
        per coordinate, ``""`` for a unitless one.
    constraints : PathConstraints or None
        Nonlinear path constraints ``g(x, u) <= 0`` beside X and U
        (:class:`~lbnmpc.plant.path.PathConstraints`, or a function ``g(x, u)``),
        tightened over the tube by the design; strictly satisfied at ``(x_e, u_e)``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import Plant
    >>> p = Plant.from_continuous(
    ...     lambda x, u, th: [x[1], -np.sin(x[0]) - th[0] * x[1] + u[0]], nx=2, nu=1,
    ...     Ts=0.05, ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]),
    ...     X=([-1, -2], [1, 2]), U=([-2], [2]))
    >>> p.nx, p.nu, p.ntheta
    (2, 1, 1)
    >>> p.step([0.1, 0.0], [0.0]).round(5).tolist()
    [0.1, -0.00499]
    """

    nx: int
    nu: int
    ntheta: int
    Ts: float | None
    f0: ca.Function
    z: ca.Function
    theta_nominal: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    theta_box: Box | None = None
    theta_true: NDArray[np.float64] | None = None
    X: Box | HPolytope | None = None
    U: Box | HPolytope | None = None
    D: Box | None = None
    x_e: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    u_e: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    rhs: ca.Function | None = None
    discretization: str = "exact"
    name: str = "plant"
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    theta_names: tuple[str, ...] = ()
    state_units: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    theta_units: tuple[str, ...] = ()
    constraints: PathConstraints | None = None

    # ------------------------------------------------------------------ construction
    def __post_init__(self) -> None:
        for attr in ("nx", "nu"):
            v = getattr(self, attr)
            if not isinstance(v, int | np.integer) or v <= 0:
                raise ValueError(f"{attr} must be a positive integer, got {v!r}")
        if not isinstance(self.ntheta, int | np.integer) or self.ntheta < 0:
            raise ValueError(f"ntheta must be a non-negative integer, got {self.ntheta!r}")
        if self.Ts is not None:
            object.__setattr__(self, "Ts", positive(self.Ts, "Ts"))
        nx, nu, p = self.nx, self.nu, self.ntheta
        if p and self.theta_nominal is None:
            raise ValueError(f"theta_nominal is required for a plant with ntheta={p}")
        tn = as_vector(self.theta_nominal if p else np.zeros(0), "theta_nominal", p)
        object.__setattr__(self, "theta_nominal", tn)
        if self.theta_true is not None:
            object.__setattr__(self, "theta_true", as_vector(self.theta_true, "theta_true", p))
        if self.theta_box is not None:
            tb = as_set(self.theta_box, "theta_box", p)
            if not isinstance(tb, Box):
                raise TypeError("theta_box must be a Box or a (lower, upper) pair")
            if not tb.contains(tn, tol=1e-12):
                raise ValueError(f"theta_nominal {tn} lies outside theta_box "
                                 f"[{tb.lb}, {tb.ub}]")
            if self.theta_true is not None and not tb.contains(self.theta_true, tol=1e-12):
                raise ValueError(f"theta_true {self.theta_true} lies outside theta_box "
                                 f"[{tb.lb}, {tb.ub}]")
            object.__setattr__(self, "theta_box", tb)
        if self.X is not None:
            object.__setattr__(self, "X", as_set(self.X, "X", nx))
        if self.U is not None:
            object.__setattr__(self, "U", as_set(self.U, "U", nu))
        if self.D is not None:
            D = as_set(self.D, "D", nx)
            if not isinstance(D, Box):
                raise TypeError("D must be a Box or a (lower, upper) pair")
            object.__setattr__(self, "D", D)
        x_e = np.zeros(nx) if self.x_e is None else as_vector(self.x_e, "x_e", nx)
        u_e = np.zeros(nu) if self.u_e is None else as_vector(self.u_e, "u_e", nu)
        for a in (tn, x_e, u_e):
            a.setflags(write=False)
        object.__setattr__(self, "x_e", x_e)
        object.__setattr__(self, "u_e", u_e)
        for attr, n, prefix in (("state_names", nx, "x"), ("input_names", nu, "u"),
                                ("theta_names", p, "theta")):
            names = tuple(getattr(self, attr)) or tuple(f"{prefix}{i + 1}" for i in range(n))
            if len(names) != n:
                raise ValueError(f"{attr} must have {n} entries, got {len(names)}")
            object.__setattr__(self, attr, names)
        for attr, n in (("state_units", nx), ("input_units", nu), ("theta_units", p)):
            units = getattr(self, attr)
            if isinstance(units, str):
                raise TypeError(f"{attr} must be a sequence of {n} strings, got the string "
                                f"{units!r}")
            units = () if units is None else tuple(units)
            if units and len(units) != n:
                raise ValueError(f"{attr} must be empty (unitless) or have {n} entries, got "
                                 f"{len(units)}")
            if not all(isinstance(v, str) for v in units):
                raise TypeError(f"{attr} must contain strings, got {units!r}")
            object.__setattr__(self, attr, units)
        self._check_functions()
        self._build_models()
        self._check_equilibrium()
        object.__setattr__(self, "constraints", as_path_constraints(self.constraints, nx, nu))
        if self.constraints is not None and not _constructors.TRIMMING.get():
            g_e = self.constraints.evaluate(self.x_e, self.u_e)
            bad = np.flatnonzero(~(g_e < 0))
            if bad.size:
                i = int(bad[0])
                raise ValueError(f"constraint {self.constraints.names[i]!r} is not strictly "
                                 f"satisfied at the equilibrium (g = {g_e[i]:.6g} at x_e, "
                                 f"u_e; it must be < 0): no tube fits around x_e")

    def _check_functions(self) -> None:
        nx, nu, p = self.nx, self.nu, self.ntheta
        for fn, name, n_in, outs in ((self.f0, "f0", 2, [(nx, 1)]),
                                     (self.z, "z", 2, [(nx, p)])):
            if not isinstance(fn, ca.Function):
                raise TypeError(f"{name} must be a casadi.Function")
            if fn.n_in() != n_in or fn.size_in(0) != (nx, 1) or fn.size_in(1) != (nu, 1):
                raise ValueError(f"{name} must take (x: {nx}, u: {nu})")
            if fn.size_out(0) != outs[0] and not (p == 0 and name == "z"):
                raise ValueError(f"{name} must return shape {outs[0]}, got {fn.size_out(0)}")

    def _build_models(self) -> None:
        nx, nu, p = self.nx, self.nu, self.ntheta
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        th = ca.SX.sym("theta", p)
        zx = self.z(x, u) if p else ca.SX(nx, 0)
        learned = self.f0(x, u) + (ca.mtimes(zx, th) if p else 0)
        nominal = self.f0(x, u) + (ca.mtimes(zx, ca.DM(self.theta_nominal)) if p else 0)
        object.__setattr__(self, "_f_learned",
                           ca.Function("f_learned", [x, u, th], [learned],
                                       ["x", "u", "theta"], ["x_next"]))
        object.__setattr__(self, "_f_nominal",
                           ca.Function("f_nominal", [x, u], [nominal], ["x", "u"], ["x_next"]))
        jac = [ca.jacobian(learned, x), ca.jacobian(learned, u)]
        object.__setattr__(self, "_jac_d", ca.Function("jac_d", [x, u, th], jac))
        if self.rhs is not None:
            r = self.rhs(x, u, th)
            object.__setattr__(self, "_jac_c", ca.Function(
                "jac_c", [x, u, th], [ca.jacobian(r, x), ca.jacobian(r, u)]))

    def _check_equilibrium(self) -> None:
        """Accept an exact equilibrium, Newton-polish a nearly-right one (within ``_EQ_TOL``;
        a 1e-10 residual fails the terminal decrease near x_e, checked to 1e-14 α), refuse the
        rest; the changes are kept in :attr:`equilibrium_polish`."""
        from .equilibrium import TrimError, polish_equilibrium, residual

        object.__setattr__(self, "_polish", None)
        if _constructors.TRIMMING.get():
            return
        r, tol = residual(self, self.x_e, self.u_e)
        if np.all(np.abs(r) <= tol):
            return  # exact up to rounding: keep the user's numbers bit for bit
        err = float(np.abs(r).max())
        scale = max(1.0, float(np.abs(self.x_e).max()))
        hint = (f"(x_e, u_e) = ({self.x_e}, {self.u_e}) is not an equilibrium of the nominal "
                f"model: f(x_e, u_e) - x_e = {r} (max {err:.3g}); choose u_e that holds x_e, "
                f"or find one with lbnmpc.trim(plant, x={{...}}) (a setpoint state or input "
                f"held, the rest solved to machine precision)")
        if not np.isfinite(err) or err > _EQ_TOL * scale:
            raise ValueError(hint)
        try:
            t = polish_equilibrium(self)
        except TrimError as exc:
            raise ValueError(f"{hint}; polishing it failed: {exc}") from None
        old_x, old_u = self.x_e, self.u_e
        for name, v in (("x_e", t.x), ("u_e", t.u)):
            v = np.array(v, float)
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        object.__setattr__(self, "_polish", {
            "x_e_given": old_x.tolist(), "u_e_given": old_u.tolist(),
            "residual_given": r.tolist(), "residual": t.residual.tolist(),
            "dx": (t.x - old_x).tolist(), "du": (t.u - old_u).tolist()})

    @property
    def equilibrium_polish(self) -> dict[str, Any] | None:
        """What the Plant changed to make ``(x_e, u_e)`` an equilibrium to machine precision
        (the given point, its residual, the corrections), or None when it was exact."""
        return self._polish  # type: ignore[attr-defined]

    # The constructors (lbnmpc.plant.constructors holds them, as it does the trim flag).
    from_continuous = classmethod(_constructors.from_continuous)
    from_discrete = classmethod(_constructors.from_discrete)

    # python-control systems (lbnmpc.plant.control_io holds them; no control import).
    from_statespace = classmethod(_control_io.from_statespace)
    from_iosys = classmethod(_control_io.from_iosys)

    def replace(self, **changes: Any) -> Plant:
        """A copy with some attributes changed (validated again); a plant read from a
        document stays marked so (:attr:`from_data`).

        Parameters
        ----------
        **changes
            The attributes to change and their values.

        Returns
        -------
        Plant
        """
        out = replace(self, **changes)
        if self.from_data:
            object.__setattr__(out, "_from_data", True)
        return out

    @property
    def from_data(self) -> bool:
        """True for a plant read from a document (:meth:`from_dict`, a design file): its
        functions came from a file, so nothing generated from them is compiled unless
        asked for (``LBNMPC(..., jit=True)``; data files are data)."""
        return bool(self.__dict__.get("_from_data", False))

    # ------------------------------------------------------------------ models
    @property
    def f_nominal(self) -> ca.Function:
        """``f(x, u) = f0 + z θ0``: the model that carries the guarantees."""
        return self._f_nominal  # type: ignore[attr-defined]

    @property
    def f_learned(self) -> ca.Function:
        """``f(x, u, θ) = f0 + z θ``: the model with θ as an argument."""
        return self._f_learned  # type: ignore[attr-defined]

    @property
    def f_true(self) -> ca.Function:
        """``f0 + z θ_true`` (the model step at the true parameters)."""
        if self.theta_true is None:
            raise ValueError("this plant has no theta_true; set it with plant.replace("
                             "theta_true=...)")
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        return ca.Function("f_true", [x, u], [self.f_learned(x, u, self.theta_true)])

    def step(self, x: ArrayLike, u: ArrayLike, theta: ArrayLike | None = None
             ) -> NDArray[np.float64]:
        """One numeric model step ``f0(x, u) + z(x, u) θ`` (θ defaults to θ0).

        Parameters
        ----------
        x, u, theta : array_like
            State, input and (optional) parameters.

        Returns
        -------
        ndarray, shape (nx,)
        """
        x = as_vector(x, "x", self.nx)
        u = as_vector(u, "u", self.nu)
        th = self.theta_nominal if theta is None else as_vector(theta, "theta", self.ntheta)
        return self._numeric_step(x, u, th)

    def __getstate__(self) -> dict[str, Any]:
        # the numeric step's buffer (C pointers) is rebuilt on first use, not pickled
        state = dict(self.__dict__)
        state.pop("_step_buffer", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def _numeric_step(self, x: NDArray, u: NDArray, th: NDArray) -> NDArray[np.float64]:
        """``f_learned`` at numbers through its buffer interface (built on first use): a
        plain call converts each argument to a DM, 40–80 µs on a 16-state chain, more
        than the whole estimator update in a closed loop."""
        buf = self.__dict__.get("_step_buffer")
        if buf is None:
            fn = self.f_learned
            fn = fn.expand() if fn.is_a("MXFunction") else fn
            args = [np.zeros(fn.nnz_in(i)) for i in range(3)]
            out = np.zeros(fn.nnz_out(0))
            b, call = fn.buffer()
            for i, a in enumerate(args):
                b.set_arg(i, memoryview(a))
            b.set_res(0, memoryview(out))
            # the Function and its buffer object must outlive the arrays' views
            buf = (args, out, call, b, fn)
            object.__setattr__(self, "_step_buffer", buf)
        args, out, call = buf[:3]
        args[0][:], args[1][:], args[2][:] = x, u, th
        call()
        return out.copy()

    def regressor(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """``z(x, u)`` as an ``(nx, ntheta)`` array.

        Parameters
        ----------
        x, u : array_like
            State and input.

        Returns
        -------
        ndarray, shape (nx, ntheta)
        """
        x = as_vector(x, "x", self.nx)
        u = as_vector(u, "u", self.nu)
        return np.asarray(self.z(x, u)).reshape(self.nx, self.ntheta, order="F") \
            if self.ntheta else np.zeros((self.nx, 0))

    def simulate_step(self, x: ArrayLike, u: ArrayLike, *, theta: ArrayLike | None = None,
                      d: ArrayLike | None = None, integrator: str = "model",
                      substeps: int = 10) -> NDArray[np.float64]:
        """Advance the *true* plant by one sample.

        Parameters
        ----------
        x, u : array_like
            State and (held) input.
        theta : array_like, optional
            Parameters of the true plant; defaults to ``theta_true`` (then θ0).
        d : array_like, optional
            Additive disturbance added after the step.
        integrator : {"model", "rk4", "euler"}
            "model" takes the model's own step (the paper's setting: the Euler system (49)
            is the plant). "rk4"/"euler" integrate the continuous-time dynamics with
            ``substeps`` sub-steps over ``Ts``: the difference is model error W must cover.
        substeps : int
            Sub-steps for the integrators.

        Returns
        -------
        ndarray, shape (nx,)
            The next true state.

        Raises
        ------
        ValueError
            An unknown integrator, "rk4"/"euler" for a plant without continuous
            dynamics, or ``substeps < 1``.
        """
        x = as_vector(x, "x", self.nx)
        u = as_vector(u, "u", self.nu)
        if theta is None:
            theta = self.theta_true if self.theta_true is not None else self.theta_nominal
        th = as_vector(theta, "theta", self.ntheta)
        if integrator == "model":
            nxt = self._numeric_step(x, u, th)
        elif integrator in ("rk4", "euler"):
            if self.rhs is None or self.Ts is None:
                raise ValueError("integrator='rk4'/'euler' needs a plant built with "
                                 "from_continuous")
            if int(substeps) < 1:
                raise ValueError(f"substeps must be >= 1, got {substeps}")
            h = self.Ts / int(substeps)
            xi = x.copy()
            f = self.rhs
            for _ in range(int(substeps)):
                if integrator == "euler":
                    xi = xi + h * np.asarray(f(xi, u, th)).ravel()
                    continue
                k1 = np.asarray(f(xi, u, th)).ravel()
                k2 = np.asarray(f(xi + 0.5 * h * k1, u, th)).ravel()
                k3 = np.asarray(f(xi + 0.5 * h * k2, u, th)).ravel()
                k4 = np.asarray(f(xi + h * k3, u, th)).ravel()
                xi = xi + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            nxt = xi
        else:
            raise ValueError(f"integrator must be 'model', 'rk4' or 'euler', got {integrator!r}")
        if d is not None:
            nxt = nxt + as_vector(d, "d", self.nx)
        return nxt

    def jacobians(self, x: ArrayLike | None = None, u: ArrayLike | None = None,
                  theta: ArrayLike | None = None, time: Time = "discrete"
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Jacobians ``(A, B)`` of the model by AD at ``(x, u, θ)``.

        Defaults: the equilibrium ``(x_e, u_e)`` and ``θ0``. ``time="continuous"`` returns
        ``∂rhs/∂x, ∂rhs/∂u`` of the continuous-time dynamics (plants built with
        :meth:`from_continuous` only).

        Parameters
        ----------
        x, u, theta : array_like, optional
            The point; ``time`` picks the discrete or the continuous model.
        time : {"discrete", "continuous"}

        Returns
        -------
        (ndarray, ndarray)
            ``A`` (nx, nx) and ``B`` (nx, nu).

        Raises
        ------
        ValueError
            ``time="continuous"`` for a plant without continuous dynamics, or another
            ``time``.
        """
        x = self.x_e if x is None else as_vector(x, "x", self.nx)
        u = self.u_e if u is None else as_vector(u, "u", self.nu)
        th = self.theta_nominal if theta is None else as_vector(theta, "theta", self.ntheta)
        if time == "discrete":
            A, B = self._jac_d(x, u, th)  # type: ignore[attr-defined]
        elif time == "continuous":
            if self.rhs is None:
                raise ValueError("time='continuous' needs a plant built with from_continuous")
            A, B = self._jac_c(x, u, th)  # type: ignore[attr-defined]
        else:
            raise ValueError(f"time must be 'discrete' or 'continuous', got {time!r}")
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """A JSON-compatible description: numbers, names and the expression graphs of
        ``f0``, ``z`` and ``rhs`` (:mod:`lbnmpc.plant.graph`), data that loads without
        running code.

        The unit lists are written only when not empty, so a unitless plant's dictionary
        is the same as before units existed.

        Returns
        -------
        dict

        Raises
        ------
        ValueError
            When a function is not made of elementary operations (an MX function that
            does not expand to SX, a call of an external library).
        """
        return plant_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, trusted: bool = False,
                  field: str = "plant") -> Plant:
        """Inverse of :meth:`to_dict`, every field checked before it is used.

        Parameters
        ----------
        data : dict
            The plant's document.
        trusted : bool
            Deprecated, no effect: a CasADi serialized blob (design files of format 1–3)
            is refused either way, since deserializing one can run code.
        field : str
            Where the document sits (for the messages).

        Returns
        -------
        Plant

        Raises
        ------
        ValueError
            (:class:`~lbnmpc._fields.FieldError` or
            :class:`~lbnmpc.plant.graph.GraphError`) naming the field that is missing,
            of the wrong type or shape, or a CasADi serialized blob.

        Examples
        --------
        >>> from lbnmpc.plants import pendulum
        >>> p = pendulum()
        >>> q = Plant.from_dict(p.to_dict())
        >>> q.step([0.1, 0.0], [0.0]).tolist() == p.step([0.1, 0.0], [0.0]).tolist()
        True
        """
        plant = cls(**plant_fields(data, trusted=trusted, field=field))
        object.__setattr__(plant, "_from_data", True)
        return plant

    def __repr__(self) -> str:
        return (f"Plant({self.name!r}, nx={self.nx}, nu={self.nu}, ntheta={self.ntheta}, "
                f"Ts={self.Ts}, discretization={self.discretization!r})")


__all__ = ["Plant", "TrustedCodeWarning", "UntrustedCodeError"]
