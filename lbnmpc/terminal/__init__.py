"""Terminal ingredients of the LBNMPC (paper Section 1.4): linearization (eq. (7)), the
terminal gain ``K_terminal``, the terminal weight P (eq. (8)), the level α of Ω (eq. (9))
and the invariance check; plus an LMI design of K and P that maximizes the region.

Sign convention
---------------
Every gain of lbnmpc — the terminal gain ``K_terminal`` and the tube gain ``K_tube`` —
is used as::

    u = u_e + K (x − x_e),        A_K = A + B K,

the *negative* of the gain python-control's ``lqr``/``dlqr`` return (theirs is for
``u = −K x``): ``lqr_gain(A, B, Q, R) == −control.dlqr(A, B, Q, R)[0]``. Other docstrings
refer here instead of repeating it.

Inside this package only the terminal gain appears, so its functions call it plainly
``K`` (``TerminalSet.K``, ``constraint_level(P, K, ...)``); outside, :class:`~lbnmpc.Design`
names it ``K_terminal`` to keep it apart from ``K_tube``.

The functions taking ``A, B`` (:func:`lqr_gain`, :func:`terminal_penalty`,
:func:`lmi_terminal`, :func:`unstabilizable_modes`, :func:`closed_loop`,
:func:`lyapunov_residual`) also accept a ``control.StateSpace`` in place of ``A``
(``B`` omitted), and :func:`linearize` returns one with ``as_statespace=True``.
τ of eq. (8) defaults to :func:`default_tau` everywhere.
"""

from .certify import DecreaseCertificate, certify_decrease, certify_terminal
from .contraction_terminal import (
    ContractionTerminal,
    check_contraction_terminal,
    contraction_terminal,
)
from .decrease import DecreaseBatch, decrease_function
from .level import (
    LevelResult,
    OutsideConstraintError,
    check_decrease,
    constraint_level,
    terminal_level,
)
from .linearization import linearize
from .lmi import LmiResult, lmi_terminal
from .lqr import closed_loop, doubling_gain, lqr_gain, unstabilizable_modes
from .options import TAU_FALLBACK, TAU_FRACTION, default_tau, ipopt_options
from .penalty import kappa_range, lyapunov_residual, terminal_penalty
from .polytopic import (
    PolytopicTerminal,
    check_terminal_polytope,
    invariance_margin,
    maximal_rpi,
    robust_terminal_polytope,
    terminal_remainder,
)
from .robust import RobustTerminalReport, max_p_norm, reference_decrease, robust_terminal
from .terminal_set import InvarianceReport, TerminalSet, design_terminal

__all__ = ["DecreaseCertificate", "certify_decrease", "certify_terminal",
           "InvarianceReport", "LevelResult", "OutsideConstraintError", "LmiResult",
           "RobustTerminalReport", "TerminalSet",
           "check_decrease", "closed_loop", "max_p_norm", "reference_decrease",
           "robust_terminal", "PolytopicTerminal", "robust_terminal_polytope",
           "terminal_remainder", "invariance_margin", "maximal_rpi",
           "check_terminal_polytope", "ContractionTerminal", "contraction_terminal",
           "check_contraction_terminal",
           "DecreaseBatch", "constraint_level", "decrease_function", "default_tau",
           "design_terminal",
           "ipopt_options", "kappa_range", "TAU_FALLBACK", "TAU_FRACTION",
           "linearize", "lmi_terminal", "lqr_gain", "lyapunov_residual", "terminal_level",
           "doubling_gain",
           "terminal_penalty", "unstabilizable_modes"]
