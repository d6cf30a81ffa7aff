"""The offline stage end to end, and its frozen, serializable result :class:`Design`.

``design(plant, Q, R, N)`` runs, in order:

1. the Jacobian linearization at ``(x_e, u_e)`` (eq. 7);
2. the tube (ancillary) gain ``K_tube`` — by default a gentle LQR, separate from the
   terminal gain ``K_terminal``, because ``U ⊖ K_tube C_k`` shrinks in proportion to
   ``|K_tube|`` (both gains in the sign convention ``u = u_e + K (x − x_e)``, see
   :mod:`lbnmpc.terminal`);
3. the model-error bound ``W ⊇ z(x,u)(θ − θ0) ⊕ D`` over the region the loop visits;
4. the bound ``remainder`` of the linearization remainder of the error dynamics (a fixed point, see
   :mod:`lbnmpc.tubes.remainder`) and the sound tube ``T_{k+1} = T_k ⊕ E_k`` with the
   gaps ``E_0 = W``, ``E_{j+1} = A_K E_j ⊕ remainder``, ``A_K = A + B K_tube`` (exact zonotopes;
   with the remainder off it is the paper's ``C_k = ⊕_{j<k} A_K^j W``);
5. the tightened sets ``X ⊖ T_k`` and ``U ⊖ K_tube T_k`` (exact, eq. 14);
6. the terminal ingredients ``K_terminal``, ``P`` (eq. 8) and ``α`` (eq. 9) inside the
   stage-N tightened sets ``X ⊖ C_N``, ``U ⊖ K_tube C_N``;
7. verification, every check labelled ``exact``, ``certified`` or ``sampled (n points)``:
   invariance of Ω under κ_f, W and ``W ⊕ remainder`` against fresh samples, the robust terminal
   conditions Lemma 1 needs (:mod:`lbnmpc.terminal.robust`).

The file format (``.lbn``, :mod:`lbnmpc.design_file`) is gzip-compressed JSON that is
data only: floats in Python's shortest round-trip repr, the plant's functions as
expression graphs, so ``load(save(d))`` reproduces every number bit for bit and loading
never runs code from the file; ``Design.load(..., check=True)`` (the default) recomputes
every derived quantity (:mod:`lbnmpc.integrity`).
"""

from __future__ import annotations

import errno
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._atomic import write_bytes
from ._json import to_jsonable
from ._validate import as_matrix, as_weight
from .design_file import FORMAT, FORMAT_VERSION, MAX_HORIZON, encode, parse_document, read_document

# Re-exported: their home was this module before lbnmpc.design_file.
from .design_file import READABLE_VERSIONS as READABLE_VERSIONS
from .design_file import DesignFileError as DesignFileError
from .feasibility import FeasibilityReport, feasibility_report
from .plant import Plant
from .scaling import default_tube_weights
from .sets import (
    Box,
    HPolytope,
    Zonotope,
    as_set,
    intersect_box,
    set_from_doc,
    set_to_dict,
)
from .terminal import (
    TerminalSet,
    constraint_level,
    design_terminal,
    linearize,
    lqr_gain,
    robust_terminal,
    robust_terminal_polytope,
)
from .terminal.level import OutsideConstraintError, check_decrease
from .terminal.options import default_tau
from .tubes import (
    EmptyTighteningError,
    RemainderDivergenceError,
    Tightening,
    bound_disturbance,
    error_tube,
    sample_error_dynamics,
    sample_remainder,
    tighten,
)
from .tubes.tightening import KNOBS, row_text

#: The choices of ``design(terminal_set=...)``.
TERMINAL_SETS = ("auto", "ellipsoid", "polytope")
#: Largest state dimension for which ``terminal_set="auto"`` tries the polytope (its LPs
#: grow with nx: the quadrotor, nx = 12, spends the 5 s budget and finds none).
AUTO_POLYTOPE_MAX_NX = 8


