"""A robust positively invariant error set for the tube-MPC initial constraint.

The paper re-initializes the nominal plan at the measured state, ``x̄(0) = x``; Lemma 1's
terminal step then needs Ω to absorb one model error propagated over the horizon, which
fails on most plants (``docs/results/guarantee.md``). The tube-MPC formulation of Mayne,
Seron & Raković (Automatica 41, 2005), for nonlinear plants Köhler et al. (IEEE TAC 2021),
makes the first nominal state a decision variable with ``x − x̄(0) ∈ E``, where ``E`` is
robust positively invariant for the error dynamics under the tube gain::

    e+ = A_K e + w + r,   w ∈ W, r ∈ R   (R: the linearization remainder over e ∈ E)
    A_K E ⊕ W ⊕ R ⊆ E.

The shifted previous plan is then a feasible candidate (``x(t+1) − x̄*_1 ∈ E``), the
constraints tighten by the same ``E`` at every stage, and Lemma 1's terminal step needs
only the *nominal* invariance of Ω inside ``X ⊖ E``, ``U ⊖ K_tube E``.

``E`` is built in the real eigenvector coordinates ``ξ = T^{-1} e`` of ``A_K``, where
the error dynamics are block diagonal: a real eigenvalue λ gives ``ξ_i+ = λ ξ_i + ŵ_i``,
a complex pair ``r e^{±iφ}`` the rotation-scaling ``ξ_b+ = r Rot(φ) ξ_b + ŵ_b``. Each block
gets its own shape — an interval, or a regular ``2p``-gon with ``r / cos(π / 2p) < 1`` (a
rotation maps the polygon into its circumcircle, which the polygon scaled by
``1 / cos(π / 2p)`` contains) — scaled to the smallest size that absorbs the block's
share of W::

    γ_b >= h_{Ŵ_b}(a) / (h_S(a) − h_{r Rot S}(a))   for each facet normal a of the block,

so that ``E = c_E + T (S_1 × … × S_m)`` is robust positively invariant, centered at the
fixed point of the centers ``c_E = (I − A_K)^{-1} c_W``. Its facets are the blocks'
facets (few: the initial constraint's rows in the controller). Invariance is then
re-decided on the whole set, **exactly** in closed form (every support
``h_{c + GB}(a) = a'c + ||G' a||_1``; a polytope contains ``A_K E ⊕ W`` iff no facet's
support is exceeded), up to floating-point rounding, which the relative inflation
:data:`SAFETY` covers. The mRPI set's own zonotope is tighter, but its reductions are
not invariant (for discretized plants, ``A_K`` contracts by 1–3 % a step, less than a
reduction loses).

The eigen-coordinate box is conservative where ``T`` is far from orthogonal. The sum

    E_k = ⊕_{j<k} A_K^j W ⊕ A_K^k E_0        (E_0 the block set above)

is invariant too: with ``F_k = ⊕_{j<k} A_K^j W``,
``A_K E_k ⊕ W = F_k ⊕ A_K^k (A_K E_0 ⊕ W) ⊆ F_k ⊕ A_K^k E_0 = E_k``
— exact algebra, no approximation — and tends to the
minimal RPI set as ``k`` grows. :func:`rpi_set` takes the smallest ``k`` of
:data:`STEPS` within :data:`STEP_TOL` of the best share. The controller never needs
``E_k``'s facets: it writes ``x − x̄(0) = c + G ξ``, ``|ξ| <= 1`` (one variable per
generator).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..sets import Box, HPolytope, Zonotope

#: Relative inflation of each block's scale over the smallest invariant one: covers the
#: rounding of the closed-form supports, so the stored set is invariant with room to spare.
SAFETY = 1e-9
#: Most sides ``2p`` of a complex block's polygon.
MAX_SIDES = 48
#: The numbers of summed steps ``k`` tried.
STEPS = (0, 5, 10, 20, 40, 80)
#: A larger ``k`` is taken only when it lowers the lost share by more than this.
STEP_TOL = 0.01
#: Most generators of ``E`` (stage-0 variables of the controller).
MAX_GENERATORS = 240


class RPIInfeasibleError(ValueError):
    """No robust positively invariant ``E`` of this construction (message names why)."""


@dataclass(frozen=True, eq=False)
class RPISet:
    """Result of :func:`rpi_set`.

    Attributes
    ----------
    set : Zonotope
        ``E = ⊕_{j<k} A_K^j W ⊕ A_K^k E_0`` with ``A_K E ⊕ W ⊆ E``.
    base : Zonotope
        ``E_0``, the eigen-block set.
    facets : HPolytope
        ``E_0`` in halfspace form (its invariance is decided on these facets).
    steps : int
        ``k``.
    blocks : list of dict
        Per eigen-block: ``{"kind": "real" | "complex", "modulus", "sides", "scale"}``.
    margin : float
        Smallest ``(h_{E_0}(a) − h_{A_K E_0 ⊕ W}(a)) / h_{E_0 − c}(a)`` over E_0's facets
        (>= 0: ``E_0`` invariant, hence ``E``; exact closed forms).
    lost : float
        Largest share of a bound's room (``X``, ``U`` around ``x_e``, ``u_e``) that ``E``
        and ``K_tube E`` take.
    seconds : float
    """

    set: Zonotope
    base: Zonotope
    facets: HPolytope
    steps: int
    blocks: list[dict[str, Any]]
    margin: float
    lost: float
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (without the sets)."""
        return {"margin": self.margin, "lost": self.lost, "blocks": self.blocks,
                "steps": self.steps,
                "n_facets": int(self.facets.H.shape[0]),
                "n_generators": int(self.set.n_generators), "seconds": self.seconds}


