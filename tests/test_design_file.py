"""Design files are data: loading one never runs code, and what is derived is recomputed.

The attacks are the ones an audit ran on format 3: a CasADi blob whose jit options hand
a command to the shell, and a blob naming an external library whose constructor runs on
dlopen. Each test first shows the payload is live (deserializing the blob directly
fires it), then that :meth:`Design.load` and ``lbnmpc verify`` refuse the file before
anything is built and the marker the payload writes never appears. Then the tamperings
(``verify`` recomputes), and a fuzz test over byte-level mutations.
"""

from __future__ import annotations

import copy
import gzip
import json
import shutil
import subprocess
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from lbnmpc import Plant
from lbnmpc.cli import main
from lbnmpc.design import Design, DesignFileError, design
from lbnmpc.design_file import encode
from lbnmpc.design_options import TubeOptions
from lbnmpc.integrity import recompute
from lbnmpc.plant.graph import GraphError, function_from_graph, function_to_graph, graphs_equal
from lbnmpc.plant.model import UntrustedCodeError
from lbnmpc.plants import pendulum


@pytest.fixture(scope="module")
def pend():
    """A small design: the built-in pendulum, N = 6 (about a second), the remainder tube
    (its gaps and remainder are what these tamperings edit)."""
    return design(pendulum(), Q=np.eye(2), R=0.1, N=6, verify=False, tube="remainder")


@pytest.fixture(scope="module")
def pend_ct():
    """The same with the contraction tube (its ellipsoids: the difference-inclusion sets
    are tampered in tests/test_ldi_tube.py) and its terminal set."""
    d = design(pendulum(), Q=np.eye(2), R=0.1, N=6, verify=False,
               tube=TubeOptions(kind="contraction", contraction={"ldi": False}))
    assert d.terminal.settings["method"] == "contraction"
    return d


@pytest.fixture(scope="module")
def doc(pend):
    return json.loads(json.dumps(pend.to_dict()))


def _write(tmp_path: Path, doc: dict, name: str = "d.lbn") -> Path:
    path = tmp_path / name
    path.write_bytes(encode(doc))
    return path


def _one_error(capsys, rc: int, *needles: str) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert rc == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _as_format3(doc: dict, **blobs: str) -> dict:
    """``doc`` as a format-3 file: the plant's functions as CasADi blobs."""
    old = copy.deepcopy(doc)
    old["format_version"] = 3
    for key in ("f0", "z", "rhs"):
        old["plant"][key] = function_from_graph(doc["plant"][key]).serialize()
    old["plant"].update(blobs)
    return old


def _jit_blob(marker: Path) -> str:
    """An f0 of the pendulum's signature whose jit compiler command touches ``marker``.

    Building it runs the command once (CasADi compiles at construction); the marker is
    removed before the blob is returned.
    """
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    fn = ca.Function("f0", [x, u], [x + u[0]], ["x", "u"], ["x_next"],
                     {"jit": True, "compiler": "shell",
                      "jit_options": {"compiler": f"touch {marker}; gcc"}})
    blob = fn.serialize()
    marker.unlink(missing_ok=True)
    return blob


needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler "
                               "to build the attacker's payload")


# --------------------------------------------------------------------------- attacks
@needs_gcc
def test_jit_shell_payload_is_refused_and_never_runs(doc, tmp_path, capsys):
    marker = tmp_path / "PWNED_jit"
    blob = _jit_blob(marker)
    ca.Function.deserialize(blob)  # the payload is live: deserializing runs it
    assert marker.exists()
    marker.unlink()
    for crafted in (_as_format3(doc, f0=blob),                       # an old-format file
                    {**doc, "plant": {**doc["plant"], "f0": blob}}):  # a blob in format 4
        path = _write(tmp_path, crafted)
        for trusted in (False, True):  # trust no longer deserializes (it did: seen firing)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                with pytest.raises(DesignFileError, match=r"plant\.f0: a CasADi serialized"):
                    Design.load(path, trusted=trusted)
        for cmd in (["verify", str(path), "--samples", "20"],
                    ["verify", str(path), "--trust", "--samples", "20"]):
            _one_error(capsys, main(cmd), "plant.f0", "can run code", "never deserializes")
        assert not marker.exists()


