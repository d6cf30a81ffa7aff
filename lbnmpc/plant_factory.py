"""User plants in specs: ``factory = "package.module:function"`` returning a :class:`Plant`.

A spec's ``[plant]`` table names either a built-in plant (``name = ...``) or a function
of the user's that builds one::

    [plant]
    factory = "my_models:make_reactor"        # module:function (dotted names allowed)
    options = { Ts = 0.05, heat_limit = 4000.0 }   # keyword arguments of the function

The module is imported from ``sys.path`` and, failing that, from the spec file's folder
(so a ``my_models.py`` next to the spec works however ``lbnmpc`` was started; console
scripts do not put the current folder on ``sys.path``). Options are passed verbatim
(TOML numbers, strings, lists, tables) after two checks made before any work: every key
is a parameter of the function and every required parameter is given. Every error is a
:class:`~lbnmpc.spec.SpecError` naming the key path (``plant.factory``,
``plant.options.Ts``) and what to change.
"""

from __future__ import annotations

import importlib
import inspect
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .plant import Plant

#: The keys of a ``[plant]`` table that names a user factory, and their TOML types.
FACTORY_KEYS: dict[str, type] = {"factory": str, "options": dict}

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_FACTORY_RE = re.compile(rf"^{_NAME}(\.{_NAME})*:{_NAME}(\.{_NAME})*$")
_FORM = 'factory = "package.module:function" (e.g. "my_models:make_plant")'


class SpecError(ValueError):
    """A spec file with a wrong key, type or value; the message names the key path.

    Defined here, the lowest module that raises it, and re-exported by
    :mod:`lbnmpc.spec` (``lbnmpc.spec.SpecError`` is this class).
    """


def _spec_error(message: str) -> SpecError:
    return SpecError(message)


def _import(module: str, path: str, search_dir: Path | None):
    """Import ``module``; on a miss of the module itself, retry from ``search_dir``."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        # Only a miss of the named module (or a parent package) is the spec's fault and
        # worth a retry; a missing dependency inside the user's module is reported as is.
        missing = exc.name or ""
        own = module == missing or module.startswith(missing + ".")
        if not own:
            raise _spec_error(f"{path}: importing {module!r} failed: {exc} (a module the "
                              f"factory's module imports is missing; install it)") from exc
        if search_dir is not None and str(search_dir) not in sys.path:
            sys.path.insert(0, str(search_dir))
            try:
                return importlib.import_module(module)
            except ModuleNotFoundError:
                pass
            finally:
                sys.path.remove(str(search_dir))
        where = "" if search_dir is None else f" nor in the spec's folder {search_dir}"
        raise _spec_error(f"{path}: no module named {module!r} on sys.path{where}; put "
                          f"{module.split('.')[0]}.py next to the spec, install the "
                          f"package, or add its folder to PYTHONPATH") from exc
    except Exception as exc:  # the user's module raised while importing
        raise _spec_error(f"{path}: importing {module!r} raised {type(exc).__name__}: "
                          f"{exc}") from exc


def resolve_factory(text: Any, path: str = "plant.factory",
                    search_dir: str | Path | None = None) -> Callable[..., Any]:
    """The function a spec's ``factory = "module:function"`` names.

    Parameters
    ----------
    text : Any
        The value read from the spec; must be a string ``"package.module:function"``
        (the function may be an attribute path such as ``"models:Reactor.build"``).
    path : str
        Its key path, named by every error.
    search_dir : str or Path, optional
        A folder to import the module from when it is not on ``sys.path`` (the spec
        file's folder).

    Returns
    -------
    callable

    Raises
    ------
    SpecError
        When ``text`` is not of that form, the module cannot be imported, it has no such
        attribute, or the attribute is not callable.
    """
    if not isinstance(text, str) or not _FACTORY_RE.match(text.strip()):
        raise _spec_error(f"{path}: write {_FORM}, got {text!r}")
    module, attr = text.strip().split(":")
    obj = _import(module, path, None if search_dir is None else Path(search_dir).resolve())
    for part in attr.split("."):
        if not hasattr(obj, part):
            public = sorted(n for n in dir(obj) if not n.startswith("_")
                            and callable(getattr(obj, n, None)))
            hint = f"; its public callables are {', '.join(public)}" if public else ""
            raise _spec_error(f"{path}: {module!r} has no attribute {attr!r}{hint}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise _spec_error(f"{path}: {text!r} is a {type(obj).__name__}, not a function "
                          f"returning a Plant")
    return obj


def _check_finite(value: Any, path: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise _spec_error(f"{path}: must be finite, got {value!r}")
    if isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite(v, f"{path}[{i}]")
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{path}.{k}")


def check_options(factory: Callable[..., Any], options: Any, text: str,
                  path: str = "plant.options") -> dict[str, Any]:
    """Check a spec's ``options`` against the factory's signature, before calling it.

    Parameters
    ----------
    factory : callable
        The function :func:`resolve_factory` returned.
    options : Any
        The value read from the spec (a table).
    text : str
        The ``factory`` string, for messages.
    path : str
        The key path of the options.

    Returns
    -------
    dict
        A copy of the options.

    Raises
    ------
    SpecError
        When ``options`` is not a table, holds a non-finite number, names a parameter the
        function does not have, or leaves a required parameter out.
    """
    if not isinstance(options, dict):
        raise _spec_error(f"{path}: must be a table of keyword arguments of {text} "
                          f"(options = {{ Ts = 0.05 }}), got {options!r}")
    _check_finite(options, path)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # a builtin without a signature: let the call decide
        return dict(options)
    params = sig.parameters
    keyword = [n for n, p in params.items()
               if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        for key in options:
            if key not in keyword:
                allowed = ", ".join(keyword) if keyword else "no keyword arguments"
                raise _spec_error(f"{path}.{key}: unknown option; {text} accepts "
                                  f"{allowed}")
    missing = [n for n in keyword if params[n].default is inspect.Parameter.empty
               and n not in options]
    if missing:
        raise _spec_error(f"{path}: {text} needs {', '.join(missing)} (required "
                          f"parameters without a default); add them to options")
    return dict(options)


def build_plant(text: str, options: dict[str, Any] | None = None, *,
                path: str = "plant", search_dir: str | Path | None = None) -> Plant:
    """Call the factory a spec names with its options and check that it made a Plant.

    Parameters
    ----------
    text : str
        ``"package.module:function"``.
    options : dict, optional
        Its keyword arguments.
    path : str
        The key path of the plant table (errors name ``{path}.factory`` /
        ``{path}.options``).
    search_dir : str or Path, optional
        See :func:`resolve_factory`.

    Returns
    -------
    Plant

    Raises
    ------
    SpecError
        From :func:`resolve_factory` and :func:`check_options`; when the call raises
        (its exception type and message are kept; the cause is chained for
        ``LBNMPC_TRACEBACK=1``), or returns something other than a :class:`Plant`.
    """
    fn = resolve_factory(text, f"{path}.factory", search_dir)
    opts = check_options(fn, {} if options is None else options, text, f"{path}.options")
    try:
        plant = fn(**opts)
    except Exception as exc:
        raise _spec_error(f"{path}.options: {text}(**options) raised "
                          f"{type(exc).__name__}: {exc}") from exc
    if not isinstance(plant, Plant):
        kind = type(plant).__name__
        article = "an" if kind[:1].lower() in "aeiou" else "a"
        raise _spec_error(f"{path}.factory: {text} returned {article} {kind}, not "
                          f"a lbnmpc.Plant (build one with Plant.from_continuous or "
                          f"Plant.from_discrete and return it)")
    return plant
