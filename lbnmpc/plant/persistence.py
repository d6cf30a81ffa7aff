"""A :class:`~lbnmpc.plant.model.Plant` as data: the document of
:meth:`~lbnmpc.plant.model.Plant.to_dict` and its checked reading back.

The functions ``f0``, ``z`` and ``rhs`` are stored as expression graphs
(:mod:`lbnmpc.plant.graph`), which load without running code. Design files of format 1–3
stored CasADi serialized blobs instead; deserializing one can run code, so a blob is
always refused (:class:`UntrustedCodeError`) — ``trusted=True`` no longer changes that.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import casadi as ca

from .._fields import (
    FieldError,
    read_array,
    read_int,
    read_mapping,
    read_number,
    read_string,
    read_strings,
)
from ..sets import set_from_doc, set_to_dict
from .graph import function_from_graph, function_to_graph
from .path import PathConstraints

if TYPE_CHECKING:
    from .model import Plant


def plant_to_dict(plant: Plant) -> dict[str, Any]:
    """The document of :meth:`Plant.to_dict <lbnmpc.plant.model.Plant.to_dict>`.

    Parameters
    ----------
    plant : Plant
        The plant.

    Returns
    -------
    dict
        The JSON-compatible document.
    """
    data = {
        "nx": plant.nx, "nu": plant.nu, "ntheta": plant.ntheta, "Ts": plant.Ts,
        "f0": function_to_graph(plant.f0), "z": function_to_graph(plant.z),
        "rhs": None if plant.rhs is None else function_to_graph(plant.rhs),
        "theta_nominal": plant.theta_nominal.tolist(),
        "theta_true": None if plant.theta_true is None else plant.theta_true.tolist(),
        "theta_box": set_to_dict(plant.theta_box), "X": set_to_dict(plant.X),
        "U": set_to_dict(plant.U),
        "D": set_to_dict(plant.D), "x_e": plant.x_e.tolist(), "u_e": plant.u_e.tolist(),
        "discretization": plant.discretization, "name": plant.name,
        "state_names": list(plant.state_names), "input_names": list(plant.input_names),
        "theta_names": list(plant.theta_names),
    }
    for attr in ("state_units", "input_units", "theta_units"):
        if getattr(plant, attr):
            data[attr] = list(getattr(plant, attr))
    if plant.constraints is not None:  # written only when present: older documents match
        data["constraints"] = {"g": function_to_graph(plant.constraints.g),
                               "names": list(plant.constraints.names)}
    return data


def plant_fields(data: dict[str, Any], *, trusted: bool = False, field: str = "plant"
                 ) -> dict[str, Any]:
    """The :class:`~lbnmpc.plant.model.Plant` keywords a document of
    :func:`plant_to_dict` holds, every field checked (see
    :meth:`Plant.from_dict <lbnmpc.plant.model.Plant.from_dict>`).

    Parameters
    ----------
    data : dict
        The document.
    trusted : bool, optional
        Deprecated, no effect: a serialized CasADi function is refused whatever it says
        (deserializing one can run code).
    field : str, optional
        The document's name in error messages.

    Returns
    -------
    dict
        Keyword arguments of :class:`~lbnmpc.plant.model.Plant`.

    Raises
    ------
    ValueError
        (:class:`~lbnmpc._fields.FieldError`) naming a missing or invalid field.
    """
    d = read_mapping(data, field)
    need = ("nx", "nu", "ntheta", "Ts", "f0", "z", "rhs", "theta_nominal", "theta_true",
            "theta_box", "X", "U", "D", "x_e", "u_e", "discretization", "name",
            "state_names", "input_names", "theta_names")
    missing = [k for k in need if k not in d]
    if missing:
        raise FieldError(f"{field}: missing the entries {missing}")
    nx = read_int(d["nx"], f"{field}.nx", 1, 100_000)
    nu = read_int(d["nu"], f"{field}.nu", 1, 100_000)
    p = read_int(d["ntheta"], f"{field}.ntheta", 0, 100_000)

    def fn(key: str) -> ca.Function | None:
        v = d[key]
        if v is None and key == "rhs":
            return None
        if isinstance(v, str):
            raise _blob_refused(f"{field}.{key}", trusted)
        return function_from_graph(v, f"{field}.{key}")

    def vec(key: str, n: int, optional: bool = False):
        if optional and d[key] is None:
            return None
        return read_array(d[key], f"{field}.{key}", (n,))

    def sset(key: str, n: int):
        return None if d[key] is None else set_from_doc(d[key], f"{field}.{key}", n)

    return dict(
        nx=nx, nu=nu, ntheta=p,
        Ts=None if d["Ts"] is None else read_number(d["Ts"], f"{field}.Ts", positive=True),
        f0=fn("f0"), z=fn("z"), rhs=fn("rhs"),
        theta_nominal=vec("theta_nominal", p), theta_true=vec("theta_true", p, True),
        theta_box=sset("theta_box", p), X=sset("X", nx), U=sset("U", nu),
        D=sset("D", nx), x_e=vec("x_e", nx), u_e=vec("u_e", nu),
        discretization=read_string(d["discretization"], f"{field}.discretization",
                                ("euler", "exact")),
        name=read_string(d["name"], f"{field}.name"),
        state_names=read_strings(d["state_names"], f"{field}.state_names", nx),
        input_names=read_strings(d["input_names"], f"{field}.input_names", nu),
        theta_names=read_strings(d["theta_names"], f"{field}.theta_names", p),
        state_units=read_strings(d.get("state_units", []), f"{field}.state_units"),
        input_units=read_strings(d.get("input_units", []), f"{field}.input_units"),
        theta_units=read_strings(d.get("theta_units", []), f"{field}.theta_units"),
        constraints=_constraints(d.get("constraints"), f"{field}.constraints"),
    )


def _constraints(v: Any, field: str) -> PathConstraints | None:
    """The path constraints' document (a graph and names), checked."""
    if v is None:
        return None
    c = read_mapping(v, field)
    if set(c) != {"g", "names"}:
        raise FieldError(f"{field}: expected the entries ['g', 'names'], got {sorted(c)}")
    g = function_from_graph(c["g"], f"{field}.g")
    try:
        return PathConstraints(g, read_strings(c["names"], f"{field}.names"))
    except (TypeError, ValueError) as exc:
        raise FieldError(f"{field}: {exc}") from None


class UntrustedCodeError(ValueError):
    """A design file holds a CasADi serialized function (formats 1–3), which can run
    code when loaded; always refused."""


def _blob_refused(field: str, trusted: bool) -> UntrustedCodeError:
    """The error for a serialized CasADi function: no file's blob is ever deserialized
    (CasADi's deserializer honours ``jit``/``compiler`` options and opens
    ``external`` libraries, so reading one can run code); the way on is a re-design."""
    if trusted:
        warnings.warn("trusted=True (--trust) is deprecated and has no effect: lbnmpc "
                      "never deserializes a file's CasADi functions", DeprecationWarning,
                      stacklevel=6)
    return UntrustedCodeError(
        f"{field}: a CasADi serialized function (design files of format 1-3 store the "
        "plant so), which can run code when it is loaded (jit/compiler options, external "
        "libraries): lbnmpc never deserializes one, trusted or not. Re-create the design "
        "from its spec with this version (lbnmpc design SPEC -o new.lbn; the old file's "
        "'spec' entry is plain data): the new file stores the plant as data")


class TrustedCodeWarning(UserWarning):
    """Kept for imports only: no blob is deserialized any more, so it is never issued."""


__all__ = ["TrustedCodeWarning", "UntrustedCodeError", "plant_fields", "plant_to_dict"]
