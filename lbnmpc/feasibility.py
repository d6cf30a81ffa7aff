"""Where a design's room goes: per bound, the room around the equilibrium, what the tube
takes at each stage, the binding bound and what each knob would give back.

For every row ``H_i x <= h_i`` of X (and of U) the report lists

* the **room** ``h_i − H_i x_e`` (for a box: the distance from ``x_e`` to that bound, in
  the state's units);
* the **offsets** ``h_{T_k}(H_i)`` that stage k's tightening subtracts (the design's
  :class:`~lbnmpc.tubes.Tightening`, the sound tube with the remainder), and the room
  left at stage N;
* the **linear part** of the stage-N offset, ``Σ_{j<N} H_i A_K^j c + |H_i A_K^j| w`` for
  ``W = c ⊕ [−w, w]`` (for input rows the direction is ``H^u_i K_tube``), and the share
  each component of W has in it — which model error eats the room;
* the **knobs**, each measured, not guessed: a horizon one stage shorter (the design's
  own offsets at stage N−1, exact); W 10 % smaller (a smaller W region, a smaller Θ or a
  smaller Ts: the linear tube re-evaluated with ``0.9 w``); the tube gain's input weight
  ``R_tube`` times 10 and divided by 10 (the LQR gain and the linear tube re-evaluated).
  The linear-tube knobs give the change of the linear part, which is what the remainder
  grows from; the remainder's own share is ``offset − linear`` in the table.

The **binding** row is the one with the smallest share of its room left at stage N:
rooms of different states are in different units, so only the share compares them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Factor of the "W smaller" knob.
W_FACTOR = 0.9
#: Factors of the tube-gain knob (R_tube times these).
R_TUBE_FACTORS = (10.0, 0.1)


@dataclass(frozen=True)
class BoundRoom:
    """One row of X or U and where its room goes.

    Attributes
    ----------
    kind : {"state", "input", "path"}
    label : str
        ``"q ≤ 2.5"`` for a box row (by name), ``"X row 3"`` otherwise.
    component : str or None
        The state or input a box row bounds.
    unit : str
        Its unit ("" when the plant has none).
    bound : float
        The original bound (for a lower box bound: the lower value itself).
    center : float
        ``x_e`` (``u_e``) in the row's direction, as signed as ``bound``.
    room : float
        ``h_i − H_i x_e`` (>= 0 when the equilibrium is inside).
    offsets : tuple of float
        ``h_{T_k}(H_i)`` for ``k = 0..N``, from the design's tightening.
    linear_offset : float
        The stage-N offset of the linear tube ``⊕_{j<N} A_K^j W`` (for a path row: its
        certified offset ``c_N``).
    w_shares : tuple of float
        Share of the linear offset's width part due to each component of W (sums to 1
        when the row is tightened at all).
    knobs : tuple of (str, float)
        ``(knob, change of the room left at stage N)``, > 0 gives room back.
    """

    kind: str
    label: str
    component: str | None
    unit: str
    bound: float
    center: float
    room: float
    offsets: tuple[float, ...]
    linear_offset: float
    w_shares: tuple[float, ...]
    knobs: tuple[tuple[str, float], ...]

    @property
    def left(self) -> float:
        """Room left at stage N: ``room − offsets[N]`` (< 0: the stage-N set misses x_e)."""
        return self.room - self.offsets[-1]

    @property
    def left_share(self) -> float:
        """``left / room``: the unit-free measure the binding row is chosen by."""
        return self.left / self.room if self.room > 0 else -np.inf

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form (:meth:`from_dict` inverts it)."""
        return {"kind": self.kind, "label": self.label, "component": self.component,
                "unit": self.unit, "bound": self.bound, "center": self.center,
                "room": self.room, "offsets": list(self.offsets),
                "linear_offset": self.linear_offset, "w_shares": list(self.w_shares),
                "knobs": [list(k) for k in self.knobs]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BoundRoom:
        """Inverse of :meth:`to_dict`."""
        return cls(kind=data["kind"], label=data["label"], component=data["component"],
                   unit=data["unit"], bound=float(data["bound"]),
                   center=float(data["center"]), room=float(data["room"]),
                   offsets=tuple(float(v) for v in data["offsets"]),
                   linear_offset=float(data["linear_offset"]),
                   w_shares=tuple(float(v) for v in data["w_shares"]),
                   knobs=tuple((str(k), float(v)) for k, v in data["knobs"]))


@dataclass(frozen=True)
class FeasibilityReport:
    """Per bound of X and U: the room, the tube's share, the binding one, the knobs.

    Attributes
    ----------
    N : int
        Horizon of the design.
    rows : tuple of BoundRoom
        The state rows, then the input rows.
    w_names : tuple of str
        The components of W (the state names), for :attr:`BoundRoom.w_shares`.
    """

    N: int
    rows: tuple[BoundRoom, ...]
    w_names: tuple[str, ...]

    @property
    def binding(self) -> BoundRoom:
        """The row with the smallest share of its room left at stage N."""
        return min(self.rows, key=lambda r: r.left_share)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form, stored in ``Design.diagnostics["feasibility"]``."""
        return {"N": self.N, "w_names": list(self.w_names),
                "rows": [r.to_dict() for r in self.rows]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeasibilityReport:
        """Inverse of :meth:`to_dict`."""
        return cls(N=int(data["N"]), w_names=tuple(data["w_names"]),
                   rows=tuple(BoundRoom.from_dict(r) for r in data["rows"]))

    def to_text(self) -> str:
        """The table ``lbnmpc design`` prints: one line per bound, the binding one
        marked, the knobs as the room they give back at stage N."""
        N = self.N
        mid = max(N // 2, 1)
        knob_names = [k for k, _ in self.rows[0].knobs] if self.rows else []
        head = (f"{'bound':<24s} {'room':>10s} {f'T_{mid}':>10s} {f'T_{N}':>10s} "
                f"{'left':>10s} {'left%':>6s} {'linear':>10s} " +
                " ".join(f"{k:>11s}" for k in knob_names) + "  most of W from")
        lines = [f"Feasibility at stage N = {N}: room from x_e/u_e to each bound, what the "
                 f"tube takes (T_k offsets), what is left, and the room each knob gives "
                 f"back at stage N (linear tube ⊕ A_K^j W re-evaluated; 'N-1' exact)", head]
        b = self.binding
        for r in self.rows:
            unit = f" [{r.unit}]" if r.unit else ""
            label = (r.label + unit)[:24]
            top = int(np.argmax(r.w_shares)) if r.w_shares and max(r.w_shares) > 0 else None
            src = ("-" if top is None else
                   f"{self.w_names[top]} ({100 * r.w_shares[top]:.0f} %)")
            mark = "  <- binding" if r is b else ""
            # a path row has only the horizon knob (its offsets are not a linear tube's)
            kv = dict(r.knobs)
            cells = [f"{kv[k]:+11.3g}" if k in kv else f"{'·':>11s}" for k in knob_names]
            if r.kind == "path":
                src = "(nonlinear: certified bound of g over the gaps)"
            lines.append(
                f"{label:<24s} {r.room:10.4g} {r.offsets[mid]:10.4g} {r.offsets[-1]:10.4g} "
                f"{r.left:10.4g} {100 * r.left_share:5.1f}% {r.linear_offset:10.4g} "
                + " ".join(cells) + f"  {src}{mark}")
        lines.append(f"binding: {b.label} ({b.kind}) keeps {100 * b.left_share:.1f} % of "
                     f"its room at stage N; "
                     + "; ".join(f"{k}: {v:+.3g}" for k, v in b.knobs))
        return "\n".join(lines)


def _box_rows(H: NDArray[np.float64]) -> bool:
    n = H.shape[1]
    return H.shape[0] == 2 * n and np.array_equal(H, np.vstack([np.eye(n), -np.eye(n)]))


def _linear_offsets(A_K: NDArray[np.float64], K: NDArray[np.float64], c: NDArray[np.float64],
                    w: NDArray[np.float64], N: int, HX: NDArray[np.float64],
                    HU: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Stage-N supports of ``⊕_{j<N} A_K^j W`` in the rows of X and of U K, and the width
    part split by component of W (rows × nx)."""
    D = np.vstack([HX, HU @ K])
    off = np.zeros(D.shape[0])
    parts = np.zeros((D.shape[0], A_K.shape[0]))
    M = np.eye(A_K.shape[0])
    for _ in range(int(N)):
        DM = D @ M
        off += DM @ c
        parts += np.abs(DM) * w
        M = A_K @ M
    return off + parts.sum(axis=1), parts


def feasibility_report(plant: Any, A: NDArray[np.float64], B: NDArray[np.float64],
                       K_tube: NDArray[np.float64], W: Any, tightening: Any, N: int,
                       Q_tube: NDArray[np.float64] | None = None,
                       R_tube: NDArray[np.float64] | None = None, *,
                       path: Any = None) -> FeasibilityReport:
    """The report of a design (see the module docstring).

    Parameters
    ----------
    plant : Plant
        Supplies ``x_e``, ``u_e``, the names and units.
    A, B : ndarray
        The linearization at the equilibrium.
    K_tube : ndarray
        The tube gain.
    W : Box
        The model-error bound.
    tightening : Tightening
        The design's tightened sets (their rows plus offsets are the original sets).
    N : int
        Horizon.
    Q_tube, R_tube : ndarray, optional
        The LQR weights ``K_tube`` came from; without them the tube-weight knobs are
        left out (a gain given as a matrix, or the terminal gain).
    path : PathTightening, optional
        The nonlinear path constraints' tightening (:mod:`lbnmpc.tubes.path`): one row
        each (kind ``"path"``), room ``−g(x_e, u_e)``, offsets ``c_k``, the horizon knob.

    Returns
    -------
    FeasibilityReport
    """
    from .terminal import lqr_gain

    tg = tightening
    HX, HU = np.asarray(tg.X[0].H, float), np.asarray(tg.U[0].H, float)
    hX = np.asarray(tg.X[0].h, float) + np.asarray(tg.offsets_x[0], float)
    hU = np.asarray(tg.U[0].h, float) + np.asarray(tg.offsets_u[0], float)
    c, w = np.asarray(W.center, float), np.asarray(W.radius, float)
    A_K = A + B @ K_tube
    lin, parts = _linear_offsets(A_K, K_tube, c, w, N, HX, HU)
    knobs: list[tuple[str, NDArray[np.float64]]] = []
    offs = np.hstack([np.asarray(tg.offsets_x, float), np.asarray(tg.offsets_u, float)])
    if N > 1:
        knobs.append(("N-1", offs[N] - offs[N - 1]))
    lin_w, _ = _linear_offsets(A_K, K_tube, c, W_FACTOR * w, N, HX, HU)
    knobs.append((f"W x{W_FACTOR:g}", lin - lin_w))
    if Q_tube is not None and R_tube is not None:
        for f in R_TUBE_FACTORS:
            name = f"R_tube x{f:g}"
            try:
                Kf = lqr_gain(A, B, Q_tube, f * np.asarray(R_tube, float))
            except (ValueError, np.linalg.LinAlgError):
                knobs.append((name, np.full(lin.shape, np.nan)))
                continue
            if np.max(np.abs(np.linalg.eigvals(A + B @ Kf))) >= 1:
                knobs.append((name, np.full(lin.shape, np.nan)))  # no stable tube
                continue
            lin_f, _ = _linear_offsets(A + B @ Kf, Kf, c, w, N, HX, HU)
            knobs.append((name, lin - lin_f))
    rows: list[BoundRoom] = []
    units_x = plant.state_units or ("",) * plant.nx
    units_u = plant.input_units or ("",) * plant.nu
    for kind, H, h, center, names, units, base in (
            ("state", HX, hX, plant.x_e, plant.state_names, units_x, 0),
            ("input", HU, hU, plant.u_e, plant.input_names, units_u, HX.shape[0])):
        box = _box_rows(H)
        n = H.shape[1]
        for i in range(H.shape[0]):
            g = base + i
            room = float(h[i] - H[i] @ center)
            if box:
                j, lower = i % n, i >= n
                comp, unit = names[j], units[j]
                bound = float(-h[i] if lower else h[i])
                label = f"{comp} {'≥' if lower else '≤'} {bound:.6g}"
                ctr = float(center[j])
            else:
                comp, unit, bound, ctr = None, "", float(h[i]), float(H[i] @ center)
                label = f"{'X' if kind == 'state' else 'U'} row {i}"
            width = parts[g].sum()
            shares = tuple(float(v) for v in (parts[g] / width if width > 0
                                              else np.zeros_like(parts[g])))
            rows.append(BoundRoom(
                kind=kind, label=label, component=comp, unit=unit, bound=bound,
                center=ctr, room=room, offsets=tuple(float(v) for v in offs[:, g]),
                linear_offset=float(lin[g]), w_shares=shares,
                knobs=tuple((k, float(v[g])) for k, v in knobs)))
    for i, name in enumerate(() if path is None else path.names):
        c = np.asarray(path.offsets[:, i], float)
        rows.append(BoundRoom(
            kind="path", label=f"{name} ≤ 0", component=None, unit="",
            bound=0.0, center=float(path.g_e[i]), room=float(-path.g_e[i]),
            offsets=tuple(float(v) for v in c), linear_offset=float(c[-1]), w_shares=(),
            knobs=(("N-1", float(c[-1] - c[-2])),) if N > 1 else ()))
    return FeasibilityReport(N=int(N), rows=tuple(rows), w_names=tuple(plant.state_names))
