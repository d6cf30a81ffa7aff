"""The declarative description of the online optimal control problem.

Kept apart from the solver (as acados_template keeps its ``AcadosOcp`` apart from the
compiled solver): :class:`OCPSpec` says *what* is solved, :mod:`lbnmpc.mpc.builder` turns
it into one CasADi NLP, built once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

Variant = Literal["lbnmpc", "nmpc", "ampc"]

VARIANTS: tuple[str, ...] = ("lbnmpc", "nmpc", "ampc")


@dataclass(frozen=True)
class OCPSpec:
    """What the controller optimizes, for one of the three variants.

    Paper eqs. (10)–(15) for ``variant="lbnmpc"``:

    * ``x̄(0) = x̂(0) = x`` (11), ``x̄+ = f(x̄, ũ)`` on the nominal model (12),
      ``x̂+ = f0(x̂, ũ) + z(x̂, ũ) θ̂`` on the learned model (13);
    * cost (10) on the learned trajectory x̂;
    * ``x̄(k) ∈ X ⊖ C_k``, ``ũ(k) ∈ U ⊖ K_tube C_k`` (14) and ``x̄(N) ∈ Ω`` (15) on the
      nominal trajectory.

    ``"nmpc"`` keeps only the nominal trajectory (cost and constraints on it, no
    learning). ``"ampc"`` keeps only the learned trajectory (certainty-equivalence
    adaptive MPC: cost *and* constraints on the learned model).

    Attributes
    ----------
    variant : {"lbnmpc", "nmpc", "ampc"}
    tightened : bool
        Use the stage-wise tightened sets (X ⊖ C_k, U ⊖ K_tube C_k) or the plain X, U.
    soft : bool or {"terminal", "all"}
        Exact-penalty (L1) slacks: ``"terminal"`` softens only the terminal constraint
        (15) (the state and input constraints stay hard, so the tube guarantee on X and
        U is kept), ``"all"`` (or True) also the state constraints. Slacks are reported
        every step and are zero whenever the hard problem is feasible and the penalty
        exceeds the largest multiplier.
    penalty : float
        Weight of the L1 slack penalty, in units of the objective scaled so that the
        largest entry of Q or R is 1.
    terminal_penalty : float, optional
        Weight of the terminal constraint's slack; None (default) uses ``penalty``. A
        smaller one gives the state constraints priority over reaching Ω (the
        controller's recovery problem uses ``penalty · 1e-3``).
    input_cost : {"deviation", "absolute"}
        ``||ũ − u_r||_R`` (tracking with feed-forward) or the paper's ``||ũ||_R``.
    terminal : bool
        Impose the terminal ellipsoid (15).
    """

    variant: Variant = "lbnmpc"
    tightened: bool = True
    soft: bool | str = False
    penalty: float = 1e3
    terminal_penalty: float | None = None
    input_cost: Literal["deviation", "absolute"] = "deviation"
    terminal: bool = True

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.input_cost not in ("deviation", "absolute"):
            raise ValueError("input_cost must be 'deviation' or 'absolute', got "
                             f"{self.input_cost!r}")
        if self.soft not in (False, True, "terminal", "all"):
            raise ValueError(f"soft must be False, True, 'terminal' or 'all', got {self.soft!r}")
        if not (np.isfinite(self.penalty) and self.penalty > 0):
            raise ValueError(f"penalty must be finite and > 0, got {self.penalty!r}")
        tp = self.terminal_penalty
        if tp is not None and not (np.isfinite(tp) and tp > 0):
            raise ValueError(f"terminal_penalty must be None or finite and > 0, got {tp!r}")

    @property
    def soft_states(self) -> bool:
        """Whether the state constraints carry slacks."""
        return self.soft is True or self.soft == "all"

    @property
    def soft_terminal(self) -> bool:
        """Whether the terminal constraint carries a slack."""
        return bool(self.soft)

    @property
    def soft_any(self) -> bool:
        """Whether there are slack variables at all."""
        return bool(self.soft)

    @property
    def uses_nominal(self) -> bool:
        """Whether the nominal trajectory x̄ is part of the problem."""
        return self.variant in ("lbnmpc", "nmpc")

    @property
    def uses_learned(self) -> bool:
        """Whether the learned trajectory x̂ is part of the problem."""
        return self.variant in ("lbnmpc", "ampc")

    @property
    def constrained_trajectory(self) -> str:
        """Which trajectory carries the constraints: "nominal" or "learned"."""
        return "learned" if self.variant == "ampc" else "nominal"


class GuaranteeLostWarning(UserWarning):
    """The tube guarantee (robust satisfaction of X and U) does not hold at some step.

    Emitted by :meth:`LBNMPC.step <lbnmpc.mpc.LBNMPC.step>` the first time after a
    :meth:`~lbnmpc.mpc.LBNMPC.reset` that a step has no feasible plan of the tightened
    problem and no valid Lemma-1 candidate (or uses a state slack); the message names the
    step and the reason. Later steps are not warned about again but are all marked
    ``StepInfo.guaranteed = False``.
    """


@dataclass(frozen=True)
class StepInfo:
    """Diagnostics of one controller step.

    Attributes
    ----------
    k : int
        Time index of the step.
    success : bool
        The solver converged and the solution passed our own residual check.
    status : str
        The solver's return status, or what was applied instead and why
        (``"fallback: shifted plan (...)"``, ``"recovery (...): ..."``,
        ``"fallback: ..., no feasible plan, ..."``).
    iterations : int
        Iterations of the main solve.
    solve_time : float
        Wall time of the solver calls of the step [s] (the main solve, plus the recovery
        solve when there was one).
    cost : float
        Optimal cost (10) of the applied plan (slack penalty excluded); NaN when no
        solved plan was applied (Lemma 1's candidate or the last resort).
    u : ndarray
        The input applied.
    u_plan : ndarray, shape (N, nu)
    x_nominal, x_learned : ndarray, shape (N + 1, nx)
        Predicted trajectories (the one a variant does not use equals the other).
    fallback : bool
        The main problem's solution was not applied: Lemma 1's candidate (shifted plan
        plus K tail), the recovery problem's plan or the last-resort input was.
    slack : float
        Largest slack of the softened constraints (0 for hard problems).
    constraint_violation : float
        Largest violation of the NLP constraints in the point returned by the main solve.
    guaranteed : bool
        The tube guarantee holds at this step: the applied plan satisfies the tightened
        state and input constraints — a feasible solution of the main problem without
        state slack, or a Lemma-1 candidate checked against the constraints. False when
        the recovery problem was used, the candidate was infeasible, a state slack was
        used, or no feasible plan was found. A terminal slack alone (``soft="terminal"``)
        keeps it, since X and U stay hard in the plan.
    guarantee_reason : str
        Why the guarantee does not hold (``""`` when it does).
    recovery : bool
        The exact-penalty recovery problem (``soft="all"``, inputs in U) was solved.
    """

    k: int
    success: bool
    status: str
    iterations: int
    solve_time: float
    cost: float
    u: NDArray[np.float64]
    u_plan: NDArray[np.float64]
    x_nominal: NDArray[np.float64]
    x_learned: NDArray[np.float64]
    fallback: bool
    slack: float
    constraint_violation: float
    guaranteed: bool = True
    guarantee_reason: str = ""
    recovery: bool = False


class Estimator(Protocol):
    """What the controller needs of a parameter estimator."""

    @property
    def theta_hat(self) -> NDArray[np.float64]:
        """The current estimate θ̂."""

    def update(self, x: ArrayLike, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Take ``x(k)`` and the input ``u(k−1)`` held since the last call (None first)."""
