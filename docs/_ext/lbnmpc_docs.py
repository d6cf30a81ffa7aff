"""Pages of the lbnmpc documentation that are generated from the code, so they cannot drift.

* the **API reference** (``docs/api/``): one page per public module, listing every name of
  its ``__all__`` (or, for a module without one, every public class and function defined
  in it), and one page per object, documented once under its *canonical* name (the
  shortest public path: ``lbnmpc.Plant``, not ``lbnmpc.plant.Plant``);
* the **spec reference** (``docs/generated/spec_keys.md``): every key the TOML parser
  accepts, from :data:`lbnmpc.spec.PLANTS`, :data:`~lbnmpc.spec.DESIGN_KEYS`,
  :data:`~lbnmpc.spec.SIMULATION_KEYS`, :data:`~lbnmpc.spec.CHOICES` and
  :data:`~lbnmpc.spec.SET_KEYS`;
* the **performance tables** (``docs/generated/performance.md``) from the JSON files in
  ``docs/results/`` (the benchmarks and campaigns are not run by the docs build).

The build fails (a Sphinx warning, an error with ``-W``) when a public function, class or
public method has no docstring, when a spec key has no description, or when a description
names a key the parser does not accept. ``tests/test_docs.py`` imports this module (it needs
no Sphinx at import time) and checks the same things.

Cross-references to any public import path of an object (``lbnmpc.mpc.problem.OCPSpec``)
resolve to its canonical page; references to objects that do not exist stay broken (and
fail the build with ``nitpicky``).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import json
import pkgutil
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
GENERATED = DOCS / "generated"
API = DOCS / "api"
PACKAGE = "lbnmpc"
#: The pages the build writes into ``docs/generated/`` (included by the hand-written ones).
GENERATED_PAGES = ("spec_keys.md", "performance.md", "cli.md")


# ----------------------------------------------------------------------------- public API
def public_modules() -> list[str]:
    """The public modules, in the order that decides canonical names.

    ``lbnmpc`` first, then its subpackages, then its other modules, then the modules of
    the subpackages; a name starting with ``_`` is private at any level.
    """
    pkg = importlib.import_module(PACKAGE)
    subpackages, modules, inner = [], [], []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        name = f"{PACKAGE}.{info.name}"
        if info.ispkg:
            subpackages.append(name)
            sub = importlib.import_module(name)
            for s in sorted(pkgutil.iter_modules(sub.__path__), key=lambda m: m.name):
                if not s.name.startswith("_") and not _deprecated_alias(f"{name}.{s.name}"):
                    inner.append(f"{name}.{s.name}")
                    if s.ispkg:  # a package inside a subpackage (lbnmpc.mpc.solvers)
                        deep = importlib.import_module(f"{name}.{s.name}")
                        inner.extend(f"{name}.{s.name}.{t.name}" for t in sorted(
                            pkgutil.iter_modules(deep.__path__), key=lambda m: m.name)
                            if not t.name.startswith("_"))
        else:
            modules.append(name)
    return [PACKAGE, *subpackages, *modules, *inner]


def _deprecated_alias(modname: str) -> bool:
    """Whether ``modname`` is the shim of a moved module (e.g. ``lbnmpc.tubes.box``).

    Read from its source, not imported: importing a shim is what emits its warning.
    """
    spec = importlib.util.find_spec(modname)
    if spec is None or not spec.origin:
        return False
    return Path(spec.origin).read_text(encoding="utf-8").startswith('"""Deprecated alias')


def public_names(modname: str) -> list[str]:
    """``__all__`` of the module; without one, the public classes and functions defined
    there and its public UPPER_CASE constants (assigned at module level in its source)."""
    mod = importlib.import_module(modname)
    names = getattr(mod, "__all__", None)
    if names is not None:
        return list(names)
    code = [n for n, obj in vars(mod).items()
            if not n.startswith("_") and (inspect.isclass(obj) or inspect.isfunction(obj))
            and getattr(obj, "__module__", None) == modname]
    return code + [n for n in _module_constants(mod) if n not in code]


def _module_constants(mod: Any) -> list[str]:
    import ast

    try:
        tree = ast.parse(inspect.getsource(mod))
    except (OSError, TypeError):  # pragma: no cover - no source
        return []
    out: list[str] = []
    for node in tree.body:
        targets = (node.targets if isinstance(node, ast.Assign) else
                   [node.target] if isinstance(node, ast.AnnAssign) else [])
        for t in targets:
            if isinstance(t, ast.Name) and re.fullmatch(r"[A-Z][A-Z0-9_]*", t.id) \
                    and hasattr(mod, t.id) and is_data(getattr(mod, t.id)):
                out.append(t.id)
    return list(dict.fromkeys(out))


def is_data(obj: Any) -> bool:
    """A public name that is a value (``__version__``, ``SOLVERS``), not code."""
    return not (inspect.isclass(obj) or callable(obj) or inspect.ismodule(obj))


@dataclass(frozen=True)
class Entry:
    """One public name of one module, and where it is documented."""

    module: str
    name: str
    obj: Any
    canonical: str

    @property
    def path(self) -> str:
        """The dotted path of the name in this module."""
        return f"{self.module}.{self.name}"