def eigen_blocks(A: NDArray[np.float64]) -> tuple[NDArray[np.float64], list[tuple[int, ...]]]:
    """The real basis ``T`` in which ``A`` is block diagonal (1×1 real eigenvalues, 2×2
    rotation-scalings ``[[a, b], [−b, a]]`` for complex pairs), and the blocks' columns.

    Raises
    ------
    RPIInfeasibleError
        ``A`` is not diagonalizable in a well-conditioned basis.
    """
    lam, V = np.linalg.eig(A)
    cols: list[NDArray[np.float64]] = []
    blocks: list[tuple[int, ...]] = []
    used: set[int] = set()
    for i, li in enumerate(lam):
        if i in used:
            continue
        used.add(i)
        if abs(li.imag) <= 1e-12 * max(1.0, abs(li)):
            v = V[:, i].real
            blocks.append((len(cols),))
            cols.append(v / np.linalg.norm(v))
            continue
        j = next((k for k in range(len(lam)) if k not in used
                  and abs(lam[k] - np.conj(li)) <= 1e-9 * max(1.0, abs(li))), None)
        if j is None:
            raise RPIInfeasibleError("A_K's complex eigenvalues are not in conjugate pairs")
        used.add(j)
        # Re v, Im v scaled together (not each to unit norm): then T^-1 A T is exactly
        # [[a, b], [-b, a]] on this block, a rotation-scaling.
        v = V[:, i] if li.imag < 0 else np.conj(V[:, i])
        s = np.linalg.norm(np.concatenate([v.real, v.imag]))
        blocks.append((len(cols), len(cols) + 1))
        cols += [v.real / s, v.imag / s]
    T = np.array(cols).T
    if np.linalg.cond(T) > 1e8:
        raise RPIInfeasibleError(f"A_K has no well-conditioned eigenbasis (condition number "
                                 f"{np.linalg.cond(T):.3g}): a repeated or defective "
                                 f"eigenvalue; perturb the tube weights")
    return T, blocks


