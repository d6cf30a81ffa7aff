"""The offline stage end to end, and its frozen, serializable result :class:`Design`.

``design(plant, Q, R, N)`` runs, in order:

1. the Jacobian linearization at ``(x_e, u_e)`` (eq. 7);
2. the tube (ancillary) gain ``K_tube`` — by default a gentle LQR, separate from the
   terminal gain, because ``U ⊖ K C_k`` shrinks in proportion to ``|K|``;
3. the model-error bound ``W ⊇ z(x,u)(θ − θ0) ⊕ D`` over the region the loop visits;
4. the tube ``C_k = ⊕_{j<k} A_K^j W`` with ``A_K = A + B K_tube`` (exact zonotopes);
5. the tightened sets ``X ⊖ C_k`` and ``U ⊖ K_tube C_k`` (exact, eq. 14);
6. the terminal ingredients ``K``, ``P`` (eq. 8) and ``α`` (eq. 9) inside the stage-N
   tightened sets;
7. verification: invariance of Ω under κ_f, W against fresh samples.

The file format (``.lbn``) is gzip-compressed JSON: ``{"format": "lbnmpc-design",
"format_version": 1, "package_version": ..., "spec": ..., ...}``. Floats are written
with Python's shortest round-trip repr and CasADi functions with
``Function.serialize``, so ``load(save(d))`` reproduces every number bit for bit.
"""

from __future__ import annotations

import gzip
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._json import to_jsonable
from ._validate import as_matrix, as_weight
from .plant import Plant
from .terminal import TerminalSet, design_terminal, linearize, lqr_gain
from .tubes import (
    Box,
    HPolytope,
    Tightening,
    Zonotope,
    bound_disturbance,
    reachable_tube,
    set_from_dict,
    set_to_dict,
    tighten,
)

