"""Built-in plants: the paper's two-link manipulator and the Chen–Allgöwer benchmark."""

from .chen_allgower import chen_allgower
from .manipulator import MANIPULATOR_PARAMETERS, two_link_manipulator

__all__ = ["MANIPULATOR_PARAMETERS", "chen_allgower", "two_link_manipulator"]
