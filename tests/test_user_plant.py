"""User plants in specs: ``[plant] factory = "module:function"`` with keyword options.

The plant is defined in a temporary module (on ``sys.path`` or only in the spec's
folder); every error is one SpecError line naming the key path.
"""

import sys
import textwrap
from pathlib import Path

import pytest

from lbnmpc import Plant
from lbnmpc.cli import main
from lbnmpc.design import Design
from lbnmpc.spec import SpecError, load_spec, parse_spec, plant_from_spec

MODULE = textwrap.dedent('''
    from lbnmpc.plants.pendulum import pendulum

    def make_pendulum(Ts=0.05, *, rate_limit=3.0, damping_guess=0.35):
        # a user's plant: the built-in pendulum with their own names for the options
        return pendulum(Ts=Ts, theta_nominal=damping_guess, angle_limit=0.6,
                        rate_limit=rate_limit, theta_box=(0.3, 0.4), theta_true=0.38)

    def needs_mass(mass):
        return make_pendulum()

    def not_a_plant(Ts=0.05):
        return {"Ts": Ts}

    def raises(Ts=0.05):
        raise ValueError("Ts must be below 0.1 for this model")

    NOT_CALLABLE = 3
''')

SPEC = textwrap.dedent('''
    [plant]
    factory = "{module}:{function}"
    options = {options}

    [design]
    N = 8
    Q = 1.0
    R = 0.1
    W_samples = 300
    verify_samples = 300
''')


@pytest.fixture
def module(tmp_path, monkeypatch):
    """A fresh module ``user_plants_<id>`` in ``tmp_path`` (not on sys.path)."""
    name = f"user_plants_{abs(hash(str(tmp_path)))}"
    (tmp_path / f"{name}.py").write_text(MODULE)
    monkeypatch.delitem(sys.modules, name, raising=False)
    yield name
    sys.modules.pop(name, None)


def _spec(tmp_path: Path, module: str, function: str = "make_pendulum",
          options: str = "{ Ts = 0.05, rate_limit = 2.0 }") -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(SPEC.format(module=module, function=function, options=options))
    return path


def test_factory_spec_builds_the_plant_with_the_options(tmp_path, module, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = parse_spec({"plant": {"factory": f"{module}:make_pendulum",
                                 "options": {"Ts": 0.02, "rate_limit": 2.0}},
                       "design": {"N": 5}})
    plant = plant_from_spec(spec)
    assert isinstance(plant, Plant)
    assert plant.Ts == 0.02
    assert plant.X.ub.tolist() == [0.6, 2.0]
    assert spec["plant"] == {"factory": f"{module}:make_pendulum",
                             "options": {"Ts": 0.02, "rate_limit": 2.0}}


def test_the_spec_folder_is_searched_when_the_module_is_not_on_sys_path(tmp_path, module):
    assert str(tmp_path) not in sys.path
    spec = load_spec(_spec(tmp_path, module))
    assert plant_from_spec(spec).X.ub.tolist() == [0.6, 2.0]
    assert str(tmp_path) not in sys.path  # searched, not added for good


@pytest.mark.parametrize(("data", "needles"), [
    ({"factory": "no colon"}, ["plant.factory", "package.module:function"]),
    ({"factory": 3}, ["plant.factory", "expected str"]),
    ({"factory": "no_such_module_xyz:make"}, ["plant.factory", "no module named",
                                              "no_such_module_xyz"]),
    ({"factory": "{m}:missing"}, ["plant.factory", "no attribute 'missing'",
                                  "make_pendulum"]),
    ({"factory": "{m}:NOT_CALLABLE"}, ["plant.factory", "int, not a function"]),
    ({"factory": "{m}:make_pendulum", "options": {"Tss": 0.1}},
     ["plant.options.Tss", "unknown option", "Ts, rate_limit, damping_guess"]),
    ({"factory": "{m}:make_pendulum", "options": 3}, ["plant.options", "table"]),
    ({"factory": "{m}:make_pendulum", "options": {"Ts": float("inf")}},
     ["plant.options.Ts", "finite"]),
    ({"factory": "{m}:needs_mass"}, ["plant.options", "needs mass"]),
    ({"factory": "{m}:make_pendulum", "name": "pendulum"}, ["plant.name", "not both"]),
    ({"factory": "{m}:make_pendulum", "Ts": 0.1}, ["plant.Ts", "unknown key"]),
])
def test_bad_factory_specs_are_one_spec_error_naming_the_key(tmp_path, module, data,
                                                              needles):
    data = {k: (v.format(m=module) if isinstance(v, str) else v) for k, v in data.items()}
    with pytest.raises(SpecError) as exc:
        parse_spec({"plant": data, "design": {"N": 5}}, search_dir=tmp_path)
    for needle in needles:
        assert needle in str(exc.value)


@pytest.mark.parametrize(("function", "needles"), [
    ("not_a_plant", ["plant.factory", "returned a dict, not a lbnmpc.Plant"]),
    ("raises", ["plant.options", "raised ValueError", "Ts must be below 0.1"]),
])
def test_a_factory_that_fails_when_called_is_a_spec_error(tmp_path, module, function,
                                                          needles):
    spec = load_spec(_spec(tmp_path, module, function, "{}"))
    with pytest.raises(SpecError) as exc:
        plant_from_spec(spec)
    for needle in needles:
        assert needle in str(exc.value)


def test_region_of_a_user_plant_is_checked_against_its_dimensions(tmp_path, module):
    path = _spec(tmp_path, module)
    path.write_text(path.read_text() + "W_region_x = { lower = [-1.0], upper = [1.0] }\n")
    with pytest.raises(SpecError, match=r"design.W_region_x.lower: needs 2 entries"):
        plant_from_spec(load_spec(path))


def test_cli_designs_a_user_plant_and_the_design_loads_without_the_module(
        tmp_path, module, capsys):
    out = tmp_path / "d.lbn"
    assert main(["design", str(_spec(tmp_path, module)), "-o", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "# Design: pendulum" in printed
    assert "<- binding" in printed and "q_dot ≤ 2 [rad/s]" in printed
    sys.modules.pop(module)
    (tmp_path / f"{module}.py").unlink()  # the design file carries the plant itself
    d = Design.load(out)
    assert d.plant.X.ub.tolist() == [0.6, 2.0]
    assert d.spec["plant"]["factory"] == f"{module}:make_pendulum"


def test_cli_reports_a_bad_factory_in_one_line(tmp_path, module, capsys):
    path = _spec(tmp_path, module, "missing")
    assert main(["design", str(path), "-o", str(tmp_path / "d.lbn")]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "plant.factory" in lines[0] and "no attribute 'missing'" in lines[0]