def api_entries() -> list[Entry]:
    """Every public name of every public module, with the object's canonical path."""
    out: list[Entry] = []
    seen: dict[int, str] = {}
    for modname in public_modules():
        mod = importlib.import_module(modname)
        for name in public_names(modname):
            if not hasattr(mod, name):
                raise AttributeError(f"{modname}.__all__ lists {name!r}, which it lacks")
            obj = getattr(mod, name)
            key = id(obj)
            if is_data(obj):  # values are documented where they are listed
                canonical = f"{modname}.{name}"
            else:
                canonical = seen.setdefault(key, f"{modname}.{name}")
            out.append(Entry(modname, name, obj, canonical))
    return out


def _own_class(cls: type) -> bool:
    return (getattr(cls, "__module__", "") or "").split(".")[0] == PACKAGE


def public_members(cls: type) -> Iterator[tuple[str, Any, Any]]:
    """``(name, static attribute, bound attribute)`` of the public methods and properties
    of ``cls`` defined by lbnmpc classes (its own or inherited from an lbnmpc base)."""
    for klass in cls.__mro__:
        if not _own_class(klass):
            continue
        for name, attr in vars(klass).items():
            if name.startswith("_"):
                continue
            if isinstance(attr, staticmethod | classmethod):
                attr = attr.__func__
            if isinstance(attr, property) or inspect.isfunction(attr) or \
                    type(attr).__name__ == "cached_property":
                yield name, inspect.getattr_static(cls, name), attr


def missing_docstrings() -> list[str]:
    """Public functions, classes and public methods (of public classes) without a
    docstring, as dotted paths (a method that overrides a documented one inherits its
    docstring, as in :func:`inspect.getdoc`)."""
    missing: list[str] = []
    done: set[int] = set()
    for e in api_entries():
        if is_data(e.obj) or id(e.obj) in done:
            continue
        done.add(id(e.obj))
        if not inspect.getdoc(e.obj):
            missing.append(e.canonical)
        if inspect.isclass(e.obj):
            seen_names: set[str] = set()
            for name, _static, attr in public_members(e.obj):
                if name in seen_names:
                    continue
                seen_names.add(name)
                doc = (attr.__doc__ if isinstance(attr, property)
                       else inspect.getdoc(getattr(e.obj, name, attr)))
                if not (doc or "").strip():
                    missing.append(f"{e.canonical}.{name}")
    return missing


# ----------------------------------------------------------------------------- API pages
def _title(text: str, char: str = "=") -> str:
    return f"{text}\n{char * len(text)}\n"


def field_names(cls: type) -> list[str]:
    """The fields of a dataclass or named tuple (documented in its Attributes section)."""
    import dataclasses

    if dataclasses.is_dataclass(cls):
        return [f.name for f in dataclasses.fields(cls)]
    return list(getattr(cls, "_fields", ()))


def _stub(e: Entry) -> str:
    """The reST page of one object, documented under its canonical name."""
    mod, _, name = e.canonical.rpartition(".")
    lines = [_title(name), f".. currentmodule:: {mod}", ""]
    if inspect.isclass(e.obj):
        stop = ", ".join(sorted({k.__name__ for k in e.obj.__mro__ if not _own_class(k)}))
        lines += [f".. autoclass:: {name}", "   :members:", "   :show-inheritance:",
                  f"   :inherited-members: {stop}"]
        fields = [f for f in field_names(e.obj) if not f.startswith("_")]
        if fields:
            lines.append(f"   :exclude-members: {', '.join(fields)}")
        lines.append("")
    else:
        lines += [f".. autofunction:: {name}", ""]
    return "\n".join(lines)


def _data_block(e: Entry) -> str:
    value = repr(e.obj)
    if len(value) > 300:
        value = value[:300] + " ..."
    doc = _data_doc(e)
    body = [f".. py:data:: {e.name}", f"   :value: {value}", ""]
    if doc:
        lines = doc.splitlines()
        escape_bars(lines)
        body += ["   " + line if line else "" for line in lines] + [""]
    return "\n".join(body)


def _data_doc(e: Entry) -> str:
    """The ``#:`` comment of a public value, from the module that assigns it."""
    try:
        from sphinx.pycode import ModuleAnalyzer
    except ImportError:  # pragma: no cover - only the docs build renders values
        return ""
    mods = [e.module] + [m for m in public_modules() if m.startswith(e.module + ".")]
    pkg = importlib.import_module(e.module)
    if hasattr(pkg, "__path__"):
        mods += [f"{e.module}.{m.name}" for m in pkgutil.iter_modules(pkg.__path__)]
    for modname in dict.fromkeys(mods):
        try:
            docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
        except Exception:  # noqa: BLE001 - a module without source
            continue
        for (_cls, attr), lines in docs.items():
            if attr == e.name and _cls == "":
                return "\n".join(lines).strip()
    return ""


def _module_page(modname: str, entries: list[Entry], objects: set[str]) -> str:
    mod = importlib.import_module(modname)
    lines = [_title(f"``{modname}``"), f".. automodule:: {modname}", "   :no-members:"]
    if modname in objects:  # e.g. the function lbnmpc.design: its name is taken
        lines.append("   :no-index:")
    lines += ["", f".. currentmodule:: {modname}", ""]
    own = [e for e in entries if e.canonical == e.path and not is_data(e.obj)]
    data = [e for e in entries if is_data(e.obj)]
    alias = [e for e in entries if e.canonical != e.path and not is_data(e.obj)]
    source = "``__all__``" if hasattr(mod, "__all__") else "public names defined here"
    if own:
        lines += [f".. rubric:: Documented here ({source})", "", ".. autosummary::", ""]
        lines += [f"   {e.name}" for e in own] + [""]
        lines += [".. toctree::", "   :hidden:", ""]
        lines += [f"   ref/{e.canonical}" for e in own] + [""]
    if alias:
        lines += [".. rubric:: Also importable from here", "", ".. autosummary::", ""]
        lines += [f"   ~{e.canonical}" for e in alias] + [""]
    if data:
        lines += [".. rubric:: Values", ""]
        lines += [_data_block(e) for e in data]
    return "\n".join(lines)


