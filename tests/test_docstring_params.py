"""Every parameter of the public API is documented, and every documented parameter exists
(issue 27; python-control's ``test_docstrings`` does the same).

The rule, over ``__all__`` of ``lbnmpc`` and of every public subpackage and module:

* a function or public method: each name of its signature (but ``self``/``cls``) is a
  name of its ``Parameters`` (or ``Other Parameters``) section, and each name there is in
  the signature. ``*args`` / ``**kwargs`` may be written with or without their stars.
* a class: each parameter of the class's own ``__init__`` (for a dataclass, its init
  fields) is documented in the class docstring's ``Parameters`` or ``Attributes``
  section (a frozen dataclass's fields are its attributes: numpydoc renders both the
  same with ``numpydoc_attributes_as_param_list``), or in ``__init__``'s own docstring.
  Names of a ``Parameters`` section must be in the signature; an ``Attributes`` section
  may also list properties and derived attributes, so its names are not checked.
  A class whose ``__init__`` comes from outside the package (``Exception``, ``object``)
  has no parameters of its own to document. A dataclass field may instead be documented
  by an attribute docstring (a string literal after it, which autodoc renders).
* a function that returns a value (a return annotation other than ``None``, or a
  ``return <value>`` in its source) has a ``Returns`` or ``Yields`` section; one with a
  ``raise SomeError(...)`` in its own body has a ``Raises`` section.

The parser is our own (no numpydoc: the README's test command installs only ``.[test]``).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import pkgutil
import re
import textwrap

#: Exempt from some checks ("parameters", "returns", "raises"), each with its reason (at
#: most 10). A key is a public path, or ``Class.*`` for the public methods of a class.
_CAP = " is at the 600-line cap of tests/test_layout.py; the sections would exceed it"
_ALL = ("parameters", "returns", "raises")
EXCEPTIONS: dict[str, tuple[tuple[str, ...], str]] = {
    "lbnmpc.terminal.decrease_function": (("raises",), "terminal/level.py" + _CAP),
}


def exempt(path: str, check: str) -> bool:
    """Whether ``path`` is exempt from ``check`` ("parameters", "returns" or "raises")."""
    owner = path.rsplit(".", 1)[0] + ".*"
    return any(key in EXCEPTIONS and check in EXCEPTIONS[key][0] for key in (path, owner))


PARAM_SECTIONS = ("Parameters", "Other Parameters")


# ----------------------------------------------------------------------------- parsing
def sections(doc: str | None) -> dict[str, list[str]]:
    """The numpydoc sections of ``doc``: heading -> its lines (dedented)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    out: dict[str, list[str]] = {}
    current = None
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if (line.strip() and not line.startswith(" ") and re.fullmatch(r"-{3,}", nxt.strip())
                and len(nxt.strip()) >= len(line.strip()) - 1):
            current = line.strip()
            out[current] = []
            i += 2
            continue
        if current is not None:
            out[current].append(line)
        i += 1
    return out


def documented_names(lines: list[str]) -> list[str]:
    """The names of a Parameters-like section: its unindented lines, ``a, b : type``."""
    names = []
    for line in lines:
        if not line.strip() or line.startswith((" ", "\t")):
            continue
        head = line.split(" : ", 1)[0].rstrip(":").strip()
        for name in head.split(","):
            name = name.strip().lstrip("*")
            if name:
                names.append(name)
    return names


def section_names(doc: str | None, heads: tuple[str, ...]) -> set[str]:
    secs = sections(doc)
    return {n for h in heads for n in documented_names(secs.get(h, []))}


def signature_names(obj) -> list[str] | None:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return None
    return [p.name for p in sig.parameters.values() if p.name not in ("self", "cls")]


