"""Built-in plants: the paper's two-link manipulator, the Chen–Allgöwer benchmark and a
large-angle pendulum."""

from .chen_allgower import chen_allgower
from .manipulator import MANIPULATOR_PARAMETERS, two_link_manipulator
from .pendulum import boundary_reference, pendulum

__all__ = ["MANIPULATOR_PARAMETERS", "boundary_reference", "chen_allgower", "pendulum",
           "two_link_manipulator"]
