"""Where Lemma 1's terminal step fails: the smallest change of one knob that makes it hold,
measured by a re-design.

A design whose ``robust_terminal`` check fails keeps its constraints only while the
online problem stays feasible (recursive feasibility is not established). Which change
would establish it is not something a bound can say: :func:`knob_search` re-designs the
spec with one knob changed at a time, in increasing steps, and reports every try's
verdict and margin (the check's own: ``>= 0`` holds):

* ``"N"``: the horizon × 0.5, 0.75, 1.5, 2 (a longer one shrinks the tube's last gap
  ``E_{N−1}`` and grows the tube, a shorter one the reverse);
* ``"Theta"``: the parameter box's margins beyond θ0 and the true θ shrunk to 50 %, 25 %,
  0 % (W shrinks with them);
* ``"tube"``: the contraction tube with its own terminal set;
* ``"Theta_width"``: the whole parameter box shrunk around θ0 to 0.5 … 0.01 of its width
  (the true θ its midpoint), with the robust terminal polytope (``terminal_set =
  "polytope"``, :data:`POLYTOPE_SECONDS` for its search): how well θ must be known.

Per knob the values are tried in the order above until one holds; the first knob (in
the order asked for) whose try holds is the report's ``first_that_holds``. Each try is a
whole design: a search costs up to a few minutes (``lbnmpc knobs SPEC`` prints a line
per try as it goes).
"""

from __future__ import annotations

import copy
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: The knobs and their values, smallest change first.
KNOBS: dict[str, tuple[Any, ...]] = {
    "N": (0.5, 0.75, 1.5, 2.0),
    "Theta": (0.5, 0.25, 0.0),
    "tube": ("contraction",),
    "Theta_width": (0.5, 0.25, 0.1, 0.05, 0.03, 0.01),
}
#: Time budget of each ``Theta_width`` re-design's polytope search (a design's default is
#: 5 s; the quadrotor's holding polytope took 40 s).
POLYTOPE_SECONDS = 60.0


@dataclass(frozen=True)
class KnobTry:
    """One re-design of :func:`knob_search`.

    Attributes
    ----------
    knob : str or None
        The knob changed (None: the spec as given).
    value : float or str or None
        Its value (a factor, a share, or ``"contraction"``).
    designs : bool
        The design succeeded.
    holds : bool
        Its ``robust_terminal`` check holds.
    margin : float or None
        That check's margin (``>= 0`` holds).
    label : str
        That check's label, or the design's error.
    seconds : float
        Time of the re-design.
    W_max_half_width : float or None
        The largest half-width of the design's W.
    box_scale : float or None
        The robust terminal polytope's box scale, where one was computed.
    """

    knob: str | None
    value: Any
    designs: bool
    holds: bool
    margin: float | None
    label: str
    seconds: float
    W_max_half_width: float | None = None
    box_scale: float | None = None

    def change(self) -> str:
        """The change in words (``"Θ width × 0.03 around θ0"``).

        Returns
        -------
        str
        """
        v = self.value
        if self.knob == "Theta":
            return f"Θ margins {100 * float(v):g} %"
        return {None: "the spec as given", "N": f"N × {v}", "tube": f"tube = {v}",
                "Theta_width": f"Θ width × {v} around θ0"}[self.knob]

    def verdict(self) -> str:
        """``"holds, margin …"``, ``"fails, margin …"`` or ``"does not design"``.

        Returns
        -------
        str
        """
        if not self.designs:
            return "does not design"
        m = "" if self.margin is None else f", margin {self.margin:.3g}"
        return ("holds" if self.holds else "fails") + m


@dataclass(frozen=True)
class KnobReport:
    """Result of :func:`knob_search`.

    Attributes
    ----------
    default : KnobTry
        The spec as given.
    tries : tuple of KnobTry
        Every re-design, in the order made (empty when the default holds).
    first_that_holds : KnobTry or None
        The smallest change that makes the check hold, of the first knob that has one.
    """

    default: KnobTry
    tries: tuple[KnobTry, ...]
    first_that_holds: KnobTry | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form.

        Returns
        -------
        dict
        """
        f = self.first_that_holds
        return {"default": asdict(self.default), "tries": [asdict(t) for t in self.tries],
                "first_that_holds": None if f is None else {"knob": f.knob,
                                                            "value": f.value}}

    def to_text(self) -> str:
        """A line per try and the answer.

        Returns
        -------
        str
        """
        lines = [f"default: {self.default.verdict()}"]
        lines += [f"{t.change()}: {t.verdict()} ({t.seconds:.1f} s)" for t in self.tries]
        f = self.first_that_holds
        lines.append("smallest change that holds: " + (
            "— (holds with the defaults)" if self.default.holds else
            "none of these" if f is None else f.change()))
        return "\n".join(lines)


def _theta_margins(lo, hi, theta0, theta_true, share: float):
    """``[a − s (a − lo), b + s (hi − b)]``, ``[a, b]`` the hull of θ0 and the true θ."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    a = np.minimum(theta0, theta_true)
    b = np.maximum(theta0, theta_true)
    return a - share * (a - lo), b + share * (hi - b)


def _theta_width(lo, hi, theta0, f: float):
    """Θ shrunk around θ0 to the share f of its width, and its midpoint."""
    lo, hi, th0 = (np.asarray(v, float) for v in (lo, hi, theta0))
    nl, nh = th0 - f * (th0 - lo), th0 + f * (hi - th0)
    return nl, nh, (nl + nh) / 2


