"""TOML design specs: strict parsing (unknown keys are errors) and spec → Plant → Design.

A spec has three tables::

    [plant]       name = one of PLANTS (two_link_manipulator, chen_allgower, cart_pole,
                  quadrotor, cstr), plus that plant's options; or a user plant,
                  factory = "package.module:function" and options = { ... } (its keyword
                  arguments; see :mod:`lbnmpc.plant_factory`)
    [design]      N, Q, R, tau, tube_gain, Q_tube, R_tube, W_margin, W_method,
                  W_region_x, W_region_u, terminal_method, verify, verify_samples, seed,
                  discretization
    [simulation]  steps, x0, solver, soft, penalty, integrator, seed

Every error names the key path (``design.Q``) and what is allowed. ``design.N`` is an
integer (a bool is refused) in ``1 .. 1000`` (``lbnmpc.design_file.MAX_HORIZON``); every
number must be finite (TOML's ``inf`` and ``nan`` are refused).

Sets (``plant.theta_box``, ``design.W_region_x``, ``design.W_region_u``) have one form,
an inline table of a lower and an upper vector, one entry per component::

    theta_box = { lower = [0.3, 1.5], upper = [1.2, 2.6] }   # p5 in [0.3, 1.2], p7 in [1.5, 2.6]

A list such as ``[[0.3, 1.2], [1.5, 2.6]]`` is refused: it reads as per-component
intervals as easily as lower/upper vectors. Both vectors must be finite, as long as the
plant's θ, x or u, and ``lower <= upper`` in every component.
"""

from __future__ import annotations

import functools
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .design import MAX_HORIZON
from .mpc.solvers import SOLVERS
from .plant import Plant
from .plant_factory import (
    FACTORY_KEYS,
    SpecError,
    build_plant,
    check_options,
    resolve_factory,
)
from .plants import cart_pole, chen_allgower, cstr, quadrotor, two_link_manipulator

PLANTS = {
    "two_link_manipulator": (two_link_manipulator, {
        "Ts": float, "theta_nominal": list, "theta_true": list, "theta_box": dict,
        "position_limit": float, "velocity_limit": float, "torque_limit": float}),
    "chen_allgower": (chen_allgower, {
        "Ts": float, "theta_nominal": float, "theta_true": float, "theta_box": dict,
        "state_limit": float, "input_limit": float}),
    "cart_pole": (cart_pole, {
        "Ts": float, "theta_nominal": float, "theta_true": float, "theta_box": dict,
        "cart_mass": float, "pole_mass": float, "pole_length": float,
        "position_limit": float, "angle_limit": float, "speed_limit": float,
        "rate_limit": float, "force_limit": float, "load_limit": float}),
    "quadrotor": (quadrotor, {
        "Ts": float, "theta_nominal": float, "theta_true": float, "theta_box": dict,
        "position_limit": float, "tilt_limit": float, "yaw_limit": float,
        "speed_limit": float, "rate_limit": float, "thrust_margin": float,
        "torque_limit": float}),
    "cstr": (cstr, {
        "Ts": float, "theta_nominal": float, "theta_true": float, "theta_box": dict,
        "setpoint": float, "concentration_band": float, "temperature_band": float,
        "heat_band": float}),
}

#: Built-in plants whose θ is a scalar: a spec's theta_box becomes a (lower, upper) pair.
SCALAR_THETA = ("chen_allgower", "cart_pole", "quadrotor", "cstr")

#: The keys of a spec that are sets, and which of the plant's vectors each lives in.
SET_KEYS: dict[str, str] = {
    "plant.theta_box": "theta", "design.W_region_x": "x", "design.W_region_u": "u",
}

#: Scalar box limits of the built-in plants (|x_i| <= limit): finite and > 0.
LIMIT_KEYS = ("position_limit", "velocity_limit", "torque_limit", "state_limit",
              "input_limit", "angle_limit", "speed_limit", "rate_limit", "force_limit",
              "tilt_limit", "yaw_limit", "thrust_margin", "concentration_band",
              "temperature_band", "heat_band", "load_limit")

