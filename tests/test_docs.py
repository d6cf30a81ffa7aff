"""The documentation: docstrings of the public API, the generated spec reference, the pages
that include the README, and the packaging the docs build and CI rely on.

The docs build itself (``sphinx -W``) runs in ``.ci/run``; these tests need no Sphinx.
After a build, ``LBNMPC_DOCS_HTML=docs/_build/html pytest tests/test_docs.py`` also checks
the rendered spec page (CI does this).
"""

from __future__ import annotations

import importlib
import inspect
import os
import pkgutil
import re
import sys
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = (ROOT / "README.md").read_text()

sys.path.insert(0, str(DOCS / "_ext"))
import lbnmpc_docs  # noqa: E402


# ----------------------------------------------------------------------------- docstrings
def undocumented(package: str) -> list[str]:
    """Public functions, classes and public methods/properties without a docstring, over
    ``__all__`` of ``package`` and of every subpackage (and module) that defines one."""
    pkg = importlib.import_module(package)
    modules = [package]
    for info in pkgutil.walk_packages(pkg.__path__, prefix=package + "."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            modules.append(info.name)
    missing: list[str] = []
    for modname in modules:
        mod = importlib.import_module(modname)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj) or inspect.isbuiltin(obj)):
                continue  # a value (__version__, SOLVERS): no docstring of its own
            if not (obj.__doc__ or "").strip():
                missing.append(f"{modname}.{name}")
            if inspect.isclass(obj):
                for attr in dir(obj):
                    if attr.startswith("_"):
                        continue
                    static = inspect.getattr_static(obj, attr)
                    owner = next((k for k in obj.__mro__ if attr in vars(k)), None)
                    if owner is None or owner.__module__.split(".")[0] != package:
                        continue  # inherited from object, Exception, ...
                    if isinstance(static, property):
                        doc = static.__doc__
                    elif isinstance(static, staticmethod | classmethod) or \
                            inspect.isfunction(static):
                        doc = inspect.getdoc(getattr(obj, attr))  # inherits an override's
                    else:
                        continue  # a field or class constant: the Attributes section
                    if not (doc or "").strip():
                        missing.append(f"{modname}.{name}.{attr}")
    return sorted(set(missing))


def test_every_public_function_class_and_method_has_a_docstring():
    missing = undocumented("lbnmpc")
    assert not missing, "public API without a docstring: " + ", ".join(missing)


def test_the_docstring_check_catches_an_undocumented_function(tmp_path, monkeypatch):
    pkg = tmp_path / "fakepkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text(
        '"""A package."""\nfrom .sub import C, f, g\n__all__ = ["C", "f", "g", "VALUE"]\n'
        "VALUE = 1\n")
    (pkg / "sub" / "__init__.py").write_text(
        '"""Sub."""\n__all__ = ["C", "f", "g"]\n\n'
        "def f():\n    pass\n\n\n"
        'def g():\n    """Documented."""\n\n\n'
        'class C:\n    """Documented."""\n\n'
        "    def method(self):\n        pass\n\n"
        '    def _private(self):\n        pass\n\n'
        "    @property\n    def prop(self):\n        return 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert undocumented("fakepkg") == ["fakepkg.C.method", "fakepkg.C.prop", "fakepkg.f",
                                       "fakepkg.sub.C.method", "fakepkg.sub.C.prop",
                                       "fakepkg.sub.f"]


def test_the_docs_build_finds_no_undocumented_public_name():
    """The same check the docs build runs (it also covers modules without ``__all__``)."""
    assert lbnmpc_docs.missing_docstrings() == []


def test_api_reference_documents_every_public_name_once():
    entries = lbnmpc_docs.api_entries()
    listed = {e.path for e in entries}
    for modname in ["lbnmpc", *(f"lbnmpc.{m.name}" for m in
                                pkgutil.iter_modules(importlib.import_module("lbnmpc").__path__)
                                if m.ispkg and not m.name.startswith("_"))]:
        for name in importlib.import_module(modname).__all__:
            assert f"{modname}.{name}" in listed
    code = [e for e in entries if not lbnmpc_docs.is_data(e.obj)]
    canonical = {id(e.obj): e.canonical for e in code}
    assert all(canonical[id(e.obj)] == e.canonical for e in code)  # one page per object
    assert canonical[id(importlib.import_module("lbnmpc").Plant)] == "lbnmpc.Plant"


def test_cross_references_by_any_public_path_resolve_to_the_canonical_page():
    resolve = lbnmpc_docs.resolve_target
    assert resolve("lbnmpc.mpc.problem.OCPSpec", []) == ("object", "lbnmpc.mpc.OCPSpec")
    assert resolve("lbnmpc.plant.Plant.simulate_step", []) == (
        "object", "lbnmpc.Plant.simulate_step")
    assert resolve("lbnmpc.mpc.StepInfo.guaranteed", []) == ("field", "lbnmpc.mpc.StepInfo")
    assert resolve("reachable_tube", ["lbnmpc.tubes.reachability"]) == (
        "object", "lbnmpc.tubes.reachable_tube")
    assert resolve("lbnmpc.tubes.no_such_function", []) is None


