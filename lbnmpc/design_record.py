"""The :class:`Design` record: everything the offline stage computed, frozen, one file.

:func:`lbnmpc.design.design` builds it; the online controller reads only it. It saves to
and loads from the data-only design file (:mod:`lbnmpc.design_file`), recomputing every
derived quantity on load (:mod:`lbnmpc.integrity`), and prints a summary.
"""

from __future__ import annotations

import errno
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._atomic import write_bytes
from ._json import to_jsonable
from ._validate import as_matrix, as_weight
from .design_file import (
    FORMAT,
    FORMAT_VERSION,
    DesignFileError,
    contraction_to_doc,
    encode,
    parse_document,
    read_document,
)
from .feasibility import FeasibilityReport
from .gains import as_gain
from .plant import Plant
from .plant.graph import function_to_graph
from .sets import (
    Box,
    HPolytope,
    Zonotope,
    set_from_doc,
    set_to_dict,
)
from .terminal import (
    TerminalSet,
    linearize,
)
from .tubes import (
    Tightening,
    tighten,
)
from .tubes.contraction import ContractionMetric
from .tubes.path import PathTightening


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
    contraction : ContractionMetric or None
        The contraction tube's ``P_δ``, ρ, ``w̄`` and Jacobian hull
        (``design(tube="contraction")``; then ``K_tube = K_δ``, the tube is
        ``{e : |e|_{P_δ} <= s_k}``); None: the remainder tube.
    initial_set : Zonotope or None
        The robust invariant error set ``E`` of the tube-MPC initial constraint
        (``design(tube="rpi")``, :mod:`lbnmpc.tube_rpi`): the controller chooses
        ``x̄(0)`` with ``x − x̄(0) ∈ E``; every ``T_k`` is ``E``. None: the paper's
        re-initialization ``x̄(0) = x``.
    path_tightening : PathTightening or None
        The certified offsets ``c_k`` of the plant's nonlinear path constraints
        (:mod:`lbnmpc.tubes.path`): the plan meets ``g(x̄_k, ū_k) + c_k <= 0``. None: the
        plant has none.
    stage_cost : casadi.Function or None
        An extra stage cost ``ℓ(x, u)`` the controller adds to the quadratic one
        (:mod:`lbnmpc.terminal.stage_cost`: what the theory covers); stored as an
        expression graph. None: the quadratic cost alone.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import Design, design
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), np.eye(2), 0.1, 8, verification=VerifyOptions(verify=False))
    >>> d.N, d.K_tube.shape, len(d.X_tight)
    (8, (1, 2), 9)
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "pendulum.lbn"
    >>> back = Design.load(d.save(path))           # recomputed and checked on load
    >>> bool(np.array_equal(back.P, d.P))
    True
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
    contraction: ContractionMetric | None = None
    initial_set: Zonotope | None = None
    path_tightening: PathTightening | None = None
    stage_cost: Any = None

    @property
    def W_total(self) -> Box:
        """``W ⊕ remainder``: the bound of the one-step error of the error dynamics."""
        if self.remainder is None:
            return self.W
        return Box(self.W.lb + self.remainder.lb, self.W.ub + self.remainder.ub)

    @classmethod
    def without_tube(cls, plant: Plant, Q: ArrayLike, R: ArrayLike, N: int,
                     P: ArrayLike, K_terminal: ArrayLike, alpha: float = 1.0, *,
                     convention: str = "lbnmpc") -> Design:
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
            Terminal gain, ``u = u_e + K (x − x_e)`` (checked: :mod:`lbnmpc.gains`).
        alpha : float
            Level of Ω.
        convention : {"lbnmpc", "control"}
            ``"control"``: ``K_terminal`` is python-control's (``u = −K x``), negated.

        Returns
        -------
        Design

        Raises
        ------
        ValueError
            If the plant has no X or U.
        """
        if plant.X is None or plant.U is None:
            raise ValueError("Design.without_tube needs a plant with X and U")
        nx, nu = plant.nx, plant.nu
        Qm = as_weight(Q, "Q", nx, definite=False)
        Rm = as_weight(R, "R", nu, definite=True)
        A, B = linearize(plant)
        Kf = as_gain(K_terminal, "K_terminal", A, B, convention=convention)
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

    def tracking_check(self, reference: Any, steps: int) -> dict[str, Any]:
        """Lemma 1's terminal step along ``reference`` for ``steps`` closed-loop steps,
        with the contraction terminal set translated to it (certified;
        :func:`lbnmpc.terminal.contraction_terminal.tracking_terminal_check`).

        Parameters
        ----------
        reference : Reference
            What the controller tracks (its terminal stages ``x_r(k + N)``,
            ``k = 0..steps``, are checked; beyond its end it holds its last value).
        steps : int
            Closed-loop steps.

        Returns
        -------
        dict
            As :func:`~lbnmpc.terminal.contraction_terminal.tracking_terminal_check`.

        Raises
        ------
        ValueError
            When the design has no contraction terminal set (the LQR ellipsoid and the
            polytope are designed for the equilibrium only: their translation along a
            reference is a heuristic).
        """
        from .terminal.contraction_terminal import tracking_terminal_check

        if self.contraction is None or self.terminal.settings.get("method") != "contraction":
            raise ValueError("tracking_check needs the contraction tube's terminal set "
                             "(design(tube='contraction') where its infinite tube fits); "
                             f"this design's terminal set is "
                             f"{self.terminal.settings.get('method')!r}")
        N = self.N
        xr, ur = reference.window(0, N + int(steps) + 1)
        m = self.contraction
        return tracking_terminal_check(
            self.terminal, m.P, self.K_tube, m.rho, m.wbar, N, self.X_tight[N],
            self.U_tight[N], self.X_tight[N - 1], self.U_tight[N - 1],
            self.plant.f_nominal, xr[N:N + int(steps) + 2], ur[N:N + int(steps) + 1])

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """The JSON document written by :meth:`save`.

        Returns
        -------
        dict
            The JSON-compatible document.
        """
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
            "contraction": (None if self.contraction is None
                            else contraction_to_doc(self.contraction)),
            "initial_set": (None if self.initial_set is None
                            else set_to_dict(self.initial_set)),
            **({} if self.path_tightening is None
               else {"path_tightening": self.path_tightening.to_dict()}),
            **({} if self.stage_cost is None
               else {"stage_cost": function_to_graph(self.stage_cost)}),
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
            Deprecated, no effect: the CasADi blobs of format 1–3 files are refused.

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
        >>> from lbnmpc.design import design
        >>> from lbnmpc.plants import pendulum
        >>> from lbnmpc.design_options import VerifyOptions
        >>> d = design(pendulum(), Q=np.eye(2), R=0.1, N=5,
        ...            verification=VerifyOptions(verify=False))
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
            Deprecated, no effect. Files of format 1–3 store the plant as CasADi
            serialized functions, and deserializing those can run code (a
            ``jit``/``compiler`` option hands a command to the shell; ``external`` loads a
            library), so they are refused either way: re-create such a design from its
            spec.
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
            code where data belongs (a CasADi serialized function), or (``check``) does not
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
        tightened sets and Ω (see :func:`lbnmpc.design_display.design_html`); ``repr`` is
        unchanged."""
        from .design_display import design_html

        return design_html(self)

    def summary(self) -> str:
        """A short human-readable summary (markdown).

        Returns
        -------
        str
            Markdown.
        """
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
        if self.diagnostics.get("options_summary"):
            lines.append("* options (changed from the defaults): "
                         + "; ".join(self.diagnostics["options_summary"]))
        rem = self.diagnostics.get("remainder", {})
        if self.remainder is not None:
            lines.append(
                f"* remainder half-widths = {np.round(self.remainder.radius, 6).tolist()} "
                f"({rem.get('label', '?')}; {rem.get('iterations', '?')} fixed-point "
                f"iterations; share of W ⊕ remainder "
                f"{np.round(rem.get('share', []), 3).tolist()})")
        elif self.contraction is not None:
            m = self.contraction
            sets = ("the difference inclusion's sets T_k over the hull's vertices, inside "
                    if m.ldi else "")
            lines.append(f"* tube: contraction, {sets}|x − x̄|_P <= s_k with ρ = "
                         f"{m.rho:.6g}, w̄ = {m.wbar:.6g}, s_N = {m.radii(self.N)[-1]:.6g} "
                         f"({m.hull.label})")
        else:
            lines.append("* remainder: switched off — the tube is the paper's ⊕ A_K^j W, "
                         "sound only for a linear model")
        tube_rep = self.diagnostics.get("tube")
        if isinstance(tube_rep, dict) and "candidates" in tube_rep:
            parts = []
            for name, c in tube_rep["candidates"].items():
                if isinstance(c, dict) and c.get("exists"):
                    parts.append(f"{name} keeps {100 * c['left_share']:.1f} % "
                                 f"({c['seconds']:.2f} s)")
                elif isinstance(c, dict):
                    parts.append(f"{name}: none ({str(c.get('error', ''))[:80]})")
            lines.append(f"* tube choice ({tube_rep.get('requested')}): "
                         f"{tube_rep.get('kind')} — {tube_rep.get('reason')}; "
                         + "; ".join(parts))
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
        if self.terminal.settings.get("method") == "contraction":
            lines.append("* tracking terminal set (Ω translated to x_r(k)): the contraction "
                         "metric's, reference-generic — `Design.tracking_check(reference, "
                         "steps)` certifies Lemma 1's terminal step along a reference")
        else:
            lines.append("* tracking terminal set (Ω translated to x_r(k)): heuristic — not "
                         "covered by the proof; `lbnmpc.terminal.reference_decrease` checks "
                         "(ii) along a reference (sampled)")
        return "\n".join(lines)
