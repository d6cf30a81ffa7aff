"""The notebooks as a reader gets them: stored clean, figures shown, no fixed paths.

Each notebook is executed once, here (it used to run a second time under nbmake: ~100 s
of the suite for nothing new). A cell that raises fails the execution test. Besides:

* each notebook is stored without outputs or execution counts;
* no notebook selects a non-interactive backend (``matplotlib.use``, ``switch_backend``,
  ``%matplotlib agg``...), and each selects the inline one — CI sets ``MPLBACKEND=Agg``,
  under which a kernel would otherwise show no figure at all;
* no code cell contains a fixed absolute path, and a notebook that writes a file creates
  a temporary folder for it (``tempfile``);
* executed (with nbclient, ``MPLBACKEND=Agg`` as in CI, from an empty working folder)
  each notebook shows at least one PNG figure, writes nothing into the working folder and
  runs in under a minute.
"""

import os
import re
import time
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = {"01_offline_design", "02_estimator", "03_closed_loop", "04_your_plant",
            "05_invariance"}
#: Seconds a notebook may take (the target: under a minute on 2 cores).
TIME_LIMIT = 60.0

NON_INTERACTIVE = re.compile(
    r"matplotlib\s*\.\s*use\s*\(|\.switch_backend\s*\(|%matplotlib\s+(?!inline\b|widget\b)\S+"
    r"|MPLBACKEND")
#: A string literal that starts like an absolute path: "/...", "~/...", "C:\..." or "C:/...".
ABSOLUTE_PATH = re.compile(r"""(?<![\w.])[rbfu]{0,2}(['"])(?:/(?!/)|~[/\\]|[A-Za-z]:[\\/])""")
WRITES = re.compile(r"\.save\(|savefig\(|write_text\(|write_bytes\(|open\([^)]*['\"][wa]")


def _code(nb) -> list[str]:
    return [c.source for c in nb.cells if c.cell_type == "code"]


@pytest.fixture(scope="module", params=NOTEBOOKS, ids=lambda p: p.stem)
def notebook(request):
    return request.param, nbformat.read(request.param, as_version=4)


def test_all_notebooks_present():
    assert EXPECTED <= {p.stem for p in NOTEBOOKS}


def test_stored_without_outputs(notebook):
    path, nb = notebook
    for i, c in enumerate(nb.cells):
        if c.cell_type == "code":
            assert c.outputs == [], f"{path.name}: cell {i} is stored with outputs"
            assert c.execution_count is None, f"{path.name}: cell {i} has an execution count"


def test_inline_backend_only(notebook):
    path, nb = notebook
    src = "\n".join(_code(nb))
    found = NON_INTERACTIVE.search(src)
    assert not found, f"{path.name} selects a backend: {found and found.group(0)}"
    assert re.search(r"^%matplotlib inline$", src, re.M), \
        f"{path.name} must select the inline backend (figures under MPLBACKEND=Agg)"


def test_no_fixed_absolute_paths(notebook):
    path, nb = notebook
    for i, src in enumerate(_code(nb)):
        for line in src.splitlines():
            assert not ABSOLUTE_PATH.search(line), \
                f"{path.name}: cell {i} has a fixed absolute path: {line.strip()}"
    src = "\n".join(_code(nb))
    if WRITES.search(src):
        assert re.search(r"\btempfile\b", src), \
            f"{path.name} writes files but creates no temporary folder (tempfile)"


def test_path_patterns():
    # the patterns themselves: what they must and must not catch
    assert ABSOLUTE_PATH.search('d.save("/tmp/x.lbn")')
    assert ABSOLUTE_PATH.search("Path('~/x')") and ABSOLUTE_PATH.search(r'"C:\\x"')
    assert not ABSOLUTE_PATH.search('Path(tmp) / "x.lbn"')
    assert not ABSOLUTE_PATH.search('ax.set_ylabel("V_f / α")')
    assert NON_INTERACTIVE.search("matplotlib.use('Agg')")
    assert NON_INTERACTIVE.search("%matplotlib agg")
    assert NON_INTERACTIVE.search("plt.switch_backend('pdf')")
    assert not NON_INTERACTIVE.search("%matplotlib inline")


@pytest.mark.slow
def test_executed_notebook_shows_figures(notebook, tmp_path, monkeypatch):
    path, nb = notebook
    monkeypatch.setenv("MPLBACKEND", "Agg")  # as in CI
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    t0 = time.perf_counter()
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(cwd)}}).execute()
    seconds = time.perf_counter() - t0
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    pngs = sum("image/png" in o.get("data", {}) for o in outputs)
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors
    assert pngs >= 1, f"{path.name} shows no figure"
    assert os.listdir(cwd) == [], f"{path.name} wrote into its working folder: {os.listdir(cwd)}"
    assert seconds < TIME_LIMIT, f"{path.name} took {seconds:.0f} s"