def _polygon(sides_half: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Generators (2 × p) and unit facet normals (2p × 2) of the regular 2p-gon of
    inradius 1."""
    p = sides_half
    ang = np.arange(p) * np.pi / p
    side = 2 * np.tan(np.pi / (2 * p))
    G = side * np.vstack([np.cos(ang), np.sin(ang)])
    nrm = np.vstack([-np.sin(ang), np.cos(ang)]).T
    return G, np.vstack([nrm, -nrm])


def invariance_margin(A_K: ArrayLike, E: Zonotope, W: Box, H: ArrayLike) -> float:
    """``min_a (h_E(a) − h_{A_K E ⊕ W}(a)) / h_{E − c}(a)`` over the facet normals ``H``
    of ``E`` (exact closed forms; >= 0 iff ``A_K E ⊕ W ⊆ E``, up to rounding).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box, Zonotope
    >>> E = Zonotope(np.zeros(1), np.array([[2.0]]))
    >>> H = np.array([[1.0], [-1.0]])
    >>> round(invariance_margin([[0.5]], E, Box([-1.0], [1.0]), H), 6)   # 2 >= 0.5·2 + 1
    0.0
    """
    A = np.asarray(A_K, float)
    H = np.asarray(H, float)
    hG = np.abs(H @ E.G).sum(axis=1)
    hE = H @ E.c + hG
    hAE = H @ (A @ E.c) + np.abs(H @ (A @ E.G)).sum(axis=1)
    hW = H @ W.center + np.abs(H) @ ((W.ub - W.lb) / 2)
    return float(np.min((hE - hAE - hW) / hG))


def lost_share(E: Zonotope, K: NDArray[np.float64], X: Box, U: Box, x_e: NDArray,
               u_e: NDArray) -> float:
    """Largest share of a bound's room (around ``x_e``, ``u_e``) ``E``, ``K E`` take."""
    out = 0.0
    for c, G, S, m in ((E.c, E.G, X, x_e), (K @ E.c, K @ E.G, U, u_e)):
        h = np.abs(G).sum(axis=1)
        out = max(out, float(np.max((c + h) / np.maximum(S.ub - m, 1e-300))),
                  float(np.max((h - c) / np.maximum(m - S.lb, 1e-300))))
    return out


def rpi_set(A_K: ArrayLike, W: Box, K_tube: ArrayLike, X: Box, U: Box,
            x_e: ArrayLike, u_e: ArrayLike, *, steps: tuple[int, ...] = STEPS) -> RPISet:
    """The robust positively invariant ``E`` of ``e+ = A_K e + w``, ``w ∈ W`` (module
    docstring), and the share of ``X``, ``U`` it takes.

    Parameters
    ----------
    A_K : array_like, shape (nx, nx)
        Schur-stable error dynamics ``A + B K_tube``.
    W : Box
        The one-step disturbance (model error ⊕ remainder).
    K_tube : array_like, shape (nu, nx)
    X, U : Box
        The constraint boxes the share is measured on (rooms around ``x_e``, ``u_e``).
    x_e, u_e : array_like
    steps : tuple of int
        The ``k`` tried (module docstring).

    Returns
    -------
    RPISet

    Raises
    ------
    RPIInfeasibleError
        ``A_K`` is not Schur-stable or not diagonalizable in a well-conditioned basis.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> A_K = np.array([[0.9, 0.2], [-0.2, 0.9]])          # a damped rotation
    >>> r = rpi_set(A_K, Box([-0.01, -0.01], [0.01, 0.01]), np.zeros((1, 2)),
    ...             Box([-1, -1], [1, 1]), Box([-1], [1]), [0, 0], [0])
    >>> r.margin >= 0, r.blocks[0]["kind"], r.lost < 0.2
    (True, 'complex', True)
    """
    t0 = time.perf_counter()
    A = np.asarray(A_K, float)
    K = np.asarray(K_tube, float)
    n = A.shape[0]
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if rho >= 1:
        raise RPIInfeasibleError(f"A_K = A + B K_tube is not Schur-stable (spectral radius "
                                 f"{rho:.6g}): no invariant error set exists")
    T, blocks = eigen_blocks(A)
    Ti = np.linalg.inv(T)
    Ab = Ti @ A @ T
    # The disturbance in eigen coordinates, T^-1 W: a zonotope; its projection on a
    # block contains what reaches that block.
    Gw = Ti * ((W.ub - W.lb) / 2)
    c = np.linalg.solve(np.eye(n) - A, W.center)
    G_parts, H_parts, info = [], [], []
    for cols in blocks:
        idx = list(cols)
        Ab_b = Ab[np.ix_(idx, idx)]
        if len(idx) == 1:
            Gs, Hs = np.ones((1, 1)), np.array([[1.0], [-1.0]])
            r_b = abs(float(Ab_b[0, 0]))
            sides = 2
        else:
            r_b = float(np.sqrt(abs(np.linalg.det(Ab_b))))
            # the fewest sides whose polygon keeps half the contraction margin
            p = 2
            while p < MAX_SIDES // 2 and r_b / np.cos(np.pi / (2 * p)) > 1 - (1 - r_b) / 2:
                p += 1
            if r_b / np.cos(np.pi / (2 * p)) >= 1:
                raise RPIInfeasibleError(
                    f"a complex pair of A_K has modulus {r_b:.6f}: no polygon of at most "
                    f"{MAX_SIDES} sides contracts; a stiffer tube gain (Q_tube) damps it")
            Gs, Hs = _polygon(p)
            sides = 2 * p
        hS = np.abs(Hs @ Gs).sum(axis=1)
        hAS = np.abs(Hs @ (Ab_b @ Gs)).sum(axis=1)
        hW = np.abs(Hs @ Gw[idx, :]).sum(axis=1)
        g = float(np.max(hW / (hS - hAS))) * (1 + SAFETY)
        g = max(g, 1e-300)
        Gfull = np.zeros((n, Gs.shape[1]))
        Gfull[idx, :] = Gs * g
        Hfull = np.zeros((Hs.shape[0], n))
        Hfull[:, idx] = Hs
        G_parts.append(Gfull)
        H_parts.append(Hfull)
        info.append({"kind": "real" if len(idx) == 1 else "complex", "modulus": r_b,
                     "sides": sides, "scale": g})
    E0 = Zonotope(c, T @ np.hstack(G_parts))
    H = np.vstack(H_parts) @ Ti
    H = H / np.linalg.norm(H, axis=1, keepdims=True)
    h = H @ c + np.abs(H @ E0.G).sum(axis=1)
    margin = invariance_margin(A, E0, W, H)
    x_e, u_e = np.asarray(x_e, float), np.asarray(u_e, float)
    best = None
    for k in steps:
        E = summed(A, W, E0, k)
        if E.n_generators > MAX_GENERATORS:
            break
        lost = lost_share(E, K, X, U, x_e, u_e)
        if best is None or lost < best[1] - STEP_TOL:
            best = (k, lost, E)
    assert best is not None
    k, lost, E = best
    return RPISet(E, E0, HPolytope(H, h), k, info, margin, lost, time.perf_counter() - t0)


def summed(A_K: ArrayLike, W: Box, E0: Zonotope, k: int) -> Zonotope:
    """``⊕_{j<k} A_K^j W ⊕ A_K^k E_0`` (exact zonotope; invariant when ``E_0`` is)."""
    A = np.asarray(A_K, float)
    hw = (W.ub - W.lb) / 2
    Gw = np.diag(hw)[:, hw > 0]
    blocks, Aj = [], np.eye(A.shape[0])
    for _ in range(int(k)):
        blocks.append(Aj @ Gw)
        Aj = A @ Aj
    # the centers: c_E0 is the fixed point, so A^k c + Σ_j A^j c_W = c again
    return Zonotope(E0.c, np.hstack([*blocks, Aj @ E0.G]))