# ----------------------------------------------------------------------------- walking
def public_api(package: str):
    """``(path, obj, owner)`` of each public function, class and public method over
    ``__all__`` (the walk of ``tests/test_docs.py::undocumented``); ``owner`` is the class
    of a method, else None. Each object once, under its first public path."""
    pkg = importlib.import_module(package)
    modules = [package]
    for info in pkgutil.walk_packages(pkg.__path__, prefix=package + "."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            modules.append(info.name)
    seen: set[int] = set()
    for modname in modules:
        mod = importlib.import_module(modname)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)) or id(obj) in seen:
                continue
            seen.add(id(obj))
            yield f"{modname}.{name}", obj, None
            if not inspect.isclass(obj):
                continue
            for attr in sorted(vars(obj)):
                if attr.startswith("_"):
                    continue
                static = inspect.getattr_static(obj, attr)
                if isinstance(static, staticmethod | classmethod) or inspect.isfunction(static):
                    yield f"{modname}.{name}.{attr}", getattr(obj, attr), obj


def own_init(cls) -> bool:
    """Whether ``cls`` (or a base of this package) defines its ``__init__``."""
    owner = next((k for k in cls.__mro__ if "__init__" in vars(k)), object)
    return owner.__module__.split(".")[0] == cls.__module__.split(".")[0]


def attribute_docstrings(cls) -> set[str]:
    """Fields of ``cls`` followed by a string literal (an attribute docstring, which
    autodoc renders as the field's documentation)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return set()
    body = tree.body[0].body
    return {a.target.id for a, b in zip(body, body[1:], strict=False)
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)}


def parameter_problems(package: str) -> list[str]:
    """Every undocumented parameter and every documented name not in the signature."""
    problems = []
    for path, obj, _owner in public_api(package):
        if exempt(path, "parameters"):
            continue
        if inspect.isclass(obj):
            if issubclass(obj, BaseException) and not own_init(obj):
                continue
            if not own_init(obj) and not dataclasses.is_dataclass(obj):
                continue
            names = signature_names(obj)
            if names is None:
                continue
            params = section_names(obj.__doc__, PARAM_SECTIONS)
            init_doc = vars(obj).get("__init__").__doc__ if "__init__" in vars(obj) else None
            params |= section_names(init_doc, PARAM_SECTIONS)
            attrs = section_names(obj.__doc__, ("Attributes",)) | attribute_docstrings(obj)
            for n in names:
                if n not in params | attrs:
                    problems.append(f"{path}: parameter {n!r} undocumented")
            for n in sorted(params - set(names)):
                problems.append(f"{path}: documents {n!r}, not a parameter")
            continue
        names = signature_names(obj)
        if names is None:
            continue
        doc = inspect.getdoc(obj)
        params = section_names(doc, PARAM_SECTIONS)
        for n in names:
            if n not in params:
                problems.append(f"{path}: parameter {n!r} undocumented")
        for n in sorted(params - set(names)):
            problems.append(f"{path}: documents {n!r}, not a parameter")
    return problems


def returns_value(func) -> bool:
    """A non-None return annotation, or a ``return <value>`` in the function's own body."""
    ann = inspect.signature(func).return_annotation
    if ann is not inspect.Signature.empty and ann not in (None, "None"):
        return True
    try:
        src = textwrap.dedent(inspect.getsource(func))
    except (OSError, TypeError):
        return False
    tree = ast.parse(src)
    fn = tree.body[0]

    def walk(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda
                          | ast.ClassDef):
                continue  # a nested function's return is not this one's
            if isinstance(child, ast.Return) and child.value is not None and not (
                    isinstance(child.value, ast.Constant) and child.value.value is None):
                return True
            if isinstance(child, ast.Yield | ast.YieldFrom):
                return True
            if walk(child):
                return True
        return False

    return walk(fn)


def returns_problems(package: str) -> list[str]:
    """Public functions and methods that return a value but have no Returns/Yields."""
    problems = []
    for path, obj, _owner in public_api(package):
        if exempt(path, "returns") or inspect.isclass(obj):
            continue
        func = inspect.unwrap(obj)
        if not (inspect.isfunction(func) or inspect.ismethod(func)):
            continue
        if returns_value(func):
            secs = sections(inspect.getdoc(obj))
            if "Returns" not in secs and "Yields" not in secs:
                problems.append(f"{path}: returns a value, no Returns section")
    return problems


def raises_directly(func) -> bool:
    """A ``raise SomeError(...)`` in the function's own body (not a bare re-raise, not in
    a nested function)."""
    try:
        fn = ast.parse(textwrap.dedent(inspect.getsource(func))).body[0]
    except (OSError, TypeError):
        return False
    nested = ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda | ast.ClassDef
    todo = list(ast.iter_child_nodes(fn))
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Raise) and node.exc is not None:
            return True
        if not isinstance(node, nested):
            todo.extend(ast.iter_child_nodes(node))
    return False