def write_api_pages(outdir: Path = API) -> list[Path]:
    """Write ``api/index.rst``, one page per public module and one per documented object.

    Returns the files written; files of a previous build that no longer belong are
    removed, so a renamed function leaves no stale page.
    """
    entries = api_entries()
    by_module: dict[str, list[Entry]] = {}
    for e in entries:
        by_module.setdefault(e.module, []).append(e)
    pages: dict[Path, str] = {}
    objects = {e.canonical for e in entries}
    for modname in public_modules():
        pages[outdir / f"{modname}.rst"] = _module_page(modname, by_module.get(modname, []),
                                                        objects)
    for e in entries:
        if e.canonical == e.path and not is_data(e.obj):
            pages[outdir / "ref" / f"{e.canonical}.rst"] = _stub(e)
            _DOC_CONTEXT[f"api/ref/{e.canonical}"] = e.obj
    top = [m for m in public_modules() if m.count(".") <= 1]
    inner = [m for m in public_modules() if m.count(".") > 1]
    index = [
        _title("API reference"),
        "Generated from the docstrings. Every public name of ``lbnmpc`` and of its",
        "subpackages (their ``__all__``) and modules is listed on its module's page and",
        "documented once, under its shortest public path; the other paths it can be",
        "imported from link there.",
        "",
        ".. toctree::",
        "   :maxdepth: 1",
        "   :caption: Package, subpackages and modules",
        "",
        *[f"   {m}" for m in top],
        "",
        ".. toctree::",
        "   :maxdepth: 1",
        "   :caption: Modules of the subpackages",
        "",
        *[f"   {m}" for m in inner],
        "",
    ]
    pages[outdir / "index.rst"] = "\n".join(index)
    outdir.mkdir(parents=True, exist_ok=True)
    for old in [*outdir.glob("*.rst"), *outdir.glob("ref/*.rst")]:
        if old not in pages:
            old.unlink()
    for path, text in pages.items():
        _write_if_changed(path, text)
    return list(pages)