FORMAT = "lbnmpc-design"
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class Design:
    """Everything the offline stage computed; the online controller reads only this.

    Attributes
    ----------
    plant : Plant
    Q, R : ndarray
        Stage weights of the cost (10).
    N : int
        Prediction horizon.
    terminal : TerminalSet
        ``A, B`` (discrete Jacobians at the equilibrium), terminal gain ``K``, ``P``, ``α``.
    K_tube : ndarray, shape (nu, nx)
        Gain of the error dynamics ``A_K = A + B K_tube`` the tube is built with.
    W : Box
        Bound of the one-step model error.
    tube : tuple of Zonotope
        ``C_0 .. C_N``.
    tightening : Tightening
        ``X ⊖ C_k`` and ``U ⊖ K_tube C_k`` for ``k = 0..N``.
    diagnostics : dict
        JSON-compatible reports (W bound, terminal level, invariance, timings).
    spec : dict
        The settings the design was made with (e.g. the TOML spec), for traceability.
    package_version : str
    """

    plant: Plant
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    N: int
    terminal: TerminalSet
    K_tube: NDArray[np.float64]
    W: Box
    tube: tuple[Zonotope, ...]
    tightening: Tightening
    diagnostics: dict[str, Any] = field(default_factory=dict)
    spec: dict[str, Any] = field(default_factory=dict)
    package_version: str = ""

    # Convenience views used by the controller.
    @property
    def A(self) -> NDArray[np.float64]:
        """Discrete-time Jacobian ∂f/∂x at the equilibrium."""
        return self.terminal.A

    @property
    def B(self) -> NDArray[np.float64]:
        """Discrete-time Jacobian ∂f/∂u at the equilibrium."""
        return self.terminal.B

    @property
    def K(self) -> NDArray[np.float64]:
        """Terminal gain, ``κ_f(x) = u_e + K (x − x_e)``."""
        return self.terminal.K

    @property
    def P(self) -> NDArray[np.float64]:
        """Terminal weight (eq. 8)."""
        return self.terminal.P

    @property
    def alpha(self) -> float:
        """Terminal level (eq. 9)."""
        return float(self.terminal.alpha)

    @property
    def W_region(self) -> tuple[Box, Box] | None:
        """The state and input boxes W was bounded over (None for a given W)."""
        w = self.diagnostics.get("W", {})
        if "region_x" not in w:
            return None

        def box(r) -> Box:
            return r if isinstance(r, Box) else set_from_dict(r)

        return box(w["region_x"]), box(w["region_u"])

    @property
    def X_tight(self) -> tuple[HPolytope, ...]:
        """``X ⊖ C_k``, k = 0..N."""
        return self.tightening.X

    @property
    def U_tight(self) -> tuple[HPolytope, ...]:
        """``U ⊖ K_tube C_k``, k = 0..N."""
        return self.tightening.U

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """The JSON document written by :meth:`save`."""
        tg = self.tightening
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "package_version": self.package_version,
            "spec": self.spec,
            "plant": self.plant.to_dict(),
            "Q": self.Q.tolist(), "R": self.R.tolist(), "N": self.N,
            "terminal": self.terminal.to_dict(),
            "K_tube": self.K_tube.tolist(),
            "W": set_to_dict(self.W),
            "tube": [set_to_dict(Z) for Z in self.tube],
            "tightening": {
                "X": [set_to_dict(S) for S in tg.X],
                "U": [set_to_dict(S) for S in tg.U],
                "offsets_x": np.asarray(tg.offsets_x).tolist(),
                "offsets_u": np.asarray(tg.offsets_u).tolist(),
                "margins": np.asarray(tg.margins).tolist(),
                "K": np.asarray(tg.K).tolist(),
            },
            "diagnostics": to_jsonable(self.diagnostics),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Design:
        """Inverse of :meth:`to_dict`; checks the format tag and version."""
        if data.get("format") != FORMAT:
            raise ValueError(f"not an lbnmpc design file (format tag {data.get('format')!r})")
        if int(data.get("format_version", -1)) != FORMAT_VERSION:
            raise ValueError(f"design file format version {data.get('format_version')} is "
                             f"not supported (this lbnmpc reads version {FORMAT_VERSION})")
        missing = [k for k in ("plant", "Q", "R", "N", "terminal", "K_tube", "W", "tube",
                               "tightening") if k not in data]
        if missing:
            raise ValueError(f"design file is missing the entries {missing}")
        plant = Plant.from_dict(data["plant"])
        t = data["tightening"]
        tightening = Tightening(
            X=tuple(set_from_dict(d) for d in t["X"]),
            U=tuple(set_from_dict(d) for d in t["U"]),
            offsets_x=np.asarray(t["offsets_x"], float),
            offsets_u=np.asarray(t["offsets_u"], float),
            margins=np.asarray(t["margins"], float), K=np.asarray(t["K"], float))
        return cls(
            plant=plant, Q=np.asarray(data["Q"], float), R=np.asarray(data["R"], float),
            N=int(data["N"]), terminal=TerminalSet.from_dict(data["terminal"]),
            K_tube=np.asarray(data["K_tube"], float),
            W=set_from_dict(data["W"]),
            tube=tuple(set_from_dict(d) for d in data["tube"]), tightening=tightening,
            diagnostics=data.get("diagnostics", {}), spec=data.get("spec", {}),
            package_version=data.get("package_version", ""))

    def save(self, path: str | Path) -> Path:
        """Write the design to ``path`` (gzip JSON, conventionally ``.lbn``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with gzip.open(path, "wt", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Design:
        """Read a design written by :meth:`save`."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"design file {path} does not exist")
        try:
            with gzip.open(path, "rt", encoding="utf-8") as fh:
                data = json.load(fh)
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path} is not a readable lbnmpc design file: {exc}") from exc
        return cls.from_dict(data)

    def summary(self) -> str:
        """A short human-readable summary (markdown)."""
        tg = self.tightening
        lines = [
            f"# Design: {self.plant.name}",
            "",
            f"* N = {self.N}, Ts = {self.plant.Ts}, Q = diag{np.diag(self.Q).tolist()}, "
            f"R = diag{np.diag(self.R).tolist()}",
            f"* terminal: α = {self.alpha:.6g}, eigenvalues of P = "
            f"{np.round(np.linalg.eigvalsh(self.P), 4).tolist()}",
            f"* terminal gain K = {np.round(self.K, 4).tolist()}",
            f"* tube gain K_tube = {np.round(self.K_tube, 4).tolist()}",
            f"* W half-widths = {np.round(self.W.radius, 6).tolist()} "
            f"(center {np.round(self.W.center, 6).tolist()})",
            f"* tightening offsets at stage N (state rows) = "
            f"{np.round(np.asarray(tg.offsets_x)[-1], 6).tolist()}",
            f"* tightening offsets at stage N (input rows) = "
            f"{np.round(np.asarray(tg.offsets_u)[-1], 6).tolist()}",
        ]
        for key, val in self.diagnostics.get("checks", {}).items():
            lines.append(f"* check {key}: {val}")
        return "\n".join(lines)