def raises_problems(package: str) -> list[str]:
    """Public functions and methods that raise but have no Raises section."""
    problems = []
    for path, obj, _owner in public_api(package):
        if exempt(path, "raises") or inspect.isclass(obj):
            continue
        func = inspect.unwrap(obj)
        if inspect.isfunction(func) and raises_directly(func) \
                and "Raises" not in sections(inspect.getdoc(obj)):
            problems.append(f"{path}: raises, no Raises section")
    return problems


# ----------------------------------------------------------------------------- tests
def test_every_public_parameter_is_documented_and_every_documented_one_exists():
    problems = parameter_problems("lbnmpc")
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems)


def test_every_public_function_that_returns_a_value_has_a_returns_section():
    problems = returns_problems("lbnmpc")
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems)


def test_every_public_function_that_raises_has_a_raises_section():
    problems = raises_problems("lbnmpc")
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems)


def test_the_exceptions_are_few_each_with_a_reason_and_each_needed():
    assert len(EXCEPTIONS) <= 10
    paths = {p for p, _obj, _owner in public_api("lbnmpc")}
    for key, (check, reason) in EXCEPTIONS.items():
        assert set(check) <= set(_ALL) and reason.strip(), key
        # a stale key (a renamed object) would exempt nothing and hide nothing
        assert key in paths or any(p.startswith(key[:-1]) for p in paths), key


def test_the_parser_reads_grouped_names_and_star_args():
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two.
    *args
        More.
    **kwargs : dict
        Keywords.

    Returns
    -------
    float
        Not a parameter.
    """
    assert section_names(doc, PARAM_SECTIONS) == {"a", "b", "args", "kwargs"}
    assert set(sections(doc)) == {"Parameters", "Returns"}


FAKE = '''"""A fake package."""
from dataclasses import dataclass

__all__ = ["C", "D", "f", "g", "h", "r"]


def f(x, y, *args, **kwargs):
    """Documented but for ``y``.

    Parameters
    ----------
    x : int
        One.
    z : int
        Not a parameter.
    *args, **kwargs
        More.
    """


def g(x):
    """All documented, returns without saying.

    Parameters
    ----------
    x : int
        One.
    """
    return x


def h():
    """Nothing to document: returns None."""
    return None


def r(x):
    """Raises without saying.

    Parameters
    ----------
    x : int
        One.
    """
    if x:
        raise ValueError("x")

    def inner():
        raise TypeError("not r's own")


class C:
    """A class with an undocumented ``__init__`` parameter.

    Parameters
    ----------
    a : int
        One.
    """

    def __init__(self, a, b):
        pass

    def method(self, c):
        """A method with an undocumented parameter."""


@dataclass(frozen=True)
class D:
    """Fields documented as attributes, one missing.

    Attributes
    ----------
    a : int
        One.
    prop : int
        A property (not checked against the fields).
    """

    a: int
    b: int
    c: int = 0
    """Documented by its attribute docstring."""
'''


def test_the_meta_test_catches_an_undocumented_parameter(tmp_path, monkeypatch):
    """The meta-test fails on a fake package: removing the signature loop (or the
    documented-name loop, the Returns or the Raises check) makes this test fail."""
    (tmp_path / "fakedocpkg").mkdir()
    (tmp_path / "fakedocpkg" / "__init__.py").write_text(FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert parameter_problems("fakedocpkg") == [
        "fakedocpkg.C: parameter 'b' undocumented",
        "fakedocpkg.C.method: parameter 'c' undocumented",
        "fakedocpkg.D: parameter 'b' undocumented",
        "fakedocpkg.f: parameter 'y' undocumented",
        "fakedocpkg.f: documents 'z', not a parameter",
    ]
    assert returns_problems("fakedocpkg") == ["fakedocpkg.g: returns a value, no Returns section"]
    assert raises_problems("fakedocpkg") == ["fakedocpkg.r: raises, no Raises section"]