def _write_if_changed(path: Path, text: str) -> None:
    """Keep the modification time of unchanged pages (Sphinx then skips re-reading)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


# ----------------------------------------------------------------------------- spec keys
#: Descriptions of the spec keys that no docstring parameter describes (the design keys
#: and the plants' keys are described by the parameters of :func:`lbnmpc.design.design`
#: and of the plant factories, which they are passed to under the same name).
SPEC_NOTES: dict[str, str] = {
    "plant.name": "Which built-in plant (required unless ``factory`` is given); its own "
                  "keys are listed below.",
    "plant.factory": "Your own plant instead of a built-in one: ``\"package.module:"
                     "function\"``, a function returning a :class:`lbnmpc.Plant` "
                     "(imported from ``sys.path``, then from the spec file's folder; see "
                     ":mod:`lbnmpc.plant_factory`). Excludes ``name``.",
    "plant.options": "With ``factory``: the function's keyword arguments, passed verbatim "
                     "(``options = { Ts = 0.05 }``); every key must be one of its "
                     "parameters and every required parameter must be given.",
    "design.N": "The prediction horizon (required), an integer from 1 to "
                "``lbnmpc.design_file.MAX_HORIZON``.",
    "design.Q": "Stage weight on the state: a number (times the identity) or the list of "
                "the diagonal. Default 1.0.",
    "design.R": "Stage weight on the input: a number (times the identity) or the list of "
                "the diagonal. Default 1.0.",
    "design.Q_tube": "State weight of the tube gain's LQR (``tube_gain = \"lqr\"``): a "
                     "number (times the identity) or the diagonal. Default 1.0.",
    "design.R_tube": "Input weight of the tube gain's LQR: a number (times the identity) "
                     "or the diagonal. Default 10.0.",
    "design.tube_gain": "``K_tube``: \"lqr\" (dlqr with ``Q_tube``, ``R_tube``), "
                        "\"terminal\" (the paper's single K), \"zero\" (open-loop tube, "
                        "a Schur-stable A only), or a matrix as a list of rows.",
    "design.W_margin": "Relative safety margin on the optimized bound of W (and of the "
                       "remainder R): W is widened by this fraction.",
    "design.W_method": "How W is bounded (:func:`lbnmpc.tubes.bound_disturbance`): "
                       "\"auto\"/\"optimize\" = samples + multistart IPOPT (evidence), "
                       "\"sample\" = samples only, \"interval\" = certified by interval "
                       "arithmetic with outward rounding.",
    "design.W_samples": "Samples of the model error used to bound W.",
    "simulation.steps": "Closed-loop samples of ``lbnmpc simulate`` and ``reproduce`` "
                        "(default 1500).",
    "simulation.x0": "Initial state of the tracking scenario, one entry per state "
                     "(default the paper's ``[0.5, 0.2, 0.05, 0.1]``).",
    "simulation.stabilize_x0": "Initial state of the stabilization scenario, one entry "
                               "per state (default the equilibrium ``x_e``).",
    "simulation.solver": "The online solver, one of :data:`lbnmpc.mpc.SOLVERS` "
                         "(default \"auto\", as the controller).",
    "simulation.soft": "Exact-penalty slacks of the tracking scenario: \"terminal\" "
                       "(default; X and U stay hard), \"all\"/true (also X) or false "
                       "(hard). Stabilization always uses the hard problem.",
    "simulation.penalty": "Weight of the L1 slack penalty (default 1000), > 0.",
    "simulation.integrator": "True-plant integrator: \"model\" (the Euler model itself, "
                             "the paper's setting; default), \"rk4\" or \"euler\" "
                             "(:meth:`lbnmpc.Plant.simulate_step`).",
    "simulation.seed": "Seed of the measurement noise (default 0).",
}

_TYPE_NAMES = {int: "integer", float: "number", bool: "boolean", str: "string",
               list: "list", dict: "table"}


def _type_text(path: str, want: Any) -> str:
    from lbnmpc import spec

    if path in spec.SET_KEYS:
        return f"set ``{{ lower = [...], upper = [...] }}`` in {spec.SET_KEYS[path]}"
    types = want if isinstance(want, tuple) else (want,)
    return " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in types)


def docstring_parameters(obj: Any, section: str = "Parameters") -> dict[str, str]:
    """``{name: description}`` of the numpydoc ``Parameters`` (or another such) section
    of ``obj``.

    A grouped entry (``Q, R : array_like``) gives every name the same text. No Sphinx or
    numpydoc needed (the tests use it too).
    """
    doc = inspect.getdoc(obj) or ""
    m = re.search(rf"^{section}\n-+\n(.*?)(?=^\S[^\n]*\n-+\n|\Z)", doc,
                  flags=re.S | re.M)
    if not m:
        return {}
    out: dict[str, str] = {}
    names: list[str] = []
    for line in m.group(1).splitlines():
        if line and not line.startswith(" "):
            names = [n.strip() for n in line.split(" : ")[0].split(",")]
            for n in names:
                out[n.lstrip("*")] = ""
        elif names:
            for n in names:
                key = n.lstrip("*")
                out[key] = (out[key] + " " + line.strip()).strip()
    return out


def _default_text(value: Any) -> str:
    if value is inspect.Parameter.empty:
        return ""
    if value is None:
        return "(computed)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_default_text(v) for v in value) + "]"
    return repr(value)


def _set_default(value: Any) -> str:
    """A factory's ``(lower, upper)`` default written as the spec writes a set."""
    if value is None or value is inspect.Parameter.empty:
        return _default_text(value)
    lo, hi = value
    lo, hi = (list(v) if isinstance(v, list | tuple) else [v] for v in (lo, hi))
    return f"`{{ lower = {lo}, upper = {hi} }}`"


@dataclass(frozen=True)
class SpecKey:
    """One key of the spec reference."""

    path: str
    type: str
    choices: str
    default: str
    description: str
    source: str


def spec_keys() -> dict[str, list[SpecKey]]:
    """Every key the parser accepts, grouped by table (``plant: <name>``, ``design``,
    ``simulation``), with its type, choices, default and description.

    Raises
    ------
    LookupError
        When a key has no description (neither in the docstring of the function it is
        passed to nor in :data:`SPEC_NOTES`), or :data:`SPEC_NOTES` describes a key the
        parser does not accept.
    """
    from lbnmpc import spec
    from lbnmpc.design import design

    groups: dict[str, list[SpecKey]] = {}
    problems: list[str] = []
    accepted: set[str] = {"plant.name"}

    def add(group: str, path: str, want: Any, func: Any, param: str | None) -> None:
        accepted.add(path)
        params = docstring_parameters(func) if func is not None else {}
        desc = SPEC_NOTES.get(path) or (params.get(param, "") if param else "")
        if not desc:
            problems.append(f"{path}: no description (document parameter {param!r} of "
                            f"{getattr(func, '__qualname__', func)} or add it to "
                            f"SPEC_NOTES)")
        default = ""
        if func is not None and param:
            sig = inspect.signature(func).parameters.get(param)
            if sig is not None:
                default = (_set_default(sig.default) if path in spec.SET_KEYS
                           else _default_text(sig.default))
        choices = spec.CHOICES.get(path)
        src = f":func:`{func.__module__}.{func.__qualname__}`" if func is not None else ""
        groups.setdefault(group, []).append(SpecKey(
            path, _type_text(path, want),
            ", ".join(_default_text(c) for c in choices) if choices else "",
            default, desc, src))

    def add_field(group: str, path: str, want: Any, cls: type, field: str) -> None:
        accepted.add(path)
        desc = SPEC_NOTES.get(path) or docstring_parameters(cls, "Attributes").get(field, "")
        if not desc:
            problems.append(f"{path}: no description (document attribute {field!r} of "
                            f"{cls.__qualname__} or add it to SPEC_NOTES)")
        dflt = {f.name: f.default for f in dataclasses.fields(cls)}.get(field)
        default = (_set_default(dflt) if path in spec.SET_KEYS else _default_text(dflt))
        choices = spec.CHOICES.get(path)
        groups.setdefault(group, []).append(SpecKey(
            path, _type_text(path, want),
            ", ".join(_default_text(c) for c in choices) if choices else "",
            default, desc, f":class:`{cls.__module__}.{cls.__qualname__}` ``{field}``"))

    groups["plant"] = [SpecKey("plant.name", "string",
                               ", ".join(f'"{n}"' for n in spec.PLANTS), "(required)",
                               SPEC_NOTES["plant.name"], "")]
    for key, want in spec.FACTORY_KEYS.items():  # a user plant instead of a built-in one
        accepted.add(f"plant.{key}")
        groups["plant"].append(SpecKey(f"plant.{key}", _type_text(f"plant.{key}", want), "",
                                       "" if key == "factory" else "{}",
                                       SPEC_NOTES[f"plant.{key}"], ""))
    for name, (factory, keys) in spec.PLANTS.items():
        for key, want in keys.items():
            add(f"plant: {name}", f"plant.{key}", want, factory, key)
    from lbnmpc import design_options as opts

    for key, want in spec.DESIGN_KEYS.items():
        # The flat spec keys are fields of design()'s option objects.
        g, f = opts.flat_key_field(key)
        if g is None:
            add("design", f"design.{key}", want, design, key)
        else:
            cls = {"W": opts.WOptions, "tube": opts.TubeOptions,
                   "terminal": opts.TerminalOptions, "verification": opts.VerifyOptions}[g]
            add_field("design", f"design.{key}", want, cls, f)
    for key, want in spec.SIMULATION_KEYS.items():
        add("simulation", f"simulation.{key}", want, None, None)
    stale = sorted(set(SPEC_NOTES) - accepted)
    if stale:
        problems.append("SPEC_NOTES describes keys the parser does not accept: "
                        + ", ".join(stale))
    if problems:
        raise LookupError("; ".join(problems))
    return groups