# ----------------------------------------------------------------------------- spec keys
def parser_keys() -> dict[str, set[str]]:
    from lbnmpc import spec

    groups = {"plant": {"plant.name", *(f"plant.{k}" for k in spec.FACTORY_KEYS)}}
    for name, (_factory, keys) in spec.PLANTS.items():
        groups[f"plant: {name}"] = {f"plant.{k}" for k in keys}
    groups["design"] = {f"design.{k}" for k in spec.DESIGN_KEYS}
    groups["simulation"] = {f"simulation.{k}" for k in spec.SIMULATION_KEYS}
    return groups


def page_groups(markdown: str) -> dict[str, set[str]]:
    """Key paths per table of the generated page, read back from its headings and rows."""
    groups: dict[str, set[str]] = {}
    group = table = None
    for line in markdown.splitlines():
        if m := re.match(r"^#+ `\[(\w+)\]`", line):
            group = table = m.group(1)
        elif m := re.match(r'^#+ `name = "(\w+)"`', line):
            group, table = f"plant: {m.group(1)}", "plant"
        elif line.startswith("| `"):
            assert group is not None, "a key row before any table heading"
            groups.setdefault(group, set()).add(f"{table}." + line.split("`")[1])
    return groups


def test_spec_reference_lists_exactly_the_keys_the_parser_accepts():
    page = lbnmpc_docs.spec_page()
    assert page_groups(page) == parser_keys()
    assert lbnmpc_docs.spec_key_paths(page) == set().union(*parser_keys().values())


def test_every_listed_spec_key_is_accepted_and_others_are_refused():
    from lbnmpc import spec

    groups = page_groups(lbnmpc_docs.spec_page())
    for plant in spec.PLANTS:
        dims = spec.plant_components(plant)
        keys = groups[f"plant: {plant}"] | groups["design"] | groups["simulation"]
        for path in sorted(keys):
            table, key = path.split(".")
            data = {"plant": {"name": plant}, "design": {"N": 5}, "simulation": {}}
            table_types = {"plant": spec.PLANTS[plant][1], "design": spec.DESIGN_KEYS,
                           "simulation": spec.SIMULATION_KEYS}[table]
            data[table][key] = _value(path, table_types[key], dims)
            try:
                spec.parse_spec(data)
            except spec.SpecError as exc:
                assert "unknown key" not in str(exc), exc
        with pytest.raises(spec.SpecError, match="unknown key"):
            spec.parse_spec({"plant": {"name": plant}, "design": {"N": 5, "not_a_key": 1}})


def _value(path: str, want, dims: dict[str, tuple[str, ...]]):
    """A value of the type the parser wants for ``path``."""
    from lbnmpc import spec

    if path in spec.SET_KEYS:
        n = len(dims[spec.SET_KEYS[path]])
        return {"lower": [-1.0] * n, "upper": [1.0] * n}
    if path in spec.CHOICES:
        return spec.CHOICES[path][-1]
    t = want[0] if isinstance(want, tuple) else want
    n = len(dims["x"])
    return {int: 5, float: 1.0, bool: True, str: "optimize",
            list: [1.0] * (len(dims["theta"]) if "theta" in path else n)}[t]


