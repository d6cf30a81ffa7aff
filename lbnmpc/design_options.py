"""The knobs of :func:`lbnmpc.design`, grouped: four frozen option objects.

``design(plant, Q, R, N)`` needs none of them; each group has the defaults the flat
keywords had:

* :class:`WOptions` — the model-error bound W (its region, margin, method, samples, the
  discretization error);
* :class:`TubeOptions` — the tube (remainder or contraction), its gain and weights, the
  remainder bound's settings, the contraction metric's;
* :class:`TerminalOptions` — the terminal ingredients (method, τ, the level search, the
  robust α, the set's shape);
* :class:`VerifyOptions` — the design-time checks (on/off, samples, certificates).

Each is validated when made (a wrong value fails there, with the field's name), shown in
the design's summary and stored in its file (``diagnostics["options"]``). The old flat
keywords (``W_margin=``, ``tube_gain=``, ``verify_samples=``, …) still work for one release
with a :class:`DeprecationWarning` that names the new form (:data:`LEGACY`).

Examples
--------
>>> from lbnmpc.design_options import TubeOptions, WOptions
>>> WOptions(margin=0.1).margin
0.1
>>> TubeOptions(kind="contraction").kind
'contraction'
>>> WOptions(margin=-1)
Traceback (most recent call last):
...
ValueError: WOptions.margin must be a finite number >= 0, got -1
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._json import to_jsonable
from .sets import Box
from .terminal_choice import TERMINAL_SETS
from .tube_choice import TUBE_GAINS, TUBES

#: ``WOptions.method``.
W_METHODS = ("auto", "optimize", "sample", "interval")
#: ``TerminalOptions.method``.
TERMINAL_METHODS = ("lqr", "lmi")
#: ``WOptions.discretization``.
DISCRETIZATIONS = (None, "rk4", "euler")


def _number(cls: str, name: str, v: Any, *, low: float = 0.0) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
            or v < low:
        raise ValueError(f"{cls}.{name} must be a finite number >= {low:g}, got {v!r}")


def _count(cls: str, name: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
        raise ValueError(f"{cls}.{name} must be an integer >= 1, got {v!r}")


def _choice(cls: str, name: str, v: Any, allowed: tuple) -> None:
    if v not in allowed:
        raise ValueError(f"{cls}.{name} must be one of {', '.join(map(repr, allowed))}, "
                         f"got {v!r}")


def _flag(cls: str, name: str, v: Any) -> None:
    if not isinstance(v, bool):
        raise ValueError(f"{cls}.{name} must be True or False, got {v!r}")


def _mapping(cls: str, name: str, v: Any) -> None:
    if v is not None and not isinstance(v, dict):
        raise ValueError(f"{cls}.{name} must be a dict or None, got {type(v).__name__}")


@dataclass(frozen=True, eq=False)
class WOptions:
    """How the model-error bound W is found (or given).

    Attributes
    ----------
    bound : Box, optional
        W itself (skips the bound; ``region_x``/``region_u`` still join the constraints).
    region_x, region_u : Box or (lower, upper), optional
        Where W is bounded (default the plant's X and U); the region joins the
        constraints, so the tube keeps the true state where W holds.
    margin : float
        Relative safety margin on the bound (0.05).
    method : {"auto", "optimize", "sample", "interval"}
        :func:`lbnmpc.tubes.bound_disturbance`'s method ("interval" certifies W).
    samples : int
        Samples of the bound (20000).
    discretization : {None, "rk4", "euler"}
        Also cover the model's discretization error against this integration.
    discretization_options : dict, optional
        Passed to :func:`lbnmpc.tubes.bound_discretization`.

    Examples
    --------
    >>> from lbnmpc.design_options import WOptions
    >>> WOptions(region_x=([-1, -1], [1, 1]), margin=0.1).margin
    0.1
    """

    bound: Box | None = None
    region_x: Any = None
    region_u: Any = None
    margin: float = 0.05
    method: str = "auto"
    samples: int = 20000
    discretization: str | None = None
    discretization_options: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.bound is not None and not isinstance(self.bound, Box):
            raise ValueError(f"WOptions.bound must be a Box, got "
                             f"{type(self.bound).__name__}")
        _number("WOptions", "margin", self.margin)
        _choice("WOptions", "method", self.method, W_METHODS)
        _count("WOptions", "samples", self.samples)
        _choice("WOptions", "discretization", self.discretization, DISCRETIZATIONS)
        _mapping("WOptions", "discretization_options", self.discretization_options)


@dataclass(frozen=True, eq=False)
class TubeOptions:
    """The tube and its settings.

    Attributes
    ----------
    kind : {"auto", "remainder", "contraction", "rpi"}
        :mod:`lbnmpc.tube_choice` ("auto": remainder and contraction, the roomier kept;
        "rpi": the tube-MPC initial constraint, :mod:`lbnmpc.tube_rpi`).
    gain : {"lqr", "terminal", "zero"} or array_like
        ``K_tube`` of the remainder tube (a matrix in lbnmpc's sign convention,
        :mod:`lbnmpc.gains`).
    Q_tube, R_tube : array_like, optional
        Weights of the "lqr" gain (default: scale-aware, :mod:`lbnmpc.scaling`).
    remainder : bool
        Bound the linearization remainder of the error dynamics (True).
    remainder_method : {None, "optimize", "interval", "sample"}
        How (None: "interval" when W is, else "optimize").
    remainder_options : dict, optional
        Passed to the remainder's fixed point.
    contraction : dict, optional
        The contraction metric's options (``rho_grid``, ``form``, ``max_vertices``,
        ``max_cost``, ``max_size``, ``terminal_radius``, ``ldi``: False keeps the
        metric's balls instead of the difference inclusion's sets).

    Examples
    --------
    >>> from lbnmpc.design_options import TubeOptions
    >>> TubeOptions(kind="rpi").kind
    'rpi'
    >>> TubeOptions(kind="fast")
    Traceback (most recent call last):
    ...
    ValueError: ...
    """

    kind: str = "auto"
    gain: Any = "lqr"
    Q_tube: Any = None
    R_tube: Any = None
    remainder: bool = True
    remainder_method: str | None = None
    remainder_options: dict[str, Any] | None = None
    contraction: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        _choice("TubeOptions", "kind", self.kind, TUBES)
        if isinstance(self.gain, str):
            _choice("TubeOptions", "gain", self.gain, TUBE_GAINS)
        _flag("TubeOptions", "remainder", self.remainder)
        _choice("TubeOptions", "remainder_method", self.remainder_method,
                (None, "optimize", "interval", "sample"))
        _mapping("TubeOptions", "remainder_options", self.remainder_options)
        _mapping("TubeOptions", "contraction", self.contraction)


@dataclass(frozen=True, eq=False)
class TerminalOptions:
    """The terminal ingredients.

    Attributes
    ----------
    method : {"lqr", "lmi"}
        K and P from the LQR and a Lyapunov equation, or from an SDP.
    tau : float, optional
        τ of eq. (8) (default :func:`~lbnmpc.terminal.default_tau` of Q).
    level_options : dict, optional
        Passed to the level search of α.
    robust_alpha : bool
        Raise α where it makes Lemma 1's terminal step hold (True).
    set : {"auto", "ellipsoid", "polytope"}
        The terminal set's shape (:mod:`lbnmpc.terminal_choice`).
    polytope_seconds : float
        Time budget of the robust terminal polytope's search over box scales (5 s; its
        report says "time budget spent" when it ran out before a scale held).
    """

    method: str = "lqr"
    tau: float | None = None
    level_options: dict[str, Any] | None = None
    robust_alpha: bool = True
    set: str = "auto"
    polytope_seconds: float = 5.0

    def __post_init__(self) -> None:
        _choice("TerminalOptions", "method", self.method, TERMINAL_METHODS)
        if self.tau is not None:
            _number("TerminalOptions", "tau", self.tau)
        _mapping("TerminalOptions", "level_options", self.level_options)
        _flag("TerminalOptions", "robust_alpha", self.robust_alpha)
        _choice("TerminalOptions", "set", self.set, TERMINAL_SETS)
        _number("TerminalOptions", "polytope_seconds", self.polytope_seconds, low=1e-3)


@dataclass(frozen=True, eq=False)
class VerifyOptions:
    """The design-time checks.

    Attributes
    ----------
    verify : bool
        Run the sampled and certified checks (True).
    samples : int
        Samples per sampled check (20000).
    certify : bool
        Also certify (ii) and the remainder by interval branch and bound (False).
    """

    verify: bool = True
    samples: int = 20000
    certify: bool = False

    def __post_init__(self) -> None:
        _flag("VerifyOptions", "verify", self.verify)
        _count("VerifyOptions", "samples", self.samples)
        _flag("VerifyOptions", "certify", self.certify)


#: Old flat keyword → (group, field) of the option objects.
LEGACY: dict[str, tuple[str, str]] = {
    "W_region_x": ("W", "region_x"), "W_region_u": ("W", "region_u"),
    "W_margin": ("W", "margin"), "W_method": ("W", "method"), "W_samples": ("W", "samples"),
    "discretization": ("W", "discretization"),
    "discretization_options": ("W", "discretization_options"),
    "tube_gain": ("tube", "gain"), "Q_tube": ("tube", "Q_tube"), "R_tube": ("tube", "R_tube"),
    "remainder": ("tube", "remainder"), "remainder_method": ("tube", "remainder_method"),
    "remainder_options": ("tube", "remainder_options"),
    "contraction_options": ("tube", "contraction"),
    "terminal_method": ("terminal", "method"), "tau": ("terminal", "tau"),
    "level_options": ("terminal", "level_options"),
    "robust_alpha": ("terminal", "robust_alpha"), "terminal_set": ("terminal", "set"),
    "verify": ("verification", "verify"), "verify_samples": ("verification", "samples"),
    "certify": ("verification", "certify"),
}
_CLASSES = {"W": WOptions, "tube": TubeOptions, "terminal": TerminalOptions,
            "verification": VerifyOptions}
#: Flat keys of a spec's ``[design]`` table that were never ``design()`` keywords.
SPEC_ONLY: dict[str, tuple[str, str]] = {
    "tube": ("tube", "kind"), "polytope_seconds": ("terminal", "polytope_seconds"),
}


def flat_key_field(key: str) -> tuple[str | None, str | None]:
    """The option group and field a flat key names (a spec's ``[design]`` key or an old
    ``design()`` keyword), or ``(None, None)`` for a ``design()`` argument of its own.

    Parameters
    ----------
    key : str

    Returns
    -------
    tuple of (str or None, str or None)

    Examples
    --------
    >>> flat_key_field("polytope_seconds"), flat_key_field("N")
    (('terminal', 'polytope_seconds'), (None, None))
    """
    return SPEC_ONLY.get(key) or LEGACY.get(key, (None, None))


@dataclass(frozen=True, eq=False)
class DesignOptions:
    """The four groups a design ran with (``Design.diagnostics["options"]``)."""

    W: WOptions
    tube: TubeOptions
    terminal: TerminalOptions
    verification: VerifyOptions

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible, one mapping per group."""
        return {g: {f.name: to_jsonable(getattr(getattr(self, g), f.name))
                    for f in dataclasses.fields(getattr(self, g))} for g in _CLASSES}

    def summary_lines(self) -> list[str]:
        """One line per group: the fields that differ from the defaults."""
        out = []
        for g, cls in _CLASSES.items():
            obj, dflt = getattr(self, g), cls()
            changed = [f"{f.name}={_short(getattr(obj, f.name))}"
                       for f in dataclasses.fields(obj)
                       if not _same(getattr(obj, f.name), getattr(dflt, f.name))]
            out.append(f"{cls.__name__}({', '.join(changed)})")
        return out


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(np.array_equal(np.asarray(a, dtype=object), np.asarray(b, dtype=object)))
    except (ValueError, TypeError):
        return a is b