DESIGN_KEYS: dict[str, type | tuple[type, ...]] = {
    "N": int, "Q": (float, list), "R": (float, list), "tau": float,
    "tube_gain": (str, list), "Q_tube": (float, list), "R_tube": (float, list),
    "W_margin": float, "W_method": str, "W_samples": int, "W_region_x": dict,
    "W_region_u": dict, "terminal_method": str, "verify": bool, "verify_samples": int,
    "seed": int, "remainder": bool, "remainder_method": str, "certify": bool,
    "discretization": str, "terminal_set": str, "tube": str, "polytope_seconds": float,
}
SIMULATION_KEYS: dict[str, type | tuple[type, ...]] = {
    "steps": int, "x0": list, "solver": str, "soft": (bool, str), "penalty": float,
    "integrator": str, "seed": int, "stabilize_x0": list,
}
CHOICES = {
    "design.tube_gain": ("lqr", "terminal", "zero"),
    "design.W_method": ("auto", "optimize", "sample", "interval"),
    "design.terminal_method": ("lqr", "lmi"),
    "design.terminal_set": ("auto", "ellipsoid", "polytope"),
    "design.tube": ("auto", "remainder", "contraction"),
    "design.discretization": ("rk4", "euler"),
    "simulation.solver": SOLVERS,
    "simulation.soft": (False, True, "terminal", "all"),
    "simulation.integrator": ("model", "rk4", "euler"),
}


@functools.cache
def plant_components(name: str) -> dict[str, tuple[str, ...]]:
    """The component names of a built-in plant's θ, x and u.

    Parameters
    ----------
    name : str
        A key of :data:`PLANTS`.

    Returns
    -------
    dict
        ``{"theta": theta_names, "x": state_names, "u": input_names}`` of the plant built
        with its defaults; their lengths are the dimensions a spec's sets must have.
    """
    plant = PLANTS[name][0]()
    return {"theta": tuple(plant.theta_names), "x": tuple(plant.state_names),
            "u": tuple(plant.input_names)}


def _set_form(path: str, names: tuple[str, ...] | None = None) -> str:
    """The one accepted way to write the set at ``path``, for error messages."""
    key = path.rsplit(".", 1)[-1]
    if names:
        lo = ", ".join(f"{n}_min" for n in names)
        hi = ", ".join(f"{n}_max" for n in names)
        return f"{key} = {{ lower = [{lo}], upper = [{hi}] }}"
    return f"{key} = {{ lower = [...], upper = [...] }}"