def _intersect(S: Box | HPolytope, region: Box | None) -> Box | HPolytope:
    """``S ∩ region`` (exact); boxes stay boxes."""
    if region is None:
        return S
    if isinstance(S, Box):
        lb, ub = np.maximum(S.lb, region.lb), np.minimum(S.ub, region.ub)
        if np.any(lb > ub):
            raise ValueError("the W region does not intersect the constraint set")
        return Box(lb, ub)
    R = region.to_hpolytope()
    return HPolytope(np.vstack([S.H, R.H]), np.concatenate([S.h, R.h]))


def design(plant: Plant, Q: ArrayLike, R: ArrayLike, N: int, *, tau: float | None = None,
           tube_gain: str | ArrayLike = "lqr", Q_tube: ArrayLike | None = None,
           R_tube: ArrayLike | None = None, W: Box | None = None,
           W_region_x: Box | tuple | None = None, W_region_u: Box | tuple | None = None,
           W_margin: float = 0.05, W_method: str = "auto", W_samples: int = 20000,
           terminal_method: str = "lqr", level_options: dict[str, Any] | None = None,
           verify: bool = True, verify_samples: int = 20000, seed: int = 0,
           spec: dict[str, Any] | None = None, progress: bool = False) -> Design:
    """Run the whole offline stage and return a :class:`Design`.

    Parameters
    ----------
    plant : Plant
        Needs ``X``, ``U`` and ``theta_box`` (or an explicit ``W``).
    Q, R : array_like
        Stage weights (scalars and vectors become diagonals).
    N : int
        Horizon, >= 1.
    tau : float, optional
        τ of eq. (8), > 0. Default ``0.01 λ_min(Q)`` (or 1e-6 for a singular Q): the
        decrease condition (ii) needs the slack τ|x|² to dominate the cubic remainder of
        the dynamics, so a τ near 0 (the paper's) shrinks α by orders of magnitude (on
        the manipulator: α = 8e-5 at τ = 1e-6 versus 269 at τ = 30, where the input
        constraint binds instead).
    tube_gain : {"lqr", "terminal", "zero"} or array_like
        ``K_tube``: "lqr" = dlqr with ``Q_tube``, ``R_tube`` (default ``I`` and
        ``10 I``: a gentle gain, so ``K_tube C_k`` stays small); "terminal" = the
        terminal gain (the paper's single K); "zero" = open-loop tube (valid only for a
        Schur-stable A); or a matrix.
    W : Box, optional
        Use this model-error bound instead of computing it.
    W_region_x, W_region_u : Box or (lower, upper), optional
        The region W is bounded over (default ``plant.X``, ``plant.U``). This is the main
        knob: the model error grows with the velocities the loop visits. The region is
        intersected with X (U) before tightening, so the controller keeps the true state
        inside the region where W is valid.
    W_margin, W_method, W_samples
        Passed to :func:`~lbnmpc.tubes.bound_disturbance`.
    terminal_method : {"lqr", "lmi"}
        LQR + Lyapunov (the paper) or the LMI design of K and P.
    level_options : dict, optional
        Passed to :func:`~lbnmpc.terminal.terminal_level` (samples, starts, ...).
    verify : bool
        Run the invariance check and the W validation and store them.
    verify_samples : int
        Samples for both checks.
    seed : int
        Seed of every random step (reproducible designs).
    spec : dict, optional
        The user's settings, stored verbatim in the design.
    progress : bool
        Print one line per stage with its time.
    """
    from . import __version__

    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be a lbnmpc.Plant, got {type(plant).__name__}")
    if not isinstance(N, int | np.integer) or N < 1:
        raise ValueError(f"N must be an integer >= 1, got {N!r}")
    if plant.X is None or plant.U is None:
        raise ValueError("the plant needs state and input sets X and U for a design; build "
                         "it with X=..., U=...")
    nx, nu = plant.nx, plant.nu
    Qm = as_weight(Q, "Q", nx, definite=False)
    Rm = as_weight(R, "R", nu, definite=True)
    if tau is None:
        lam = float(np.linalg.eigvalsh(Qm).min())
        tau = 0.01 * lam if lam > 0 else 1e-6
    times: dict[str, float] = {}
    t_all = time.perf_counter()

    def stage(name: str, t0: float) -> None:
        times[name] = time.perf_counter() - t0
        if progress:
            print(f"[design] {name:<22s} {times[name]:7.3f} s", flush=True)

    t0 = time.perf_counter()
    A, B = linearize(plant)
    if isinstance(tube_gain, str):
        if tube_gain == "lqr":
            Kt = lqr_gain(A, B, np.eye(nx) if Q_tube is None else Q_tube,
                          10.0 * np.eye(nu) if R_tube is None else R_tube)
        elif tube_gain == "terminal":
            Kt = lqr_gain(A, B, Qm, Rm)
        elif tube_gain == "zero":
            Kt = np.zeros((nu, nx))
            rho = float(np.max(np.abs(np.linalg.eigvals(A))))
            if rho >= 1:
                raise ValueError(f"tube_gain='zero' needs a Schur-stable A (spectral radius "
                                 f"{rho:.4g} >= 1); use 'lqr'")
        else:
            raise ValueError(f"tube_gain must be 'lqr', 'terminal', 'zero' or a matrix, got "
                             f"{tube_gain!r}")
    else:
        Kt = as_matrix(tube_gain, "tube_gain", (nu, nx))
    stage("linearize + tube gain", t0)

    t0 = time.perf_counter()
    w_diag: dict[str, Any] = {}
    if W is None:
        if plant.theta_box is None and plant.ntheta:
            raise ValueError("the plant has no theta_box: give one (where the true θ may lie) "
                             "or pass W explicitly")
        # bound_disturbance normalizes the regions (pairs, polytopes' interval hulls).
        wb = bound_disturbance(plant, X=W_region_x, U=W_region_u, margin=W_margin,
                               method=W_method,
                               n_samples=W_samples, seed=seed)
        Wset = wb.W
        w_diag = {"method": wb.method, "margin": wb.margin, "certified": bool(wb.certified),
                  "raw_lb": wb.raw_bound.lb, "raw_ub": wb.raw_bound.ub,
                  "sampled_max": wb.sampled_max, "n_samples": wb.n_samples,
                  "n_starts": wb.n_starts, "region_x": wb.X, "region_u": wb.U}
    else:
        if not isinstance(W, Box):
            raise TypeError("W must be a Box")
        Wset, wb = W, None
        w_diag = {"method": "given"}
    stage("disturbance bound W", t0)

    t0 = time.perf_counter()
    A_K = A + B @ Kt
    tube = tuple(reachable_tube(A_K, Wset, N))
    # W holds only on the region it was bounded over; making that region part of the
    # constraints lets the tube keep the true state there, so the guarantee's premise is
    # enforced rather than assumed.
    X_con = _intersect(plant.X, w_diag.get("region_x"))
    U_con = _intersect(plant.U, w_diag.get("region_u"))
    tg = tighten(X_con, U_con, Kt, tube, state_names=plant.state_names,
                 input_names=plant.input_names)
    stage("tube + tightening", t0)

    t0 = time.perf_counter()
    # The paper's single K: reuse the gain already computed for the tube.
    K_term = Kt if (isinstance(tube_gain, str) and tube_gain == "terminal"
                    and terminal_method == "lqr") else None
    term = design_terminal(plant, Qm, Rm, X=tg.X[N], U=tg.U[N], K=K_term, tau=tau,
                           method=terminal_method, **(level_options or {"seed": seed}))
    stage("terminal K, P, alpha", t0)

    checks: dict[str, Any] = {}
    if verify:
        t0 = time.perf_counter()
        inv = term.verify_invariance(plant, n_samples=verify_samples, seed=seed,
                                     U=tg.U[N])
        checks["terminal_invariance"] = bool(inv.passed)
        checks["terminal_worst_margin"] = float(inv.worst_margin)
        if wb is not None:
            val = wb.validate(plant, n=verify_samples, seed=seed + 1)
            checks["W_covers_samples"] = bool(val.all_inside)
            checks["W_worst_excess"] = float(val.worst_excess)
        # tighten() already raises on an empty stage; record the room left as evidence.
        margins = np.asarray(tg.margins)
        checks["tightened_nonempty"] = bool(np.all(margins >= 0))
        checks["tightened_min_margin_state_input"] = margins.min(axis=0).tolist()
        stage("verification", t0)
    times["total"] = time.perf_counter() - t_all
    diagnostics = {"W": w_diag, "checks": checks, "seconds": times,
                   "level": None if term.level is None else term.level.to_dict()}
    return Design(plant=plant, Q=Qm, R=Rm, N=int(N), terminal=term, K_tube=np.asarray(Kt),
                  W=Wset, tube=tube, tightening=tg, diagnostics=diagnostics,
                  spec=dict(spec or {}), package_version=__version__)