def _short(v: Any) -> str:
    text = repr(to_jsonable(v))
    return text if len(text) <= 60 else text[:57] + "..."


def resolve(W: Any = None, tube: Any = "auto", terminal: Any = None,
            verification: Any = None, legacy: dict[str, Any] | None = None
            ) -> DesignOptions:
    """The option objects of one :func:`lbnmpc.design` call.

    ``W`` may be a Box (the bound itself), ``tube`` a kind string, ``verification`` a bool
    (shorthands that stay). ``legacy`` holds the old flat keywords: each is moved into its
    group with one :class:`DeprecationWarning`; an unknown keyword is a ``TypeError`` as
    Python's own, a field given both ways a ``ValueError``.

    Raises
    ------
    TypeError, ValueError
    """
    if isinstance(tube, str) and tube not in TUBES:
        raise ValueError(f"tube must be one of {', '.join(TUBES)}, got {tube!r}")
    groups: dict[str, Any] = {
        "W": WOptions(bound=W) if isinstance(W, Box) else (WOptions() if W is None else W),
        "tube": TubeOptions(kind=tube) if isinstance(tube, str) else tube,
        "terminal": TerminalOptions() if terminal is None else terminal,
        "verification": (VerifyOptions(verify=verification) if isinstance(verification, bool)
                         else VerifyOptions() if verification is None else verification),
    }
    for g, cls in _CLASSES.items():
        if not isinstance(groups[g], cls):
            raise TypeError(f"design(): {g}= must be a {cls.__name__}"
                            + (" or a Box" if g == "W" else " or a kind string" if
                               g == "tube" else " or a bool" if g == "verification" else "")
                            + f", got {type(groups[g]).__name__}")
    legacy = dict(legacy or {})
    unknown = sorted(k for k in legacy if k not in LEGACY)
    if unknown:
        raise TypeError(f"design() got an unexpected keyword argument {unknown[0]!r}")
    if legacy:
        moved: dict[str, dict[str, Any]] = {}
        for k, v in legacy.items():
            g, f = LEGACY[k]
            if not _same(getattr(groups[g], f), getattr(_CLASSES[g](), f)):
                raise ValueError(f"design(): {k}= and {g}={_CLASSES[g].__name__}({f}=...) "
                                 f"both given; pass it once, in {_CLASSES[g].__name__}")
            moved.setdefault(g, {})[f] = v
        for g, fields in moved.items():
            try:
                groups[g] = dataclasses.replace(groups[g], **fields)
            except ValueError as exc:
                # Name the keyword the caller wrote, not the field it maps to.
                msg = str(exc)
                for k, (gg, f) in LEGACY.items():
                    if gg == g and k in legacy:
                        msg = msg.replace(f"{_CLASSES[g].__name__}.{f} ", f"{k} ")
                raise ValueError(msg) from None
        new = ", ".join(f"{g}={_CLASSES[g].__name__}({', '.join(f'{f}=...' for f in fs)})"
                        for g, fs in moved.items())
        warnings.warn(f"design({', '.join(f'{k}=...' for k in legacy)}) is deprecated and "
                      f"goes in the next release: pass {new} (lbnmpc.design_options)",
                      DeprecationWarning, stacklevel=3)
    return DesignOptions(**groups)