def _check_set(value: Any, path: str, names: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Validate a set written as ``{ lower = [...], upper = [...] }``.

    Parameters
    ----------
    value : Any
        The value read from the spec.
    path : str
        Its key path (``plant.theta_box``), named by every error.
    names : tuple of str, optional
        The component names of the vector the set lives in (``("p5", "p7")``); when
        given, both vectors must have that many entries, and errors name the component.

    Returns
    -------
    dict
        ``{"lower": [float, ...], "upper": [float, ...]}``.

    Raises
    ------
    SpecError
        On the list form (ambiguous), a missing or unknown key, a non-number, a
        non-finite value, a wrong length, or ``lower > upper`` in some component.
    """
    if isinstance(value, list):
        raise SpecError(f"{path}: write sets as {{ lower = [...], upper = [...] }} (a list "
                        f"[[a, b], [c, d]] is ambiguous: per-parameter intervals or lower/upper "
                        f"vectors?); here: {_set_form(path, names)}; got {value!r}")
    if not isinstance(value, dict):
        raise SpecError(f"{path}: write sets as {_set_form(path, names)}, got {value!r}")
    _check_table(value, path, {"lower": list, "upper": list})
    if set(value) != {"lower", "upper"}:
        missing = " and ".join(sorted({"lower", "upper"} - set(value)))
        raise SpecError(f"{path}: needs both lower and upper (missing {missing}); write "
                        f"{_set_form(path, names)}")
    out: dict[str, list[float]] = {}
    for side in ("lower", "upper"):
        vals = value[side]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            raise SpecError(f"{path}.{side}: must be a list of numbers, got {vals!r}")
        if names is not None and len(vals) != len(names):
            raise SpecError(f"{path}.{side}: needs {len(names)} entries (one per component "
                            f"{', '.join(names)}), got {len(vals)}")
        for i, v in enumerate(vals):
            if not math.isfinite(v):
                raise SpecError(f"{path}.{side}[{i}]{_component(names, i)}: must be finite, "
                                f"got {v}")
        out[side] = [float(v) for v in vals]
    lo, hi = out["lower"], out["upper"]
    if len(lo) != len(hi):
        raise SpecError(f"{path}: lower has {len(lo)} entries, upper {len(hi)}; they must "
                        f"be equally long")
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if a > b:
            raise SpecError(f"{path}: lower > upper in component {i}{_component(names, i)}: "
                            f"lower[{i}] = {a:g} > upper[{i}] = {b:g}")
    return out


def _component(names: tuple[str, ...] | None, i: int) -> str:
    return f" ({names[i]})" if names is not None and i < len(names) else ""


def _check_table(table: Any, path: str, allowed: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise SpecError(f"{path}: must be a table, got {type(table).__name__}")
    for key, val in table.items():
        if key not in allowed:
            raise SpecError(f"{path}.{key}: unknown key; allowed keys are "
                            f"{', '.join(sorted(allowed))}")
        if f"{path}.{key}" in SET_KEYS:
            continue  # a set: parse_spec checks it with _check_set (and says how to write it)
        want = allowed[key]
        want_t = want if isinstance(want, tuple) else (want,)
        ok = isinstance(val, want_t) or (float in want_t and isinstance(val, int)
                                          and not isinstance(val, bool))
        if isinstance(val, bool) and bool not in want_t:
            ok = False
        if not ok:
            names = " or ".join(t.__name__ for t in want_t)
            raise SpecError(f"{path}.{key}: expected {names}, got {val!r}")
        choice = CHOICES.get(f"{path}.{key}")
        if choice is not None and isinstance(val, str | bool) and val not in choice:
            raise SpecError(f"{path}.{key}: {val!r} is not allowed; choose one of {choice}")
    return dict(table)


def _check_finite(table: dict[str, Any], path: str) -> None:
    """Every number of ``table`` (and of its lists) is finite; TOML allows inf and nan.

    Sets are skipped (:func:`_check_set` checks them and names the component).
    """
    for key, val in table.items():
        if f"{path}.{key}" in SET_KEYS:
            continue
        vals = val if isinstance(val, list) else [val]
        for v in vals:
            if isinstance(v, float) and not math.isfinite(v):
                raise SpecError(f"{path}.{key}: must be finite, got {val!r}")


def parse_spec(data: dict[str, Any], *, search_dir: str | Path | None = None
               ) -> dict[str, Any]:
    """Validate a spec dictionary (as read from TOML) and return it normalized.

    Parameters
    ----------
    data : dict
        The ``[plant]``, ``[design]`` and ``[simulation]`` tables.
    search_dir : str or Path, optional
        Where a user plant's module (``plant.factory``) is looked for when it is not on
        ``sys.path`` (:func:`load_spec` passes the spec file's folder).

    Returns
    -------
    dict
        The same tables (copies); every set (``plant.theta_box``, ``design.W_region_x``,
        ``design.W_region_u``) as ``{"lower": [float, ...], "upper": [float, ...]}``.

    Raises
    ------
    SpecError
        On an unknown table or key, a wrong type or value; the message starts with the key
        path. A set written as a list (``[[a, b], [c, d]]``) is refused with the form to
        use, as are sets with non-finite entries, ``lower > upper`` in a component (named)
        or a length other than the plant's θ, x or u dimension.
    """
    allowed_top = {"plant", "design", "simulation"}
    for key in data:
        if key not in allowed_top:
            raise SpecError(f"{key}: unknown table; allowed tables are "
                            f"{', '.join(sorted(allowed_top))}")
    if "plant" not in data:
        raise SpecError("plant: missing table (with at least name = ...)")
    plant = dict(data["plant"]) if isinstance(data["plant"], dict) else data["plant"]
    if isinstance(plant, dict) and "factory" in plant:
        return _parse_user_plant(data, plant, search_dir)
    if not isinstance(plant, dict) or "name" not in plant:
        raise SpecError("plant.name: missing; choose one of " + ", ".join(PLANTS)
                        + ' (or name your own: factory = "package.module:function")')
    name = plant.pop("name")
    if name not in PLANTS:
        raise SpecError(f"plant.name: {name!r} is not a built-in plant; choose one of "
                        + ", ".join(PLANTS))
    components = plant_components(name)
    _check_table(plant, "plant", PLANTS[name][1])
    for key in LIMIT_KEYS:
        if key in plant and not (math.isfinite(plant[key]) and plant[key] > 0):
            raise SpecError(f"plant.{key}: must be finite and > 0 (the box is "
                            f"[-{key}, {key}]), got {plant[key]}")
    design, sim = _parse_design_simulation(data, plant, components)
    return {"plant": {"name": name, **plant}, "design": design, "simulation": sim}


def _parse_user_plant(data: dict[str, Any], plant: dict[str, Any],
                      search_dir: str | Path | None) -> dict[str, Any]:
    """:func:`parse_spec` for ``[plant] factory = ...``: the factory resolves and its
    options fit its signature (it is called by :func:`plant_from_spec`)."""
    if "name" in plant:
        raise SpecError("plant.name: give either name (a built-in plant) or factory (your "
                        "own), not both")
    # options: check_options says how to write them (a table of keyword arguments).
    _check_table(plant, "plant", {**FACTORY_KEYS, "options": object})
    fn = resolve_factory(plant["factory"], "plant.factory", search_dir)
    plant["options"] = check_options(fn, plant.get("options", {}), plant["factory"],
                                     "plant.options")
    # The dimensions of the sets are known once the plant is built (plant_from_spec).
    design, sim = _parse_design_simulation(data, plant, {"theta": None, "x": None,
                                                         "u": None})
    return {"plant": plant, "design": design, "simulation": sim}


def _parse_design_simulation(data: dict[str, Any], plant: dict[str, Any],
                             components: dict[str, Any]
                             ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``[design]`` and ``[simulation]`` tables of :func:`parse_spec`."""
    design = _check_table(data.get("design", {}), "design", DESIGN_KEYS)
    if "N" not in design:
        raise SpecError("design.N: missing (the prediction horizon, an integer >= 1)")
    if not 1 <= design["N"] <= MAX_HORIZON:
        raise SpecError(f"design.N: must be between 1 and {MAX_HORIZON} (the prediction "
                        f"horizon; the tube and the NLP grow with it), got {design['N']}")
    _check_finite(design, "design")
    for spec_path, vector in SET_KEYS.items():
        table, key = spec_path.split(".")
        holder = plant if table == "plant" else design
        if key in holder:
            holder[key] = _check_set(holder[key], spec_path, components[vector])
    sim = _check_table(data.get("simulation", {}), "simulation", SIMULATION_KEYS)
    _check_finite(sim, "simulation")
    if "steps" in sim and sim["steps"] < 1:
        raise SpecError(f"simulation.steps: must be >= 1, got {sim['steps']}")
    if "penalty" in sim and not sim["penalty"] > 0:
        raise SpecError(f"simulation.penalty: must be > 0, got {sim['penalty']}")
    for key in ("x0", "stabilize_x0"):
        if key in sim and not all(isinstance(v, int | float) and not isinstance(v, bool)
                                  for v in sim[key]):
            raise SpecError(f"simulation.{key}: must be a list of numbers, got {sim[key]!r}")
    for key in ("verify_samples", "W_samples"):
        if key in design and design[key] < 1:
            raise SpecError(f"design.{key}: must be >= 1, got {design[key]}")
    for table, where in ((design, "design"), (sim, "simulation")):
        if "seed" in table and table["seed"] < 0:
            raise SpecError(f"{where}.seed: must be an integer >= 0 (a random seed), got "
                            f"{table['seed']}")
    for key in ("tau", "W_margin"):
        if key in design and not design[key] >= 0:
            raise SpecError(f"design.{key}: must be >= 0, got {design[key]}")
    for key in ("Q", "R", "Q_tube", "R_tube"):
        v = design.get(key)
        if isinstance(v, list) and not all(isinstance(e, int | float) and
                                           not isinstance(e, bool) for e in v):
            raise SpecError(f"design.{key}: must be a number or a list of numbers (the "
                            f"diagonal), got {v!r}")
    return design, sim


def load_spec(path: str | Path) -> dict[str, Any]:
    """Read and validate a TOML spec file.

    Parameters
    ----------
    path : str or Path
        The spec file.

    Returns
    -------
    dict
        The spec as :func:`parse_spec` returns it.

    Raises
    ------
    SpecError
        When the file is missing, not TOML, or :func:`parse_spec` refuses it.
    """
    path = Path(path)
    if not path.exists():
        raise SpecError(f"spec file {path} does not exist")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:  # tomllib decodes the bytes as UTF-8 first
        raise SpecError(f"{path}: not a TOML spec: byte {exc.start} is not UTF-8 text "
                        f"({exc.reason}); give a TOML text file such as "
                        f"examples/two_link.toml") from exc
    return parse_spec(data, search_dir=path.resolve().parent)


def plant_from_spec(spec: dict[str, Any]) -> Plant:
    """Build the spec's plant.

    Parameters
    ----------
    spec : dict
        A spec as :func:`parse_spec` returns it.

    Returns
    -------
    Plant
        The built-in plant ``spec["plant"]["name"]`` with the spec's options, or what
        the user's ``spec["plant"]["factory"]`` returns for ``**options``.

    Raises
    ------
    SpecError
        When the factory refuses an option (or raises, or returns no Plant), or a set
        or initial state does not fit the plant's dimensions.
    """
    opts = dict(spec["plant"])
    if "factory" in opts:
        plant = build_plant(opts["factory"], opts.get("options", {}), path="plant")
        _check_dimensions(spec, plant)
        return plant
    name = opts.pop("name")
    factory = PLANTS[name][0]
    if "theta_box" in opts:
        tb = _check_set(opts["theta_box"], "plant.theta_box", plant_components(name)["theta"])
        if name in SCALAR_THETA:
            opts["theta_box"] = (tb["lower"][0], tb["upper"][0])
        else:
            opts["theta_box"] = (tuple(tb["lower"]), tuple(tb["upper"]))
    try:
        plant = factory(**opts)
    except (TypeError, ValueError) as exc:
        raise SpecError(f"plant: {exc}") from exc
    _check_dimensions(spec, plant)
    return plant


def _check_dimensions(spec: dict[str, Any], plant: Plant) -> None:
    """The spec's initial states and W regions fit the plant built from it."""
    sim = spec.get("simulation", {})
    for key in ("x0", "stabilize_x0"):
        if key in sim and len(sim[key]) != plant.nx:
            raise SpecError(f"simulation.{key}: needs {plant.nx} entries (the plant's states "
                            f"{', '.join(plant.state_names)}), got {len(sim[key])}")
    design = spec.get("design", {})
    for region, names in (("W_region_x", plant.state_names), ("W_region_u", plant.input_names)):
        if region in design:
            _check_set(design[region], f"design.{region}", tuple(names))


def _weight(val: Any) -> Any:
    return np.asarray(val, float) if isinstance(val, list) else float(val)


def design_from_spec(spec: dict[str, Any], progress: bool = False):
    """Run :func:`lbnmpc.design` with the spec's settings; stores the spec in the Design."""
    from .design import design

    plant = plant_from_spec(spec)
    d = dict(spec["design"])
    check_design_resources(d, plant)
    from .design_options import (
        TerminalOptions,
        TubeOptions,
        VerifyOptions,
        WOptions,
        flat_key_field,
    )

    # The spec's flat keys are the option objects' fields (lbnmpc.design_options).
    groups: dict[str, dict[str, Any]] = {"W": {}, "tube": {}, "terminal": {},
                                         "verification": {}}
    for key, v in d.items():
        if key in ("Q_tube", "R_tube"):
            n = plant.nx if key == "Q_tube" else plant.nu
            v = np.diag(np.asarray(v, float)) if isinstance(v, list) else float(v) * np.eye(n)
        elif key in ("W_region_x", "W_region_u"):
            v = (np.asarray(v["lower"], float), np.asarray(v["upper"], float))
        elif key == "tube_gain" and isinstance(v, list):
            v = np.asarray(v, float)
        g, f = flat_key_field(key)
        if g is not None:
            groups[g][f] = v
    try:
        return design(plant, _weight(d.get("Q", 1.0)), _weight(d.get("R", 1.0)), int(d["N"]),
                      W=WOptions(**groups["W"]), tube=TubeOptions(**groups["tube"]),
                      terminal=TerminalOptions(**groups["terminal"]),
                      verification=VerifyOptions(**groups["verification"]),
                      seed=int(d.get("seed", 0)), spec=spec, progress=progress)
    except SpecError:
        raise
    except ValueError as exc:
        raise SpecError(f"design: {_spec_hint(str(exc), d)}") from exc


def check_design_resources(d: dict[str, Any], plant: Plant) -> None:
    """Refuse a ``[design]`` table whose design would not fit in the available memory
    (:func:`lbnmpc.resources.check_design_memory`); the :class:`SpecError` names the key
    (``design.N``, ``design.verify_samples``, ``design.W_samples``) and the estimate."""
    from .resources import ResourceError, check_design_memory

    samples = {f"design.{k}": int(d.get(k, 20000)) for k in ("verify_samples", "W_samples")}
    try:
        check_design_memory(int(d["N"]), plant.nx, plant.nu, plant.ntheta, samples,
                            "design.N")
    except ResourceError as exc:
        raise SpecError(str(exc)) from None


def _spec_hint(msg: str, design: dict[str, Any]) -> str:
    """Say which spec keys move a library error whose advice names no spec key."""
    if msg.endswith("choose another K"):
        # A spec has no K: the terminal gain is the LQR (or LMI) gain of Q and R.
        q = design.get("Q", 1.0)
        zero = np.all(np.asarray(q, float) == 0)
        why = ("design.Q = 0 weights no state, so the LQR gain does not stabilize the "
               "linearization" if zero else
               "the LQR gain of design.Q, design.R does not stabilize the linearization "
               "(a state that Q does not weight is left unstabilized)")
        return (msg[: -len("choose another K")].rstrip("; ") + f"; the terminal gain K "
                f"comes from design.Q and design.R: {why}; make design.Q positive definite "
                f"(e.g. Q = 1.0) or set design.terminal_method = \"lmi\"")
    return msg


def default_spec_path() -> Path:
    """The built-in manipulator spec (a copy of ``examples/two_link.toml``)."""
    return Path(__file__).parent / "specs" / "two_link.toml"


def simulate_from_spec(design, scenario: str = "tracking", *, variant: str = "lbnmpc",
                       learning: bool = True, noise: float = 0.0, steps: int | None = None,
                       solver: str | None = None, seed: int | None = None,
                       label: str | None = None, progress: bool = False,
                       x0: Any = None, soft: bool | str | None = None):
    """One closed loop as the design's ``[simulation]`` table describes it.

    Parameters
    ----------
    design : Design
        Its ``spec["simulation"]`` supplies x0 / stabilize_x0, steps, solver, soft,
        penalty, integrator and seed; the arguments here override them.
    scenario : {"tracking", "stabilize"}
        The paper's moving reference (only for the plants of
        :data:`lbnmpc.reference.PAPER_REFERENCE_PLANTS` whose X holds it, see
        :func:`lbnmpc.reference.paper_reference_problem`; a ``ValueError`` otherwise),
        or stabilization to ``x_e`` with the hard terminal constraint.
    variant : {"lbnmpc", "nmpc", "ampc"}
    learning : bool
        Attach a concurrent-learning estimator (never for "nmpc").
    noise : float
        Std of the Gaussian noise on the measured velocities (states 3 and 4 of the
        manipulator; all states otherwise).
    x0 : array_like, optional
        Initial state instead of the scenario's (``x0`` / ``stabilize_x0``).
    soft : bool or {"terminal", "all"}, optional
        Exact-penalty slacks instead of the scenario's (``soft`` for tracking, hard for
        stabilization).

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        An unknown scenario, or "tracking" for a plant without the paper's reference;
        a :class:`~lbnmpc.resources.ResourceError` when building the controller would
        need more memory than is available (estimated from N, nx, nu).
    """
    from .estimator import ConcurrentLearningEstimator
    from .mpc import LBNMPC
    from .reference import Reference, paper_reference, paper_reference_problem
    from .resources import check_memory, controller_memory_estimate
    from .simulation import simulate

    sim = design.spec.get("simulation", {})
    plant = design.plant
    T = int(steps if steps is not None else sim.get("steps", 1500))
    if scenario == "tracking":
        problem = paper_reference_problem(plant)
        if problem is not None:
            raise ValueError(f"scenario 'tracking' is not available: {problem}; use "
                             f"scenario 'stabilize'")
        ref = paper_reference(plant, T, design.N)
        x0_s, soft_s = sim.get("x0", [0.5, 0.2, 0.05, 0.1]), sim.get("soft", "terminal")
    elif scenario == "stabilize":
        ref = Reference.constant(plant.x_e, plant.u_e)
        x0_s, soft_s = sim.get("stabilize_x0", list(plant.x_e)), False
    else:
        raise ValueError(f"scenario must be 'tracking' or 'stabilize', got {scenario!r}")
    check_memory(controller_memory_estimate(design.N, plant.nx, plant.nu),
                 f"the controller of the design with N = {design.N} at nx = {plant.nx}, "
                 f"nu = {plant.nu}", "use a design with a smaller N")
    est = ConcurrentLearningEstimator(plant) if (learning and variant != "nmpc") else None
    c = LBNMPC(design, estimator=est, variant=variant,
               solver=solver or sim.get("solver", "auto"), reference=ref,
               soft=soft_s if soft is None else soft,
               penalty=float(sim.get("penalty", 1e3)))
    noise_states = ([2, 3] if plant.nx == 4 else None) if noise else None
    return simulate(c, np.asarray(x0_s if x0 is None else x0, float), T,
                    integrator=sim.get("integrator", "model"),
                    noise_std=noise, noise_states=noise_states,
                    seed=int(sim.get("seed", 0)) if seed is None else seed,
                    label=label or variant, progress=progress)
