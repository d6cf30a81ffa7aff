"""Built-in plants: the paper's two-link manipulator, the Chen–Allgöwer benchmark, a
large-angle pendulum, an underactuated cart-pole, a 12-state quadrotor, an exothermic
CSTR with badly scaled units, and a chain of coupled pendula of any size (the scale
benchmark's plant)."""

from .cart_pole import cart_pole
from .chain import pendulum_chain
from .chen_allgower import chen_allgower
from .cstr import cstr
from .manipulator import MANIPULATOR_PARAMETERS, two_link_manipulator
from .pendulum import boundary_reference, pendulum
from .quadrotor import quadrotor

__all__ = ["MANIPULATOR_PARAMETERS", "boundary_reference", "cart_pole", "chen_allgower", "cstr",
           "pendulum", "pendulum_chain", "quadrotor", "two_link_manipulator"]