def _cell(text: str) -> str:
    """Table-cell markdown: ``|`` escaped, reST roles (``:func:`x```) as MyST roles."""
    text = re.sub(r"(?<![\w`]):((?:py:)?\w+):`", r"{\1}`", text)
    return text.replace("|", "\\|").replace("\n", " ")


def spec_page() -> str:
    """The markdown of the spec reference (included by ``user-guide/spec.md``)."""
    groups = spec_keys()
    out = ["<!-- generated by docs/_ext/lbnmpc_docs.py from lbnmpc.spec: do not edit -->", ""]
    intro = {
        "plant": "The `[plant]` table names a built-in plant (the other keys depend on "
                 "it) or, with `factory` and `options`, a function of yours returning a "
                 "Plant.",
        "design": "The `[design]` table: the settings of {func}`lbnmpc.design.design`, "
                  "passed under the same names (N is required).",
        "simulation": "The `[simulation]` table: what `lbnmpc simulate`, `reproduce` and "
                      "{func}`lbnmpc.spec.simulate_from_spec` run.",
    }
    for group, keys in groups.items():
        table = group.split(":")[0]
        if group.startswith("plant: "):
            out += [f"#### `name = \"{group[7:]}\"`", ""]
        else:
            out += [f"### `[{table}]`", "", intro[table], ""]
        out += ["| key | type | choices | default | description |",
                "|---|---|---|---|---|"]
        for k in keys:
            key = k.path.split(".", 1)[1]
            out.append(f"| `{key}` | {_cell(k.type)} | {_cell(k.choices)} | "
                       f"{_cell(k.default)} | {_cell(k.description)} |")
        out.append("")
        if group == "plant":
            out += ["The keys of each plant are the parameters of its factory "
                    "({func}`lbnmpc.plants.two_link_manipulator`, "
                    "{func}`lbnmpc.plants.chen_allgower`):", ""]
    return "\n".join(out)


def spec_key_paths(markdown: str) -> set[str]:
    """The key paths listed by :func:`spec_page` output (parsed back from its tables)."""
    paths: set[str] = set()
    table = None
    for line in markdown.splitlines():
        m = re.match(r"^#+ `\[(\w+)\]`", line)
        if m:
            table = m.group(1)
        elif re.match(r"^#+ `name = ", line):
            table = "plant"
        elif line.startswith("| `") and table:
            paths.add(f"{table}." + line.split("`")[1])
    if any(line.startswith("| `") for line in markdown.splitlines()) and table is None:
        raise ValueError("rows before any table heading")
    return paths


# ----------------------------------------------------------------------------- CLI
def cli_page() -> str:
    """The ``--help`` of ``lbnmpc`` and of each subcommand, from :func:`lbnmpc.cli.build_parser`."""
    import argparse
    import os

    from lbnmpc.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "92"
    try:
        parser = build_parser()
        out = ["<!-- generated by docs/_ext/lbnmpc_docs.py from lbnmpc.cli: do not edit -->",
               "", "```text", "$ lbnmpc --help", parser.format_help().rstrip(), "```", ""]
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        for action in subs:
            for name, sub in action.choices.items():
                out += [f"## `lbnmpc {name}`", "", "```text", f"$ lbnmpc {name} --help",
                        sub.format_help().rstrip(), "```", ""]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


# ----------------------------------------------------------------------------- performance
def _md_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(str(c)) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict | list):
        return "…"
    return str(v)


