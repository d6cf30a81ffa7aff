"""Terminal ingredients of the LBNMPC (paper Section 1.4): linearization (eq. (7)), the
local gain K, the terminal weight P (eq. (8)), the level α of Ω (eq. (9)) and the
invariance check; plus an LMI design of K and P that maximizes the region."""

from .certify import DecreaseCertificate, certify_decrease, certify_terminal
from .level import (
    LevelResult,
    check_decrease,
    constraint_level,
    decrease_function,
    terminal_level,
)
from .linearization import linearize
from .lmi import LmiResult, lmi_terminal
from .lqr import closed_loop, lqr_gain, unstabilizable_modes
from .penalty import kappa_range, lyapunov_residual, terminal_penalty
from .robust import RobustTerminalReport, max_p_norm, reference_decrease, robust_terminal
from .terminal_set import InvarianceReport, TerminalSet, design_terminal

__all__ = ["DecreaseCertificate", "certify_decrease", "certify_terminal",
           "InvarianceReport", "LevelResult", "LmiResult", "RobustTerminalReport", "TerminalSet",
           "check_decrease", "closed_loop", "max_p_norm", "reference_decrease",
           "robust_terminal",
           "constraint_level", "decrease_function", "design_terminal", "kappa_range",
           "linearize", "lmi_terminal", "lqr_gain", "lyapunov_residual", "terminal_level",
           "terminal_penalty", "unstabilizable_modes"]