@dataclass(frozen=True, eq=False)
class Design:
    """Everything the offline stage computed; the online controller reads only this.

    Attributes
    ----------
    plant : Plant
    Q, R : ndarray
        Stage weights of the cost (10) (``R`` is the input weight; the remainder bound is
        :attr:`remainder`).
    N : int
        Prediction horizon.
    terminal : TerminalSet
        ``A, B`` (discrete Jacobians at the equilibrium), the terminal gain
        (``terminal.K``, also :attr:`K_terminal`), ``P``, ``α``.
    K_tube : ndarray, shape (nu, nx)
        Gain of the error dynamics ``A_K = A + B K_tube`` the tube is built with.
    W : Box
        Bound of the one-step model error (the premise about the true plant).
    tube : tuple of Zonotope
        ``T_0 .. T_N``, the tightening sets (the paper's ``C_k`` without the remainder).
    tightening : Tightening
        ``X ⊖ T_k`` and ``U ⊖ K_tube T_k`` for ``k = 0..N``.
    diagnostics : dict
        JSON-compatible reports (W bound, terminal level, invariance, timings).
    spec : dict
        The settings the design was made with (e.g. the TOML spec), for traceability.
    package_version : str
    remainder : Box or None
        Bound of the linearization remainder of the error dynamics (None: switched
        off).
    gaps : tuple of Zonotope
        ``E_0 .. E_{N−1}``: where Lemma 1's candidate may deviate from the shifted plan.
    terminal_polytope : HPolytope or None
        The terminal constraint when it is the robust invariant polytope of
        :func:`~lbnmpc.terminal.robust_terminal_polytope` (``design(terminal_set=...)``);
        None: the ellipsoid ``Ω = {V_f <= α}`` is the terminal constraint.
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
    remainder: Box | None = None
    gaps: tuple[Zonotope, ...] = ()
    terminal_polytope: HPolytope | None = None

    @property
    def W_total(self) -> Box:
        """``W ⊕ remainder``: the bound of the one-step error of the error dynamics."""
        if self.remainder is None:
            return self.W
        return Box(self.W.lb + self.remainder.lb, self.W.ub + self.remainder.ub)

    @classmethod
    def without_tube(cls, plant: Plant, Q: ArrayLike, R: ArrayLike, N: int,
                     P: ArrayLike, K_terminal: ArrayLike, alpha: float = 1.0) -> Design:
        """A design with no model error: tube ``{0}``, ``K_tube = 0``, the plant's X and
        U at every stage, and the given terminal ingredients (not verified).

        For a nominal NMPC (a peer's problem in a benchmark, a test) run by
        :class:`~lbnmpc.mpc.LBNMPC`, which accepts only a Design. Nothing of the tube
        MPC's guarantee carries over: W is ``{0}`` by assumption.

        Parameters
        ----------
        plant : Plant
            Needs X and U.
        Q, R : array_like
            Stage weights.
        N : int
            Horizon.
        P : array_like
            Terminal weight.
        K_terminal : array_like, shape (nu, nx)
            Terminal gain (sign convention of :mod:`lbnmpc.terminal`).
        alpha : float
            Level of Ω.

        Returns
        -------
        Design
        """
        if plant.X is None or plant.U is None:
            raise ValueError("Design.without_tube needs a plant with X and U")
        nx, nu = plant.nx, plant.nu
        Qm = as_weight(Q, "Q", nx, definite=False)
        Rm = as_weight(R, "R", nu, definite=True)
        Kf = as_matrix(K_terminal, "K_terminal", (nu, nx))
        A, B = linearize(plant)
        term = TerminalSet(A=A, B=B, K=Kf, P=as_matrix(P, "P", (nx, nx)), alpha=alpha,
                           x_e=plant.x_e, u_e=plant.u_e, Q=Qm, R=Rm, time="discrete",
                           tau=0.0, kappa=None, level=None,
                           settings={"method": "given (Design.without_tube)"})
        zero = Zonotope.point(np.zeros(nx))
        tube = (zero,) * (int(N) + 1)
        Kt = np.zeros((nu, nx))
        tg = tighten(plant.X, plant.U, Kt, tube, state_names=plant.state_names,
                     input_names=plant.input_names)
        return cls(plant=plant, Q=Qm, R=Rm, N=int(N), terminal=term, K_tube=Kt,
                   W=Box(np.zeros(nx), np.zeros(nx)), tube=tube, tightening=tg,
                   diagnostics={"W": {"method": "zero (Design.without_tube)"}},
                   gaps=(zero,) * int(N))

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
    def K_terminal(self) -> NDArray[np.float64]:
        """Terminal gain, ``κ_f(x) = u_e + K_terminal (x − x_e)`` (not :attr:`K_tube`)."""
        return self.terminal.K

    @property
    def K(self) -> NDArray[np.float64]:
        """Deprecated alias of :attr:`K_terminal` (kept for one release)."""
        warnings.warn("Design.K is deprecated: use Design.K_terminal (the terminal gain; "
                      "the tube gain is Design.K_tube)", DeprecationWarning, stacklevel=2)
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
        if not isinstance(w, dict) or "region_x" not in w:
            return None

        # The diagnostics come from a file like everything else: read them as data
        # (a ValueError naming the field, never a KeyError).
        def box(key: str, dim: int) -> Box:
            r = w.get(key)
            return r if isinstance(r, Box) else set_from_doc(r, f"diagnostics.W.{key}",
                                                             dim, ("box",))

        return box("region_x", self.plant.nx), box("region_u", self.plant.nu)

    @property
    def feasibility(self) -> FeasibilityReport | None:
        """Where the room goes, per bound (:mod:`lbnmpc.feasibility`); None for files
        written before the report existed."""
        data = self.diagnostics.get("feasibility")
        return None if data is None else FeasibilityReport.from_dict(data)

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
                "K_tube": np.asarray(tg.K_tube).tolist(),
            },
            "diagnostics": to_jsonable(self.diagnostics),
            "remainder": None if self.remainder is None else set_to_dict(self.remainder),
            "gaps": [set_to_dict(Z) for Z in self.gaps],
            "terminal_polytope": (None if self.terminal_polytope is None
                                  else set_to_dict(self.terminal_polytope)),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, trusted: bool = False) -> Design:
        """Inverse of :meth:`to_dict`: every field checked
        (:func:`lbnmpc.design_file.parse_document`), nothing executed.

        Parameters
        ----------
        data : dict
            The document.
        trusted : bool
            Accept the CasADi serialized blobs of format 1–3 files (they can run code).

        Returns
        -------
        Design

        Raises
        ------
        ValueError
            Naming the field that is missing, of the wrong type, shape or range.
        """
        return cls(**parse_document(data, trusted=trusted))

    def save(self, path: str | Path) -> Path:
        """Write the design to ``path`` (gzip JSON, conventionally ``.lbn``), atomically.

        Parameters
        ----------
        path : str or Path
            The file; its folder is created if missing. The document is written to a
            temporary file in that folder and moved onto ``path`` with :func:`os.replace`,
            so ``path`` is either the old file or the complete new one, never a part.

        Returns
        -------
        Path
            ``path``.

        Raises
        ------
        IsADirectoryError
            When ``path`` is an existing folder.
        OSError
            When the folder cannot be created or written.
        ValueError
            When the plant's functions are not made of elementary operations (they could
            not be stored as data).

        Examples
        --------
        >>> import numpy as np, tempfile, pathlib
        >>> from lbnmpc.plants import pendulum
        >>> d = design(pendulum(), Q=np.eye(2), R=0.1, N=5, verify=False)
        >>> path = d.save(pathlib.Path(tempfile.mkdtemp()) / "pendulum.lbn")
        >>> Design.load(path).alpha == d.alpha
        True
        """
        path = Path(path)
        if path.is_dir():
            raise IsADirectoryError(errno.EISDIR, "is a folder; give a file name such as "
                                    "design.lbn", str(path))
        data = encode(self.to_dict())
        path.parent.mkdir(parents=True, exist_ok=True)
        return write_bytes(path, data)

    @classmethod
    def load(cls, path: str | Path, *, trusted: bool = False, check: bool = True) -> Design:
        """Read a design written by :meth:`save`; nothing in the file is executed.

        Parameters
        ----------
        path : str or Path
            A ``.lbn`` file.
        trusted : bool
            Also read files of format 1–3, whose plant is stored as CasADi serialized
            functions: deserializing those can run code (a ``jit``/``compiler`` option
            hands a command to the shell; ``external`` loads a library). Only for a file
            whose author you trust; a :class:`~lbnmpc.plant.model.TrustedCodeWarning`
            says it happened. Save the design again to get a data-only file.
        check : bool
            Recompute every derived quantity from the primary data
            (:func:`lbnmpc.integrity.recompute`: linearization, gaps, tube, tightening,
            condition (i)) and refuse a file where one differs beyond rounding.

        Returns
        -------
        Design

        Raises
        ------
        FileNotFoundError
            When ``path`` does not exist.
        DesignFileError
            When it is a folder, not gzip, truncated, not JSON, not a design of a
            readable format version, has a field of the wrong type or shape, holds
            code where data belongs (without ``trusted``), or (``check``) does not
            recompute. The message names the file and the field.
        """
        from .integrity import recompute

        path = Path(path)
        data = read_document(path)
        try:
            d = cls.from_dict(data, trusted=trusted)
        except (ValueError, TypeError, KeyError, IndexError, OverflowError,
                RuntimeError) as exc:  # RuntimeError: CasADi refused a built object
            raise DesignFileError(f"{path}: {' '.join(str(exc).split())}") from None
        if check:
            report = recompute(d)
            if not report.holds:
                raise DesignFileError(
                    f"{path}: derived data does not match its recomputation from the "
                    f"primary data (edited or damaged): {report.first_failure()}")
        return d

    def _repr_html_(self) -> str:
        """Jupyter's rich display: key numbers, the labelled checks and a figure of X, the
        tightened sets and Ω (see :func:`lbnmpc.display.design_html`); ``repr`` is
        unchanged."""
        from .display import design_html

        return design_html(self)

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
            f"* terminal gain K_terminal = {np.round(self.K_terminal, 4).tolist()}",
            f"* tube gain K_tube = {np.round(self.K_tube, 4).tolist()}",
            f"* W (model error) half-widths = {np.round(self.W.radius, 6).tolist()} "
            f"(center {np.round(self.W.center, 6).tolist()})",
        ]
        rem = self.diagnostics.get("remainder", {})
        if self.remainder is not None:
            lines.append(
                f"* remainder half-widths = {np.round(self.remainder.radius, 6).tolist()} "
                f"({rem.get('label', '?')}; {rem.get('iterations', '?')} fixed-point "
                f"iterations; share of W ⊕ remainder "
                f"{np.round(rem.get('share', []), 3).tolist()})")
        else:
            lines.append("* remainder: switched off — the tube is the paper's ⊕ A_K^j W, "
                         "sound only for a linear model")
        lines += [
            f"* tightening offsets at stage N (state rows) = "
            f"{np.round(np.asarray(tg.offsets_x)[-1], 6).tolist()}",
            f"* tightening offsets at stage N (input rows) = "
            f"{np.round(np.asarray(tg.offsets_u)[-1], 6).tolist()}",
        ]
        for key, val in self.diagnostics.get("checks", {}).items():
            if isinstance(val, dict):
                verdict = "holds" if val.get("holds") else "FAILS"
                value = val.get("margin")
                vtxt = "" if value is None else f", margin {value:.4g} (>= 0 holds)"
                lines.append(f"* check {key}: {verdict} — {val.get('label', '?')}{vtxt}")
            else:  # files written before checks carried labels
                lines.append(f"* check {key}: {val} (unlabelled)")
        lines.append("* tracking terminal set (Ω translated to x_r(k)): heuristic — not "
                     "covered by the proof; `lbnmpc.terminal.reference_decrease` checks (ii) "
                     "along a reference (sampled)")
        return "\n".join(lines)


def design(plant: Plant, Q: ArrayLike, R: ArrayLike, N: int, *, tau: float | None = None,
           tube_gain: str | ArrayLike = "lqr", Q_tube: ArrayLike | None = None,
           R_tube: ArrayLike | None = None, W: Box | None = None,
           W_region_x: Box | tuple | None = None, W_region_u: Box | tuple | None = None,
           W_margin: float = 0.05, W_method: str = "auto", W_samples: int = 20000,
           remainder: bool = True, remainder_method: str | None = None,
           remainder_options: dict[str, Any] | None = None,
           terminal_method: str = "lqr", level_options: dict[str, Any] | None = None,
           robust_alpha: bool = True, terminal_set: str = "auto",
           verify: bool = True, verify_samples: int = 20000, certify: bool = False,
           seed: int = 0, spec: dict[str, Any] | None = None,
           progress: bool = False, discretization: str | None = None,
           discretization_options: dict[str, Any] | None = None) -> Design:
    """Run the whole offline stage and return a :class:`Design`.

    Parameters
    ----------
    plant : Plant
        Needs ``X``, ``U`` and ``theta_box`` (or an explicit ``W``).
    Q, R : array_like
        Stage weights (scalars and vectors become diagonals).
    N : int
        Horizon, ``1 <= N <= MAX_HORIZON`` (1000); a bool is refused.
    tau : float, optional
        τ of eq. (8), > 0. Default :func:`~lbnmpc.terminal.default_tau` ``(Q)`` =
        ``0.01 λ_min(Q)`` (or 1e-6 for a singular Q), as in every terminal function: the
        decrease condition (ii) needs the slack τ|x|² to dominate the cubic remainder of
        the dynamics, so a τ near 0 (the paper's) shrinks α by orders of magnitude (on
        the manipulator: α = 8e-5 at τ = 1e-6 versus 269 at τ = 30, where the input
        constraint binds instead).
    tube_gain : {"lqr", "terminal", "zero"} or array_like
        ``K_tube``: "lqr" = dlqr with ``Q_tube``, ``R_tube``; "terminal" = the terminal
        gain (the paper's single K); "zero" = open-loop tube (valid only for a
        Schur-stable A); or a matrix.
    Q_tube, R_tube : array_like, optional
        Weights of the "lqr" tube gain. Default (both omitted): unit-free, from the
        constraint sets (:func:`lbnmpc.scaling.default_tube_weights`): Bryson's rule
        ``Q_B = diag(1/ρ_x²)``, ``R_B = diag(1/ρ_u²)`` with ``ρ`` the room between
        ``x_e``/``u_e`` and the nearer bound of X/U (W's region), and ``R_tube = r R_B``
        with r on a log grid balancing the state and the input tightening (the largest
        share of room any row loses to the linear tube at stage N, minimized; reported
        in ``diagnostics["tube_weights"]``). Only one given: the other is Bryson's.
        (Before: ``I`` and ``10 I``, unit-dependent; on the manipulator the new default
        gives α = 226.8 instead of 150.3, and the row that loses most room to the stage-N
        tube (q2_dot) loses 35 % instead of 57 %.)
    W : Box, optional
        Use this model-error bound instead of computing it.
    W_region_x, W_region_u : Box or (lower, upper), optional
        The region W is bounded over (default ``plant.X``, ``plant.U``). This is the main
        knob: the model error grows with the velocities the loop visits. The region is
        intersected with X (U) before tightening, so the controller keeps the true state
        inside the region where W is valid.
    W_margin, W_method, W_samples
        Passed to :func:`~lbnmpc.tubes.bound_disturbance`.
    remainder : bool
        Bound the linearization remainder of the error dynamics and build the sound
        tube (default). False gives the paper's ``⊕ A_K^j W``, sound only for a model
        linear in ``(x, u)``: for comparison and tests, not for a nonlinear plant.
    remainder_method : {"optimize", "sample", "interval"}, optional
        How the remainder is bounded; default "interval" (certified) when
        ``W_method="interval"``, else "optimize". ``W_margin`` is its safety margin too.
    remainder_options : dict, optional
        Passed to :func:`~lbnmpc.tubes.error_tube` (rtol, max_iter, n_samples, ...).
    terminal_method : {"lqr", "lmi"}
        LQR + Lyapunov (the paper) or the LMI design of K and P.
    level_options : dict, optional
        Passed to :func:`~lbnmpc.terminal.terminal_level` (samples, starts, ...).
    robust_alpha : bool
        When the robust terminal conditions of Lemma 1
        (:func:`~lbnmpc.terminal.robust_terminal`) fail only because (ii) is unknown on
        the level ``(sqrt α + ε)²``, shrink α to ``(sqrt α − ε)²`` if that makes them
        hold (reported in the ``robust_terminal`` check). They are always checked and
        reported.
    terminal_set : {"auto", "ellipsoid", "polytope"}
        The terminal constraint. ``"ellipsoid"``: the paper's ``Ω = {V_f <= α}``, its
        robust terminal step checked by the contraction bound. ``"polytope"``: the
        maximal robust positively invariant polytope of Lemma 1's terminal step
        (:func:`~lbnmpc.terminal.robust_terminal_polytope`: certified by construction,
        the decrease (ii) sampled on it), the ellipsoid kept when no such polytope
        exists. ``"auto"`` (default): the ellipsoid when its robust terminal check
        holds, else the polytope when one exists (tried up to nx = 8,
        ``AUTO_POLYTOPE_MAX_NX``); the ``robust_terminal`` check says which set was
        chosen and why.
    verify : bool
        Run the invariance check and the W validation and store them.
    verify_samples : int
        Samples for the sampled checks.
    certify : bool
        Also certify the decrease condition (ii) on Ω (and on the robust level β) by
        branch and bound on interval arithmetic (:func:`~lbnmpc.terminal.certify_decrease`).
    seed : int
        Seed of every random step (reproducible designs).
    spec : dict, optional
        The user's settings, stored verbatim in the design.
    progress : bool
        Print one line per stage with its time.
    discretization : {"rk4", "euler"}, optional
        Also cover the error of the model's discretization against this integration of
        the continuous dynamics (``simulate``'s ``integrator``): it is bounded over the W
        region (:func:`lbnmpc.tubes.bound_discretization`, sampled/optimized,
        ``W_margin`` on top) and added to the plant's D, so W covers it. The design's
        plant carries the enlarged D. Default: the model is the plant (the paper's
        setting).
    discretization_options : dict, optional
        Passed to :func:`~lbnmpc.tubes.bound_discretization` (substeps,
        n_samples, n_starts).
    """
    from ._version import __version__

    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be a lbnmpc.Plant, got {type(plant).__name__}")
    if isinstance(N, bool) or not isinstance(N, int | np.integer):
        raise ValueError(f"N must be an integer (the horizon; a bool is not one), got {N!r}")
    if not 1 <= N <= MAX_HORIZON:
        raise ValueError(f"N must be between 1 and {MAX_HORIZON} (the horizon; the tube and "
                         f"the NLP grow with it), got {N}")
    if plant.X is None or plant.U is None:
        raise ValueError("the plant needs state and input sets X and U for a design; build "
                         "it with X=..., U=...")
    nx, nu = plant.nx, plant.nu
    if isinstance(tube_gain, str) and tube_gain not in ("lqr", "terminal", "zero"):
        raise ValueError(f"tube_gain must be 'lqr', 'terminal', 'zero' or a matrix, got "
                         f"{tube_gain!r}")
    Qm = as_weight(Q, "Q", nx, definite=False)
    Rm = as_weight(R, "R", nu, definite=True)
    if tau is None:
        tau = default_tau(Qm)
    times: dict[str, float] = {}
    t_all = time.perf_counter()

    def stage(name: str, t0: float) -> None:
        times[name] = time.perf_counter() - t0
        if progress:
            print(f"[design] {name:<22s} {times[name]:7.3f} s", flush=True)

    A, B = linearize(plant)
    t0 = time.perf_counter()
    w_diag: dict[str, Any] = {}
    if W is None:
        if plant.theta_box is None and plant.ntheta:
            raise ValueError("the plant has no theta_box: give one (where the true θ may lie) "
                             "or pass W explicitly")
        if discretization is not None:
            plant, w_diag["discretization"] = _with_discretization(
                plant, discretization, W_region_x, W_region_u, W_margin, seed,
                discretization_options)
        # bound_disturbance normalizes the regions (pairs, polytopes' interval hulls).
        wb = bound_disturbance(plant, X=W_region_x, U=W_region_u, margin=W_margin,
                               method=W_method,
                               n_samples=W_samples, seed=seed)
        Wset = wb.W
        w_diag = {**w_diag, "method": wb.method, "margin": wb.margin,
                  "certified": bool(wb.certified),
                  "raw_lb": wb.raw_bound.lb, "raw_ub": wb.raw_bound.ub,
                  "sampled_max": wb.sampled_max, "n_samples": wb.n_samples,
                  "n_starts": wb.n_starts, "region_x": wb.X, "region_u": wb.U}
    else:
        if not isinstance(W, Box):
            raise TypeError("W must be a Box")
        if discretization is not None:
            raise ValueError("discretization= adds its bound to a computed W; with W given "
                             "explicitly, add lbnmpc.tubes.bound_discretization(...)"
                             ".D to it yourself")
        Wset, wb = W, None
        w_diag = {"method": "given"}
        # A given W still holds only where its author bounded it: the region, if named,
        # joins the constraints as for a computed W.
        if W_region_x is not None or W_region_u is not None:
            w_diag["region_x"] = _hull(as_set(plant.X if W_region_x is None
                                              else W_region_x, "W_region_x", nx))
            w_diag["region_u"] = _hull(as_set(plant.U if W_region_u is None
                                              else W_region_u, "W_region_u", nu))
    stage("disturbance bound W", t0)
    # W holds only on the region it was bounded over; making that region part of the
    # constraints lets the tube keep the true state there, so the guarantee's premise is
    # enforced rather than assumed.
    X_con = intersect_box(plant.X, w_diag.get("region_x"))
    U_con = intersect_box(plant.U, w_diag.get("region_u"))
    tube_weights: dict[str, Any] | None = None
    stiffer: list[float] = []  # tube-weight factors to retry if the remainder diverges
    tw = None
    t0 = time.perf_counter()
    if isinstance(tube_gain, str):
        if tube_gain == "lqr":
            if Q_tube is None and R_tube is None:
                tw = default_tube_weights(A, B, Wset, int(N), _hull(X_con), _hull(U_con),
                                          plant.x_e, plant.u_e, plant.state_names,
                                          plant.input_names)
                stiffer = tw.stiffer()
            if Q_tube is None or R_tube is None:
                # Unit-free defaults: Bryson's rule on the room around (x_e, u_e), the
                # input weight balanced so neither the state nor the input rows lose
                # most of their room (see lbnmpc.scaling).
                if tw is None:
                    tw = default_tube_weights(A, B, Wset, int(N), _hull(X_con),
                                              _hull(U_con), plant.x_e, plant.u_e,
                                              plant.state_names, plant.input_names)
                tube_weights = tw.to_dict()
                both = Q_tube is None and R_tube is None
                Q_tube = tw.Q_tube if Q_tube is None else Q_tube
                R_tube = (tw.R_tube if both else tw.R_tube / tw.r) if R_tube is None \
                    else R_tube
            Kt = lqr_gain(A, B, Q_tube, R_tube)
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
    A_K = A + B @ Kt
    rm = remainder_method or ("interval" if W_method == "interval" else "optimize")
    retried: list[dict[str, Any]] = []
    while True:
        try:
            et = error_tube(plant, A_K, Kt, Wset, int(N), _hull(X_con), _hull(U_con),
                            remainder=remainder, method=rm, margin=W_margin, seed=seed,
                            **(remainder_options or {}))
            break
        except RemainderDivergenceError as exc:
            # The default weights prefer the gentlest gain that balances the linear tube;
            # a slow A_K can make the remainder's fixed point diverge where a stiffer
            # (still default) gain converges, so try those before giving up — a user's
            # own weights are never changed.
            if not stiffer:
                raise
            r = stiffer.pop(0)
            retried.append({"r": tube_weights["r"] if not retried else retried[-1]["next_r"],
                            "error": str(exc).split("\n")[0][:200], "next_r": r})
            R_tube = tw.R_at(r)
            Kt = lqr_gain(A, B, Q_tube, R_tube)
            A_K = A + B @ Kt
    if retried:
        tube_weights = {**tube_weights, "r": retried[-1]["next_r"],
                                "retried_after_divergence": retried}
    tube = et.tube
    hull = et.gap_hull
    rem_diag = {"enabled": bool(remainder), "method": rm if remainder else None,
                "certified": bool(et.certified), "iterations": et.iterations,
                "share": et.remainder_share, "history": list(et.history),
                "gap_hull_lb": hull.lb, "gap_hull_ub": hull.ub,
                "seconds": et.seconds,
                "label": ("switched off" if not remainder else
                          "certified (interval, mean-value form)" if et.certified else
                          f"sampled/optimized ({et.settings['n_samples']} samples, "
                          f"{et.settings['n_starts']} starts)")}
    stage("remainder fixed point", t0)
    t0 = time.perf_counter()
    try:
        tg = tighten(X_con, U_con, Kt, tube, state_names=plant.state_names,
                     input_names=plant.input_names)
    except EmptyTighteningError as exc:
        if retried:  # say why the gain is stiffer than the default's first choice
            exc.args = (f"{exc.args[0]} (The default tube weights were made stiffer, r = "
                        f"{retried[0]['r']:.3g} -> {retried[-1]['next_r']:.3g}, because the "
                        f"remainder fixed point diverged with the gentler gains: the region "
                        f"of W or N are the knobs that serve both.)", *exc.args[1:])
        raise
    stage("tube + tightening", t0)
    lqr_tube = isinstance(tube_gain, str) and tube_gain == "lqr"
    feasibility = feasibility_report(plant, A, B, Kt, Wset, tg, int(N),
                                     Q_tube if lqr_tube else None,
                                     R_tube if lqr_tube else None)

    t0 = time.perf_counter()
    # The paper's single K: reuse the gain already computed for the tube.
    K_term = Kt if (isinstance(tube_gain, str) and tube_gain == "terminal"
                    and terminal_method == "lqr") else None
    try:
        term = design_terminal(plant, Qm, Rm, X=tg.X[N], U=tg.U[N], K=K_term, tau=tau,
                               method=terminal_method, **(level_options or {"seed": seed}))
    except OutsideConstraintError as exc:
        # The sets handed over are the stage-N tightened ones: say so, with the user's
        # own bound and what the tube took off it, instead of "relax X".
        raise OutsideConstraintError(_outside_tightened_message(exc, plant, tg, int(N)),
                                     exc.set, exc.facet, exc.facet_name,
                                     exc.margin) from exc
    # Lemma 1 for every w ∈ W: the robust terminal conditions (iii)-(iv). When only (ii)
    # on the larger level β = (sqrt α + ε)² fails, the level sqrt α − ε (where (ii) was
    # verified) may still meet them: shrink α to it only if that makes them hold.
    rob = robust_terminal(plant, term, et.gaps[-1], tg.X[N - 1], tg.U[N - 1], seed=seed,
                          certify=certify)
    alpha_shrunk_from = None
    if not rob.holds and robust_alpha and rob.epsilon < np.sqrt(term.alpha):
        a_new = float((np.sqrt(term.alpha) - rob.epsilon) ** 2)
        if rob.alpha_needed <= a_new and rob.input_margin >= 0 and rob.state_margin >= 0:
            cand = replace(term, alpha=a_new,
                           settings={**term.settings, "alpha_robust_from": term.alpha})
            rob2 = robust_terminal(plant, cand, et.gaps[-1], tg.X[N - 1], tg.U[N - 1],
                                   seed=seed, certify=certify)
            if rob2.holds:
                alpha_shrunk_from, term, rob = term.alpha, cand, rob2
    stage("terminal K, P, alpha", t0)
    poly = None
    if terminal_set not in TERMINAL_SETS:
        raise ValueError(f"terminal_set must be one of {', '.join(TERMINAL_SETS)}, got "
                         f"{terminal_set!r}")
    skipped = (terminal_set == "auto" and not rob.holds and plant.nx > AUTO_POLYTOPE_MAX_NX)
    if terminal_set == "polytope" or (terminal_set == "auto" and not rob.holds
                                      and not skipped):
        t0 = time.perf_counter()
        poly = robust_terminal_polytope(plant, term, et.gaps[-1], tg.X[N], tg.X[N - 1],
                                        tg.U[N - 1], seed=seed)
        stage("robust terminal polytope", t0)

    checks: dict[str, Any] = {}
    if verify:
        t0 = time.perf_counter()
        checks = _verify(plant, term, wb, et, tg, A_K, Kt, X_con, U_con, int(N),
                         verify_samples, seed, certify)
        stage("verification", t0)
    ellipsoid = dict(alpha=rob.alpha, alpha_needed=rob.alpha_needed, epsilon=rob.epsilon,
                     beta=rob.beta, sampled_worst=rob.sampled_worst,
                     input_margin=rob.input_margin, alpha_shrunk_from=alpha_shrunk_from)
    use_poly = poly is not None and poly.holds
    if use_poly:
        checks["robust_terminal"] = _check(
            True, f"{poly.label}; terminal set: the polytope"
            + ("" if rob.holds else f" (the ellipsoid {rob.label})"), poly.margin,
            terminal_set="polytope", ellipsoid_label=rob.label, **ellipsoid)
        checks["terminal_decrease_polytope"] = _check(
            poly.decrease_holds, f"sampled ({poly.decrease_samples} hit-and-run points of "
            f"the terminal polytope)", -poly.decrease_worst)
    else:
        why = ("" if poly is None and not skipped else
               f"; the robust terminal polytope not tried (nx = {plant.nx} > "
               f"{AUTO_POLYTOPE_MAX_NX}: pass terminal_set='polytope' to try it)"
               if poly is None else f"; no robust terminal polytope: {poly.label}")
        checks["robust_terminal"] = _check(rob.holds, rob.label + why, rob.margin,
                                           terminal_set="ellipsoid", **ellipsoid)
    times["total"] = time.perf_counter() - t_all
    diagnostics = {"W": w_diag, "remainder": rem_diag, "checks": checks, "seconds": times,
                   "tube_weights": tube_weights, "feasibility": feasibility.to_dict(),
                   "level": None if term.level is None else term.level.to_dict(),
                   "terminal_polytope": None if poly is None else poly.to_dict()}
    return Design(plant=plant, Q=Qm, R=Rm, N=int(N), terminal=term, K_tube=np.asarray(Kt),
                  W=Wset, tube=tube, tightening=tg, diagnostics=diagnostics,
                  spec=dict(spec or {}), package_version=__version__,
                  remainder=et.remainder if remainder else None, gaps=et.gaps,
                  terminal_polytope=poly.polytope() if use_poly else None)


def _outside_tightened_message(exc: OutsideConstraintError, plant: Plant, tg: Tightening,
                               N: int) -> str:
    """The message of an equilibrium outside a stage-N tightened set, in the user's terms:
    the tightened set, the state or input by name, the original bound, the tube's
    offset and the knobs that move it."""
    i = exc.facet
    if exc.set == "X":
        S, offs, names, where, center = tg.X[N], tg.offsets_x[N], plant.state_names, \
            "x_e", plant.x_e
        tight, orig_name, kind = f"X ⊖ C_{N}", "X", "state"
    else:
        S, offs, names, where, center = tg.U[N], tg.offsets_u[N], plant.input_names, \
            "u_e", plant.u_e
        tight, orig_name, kind = f"U ⊖ K_tube C_{N}", "U", "input"
    H_i, h_i, off = S.H[i], float(S.h[i]), float(offs[i])
    nz = np.flatnonzero(H_i)
    if nz.size == 1:  # a bound on one coordinate: say its value, not the row's (-x for >=)
        j = int(nz[0])
        who, value = f"{kind} {names[j]}", f"{names[j]} = {float(center[j]):.6g}"
    else:
        who, value = f"{kind} row {i}", f"{float(H_i @ center):.6g}"
    pos = "outside" if exc.margin < 0 else "on the boundary of"
    return (f"{where} lies {pos} the tightened set {tight} (stage N = {N}) at {who}: the "
            f"original bound {orig_name} says {row_text(H_i, h_i + off, names)}, the tube "
            f"takes {off:.6g} off it, so {tight} requires {row_text(H_i, h_i, names)}, and "
            f"{where} gives {value} there (room {exc.margin:.6g}): no terminal set fits "
            f"(α = 0). Knobs that shrink the tube's offset: " + "; ".join(KNOBS)
            + f"; or move {where} away from that bound, or relax {orig_name}.")


def _with_discretization(plant: Plant, integrator: str, region_x, region_u, margin: float,
                         seed: int, options: dict[str, Any] | None
                         ) -> tuple[Plant, dict[str, Any]]:
    """The plant with the discretization error bound added to its D, and the report."""
    from .tubes import bound_discretization

    db = bound_discretization(plant, region_x, region_u, integrator=integrator,
                              margin=margin, seed=seed, **(options or {}))
    D = db.D if plant.D is None else Box(plant.D.lb + db.D.lb, plant.D.ub + db.D.ub)
    return plant.replace(D=D), db.to_dict()


def _hull(S: Box | HPolytope) -> Box:
    """The interval hull (exact for a box, outer for a polytope: a larger region keeps
    the remainder bound valid)."""
    return S if isinstance(S, Box) else S.interval_hull()


def _check(holds: bool, label: str, margin: float | None = None, **extra: Any
           ) -> dict[str, Any]:
    """One labelled check. ``margin`` follows the one convention of the package: ``>= 0``
    holds (the room left), ``< 0`` fails (by how much)."""
    # One convention: a negative margin never goes with "holds".
    holds = bool(holds) and (margin is None or float(margin) >= 0)
    return {"holds": holds, "label": label,
            "margin": None if margin is None else float(margin), **extra}


def _verify(plant: Plant, term, wb, et, tg: Tightening, A_K, Kt, X_con, U_con,
            N: int, n: int, seed: int, certify: bool) -> dict[str, Any]:
    """Every check of the design, each labelled exact / certified / sampled."""
    checks: dict[str, Any] = {}
    inv = term.verify_invariance(plant, n_samples=n, seed=seed, U=tg.U[N])
    checks["terminal_invariance"] = _check(
        inv.passed, f"sampled ({inv.n_samples} points, {inv.n_starts} starts)",
        -inv.worst_margin, meaning="1 − max V_f(x+)/α")
    # (i) and (ii) at the final α, with fresh samples: whatever changed α after the level
    # search (the robust shrink, an edit) is checked, not the search's own record.
    try:
        a_i = float(constraint_level(term.P, term.K, X=tg.X[N], U=tg.U[N], x_e=plant.x_e,
                                     u_e=plant.u_e)[0])
    except ValueError:  # x_e on or outside a tightened facet
        a_i = 0.0
    checks["terminal_constraints"] = _check(
        term.alpha <= a_i, "exact (closed form per facet)", a_i - term.alpha,
        meaning="(i): largest level inside X ⊖ T_N, U ⊖ K_tube T_N, minus α")
    lvl = term.level
    vrel = 1e-14 if lvl is None else float(lvl.settings.get("vtol", 1e-14))
    n_dec = min(n, 20000)
    ok, worst, _ = check_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                  plant.x_e, plant.u_e, n_samples=n_dec, seed=seed + 3,
                                  vtol=vrel)
    # the search's tolerance vtol·α (rounding of V_f(x+) − V_f(x)) is where the margin is
    # measured from, so "holds" and "margin >= 0" say the same thing
    checks["terminal_decrease"] = _check(
        ok, f"sampled ({n_dec} points + NLP starts, at the final α)",
        vrel * term.alpha - worst,
        meaning="vtol·α − max of the decrease function (ii) on Ω")
    if certify:
        from .terminal import certify_decrease

        cert = certify_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                term.x_e, term.u_e)
        checks["terminal_decrease_certificate"] = _check(
            cert.certified, cert.label, cert.margin, seconds=cert.seconds,
            meaning="tol − (largest bound of the decrease function on Ω)")
    if wb is not None:
        val = wb.validate(plant, n=n, seed=seed + 1)
        checks["W_covers_samples"] = _check(val.all_inside, f"sampled ({val.n} points)",
                                            0.0 - val.worst_excess,
                                            meaning="−(largest excess of a sample over W)")
        checks["W_bound"] = _check(
            True, "certified (interval arithmetic, outward rounding)" if wb.certified
            else f"sampled/optimized ({wb.n_samples} samples, {wb.n_starts} starts)")
    # The premise of the sound tube: one-step errors of the error dynamics (model error
    # plus remainder) with the gap at the vertices of its hull lie in W ⊕ remainder.
    Wt = et.W_total
    w = sample_error_dynamics(plant, A_K, Kt, _hull(X_con), _hull(U_con), et.gap_hull, n,
                              seed + 2)
    excess = float(max(np.max(np.maximum(w - Wt.ub, Wt.lb - w)), 0.0))
    # Affine rows (r ≡ 0 in real arithmetic) evaluate to ±1e-16: rounding, not excess.
    tol = 1e-12 * max(1.0, float(np.abs(Wt.ub).max()))
    excess = excess if excess > tol else 0.0
    checks["error_dynamics_in_W_plus_R"] = _check(
        excess == 0.0, f"sampled ({n} points, gaps at vertices)", 0.0 - excess,
        meaning="−(largest excess of a sample over W ⊕ remainder)")
    if et.remainder is not None and np.any(et.remainder.ub > et.remainder.lb):
        # The proof uses r ∈ R on its own; W's margin must not hide an R that is too small.
        r = sample_remainder(plant, A_K, Kt, _hull(X_con), _hull(U_con), et.gap_hull, n,
                             seed + 4)
        R = et.remainder
        ex = float(max(np.max(np.maximum(r - R.ub, R.lb - r)), 0.0))
        ex = ex if ex > 1e-12 * max(1.0, float(np.abs(R.ub).max())) else 0.0
        checks["remainder_in_R"] = _check(
            ex == 0.0, f"sampled ({n} points, gaps at vertices)", 0.0 - ex,
            meaning="−(largest excess of a remainder sample over R)")
    margins = np.asarray(tg.margins)
    checks["tightened_nonempty"] = _check(bool(np.all(margins >= 0)), "exact",
                                          float(margins.min()),
                                          meaning="smallest room left in a tightened set")
    return checks