class _Rows(HTMLParser):
    """(heading, first cell) of every table row of a Sphinx page."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[str, str]] = []
        self._heading = self._cell = None
        self._in = None
        self._first = False

    def handle_starttag(self, tag, attrs):
        if re.fullmatch(r"h[1-6]", tag):
            self._in, self._heading = "h", ""
        elif tag == "tr":
            self._first = True
        elif tag == "td" and self._first:
            self._in, self._cell, self._first = "td", "", False

    def handle_endtag(self, tag):
        if re.fullmatch(r"h[1-6]", tag):
            self._in = None
        elif tag == "td" and self._in == "td":
            self.rows.append((self._heading or "", self._cell.strip()))
            self._in = None

    def handle_data(self, data):
        if self._in == "h":
            self._heading += data
        elif self._in == "td":
            self._cell += data


def test_built_spec_page_lists_exactly_the_parser_keys():
    html_dir = os.environ.get("LBNMPC_DOCS_HTML")
    if not html_dir:
        pytest.skip("set LBNMPC_DOCS_HTML to a built docs/_build/html (CI does)")
    page = Path(html_dir) / "user-guide" / "spec.html"
    assert page.exists(), f"{page} missing: build the docs first"
    parser = _Rows()
    parser.feed(page.read_text())
    groups: dict[str, set[str]] = {}
    for heading, key in parser.rows:
        heading = heading.replace("¶", "").replace("#", "").strip()
        if m := re.fullmatch(r"\[(\w+)\]", heading):
            groups.setdefault(m.group(1), set()).add(f"{m.group(1)}.{key}")
        elif m := re.fullmatch(r'name = "(\w+)"', heading):
            groups.setdefault(f"plant: {m.group(1)}", set()).add(f"plant.{key}")
    assert groups == parser_keys()


# ----------------------------------------------------------------------------- pages
def _includes(page: Path) -> list[tuple[str, str | None, str | None]]:
    """``(path, start-after, end-before)`` of every ``{include}`` of a MyST page."""
    text = page.read_text()
    out = []
    for m in re.finditer(r"```\{include\} (\S+)\n((?::[\w-]+: .*\n)*)```", text):
        opts = dict(re.findall(r":([\w-]+): (.*)", m.group(2)))
        unq = {k: v.strip().strip('"') for k, v in opts.items()}
        out.append((m.group(1), unq.get("start-after"), unq.get("end-before")))
    return out


def _region(text: str, start: str | None, end: str | None) -> str:
    if start is not None:
        assert start in text, f"{start!r} not in the included file"
        text = text.split(start, 1)[1]
    if end is not None:
        assert end in text, f"{end!r} not after the start marker"
        text = text.split(end, 1)[0]
    return text


def test_getting_started_includes_the_readme_quick_start_and_example():
    incs = [i for i in _includes(DOCS / "getting-started.md") if i[0] == "../README.md"]
    assert len(incs) == 1
    region = _region(README, incs[0][1], incs[0][2])
    blocks = re.findall(r"```\n(.*?)\n```", region, flags=re.S)
    assert len(blocks) == 2 and "lbnmpc reproduce" in blocks[0] and "pytest" in blocks[1]
    example = re.search(r"```python\n(.*?)\n```", README, flags=re.S).group(1)
    assert example in region and len(example.splitlines()) <= 25


def test_every_readme_include_finds_its_markers():
    pages = sorted(DOCS.rglob("*.md"))
    found = 0
    for page in pages:
        if "_build" in page.parts or "generated" in page.parts:
            continue
        for path, start, end in _includes(page):
            target = (page.parent / path).resolve()
            if target.parent == DOCS / "generated":  # written by the docs build
                assert target.name in lbnmpc_docs.GENERATED_PAGES, f"{page}: {path}"
                continue
            assert target.exists(), f"{page}: includes missing {path}"
            if target.name == "README.md":
                found += 1
                assert _region(README, start, end).strip()
    assert found >= 1  # getting started


def test_notebooks_are_rendered_from_the_notebooks_folder():
    link = lbnmpc_docs.link_notebooks()  # what the docs build does first
    assert link.resolve() == (ROOT / "notebooks").resolve()
    assert sorted(p.name for p in link.glob("*.ipynb")) == sorted(
        p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert ":glob:" in (DOCS / "examples" / "index.md").read_text()


def test_performance_page_renders_the_committed_results():
    page = lbnmpc_docs.performance_page()
    for name in ("campaign_binding.json", "feasibility_map.json"):
        if (DOCS / "results" / name).exists():
            assert f"docs/results/{name}" in page
    for png in (DOCS / "figures").glob("*.png"):
        assert f"figures/{png.name}" in page


# ----------------------------------------------------------------------------- packaging
def test_packaging_metadata_license_and_extras():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "BSD-3-Clause" and meta["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("BSD 3-Clause License")
    extras = meta["optional-dependencies"]
    docs = " ".join(extras["docs"])
    for tool in ("sphinx", "pydata-sphinx-theme", "numpydoc", "myst-nb"):
        assert tool in docs
    bench = " ".join(extras["bench"])
    assert "pycddlib" not in bench and "pytope" not in bench  # need libcdd/libgmp
    assert any("pycddlib" in r for r in extras["cdd"])
    changelog = (ROOT / "CHANGELOG.md").read_text()
    assert "## Unreleased" in changelog and "## 0.1.0" in changelog


def test_ci_builds_the_docs_with_warnings_as_errors_and_checks_the_wheel():
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"sphinx .*-W --keep-going", ci)
    assert 'pip install -q -e ".[test,docs]"' in ci
    assert "-m build" in ci and "twine check" in ci and "tar tzf" in ci


def test_online_guide_names_the_kept_backends_the_code_has():
    # The guide once still called sqp-hpipm the large-problem default after it had been
    # marked experimental: the guide's names must be the code's.
    from lbnmpc.mpc.solvers import REMOVED, SOLVERS

    text = (DOCS / "user-guide" / "online.md").read_text()
    default = text[text.index('The controller\'s default is `solver="auto"`'):]
    default = default[:default.index("\n\n")]
    named = set(re.findall(r'`"([a-z-]+)"`', default))
    assert named == set(SOLVERS) - {"auto"}, named
    assert not set(re.findall(r'`"([a-z-]+)"`', text)) & set(REMOVED)

