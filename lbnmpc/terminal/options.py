"""Settings shared by the terminal-design functions: the IPOPT options of their searches
and the default τ of eq. (8).

Sign convention of every gain in lbnmpc (stated once here and in ``docs/theory.md``)::

    u = u_e + K (x − x_e),        A_K = A + B K,

i.e. the *negative* of python-control's ``lqr``/``dlqr`` gain (which is for ``u = −K x``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: τ of eq. (8) for a singular Q (no λ_min to scale by): the paper's value. On its own it
#: leaves the nonlinear remainder almost no room and collapses α.
TAU_FALLBACK = 1e-6
#: τ = TAU_FRACTION · λ_min(Q) by default.
TAU_FRACTION = 0.01


def default_tau(Q: ArrayLike) -> float:
    """The default τ of eq. (8): ``0.01 λ_min(Q)``, or ``1e-6`` when Q is singular.

    The decrease condition (ii) needs the slack ``τ |x − x_e|²`` to dominate the cubic
    remainder of the dynamics near x_e, so a τ near 0 (the paper's 1e-6) shrinks α by
    orders of magnitude; a τ proportional to Q keeps the slack in Q's units. Used by
    :func:`~lbnmpc.design`, :func:`~lbnmpc.terminal.design_terminal`,
    :func:`~lbnmpc.terminal.terminal_penalty`, :func:`~lbnmpc.terminal.lmi_terminal` and
    :func:`~lbnmpc.terminal.lyapunov_residual` whenever ``tau`` is not given.

    Parameters
    ----------
    Q : array_like
        State weight (square; a scalar or vector is read as a diagonal).

    Returns
    -------
    float
        ``> 0``.
    """
    Qm = np.asarray(Q, dtype=float)
    if Qm.ndim < 2:
        Qm = np.diag(np.atleast_1d(Qm))
    lam = float(np.linalg.eigvalsh(0.5 * (Qm + Qm.T)).min())
    return TAU_FRACTION * lam if lam > 0 else TAU_FALLBACK


def ipopt_options(**overrides: Any) -> dict[str, Any]:
    """CasADi ``nlpsol`` options of the terminal searches (silent IPOPT, tight tolerances).

    Returns a fresh dict each call, so a caller can change it without affecting others.

    Parameters
    ----------
    **overrides
        Entries to add or replace, e.g. ``ipopt_options(**{"ipopt.max_iter": 50})``.

    Returns
    -------
    dict
    """
    opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.max_iter": 200, "ipopt.tol": 1e-10,
                            "ipopt.acceptable_tol": 1e-8}
    opts.update(overrides)
    return opts


__all__ = ["TAU_FALLBACK", "TAU_FRACTION", "default_tau", "ipopt_options"]