def changed_spec(spec: dict[str, Any], knob: str | None, value: Any) -> dict[str, Any]:
    """A copy of ``spec`` with one knob changed (``verify`` off: the checks that matter
    here are the design's own).

    Parameters
    ----------
    spec : dict
        A loaded spec (:func:`lbnmpc.spec.load_spec`).
    knob : str or None
        A key of :data:`KNOBS`, or None for the spec as given.
    value
        The knob's value.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        For an unknown knob, or a Θ knob on a spec without ``theta_box``.

    Examples
    --------
    >>> s = {"plant": {"theta_nominal": 1.0, "theta_box": {"lower": [0.0], "upper": [4.0]}},
    ...      "design": {"N": 10}}
    >>> changed_spec(s, "Theta_width", 0.5)["plant"]["theta_box"]
    {'lower': [0.5], 'upper': [2.5]}
    """
    if knob is not None and knob not in KNOBS:
        raise ValueError(f"knob must be one of {', '.join(KNOBS)}, got {knob!r}")
    s = copy.deepcopy(spec)
    s["design"]["verify"] = False
    pl = s["plant"]
    if knob in ("Theta", "Theta_width") and "theta_box" not in pl:
        raise ValueError(f"the knob {knob!r} needs plant.theta_box in the spec")
    if knob == "N":
        s["design"]["N"] = max(1, int(round(s["design"]["N"] * value)))
    elif knob == "Theta":
        th0 = np.asarray(pl["theta_nominal"], float)
        lo, hi = _theta_margins(pl["theta_box"]["lower"], pl["theta_box"]["upper"], th0,
                                np.asarray(pl.get("theta_true", th0), float), value)
        pl["theta_box"] = {"lower": lo.tolist(), "upper": hi.tolist()}
    elif knob == "tube":
        s["design"]["tube"] = value
    elif knob == "Theta_width":
        lo, hi, mid = _theta_width(pl["theta_box"]["lower"], pl["theta_box"]["upper"],
                                   pl["theta_nominal"], value)
        pl["theta_box"] = {"lower": lo.tolist(), "upper": hi.tolist()}
        if "theta_true" in pl:
            pl["theta_true"] = mid.tolist() if mid.size > 1 else float(mid[0])
        s["design"]["terminal_set"] = "polytope"
        s["design"]["polytope_seconds"] = POLYTOPE_SECONDS
    return s


def redesign(spec: dict[str, Any], knob: str | None = None, value: Any = None) -> KnobTry:
    """Design ``spec`` with one knob changed; the robust terminal check's verdict.

    Parameters
    ----------
    spec : dict
    knob : str or None
    value
        As for :func:`changed_spec`.

    Returns
    -------
    KnobTry
        ``designs=False`` with the error as its label when the design fails.
    """
    from .spec import design_from_spec

    t0 = time.perf_counter()
    s = changed_spec(spec, knob, value)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d = design_from_spec(s)
    except ValueError as exc:
        return KnobTry(knob, value, False, False, None, " ".join(str(exc).split())[:200],
                       time.perf_counter() - t0)
    rob = d.diagnostics["checks"]["robust_terminal"]
    margin = rob.get("margin")
    return KnobTry(knob, value, True, bool(rob["holds"]),
                   None if margin is None else float(margin), rob.get("label", "")[:200],
                   time.perf_counter() - t0, float(np.max((d.W.ub - d.W.lb) / 2)),
                   (d.diagnostics.get("terminal_polytope") or {}).get("scale"))


def knob_search(spec: dict[str, Any], knobs: tuple[str, ...] = tuple(KNOBS), *,
                on_try: Callable[[KnobTry], None] | None = None) -> KnobReport:
    """The smallest change of one knob that makes Lemma 1's terminal step hold.

    Parameters
    ----------
    spec : dict
        A loaded spec (:func:`lbnmpc.spec.load_spec`).
    knobs : tuple of str
        Keys of :data:`KNOBS`, in the order to try them.
    on_try : callable, optional
        Called with each :class:`KnobTry` as it is made (progress).

    Returns
    -------
    KnobReport

    Raises
    ------
    ValueError
        For an unknown knob, or a Θ knob on a spec without ``theta_box`` (before any
        design).

    Examples
    --------
    >>> from lbnmpc.spec import load_spec                        # doctest: +SKIP
    >>> r = knob_search(load_spec("examples/cart_pole.toml"))   # doctest: +SKIP
    >>> r.first_that_holds.change()                              # doctest: +SKIP
    'Θ width × 0.03 around θ0'
    """
    unknown = [k for k in knobs if k not in KNOBS]
    if unknown:
        raise ValueError(f"knob must be one of {', '.join(KNOBS)}, got {unknown[0]!r}")
    if any(k.startswith("Theta") for k in knobs) and "theta_box" not in spec["plant"]:
        # before the first design, not after it (each one takes seconds)
        raise ValueError("the Θ knobs need plant.theta_box in the spec; pass knobs "
                         "without them (N, tube)")
    report = on_try or (lambda t: None)
    base = redesign(spec)
    report(base)
    tries: list[KnobTry] = []
    found = None
    if not base.holds:
        for knob in knobs:
            for v in KNOBS[knob]:
                t = redesign(spec, knob, v)
                report(t)
                tries.append(t)
                if t.holds:
                    found = found or t
                    break  # the smallest value of this knob; on to the next knob
    return KnobReport(base, tuple(tries), found)


__all__ = ["KNOBS", "POLYTOPE_SECONDS", "KnobReport", "KnobTry", "changed_spec", "knob_search",
           "redesign"]