def _bench_section(path: Path, data: dict[str, Any]) -> list[str]:
    """A benchmark file as tables (its own markdown, a sibling ``.md``, or its summary and
    rows), never a raw JSON dump: the file itself is linked for the rest."""
    if isinstance(data.get("markdown"), str):
        return [data["markdown"].replace("### ", "#### "), ""]
    md = path.with_suffix(".md")
    if md.exists():
        text = md.read_text().strip()
        return [text.replace("\n# ", "\n#### ").replace("\n## ", "\n#### ")
                .lstrip("# ").split("\n", 1)[-1], ""]
    out: list[str] = []
    head = [f"`{data[k]}`" if k == "command" else str(data[k])
            for k in ("command", "machine") if isinstance(data.get(k), str)]
    if head:
        out += ["Generated by " + " on ".join(head) + ".", ""]
    for key in ("summary", "rows"):
        rows = data.get(key)
        if isinstance(rows, list) and rows and all(isinstance(r, dict) for r in rows):
            cols = [c for c in rows[0] if not isinstance(rows[0][c], dict | list)][:8]
            out += [_md_table(cols, [[_fmt_value(r.get(c)) for c in cols] for r in rows]),
                    ""]
    out += [f"The full record: `{_rel(path)}`.", ""]
    return out


def performance_page(results: Path | None = None) -> str:
    """The markdown of the measured-results tables, rendered from ``docs/results``."""
    results = results or DOCS / "results"
    out = ["<!-- generated by docs/_ext/lbnmpc_docs.py from docs/results: do not edit -->", ""]
    for path in sorted(results.glob("bench_*.json")):  # benchmarks saved with --out there
        data = json.loads(path.read_text())
        out += [f"### `{_rel(path)}`", ""]
        out += _bench_section(path, data)
    camp = results / "campaign_binding.json"
    if camp.exists():
        d = json.loads(camp.read_text())
        mut = d.get("mutated_W_shrunk_10pct", {})
        out += ["### The binding campaign", "",
                f"From `{_rel(camp)}` (`python examples/campaign_binding.py`); criteria fixed "
                "before the run: " + "; ".join(f"{k}: {v}" for k, v in
                                                d.get("criteria", {}).items()) + ".", "",
                _md_table(["quantity", "value"], [
                    ["runs", d["runs"]],
                    ["runs with a state / input violation",
                     f"{d['runs_with_state_violation']} / {d['runs_with_input_violation']}"],
                    ["smallest state margin", f"{d['min_state_margin']:.2g}"],
                    ["share of runs with margin < 0.01",
                     f"{100 * d['share_margin_below_0.01']:.0f} %"],
                    ["runs whose model error left W", d["runs_model_error_outside_W"]],
                    ["steps without the guarantee", d["steps_without_guarantee"]],
                    ["W shrunk 10 %: runs leaving X",
                     f"{mut.get('runs_with_state_violation')} / {mut.get('runs')} "
                     f"(margin {mut.get('min_state_margin', float('nan')):.2g})"],
                    ["guarantee held / binding / mutation caught",
                     f"{d.get('guarantee_held')} / {d.get('binding')} / "
                     f"{d.get('mutation_caught')}"],
                    ["wall time [s]", f"{d.get('seconds', float('nan')):.0f}"],
                ]), ""]
    manip = results / "campaign_manipulator" / "table.md"
    if manip.exists():
        out += ["### 1000 randomized closed loops of the manipulator", "",
                f"From `{_rel(manip)}` (the two campaigns' `summary.json`):", "",
                manip.read_text().strip(), ""]
    fmap = results / "feasibility_map.json"
    if fmap.exists():
        d = json.loads(fmap.read_text())
        out += ["### The feasibility map", "", f"From `{_rel(fmap)}`: "
                + d.get("description", "") + ".", ""]
        out += _feasibility_tables(d)
    out += _figures(results)
    claims = results / "reproduce" / "claims.md"
    if claims.exists():
        out += ["### `lbnmpc reproduce`", "", f"From `{_rel(claims)}`:", "",
                claims.read_text().replace("\n# ", "\n#### ").replace("\n## ", "\n#### "),
                ""]
    return "\n".join(out)


#: Captions of the known figures (by file name); any other figure gets its file name.
FIGURE_CAPTIONS = {
    "feasibility_map.png": "The feasibility map: first hard-feasible step of the "
                           "soft-terminal LBNMPC from the paper's x0 over Ts × N "
                           "(`python examples/feasibility_map.py`).",
    "campaign_binding_worst.png": "The worst of the 1000 runs of the campaign in which the "
                                  "constraints bind (`python examples/campaign_binding.py`).",
    "fig2_tracking.png": "`lbnmpc reproduce`: tracking (the paper's Fig. 2), with the "
                         "cumulative stage cost after the transient.",
    "fig3_errors.png": "Tracking errors (Fig. 3); right: zoom after the transient.",
    "fig4_estimates.png": "The estimates of p5, p7 (Fig. 4).",
    "fig5_inputs.png": "The inputs and U (Fig. 5).",
    "fig6_cost.png": "The optimal cost V_N (Fig. 6).",
    "fig7_noise.png": "Tracking under velocity noise (Fig. 7); right: zoom after the "
                      "transient.",
    "fig8_stabilization.png": "Stabilization from the paper's x0 (Fig. 8).",
    "fig9_comparison.png": "LBNMPC, AMPC and NMPC (Fig. 9); right: zoom after the "
                           "transient.",
    "fig10_cost.png": "Realized costs of LBNMPC, AMPC and NMPC (Fig. 10).",
    "tightened_sets.png": "The tightened state sets and the tube sections of the design.",
}


