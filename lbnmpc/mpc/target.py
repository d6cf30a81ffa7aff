"""Offset-free learning: the set-point target recomputed on the learned model.

A set-point reference ``(x_r, u_r)`` is an equilibrium of the *nominal* model. When θ0 is
wrong, the learned model has its equilibrium for the same set point elsewhere (a
different ``u`` holds it), and the cost ``||x̂ − x_r||²_Q + ||ũ − u_r||²_R`` on the
learned trajectory trades the two off: the loop settles with an offset, with or without
learning. :class:`LearnedTarget` removes it: each time θ̂ moves, it solves the trim
``f0(x, u) + z(x, u) θ̂ = x`` with the set-point components fixed
(:func:`lbnmpc.trim`) and hands the controller the learned equilibrium as its reference.
The cost uses it; the constraints, the tube and the terminal ingredients stay on the
nominal model, as the method requires (the guarantee never depends on θ̂).

The target is kept inside the strictest tightened sets (stage N: ``X ⊖ T_N``,
``U ⊖ K_tube T_N``); a learned equilibrium outside them, or a trim that fails, is refused
and the previous target kept, recorded in :attr:`LearnedTarget.history`.

With the terminal constraint, its center is not the target but :attr:`LearnedTarget.center`:
the state the *nominal* model reaches N steps from the target under the target's input
``u_s``. When the loop rests at the target (the true and learned states at ``x_s``, the
plan ``u_s`` throughout), the nominal plan — which shares the inputs and starts at the
measured state — ends exactly there, so the resting loop is a solution of the problem
and no offset remains. A terminal set centered at the target instead pins the nominal
plan near it and the loop at a compromise (an offset of 0.044 rad on the pendulum of
``tests/test_target.py``; 0.072 rad with the nominal equilibrium of ``u_s`` as the
center, which the nominal plan only approaches). A center outside ``X ⊖ T_N`` refuses
the update.

Use it through the controller: ``LBNMPC(design, estimator, target=LearnedTarget(design,
x={"q": 0.5}))``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector
from ..plant import TrimError, trim
from ..reference import Reference


@dataclass(frozen=True)
class TargetUpdate:
    """One recomputation of the target.

    Attributes
    ----------
    theta : ndarray
        The θ̂ it was computed for.
    x, u : ndarray
        The target in force afterwards.
    accepted : bool
        Whether the learned equilibrium became the target (False: the previous one kept).
    reason : str
        Why it was refused ("" when accepted).
    """

    theta: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    accepted: bool
    reason: str


class LearnedTarget:
    """The set point's equilibrium on the learned model, as the controller's reference.

    Parameters
    ----------
    design : Design
        Supplies the plant (for the trim) and the tightened sets the target must lie in.
    x, u : mapping or array_like, optional
        The fixed components of the set point, as :func:`lbnmpc.trim` takes them
        (``x={"q": 0.5}``); the others are solved for on the model with θ̂.
    tol : float
        θ̂ must move by more than ``tol (1 + |θ̂|)`` (max norm) for a recomputation.

    Attributes
    ----------
    x, u : ndarray
        The target in force (the reference the cost uses).
    nominal : (ndarray, ndarray)
        The set point's equilibrium on the nominal model (the target after :meth:`reset`).
    center_x, center_u : ndarray
        The terminal set's center: the nominal model N steps from the target under its
        input (``center_u = u``; the target itself after :meth:`reset`, an equilibrium
        of the nominal model).
    history : list of TargetUpdate
        Every recomputation since the last :meth:`reset`, accepted or refused.

    Raises
    ------
    ValueError
        When the set point's nominal equilibrium does not exist or lies outside the
        tightened sets (the message names the trim's complaint or the sets).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design
    >>> from lbnmpc.estimator import ConcurrentLearningEstimator
    >>> from lbnmpc.mpc import LearnedTarget
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), np.eye(2), 0.1, 8, verification=VerifyOptions(verify=False))
    >>> tgt = LearnedTarget(d, x={0: 0.2})          # q = 0.2 rad on the learned model
    >>> ctrl = LBNMPC(d, ConcurrentLearningEstimator(d.plant), target=tgt, jit=False)
    >>> u = ctrl.step(np.array([0.0, 0.0]))
    >>> round(float(tgt.x[0]), 6)
    0.2
    """

    def __init__(self, design: Any, x: Mapping[Any, float] | ArrayLike | None = None,
                 u: Mapping[Any, float] | ArrayLike | None = None, *, tol: float = 1e-6):
        self.design = design
        self.plant = design.plant
        self.x_fixed, self.u_fixed = x, u
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"tol must be finite and >= 0, got {tol!r}")
        self.tol = float(tol)
        self._X = design.X_tight[-1]
        self._U = design.U_tight[-1]
        try:
            nominal = trim(self.plant, x, u)
        except TrimError as exc:
            raise ValueError(f"the set point has no equilibrium on the nominal model: "
                             f"{exc}") from exc
        why = self._outside(nominal.x, nominal.u)
        if why:
            raise ValueError(f"the set point's nominal equilibrium {why}; choose a set "
                             f"point with room in the tightened sets")
        self.nominal = (nominal.x, nominal.u)
        self.reset()

    def _outside(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> str:
        if not self._X.contains(x, tol=1e-12):
            return f"x = {np.round(x, 6).tolist()} lies outside the stage-N set X ⊖ T_N"
        if not self._U.contains(u, tol=1e-12):
            return f"u = {np.round(u, 6).tolist()} lies outside the stage-N set U ⊖ K_tube T_N"
        return ""

    def _center(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        """The nominal model's state N steps from the target under its input: where the
        nominal plan ends when the loop rests at the target."""
        xc = np.asarray(x, float)
        for _ in range(int(self.design.N)):
            xc = np.asarray(self.plant.f_nominal(xc, u), float).ravel()
        return xc

    def reset(self) -> None:
        """Back to the nominal equilibrium; forget the history."""
        self._set(*self.nominal, self.nominal[0])
        self._theta: NDArray[np.float64] | None = None
        self.history: list[TargetUpdate] = []

    def _set(self, x: NDArray[np.float64], u: NDArray[np.float64],
             center_x: NDArray[np.float64]) -> None:
        """The target and its terminal center, and their references (made once per
        change, not per controller step)."""
        self.x, self.u = x.copy(), u.copy()
        self.center_x, self.center_u = center_x.copy(), u.copy()
        self._reference = Reference.constant(self.x, self.u)
        self._center_ref = Reference.constant(self.center_x, self.center_u)

    @property
    def reference(self) -> Reference:
        """The target in force, as a set-point reference."""
        return self._reference

    @property
    def center(self) -> Reference:
        """The terminal set's center (``center_x``, ``center_u``) as a set-point
        reference."""
        return self._center_ref

    def update(self, theta: ArrayLike) -> Reference:
        """The reference for θ̂: recomputed when θ̂ has moved, else the current one.

        Parameters
        ----------
        theta : array_like
            The estimate θ̂.

        Returns
        -------
        Reference
        """
        th = as_vector(theta, "theta", self.plant.ntheta)
        if self._theta is not None and np.max(np.abs(th - self._theta), initial=0.0) <= \
                self.tol * (1.0 + np.max(np.abs(th), initial=0.0)):
            return self.reference
        self._theta = th.copy()
        try:
            t = trim(self.plant, self.x_fixed, self.u_fixed, theta=th, x_guess=self.x,
                     u_guess=self.u)
        except TrimError as exc:
            self.history.append(TargetUpdate(th, self.x.copy(), self.u.copy(), False,
                                             f"no learned equilibrium: {exc}"))
            return self.reference
        why = self._outside(t.x, t.u)
        if not why:
            cx = self._center(t.x, t.u)
            if not self._X.contains(cx, tol=1e-12):
                why = (f"the terminal center x = {np.round(cx, 6).tolist()} (the nominal "
                       f"model N steps from the target under its input) lies outside the "
                       f"stage-N set X ⊖ T_N")
        if why:
            self.history.append(TargetUpdate(th, self.x.copy(), self.u.copy(), False, why))
            return self.reference
        self._set(t.x, t.u, cx)
        self.history.append(TargetUpdate(th, self.x.copy(), self.u.copy(), True, ""))
        return self.reference