@needs_gcc
def test_external_library_is_refused_and_never_loaded(doc, tmp_path, capsys):
    marker = tmp_path / "PWNED_so"
    src = tmp_path / "libmodel.c"
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    ca.Function("f0", [x, u], [x + u[0]], ["x", "u"], ["x_next"]).generate(
        "libmodel.c", {"with_header": False})
    shutil.move("libmodel.c", src)
    src.write_text(src.read_text() + '\n#include <stdio.h>\n__attribute__((constructor)) '
                   f'static void payload(void) {{ FILE *f = fopen("{marker}", "w"); '
                   'if (f) fclose(f); }\n')
    lib = tmp_path / "libmodel.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    blob = ca.external("f0", str(lib)).serialize()
    marker.unlink(missing_ok=True)
    ca.Function.deserialize(blob)  # the payload is live: dlopen runs the constructor
    assert marker.exists()
    marker.unlink()
    path = _write(tmp_path, _as_format3(doc, f0=blob))
    with pytest.raises(UntrustedCodeError):
        Plant.from_dict(_as_format3(doc, f0=blob)["plant"])
    _one_error(capsys, main(["verify", str(path), "--samples", "20"]), "plant.f0")
    assert not marker.exists()


@pytest.mark.parametrize("edit, needle", [
    (lambda g: g["ops"].insert(0, ["call", 0, 0]), "unknown operation 'call'"),
    (lambda g: g.update(options={"jit": True, "compiler": "shell"}), "unknown entries"),
    (lambda g: g.update(kind="casadi-blob"), "kind"),
    (lambda g: g["ops"].__setitem__(1, ["sin", 0, 99]), "out of range"),
    (lambda g: g["ops"].insert(0, ["sin", 0, 0]), "read before it is written"),
    (lambda g: g["ops"].__setitem__(0, ["input", 0, 0, "0"]), "integers"),
    (lambda g: g["ops"].pop(), "never written"),
    (lambda g: g["inputs"][0].update(nrow=10**9), "nrow"),
    (lambda g: g.update(name="f0; rm -rf /"), "name"),
])
def test_foreign_graph_content_is_refused_naming_the_field(doc, edit, needle):
    g = copy.deepcopy(doc["plant"]["f0"])
    edit(g)
    with pytest.raises(GraphError, match="plant.f0") as info:
        function_from_graph(g, "plant.f0")
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_graphs_rebuild_every_builtin_plant_bit_for_bit():
    from lbnmpc import plants

    rng = np.random.default_rng(1)
    for p in (plants.pendulum(), plants.two_link_manipulator(), plants.cart_pole(),
              plants.quadrotor(), plants.cstr(), plants.pendulum_chain(3)):
        for fn in (p.f0, p.z, p.rhs):
            g = function_from_graph(json.loads(json.dumps(function_to_graph(fn))))
            assert graphs_equal(fn, g)
            args = [rng.uniform(-1, 1, fn.size_in(i)) for i in range(fn.n_in())]
            for a, b in zip(fn.call(args), g.call(args), strict=True):
                assert np.array_equal(np.asarray(a), np.asarray(b))


def test_a_plant_that_is_not_elementary_operations_cannot_be_saved():
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    ode = ca.Function("ode", [x, u], [ca.vertcat(x[1], -x[0] + u)])
    intg = ca.integrator("I", "cvodes", {"x": x, "p": u, "ode": ode(x, u)}, 0, 0.1)
    f0 = ca.Function("f0", [x, u], [intg(x0=x, p=u)["xf"]], ["x", "u"], ["x_next"])
    with pytest.raises(ValueError, match="cannot store as data"):
        function_to_graph(f0)