def _figures(results: Path) -> list[str]:
    """A figure directive for every PNG in ``docs/figures`` and ``docs/results``."""
    pngs = sorted((DOCS / "figures").glob("*.png")) + sorted(results.rglob("*.png"))
    out = ["### Figures", ""] if pngs else []
    for png in pngs:
        rel = png.relative_to(DOCS).as_posix()
        caption = FIGURE_CAPTIONS.get(png.name, f"`{png.name}`")
        out += [f"```{{figure}} {rel}", f":alt: {png.stem}", "",
                f"{caption} (`docs/{rel}`)", "```", ""]
    return out


def _feasibility_tables(d: dict[str, Any]) -> list[str]:
    """First hard-feasible step per (Ts, N) cell, one table per scenario."""
    cells = d.get("cells") or d.get("results") or []
    s = d.get("settings", {})
    Ts, Ns = s.get("Ts_grid", []), s.get("N_grid", [])
    if not (isinstance(cells, list) and Ts and Ns):
        return []
    out: list[str] = []
    for scen in s.get("scenarios", []):
        grid: dict[tuple[float, int], str] = {}
        for c in cells:
            if not isinstance(c, dict) or c.get("scenario") != scen:
                continue
            if c.get("status") != "ok":
                txt = str(c.get("failure") or c.get("status"))
            elif c.get("never") or c.get("first_hard_feasible_time_s") is None:
                txt = "never"
            else:
                txt = f"{c['first_hard_feasible_time_s']:.3g} s"
            grid[(c.get("Ts"), c.get("N"))] = txt
        if not grid:
            continue
        out += [f"First hard-feasible time, {scen} (rows Ts [s], columns N; a design "
                "that fails names why):", "",
                _md_table(["Ts \\ N", *map(str, Ns)],
                          [[t, *(grid.get((t, n), "–") for n in Ns)] for t in Ts]), ""]
    return out


# ----------------------------------------------------------------------------- docstrings
_LITERAL = re.compile(r"(``.+?``|:[\w:+-]+:`[^`]*`|`[^`]*`_?)")


def escape_bars(lines: list[str]) -> None:
    """Escape ``|`` outside literals in place: ``|x|`` in a docstring is a norm, never a
    reST substitution reference (literal blocks after ``::`` and tables are kept)."""
    literal_indent: int | None = None
    after_marker = False
    for i, line in enumerate(lines):
        stripped = line.strip()
        indent = len(line) - len(line.lstrip())
        if literal_indent is not None:
            if not stripped or indent > literal_indent:
                continue
            literal_indent = None
        if after_marker and stripped:
            after_marker = False
        if stripped.startswith(("+-", "+=", "| ")) or stripped.startswith(".. "):
            continue
        if "|" in line:
            parts = _LITERAL.split(line)
            lines[i] = "".join(p if j % 2 else re.sub(r"(?<!\\)\|", r"\\|", p)
                               for j, p in enumerate(parts))
        if stripped.endswith("::"):
            literal_indent = indent


def _process_docstring(app, what, name, obj, options, lines) -> None:
    escape_bars(lines)


# ----------------------------------------------------------------------------- references
def _contexts(modname: str | None, clsname: str | None, docname: str) -> list[str]:
    """Where a relative name may live: the class, the module and its parent packages of
    the reference, and the module (and class) that defines the object of the page."""
    out: list[str] = []

    def add(mod: str | None, cls: str | None) -> None:
        if not mod:
            return
        if cls:
            out.append(f"{mod}.{cls}")
        parts = mod.split(".")
        out.extend(".".join(parts[:i]) for i in range(len(parts), 0, -1))

    add(modname, clsname)
    obj = _DOC_CONTEXT.get(docname)
    if obj is not None:
        add(getattr(obj, "__module__", None),
            obj.__qualname__ if inspect.isclass(obj) else None)
    return list(dict.fromkeys(out))


def resolve_target(target: str, contexts: list[str]) -> tuple[str, str] | None:
    """``(kind, path)`` for a target that names a public object by a path other than its
    canonical one: ``("object", canonical path)``, or ``("field", canonical class)`` for a
    field or attribute described in a documented class's Attributes section."""
    canon = {id(e.obj): e.canonical for e in _ENTRIES() if not is_data(e.obj)}
    data = {e.path: e.canonical for e in _ENTRIES() if is_data(e.obj)}
    for cand in [*(f"{c}.{target}" for c in contexts), target]:
        if cand in data:
            return "object", data[cand]
        parts = cand.split(".")
        full = _import_path(parts)
        if full is not _MISSING:
            for j in range(len(parts), 0, -1):
                obj = full if j == len(parts) else _import_path(parts[:j])
                if obj is not _MISSING and id(obj) in canon:
                    rest = parts[j:]
                    if len(rest) == 1 and inspect.isclass(obj) and _is_field(obj, rest[0]):
                        return "field", canon[id(obj)]
                    return "object", ".".join([canon[id(obj)], *rest])
        owner = _import_path(parts[:-1]) if len(parts) > 1 else _MISSING
        if inspect.isclass(owner) and id(owner) in canon and _is_attribute(owner, parts[-1]):
            return "field", canon[id(owner)]
    return None


