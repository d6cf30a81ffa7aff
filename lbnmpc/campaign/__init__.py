"""Robustness campaigns (moved from ``lbnmpc/campaign.py``; split into modules next)."""

from .runner import *  # noqa: F403
from .runner import (  # noqa: F401
    BACKENDS,
    DISTURBANCES,
    ESTIMATORS,
    INTEGRATORS,
    SCENARIOS,
    TIMING_KEY,
    __all__,
    uniform_theta,
)