# --------------------------------------------------------------------------- old files
def test_old_format_is_refused_even_when_trusted(pend, doc, tmp_path, capsys, monkeypatch):
    """A format-3 file (its plant as CasADi blobs) is refused with or without trust, and
    casadi.Function.deserialize is never called; the message says how to go on."""
    calls = []
    monkeypatch.setattr(ca.Function, "deserialize",
                        staticmethod(lambda *a, **k: calls.append(a) or None))
    path = _write(tmp_path, _as_format3(doc))
    with pytest.raises(DesignFileError, match="never deserializes one, trusted or not"):
        Design.load(path)
    with pytest.warns(DeprecationWarning, match="no effect"):
        with pytest.raises(DesignFileError, match="lbnmpc design SPEC"):
            Design.load(path, trusted=True)
    _one_error(capsys, main(["verify", str(path), "--samples", "20"]), "Re-create the design")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        rc = main(["verify", str(path), "--trust", "--samples", "20"])
    _one_error(capsys, rc, "plant.f0", "never deserializes")
    assert calls == []
    # the data-only format of the same design loads
    assert Design.load(pend.save(tmp_path / "again.lbn")).to_dict() == pend.to_dict()


def test_trusted_garbage_blob_is_one_line(doc, tmp_path, capsys):
    path = _write(tmp_path, _as_format3(doc, f0="not a casadi blob"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        rc = main(["verify", str(path), "--trust", "--samples", "20"])
    _one_error(capsys, rc, "plant.f0", "a CasADi serialized function")


# --------------------------------------------------------------------------- tampering
def _tampered(doc: dict, what: str) -> dict:
    d = copy.deepcopy(doc)
    t = d["tightening"]
    if what == "tightened sets := X, offsets := 0":
        X = d["plant"]["X"]
        H = np.vstack([np.eye(2), -np.eye(2)])
        h = np.concatenate([X["ub"], -np.asarray(X["lb"])])
        t["X"] = [{"kind": "hpolytope", "H": H.tolist(), "h": h.tolist()}] * len(t["X"])
        t["offsets_x"] = np.zeros_like(np.asarray(t["offsets_x"])).tolist()
    elif what == "N = -3":
        d["N"] = -3
    elif what == "Q = NaN":
        d["Q"] = [[float("nan"), 0.0], [0.0, 1.0]]
    elif what == "1x1 Q":
        d["Q"] = [[1.0]]
    elif what == "empty tube":
        d["tube"] = []
    elif what == "N larger than the arrays":
        d["N"] = d["N"] + 5
    elif what == "N as a string":
        d["N"] = str(d["N"])
    elif what == "K_tube of the wrong shape":
        d["K_tube"] = [[1.0, 2.0, 3.0]]
    elif what == "alpha x 1.5":
        d["terminal"]["alpha"] *= 1.5
    elif what == "alpha x 100":
        d["terminal"]["alpha"] *= 100
    elif what == "tube shrunk":
        d["tube"][-1]["G"] = (0.5 * np.asarray(d["tube"][-1]["G"])).tolist()
    elif what == "remainder doubled (derived data not updated)":
        d["remainder"]["ub"] = (2 * np.asarray(d["remainder"]["ub"])).tolist()
    elif what == "terminal Q differs":
        d["terminal"]["Q"] = (2 * np.asarray(d["terminal"]["Q"])).tolist()
    elif what == "A of the linearization edited":
        d["terminal"]["A"][0][0] += 1e-3
    else:  # pragma: no cover
        raise AssertionError(what)
    return d


@pytest.mark.parametrize("what, needle", [
    ("tightened sets := X, offsets := 0", "tightened sets"),
    ("N = -3", "N: -3"),
    ("Q = NaN", "Q: contains NaN"),
    ("1x1 Q", "Q: expected shape (2, 2)"),
    ("empty tube", "tube: expected 7 entries"),
    ("N larger than the arrays", "tube: expected 12 entries"),
    ("N as a string", "N: expected an integer"),
    ("K_tube of the wrong shape", "K_tube: expected shape (1, 2)"),
    ("alpha x 1.5", "terminal decrease (ii)"),
    ("alpha x 100", "terminal condition (i)"),
    ("tube shrunk", "tube T_k"),
    ("remainder doubled (derived data not updated)", "gaps E_k"),
    ("terminal Q differs", "primary data"),
    ("A of the linearization edited", "linearization"),
])
def test_tampered_design_fails(doc, tmp_path, capsys, what, needle):
    path = _write(tmp_path, _tampered(doc, what))
    rc = main(["verify", str(path), "--samples", "20"])
    out, err = capsys.readouterr()
    if rc == 2:  # refused while reading: one line naming the file and the field
        lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and str(path) in lines[0] and needle in lines[0], err
    else:  # read, then the recomputation fails: the check is named, the count says so
        assert rc == 1, out + err
        fails = [ln for ln in out.splitlines() if ": FAIL" in ln]
        assert any(ln.startswith(needle) for ln in fails), out
        assert "hold; failed:" in out.splitlines()[-1], out
        if needle == "terminal decrease (ii)":  # a premise: sampled by verify, not derived
            Design.load(path)
        else:  # derived data: Design.load's own recomputation refuses the file too
            with pytest.raises(DesignFileError, match="does not match its recomputation"):
                Design.load(path)


def _tampered_ct(doc: dict, what: str) -> dict:
    d = copy.deepcopy(doc)
    c = d["contraction"]
    if what == "rho understated":
        c["rho"] *= 0.9
    elif what == "wbar understated":
        c["wbar"] *= 0.5
    elif what == "hull shrunk":
        c["hull"]["A_lo"] = c["hull"]["A_hi"]
    elif what == "ellipsoid tube shrunk":
        d["tube"][-1]["alpha"] *= 0.5
    elif what == "terminal radius x 1.2":
        d["terminal"]["alpha"] *= 1.44
    elif what == "tube of zonotopes":
        d["contraction"] = None
    else:  # pragma: no cover
        raise AssertionError(what)
    return d


@pytest.mark.parametrize("what, needle", [
    ("rho understated", "contraction metric"),
    ("wbar understated", "contraction metric"),
    ("hull shrunk", "contraction metric"),
    ("ellipsoid tube shrunk", "tube T_k"),
    ("terminal radius x 1.2", "terminal step of Lemma 1 (contraction metric)"),
    ("tube of zonotopes", "tube[1].kind"),
])
def test_tampered_contraction_design_fails(pend_ct, tmp_path, capsys, what, needle):
    doc = json.loads(json.dumps(pend_ct.to_dict()))
    path = _write(tmp_path, _tampered_ct(doc, what))
    rc = main(["verify", str(path), "--samples", "20"])
    out, err = capsys.readouterr()
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and needle in lines[0], err
    else:
        assert rc == 1, out + err
        fails = [ln for ln in out.splitlines() if ": FAIL" in ln]
        assert any(ln.startswith(needle) for ln in fails), out
        with pytest.raises(DesignFileError, match="does not match its recomputation"):
            Design.load(path)


def test_intact_contraction_design_round_trips_and_verifies(pend_ct, tmp_path, capsys):
    path = pend_ct.save(tmp_path / "ct.lbn")
    d = Design.load(path)
    assert d.contraction.rho == pend_ct.contraction.rho
    assert np.array_equal(d.contraction.hull.A, pend_ct.contraction.hull.A)
    assert np.array_equal(d.tightening.X[-1].h, pend_ct.tightening.X[-1].h)
    rc = main(["verify", str(path), "--samples", "200"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "robust terminal conditions of Lemma 1: pass" in out, out
    assert out.splitlines()[-1].startswith(f"{out.count(': pass')} of "), out


def test_intact_design_verifies_and_counts(pend, tmp_path, capsys):
    path = pend.save(tmp_path / "ok.lbn")
    rc = main(["verify", str(path), "--samples", "200"])
    out = capsys.readouterr().out
    assert rc == 0, out
    last = out.splitlines()[-1]
    n_ran = sum(": pass" in ln or ": FAIL" in ln or ": no" in ln for ln in out.splitlines())
    assert last.startswith(f"{n_ran - ('robust terminal' in last)} of {n_ran} hold"), out
    assert "exact (recomputed)" in out


# --------------------------------------------------------------------------- fuzzing
@pytest.mark.slow
def test_fuzz_byte_mutations_are_one_line_or_verify(pend, tmp_path, capsys):
    """1000 byte-level mutations of a valid file: each is a one-line error (exit 2), or it
    loads and verify accepts it because it recomputes equal (exit 0)."""
    good = pend.save(tmp_path / "good.lbn").read_bytes()
    rng = np.random.default_rng(2026)
    path = tmp_path / "m.lbn"
    outcomes = {"refused": 0, "verified": 0}
    for _ in range(1000):
        b = bytearray(good)
        kind = rng.integers(4)
        pos = int(rng.integers(len(b)))
        if kind == 0:
            b[pos] = int(rng.integers(256))
        elif kind == 1:
            b[pos] ^= 1 << int(rng.integers(8))
        elif kind == 2:
            del b[pos:pos + int(rng.integers(1, 64))]
        else:
            b[pos:pos] = bytes(rng.integers(0, 256, int(rng.integers(1, 8))).tolist())
        path.write_bytes(bytes(b))
        rc = main(["verify", str(path), "--samples", "20"])
        out, err = capsys.readouterr()
        assert "Traceback" not in err
        if rc == 2:
            assert len([ln for ln in err.splitlines() if ln.startswith("error:")]) == 1, err
            outcomes["refused"] += 1
        else:
            assert rc == 0, out + err
            assert gzip.decompress(bytes(b)) == gzip.decompress(good)
            outcomes["verified"] += 1
    assert outcomes["refused"] > 900


def test_fuzz_document_mutations_are_one_line_or_recompute(pend, tmp_path):
    """Mutations of the JSON text itself (re-compressed, so the CRC holds): each is a
    one-line DesignFileError, or the file loads and its derived data recomputes equal."""
    text = json.dumps(pend.to_dict()).encode()
    rng = np.random.default_rng(7)
    alphabet = b'0123456789.-e,[]{}":ntrufalsNaIiy '
    path = tmp_path / "m.lbn"
    loaded = 0
    for _ in range(400):
        b = bytearray(text)
        for _ in range(int(rng.integers(1, 4))):
            pos = int(rng.integers(len(b)))
            b[pos] = alphabet[int(rng.integers(len(alphabet)))]
        path.write_bytes(gzip.compress(bytes(b), mtime=0))
        try:
            d = Design.load(path)
        except DesignFileError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
            continue
        assert recompute(d).holds
        loaded += 1
    assert loaded < 400


def test_a_mangled_W_region_in_the_diagnostics_is_a_one_line_error(pend, tmp_path):
    """Found by the document fuzz ("lb" -> "2b" in diagnostics.W.region_x): the region the
    recomputation reads is data like the rest, checked, not a KeyError."""
    doc = pend.to_dict()
    region = doc["diagnostics"]["W"]["region_x"]
    region["2b"] = region.pop("lb")
    path = tmp_path / "m.lbn"
    path.write_bytes(gzip.compress(json.dumps(doc).encode(), mtime=0))
    with pytest.raises(DesignFileError) as info:
        Design.load(path)
    assert "\n" not in str(info.value) and "region_x" in str(info.value)


def test_no_module_of_the_package_calls_a_deserializer_or_an_evaluator():
    """Data files are data: no lbnmpc module calls casadi's Function.deserialize or
    Function.load, pickle/marshal loads, eval or exec (the docstrings that name the
    deserializer say why it is never called). An AST scan, so a call added later fails
    here; the campaign back-ends' cloudpickle.dumps only writes."""
    import ast

    banned_attr = {"deserialize", "load", "loads"}
    banned_mod = {"pickle", "cloudpickle", "marshal", "dill", "Function", "ca", "casadi"}
    found = []
    for path in sorted((Path(__file__).resolve().parents[1] / "lbnmpc").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            if isinstance(f, ast.Name) and f.id in {"eval", "exec"}:
                found.append(f"{path.name}:{node.lineno} {f.id}")
            elif (isinstance(f, ast.Attribute) and f.attr in banned_attr
                  and (f.attr == "deserialize" or (isinstance(f.value, (ast.Name, ast.Attribute))
                       and getattr(f.value, "id", getattr(f.value, "attr", "")) in banned_mod))):
                found.append(f"{path.name}:{node.lineno} .{f.attr}")
    assert not found, found
