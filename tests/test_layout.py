"""The import graph of lbnmpc, read from the source (AST), against its layer map.

Every ``import`` / ``from ... import`` in every ``lbnmpc/**/*.py`` counts — at module
level, inside functions, under ``if TYPE_CHECKING`` — since each is a dependency a reader
has to follow and a cycle the interpreter may hit. Relative imports are resolved against
the file's package.

The layers, lowest first; a module may import its own layer and those below it, never one
above (names are the top-level modules and packages of ``lbnmpc``):

0. utilities: ``_validate``, ``_json``, ``_atomic``, ``_version`` (import nothing of lbnmpc)
1. ``sets`` — the geometry
2. ``plant``
3. ``terminal``, ``tubes``, ``estimator``, ``plants``, ``reference``
4. ``design`` (and ``design_display``, the design's HTML display)
5. ``mpc``
6. ``simulation`` (and ``simulation_display``)
7. ``plotting`` (figures of simulation results), ``campaign``, ``testing`` (assertions,
   strategies and the pytest plugin for a user's tests of a design)
8. ``display`` (gathers the tables and figures of designs, closed loops, campaigns),
   ``spec``
9. ``reproduce``
10. ``cli`` and the package facade ``lbnmpc/__init__.py``

No exceptions: a class's ``_repr_html_`` (IPython's display protocol wants the method on
the class) builds its HTML in the class's own layer (``sets.html``, ``design_display``,
``simulation_display``, ``campaign.display``); :mod:`lbnmpc.display` only gathers them.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "lbnmpc"

LAYERS: dict[str, int] = {
    "_validate": 0, "_json": 0, "_atomic": 0, "_version": 0, "_batch": 0, "_fields": 0,
    "sets": 1,
    "plant": 2,
    "terminal": 3, "tubes": 3, "estimator": 3, "plants": 3, "reference": 3,
    "plant_factory": 3,
    "design": 4, "design_record": 4, "design_file": 4, "integrity": 4, "verify": 4, "scaling": 4,
    "feasibility": 4, "tube_choice": 4, "tube_rpi": 4, "terminal_choice": 4,
    "design_options": 4, "design_display": 4, "design_path": 4,
    "mpc": 5,
    "simulation": 6, "simulation_display": 6,
    "plotting": 7, "campaign": 7, "testing": 7,
    "display": 8, "spec": 8,
    "reproduce": 9, "knobs": 9,
    "cli": 10, "_cli_io": 10, "cli_knobs": 10, "": 10,  # "" is lbnmpc/__init__.py, the facade
    "resources": 0, "checks": 0, "gains": 0, "markdown": 0,
}
UTILITIES = frozenset({"_validate", "_json", "_atomic", "_version", "_batch", "_fields", "checks",
                       "markdown",
                       "resources", "gains"})
@dataclass(frozen=True)
class Edge:
    """One import: ``src`` (a module) imports ``dst`` (a module), naming ``name``."""

    src: str
    dst: str
    name: str | None  # the imported name of a from-import (None for ``import x``)
    line: int
    function: str | None  # the innermost enclosing function, if any

    @property
    def where(self) -> str:
        return f"{self.src}:{self.line} imports {self.dst}" + (f".{self.name}" if self.name
                                                                else "")


def module_name(path: Path) -> str:
    parts = ("lbnmpc",) + path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_package(path: Path) -> bool:
    return path.name == "__init__.py"


MODULES: dict[str, Path] = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _resolve(mod: str, pkg_file: Path, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import ...`` in module ``mod``."""
    if level == 0:
        return target or ""
    base = mod.split(".") if is_package(pkg_file) else mod.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def _edges_of(mod: str, path: Path) -> list[Edge]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out: list[Edge] = []

    def visit(node: ast.AST, function: str | None) -> None:
        for child in ast.iter_child_nodes(node):
            fn = child.name if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef) \
                else function
            if isinstance(child, ast.Import):
                out.extend(Edge(mod, a.name, None, child.lineno, function)
                           for a in child.names if a.name.split(".")[0] == "lbnmpc")
            elif isinstance(child, ast.ImportFrom):
                target = _resolve(mod, path, child.level, child.module)
                if target.split(".")[0] != "lbnmpc":
                    continue
                for a in child.names:
                    sub = f"{target}.{a.name}"
                    # ``from pkg import module`` depends on the module, else on pkg.
                    dst = sub if sub in MODULES else target
                    out.append(Edge(mod, dst, a.name, child.lineno, function))
            visit(child, fn)

    visit(tree, None)
    return out


EDGES: list[Edge] = [e for m, p in MODULES.items() for e in _edges_of(m, p)]


def unit(module: str) -> str:
    """The top-level module or package of lbnmpc that ``module`` belongs to."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_unit_has_a_layer():
    units = {unit(m) for m in MODULES}
    assert units <= set(LAYERS), f"add to LAYERS: {sorted(units - set(LAYERS))}"
    assert len(EDGES) > 100  # the walk found the imports (a broken walk passes vacuously)
    assert any(e.function for e in EDGES)  # ... including those inside functions


def test_utilities_import_nothing_of_lbnmpc():
    bad = [e.where for e in EDGES if unit(e.src) in UTILITIES and unit(e.dst) not in UTILITIES]
    assert not bad, bad


def test_sets_import_only_the_utilities():
    bad = [e.where for e in EDGES
           if unit(e.src) == "sets" and unit(e.dst) not in UTILITIES | {"sets"}]
    assert not bad, bad


def test_plant_imports_only_sets():
    bad = [e.where for e in EDGES
           if unit(e.src) == "plant" and unit(e.dst) not in UTILITIES | {"sets", "plant"}]
    assert not bad, bad


def test_no_import_goes_up_a_layer():
    bad = [f"{e.where} (layer {LAYERS[unit(e.src)]} → {LAYERS[unit(e.dst)]})" for e in EDGES
           if LAYERS[unit(e.dst)] > LAYERS[unit(e.src)]]
    assert not bad, "\n".join(bad)


def test_no_cycle_between_files_of_different_packages():
    """No cycle of imports (between files) that leaves a package and comes back."""
    graph: dict[str, set[str]] = defaultdict(set)
    for e in EDGES:
        if e.src != e.dst:
            graph[e.src].add(e.dst)
    # Strongly connected components (Tarjan); a component spanning two units is a cycle
    # across packages (a package's __init__ importing its own modules is fine).
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[set[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            comps.append(comp)

    for v in list(MODULES):
        if v not in index:
            strong(v)
    bad = [sorted(c) for c in comps if len({unit(m) for m in c}) > 1]
    assert not bad, bad


def _private_imports() -> set[tuple[str, str]]:
    return {(e.src, e.name) for e in EDGES
            if e.name and e.name.startswith("_") and not e.name.startswith("__")}


def test_no_private_name_imported_from_another_module():
    bad = sorted(_private_imports())
    assert not bad, bad


#: The most lines a module may have (the project's style: small modules, one idea each).
MAX_LINES = 600


def test_every_module_is_at_most_600_lines():
    long = {m: n for m, p in MODULES.items()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines (split them by idea): {long}"
