"""The online LBNMPC in CasADi: one NLP built once, re-solved warm (paper eqs. 10–15)."""

from .controller import LBNMPC, problem_data
from .problem import VARIANTS, GuaranteeLostWarning, OCPSpec, StepInfo
from .solvers import SOLVERS, make_solver
from .target import LearnedTarget, TargetUpdate

__all__ = ["GuaranteeLostWarning", "LBNMPC", "LearnedTarget", "OCPSpec", "SOLVERS", "StepInfo",
           "TargetUpdate", "VARIANTS", "make_solver", "problem_data"]