def _is_field(cls: type, name: str) -> bool:
    """A data attribute of ``cls`` (a field), not a method or property."""
    if name in field_names(cls):
        return True
    attr = inspect.getattr_static(cls, name, None)
    return not (attr is None or callable(attr) or isinstance(attr, property | staticmethod
                                                                 | classmethod))


def _is_attribute(cls: type, name: str) -> bool:
    doc = inspect.getdoc(cls) or ""
    attrs = re.search(r"^Attributes\n-+\n(.*?)(?=^\S[^\n]*\n-+\n|\Z)", doc, re.S | re.M)
    listed = attrs is not None and re.search(
        rf"^{re.escape(name)}\b|^[\w, ]*\b{re.escape(name)}\b[\w, ]* :", attrs.group(1), re.M)
    annotated = any(name in getattr(k, "__annotations__", {}) for k in cls.__mro__)
    return bool(listed) or name in field_names(cls) or annotated


_MISSING = object()


def _import_path(parts: list[str]) -> Any:
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except Exception:  # noqa: BLE001 - not a module path
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr, _MISSING)
            if obj is _MISSING:
                return _MISSING
        return obj
    return _MISSING


_cache: dict[str, list[Entry]] = {}
#: docname of an object page -> the object (for the context of relative references).
_DOC_CONTEXT: dict[str, Any] = {}


def _ENTRIES() -> list[Entry]:  # noqa: N802 - a cached constant
    if "entries" not in _cache:
        _cache["entries"] = api_entries()
    return _cache["entries"]


def _missing_reference(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    if node.get("reftype") == "mod" and target in public_modules():
        # a module whose name is also an object's (lbnmpc.design): link its page
        from sphinx.util.nodes import make_refnode

        return make_refnode(app.builder, node.get("refdoc", ""), f"api/{target}", "",
                            contnode, target)
    found = resolve_target(target, _contexts(node.get("py:module"), node.get("py:class"),
                                             node.get("refdoc", "")))
    if found is None:
        return None
    kind, new = found
    py = env.get_domain("py")
    typ = "class" if kind == "field" else node["reftype"]
    if new == target and kind == "object":
        return None
    node = node.deepcopy()
    node["reftarget"] = new
    return py.resolve_xref(env, node.get("refdoc", ""), app.builder, typ, new, node,
                           contnode)


# ----------------------------------------------------------------------------- Sphinx
def link_notebooks() -> Path:
    """``docs/examples/notebooks`` -> ``notebooks/`` (a symlink, made when missing).

    The notebooks are executed where they live (myst-nb runs a notebook in its folder;
    the symlink resolves to ``notebooks/``), so their relative paths such as
    ``../examples/two_link.toml`` work in the docs build as in ``pytest --nbmake``.
    """
    link = DOCS / "examples" / "notebooks"
    target = ROOT / "notebooks"
    if link.is_symlink() and link.resolve() != target.resolve():
        link.unlink()
    if not link.exists():
        link.symlink_to(Path("..") / ".." / "notebooks", target_is_directory=True)
    return link


def _generate(app) -> None:
    from sphinx.util import logging

    log = logging.getLogger("lbnmpc_docs")
    link_notebooks()
    write_api_pages()
    for path in missing_docstrings():
        log.warning(f"public API without a docstring: {path} (tests/test_docs.py fails too)",
                    type="lbnmpc", subtype="docstring")
    try:
        text = spec_page()
    except LookupError as exc:
        log.warning(f"spec reference: {exc}", type="lbnmpc", subtype="spec")
        text = "(the spec reference could not be generated; see the build log)\n"
    pages = {"spec_keys.md": text, "performance.md": performance_page(),
             "cli.md": cli_page()}
    assert set(pages) == set(GENERATED_PAGES)
    for name, page in pages.items():
        _write_if_changed(GENERATED / name, page)


_SENTENCE_END = re.compile(r"``.*?``|`[^`]*`|\.(?=\s|$)")


def extract_summary(doc: list[str], settings: Any) -> str:
    """Autosummary's one-line summary, without cutting a sentence inside a literal
    (``[C_0, ..., C_N]``): the first period outside backquotes ends it."""
    stanza: list[str] = []
    for line in doc:
        if not line.strip():
            if stanza:
                break
            continue
        stanza.append(line)
    text = " ".join(line.strip() for line in stanza)
    if not text or re.match(r"^[=\-~^\"'`#*+<>]{3,}$", stanza[-1].strip()) or \
            text.startswith(".. "):
        return _ORIGINAL_EXTRACT[0](doc, settings)
    for m in _SENTENCE_END.finditer(text):
        if m.group(0) == ".":
            head = text[: m.end()]
            if not head.endswith(("e.g.", "i.e.", "cf.", "vs.", "eq.", "eqs.", "Fig.",
                                  "Figs.", "et al.")):
                return head
    return text


_ORIGINAL_EXTRACT: list[Any] = []


def setup(app):
    """Register the generators (``builder-inited``), the docstring filter and the alias
    resolution of cross-references."""
    from sphinx.ext import autosummary

    if not _ORIGINAL_EXTRACT:
        _ORIGINAL_EXTRACT.append(autosummary.extract_summary)
        autosummary.extract_summary = extract_summary
    app.connect("builder-inited", _generate)
    app.connect("autodoc-process-docstring", _process_docstring, priority=400)
    app.connect("missing-reference", _missing_reference)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
