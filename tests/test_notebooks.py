"""Notebooks (issue 6): every notebook in notebooks/ runs top to bottom from a fresh kernel with
JAXSLIDER_QUICK=1, draws its plots, writes its files into a scratch folder (not the repository),
and is committed with its outputs stripped.

The default suite executes notebooks/autotune.ipynb; the robustness and identify notebooks are
executed under `-m slow` (about 70 s each under the suite's load, whose parts test_robustness.py,
test_study.py, test_identify.py and test_stage.py test on their own). In the default suite every
notebook's imports resolve and its calls of jaxslider / tuning functions name only keywords those
functions take (`test_imports_and_keywords_match_the_api`): the API drifting under a notebook fails there.

The kernels inherit the run's persistent JAX compilation cache (tests/conftest.py). The robustness
notebook takes the gains file the autotune notebook wrote (JAXSLIDER_GAINS, the notebook's option for a
gains file of your own) when that ran first in this process: the same quick tuning, not repeated.
"""
from __future__ import annotations

import ast
import importlib
import inspect
import os
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("*.ipynb"))

# cells (by metadata tag) that must show a PNG, and files the notebook must write in its scratch folder
PLOTS = {
    "autotune.ipynb": ("figure5", "loss-history", "before-after"),
    "identify.ipynb": ("compare-overlay", "evaluation"),
    "robustness.ipynb": ("robustness-cdf", "robustness-envelope", "robustness-sensitivity", "study-figure"),
}
WRITES = {
    "autotune.ipynb": ("realistic-tuned.gains.json", "c/jaxslider_ctrl.h", "c/jaxslider_ctrl.c"),
    "identify.ipynb": ("run.npz", "fitted.json", "fitted-spec.json", "tuned-fitted.json", "eval-fitted.json"),
    "robustness.ipynb": ("realistic-tuned.gains.json", "robustness-report.json", "study.json", "study-gains/pid.json"),
}
CELL_TIMEOUT = 600  # [s]


def test_every_notebook_is_covered():
    assert sorted(PLOTS) == [p.name for p in NOTEBOOKS]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name}: cell {i} has outputs (strip them before committing)"
            assert cell.execution_count is None, f"{path.name}: cell {i} has an execution count"
    tags = {t for c in nb.cells for t in c.metadata.get("tags", [])}
    missing = set(PLOTS[path.name]) - tags
    assert not missing, f"{path.name}: no cell tagged {sorted(missing)}"


def _api_names(tree) -> dict:
    """{local name: object} of the notebook's imports from this project (jaxslider, tuning)."""
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("jaxslider", "tuning"):
            mod = importlib.import_module(node.module)
            for a in node.names:
                if not hasattr(mod, a.name):  # a submodule (from jaxslider import cli)
                    importlib.import_module(f"{node.module}.{a.name}")
                assert hasattr(mod, a.name), f"{node.module} has no {a.name}"
                names[a.asname or a.name] = getattr(mod, a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in ("jaxslider", "tuning"):
                    names[a.asname or a.name] = importlib.import_module(a.name)
    return names


def _callee(func, names):
    if isinstance(func, ast.Name):
        return names.get(func.id)
    if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and inspect.ismodule(names.get(func.value.id)):
        target = getattr(names[func.value.id], func.attr, None)
        assert target is not None, f"{func.value.id} has no {func.attr}"
        return target
    return None


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_imports_and_keywords_match_the_api(path):
    """Without running it: every import of the notebook resolves and every keyword it passes to a
    function of this project is one the function takes (for those with keyword options, one they accept)."""
    import argparse

    from jaxslider.commands.robustness import register, robustness
    from jaxslider.identify import IdentifyConfig, run_identify
    from jaxslider.robustness import robustness_study
    from jaxslider.study import study
    from tuning.job import DEFAULTS, tune
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    # the options of the functions that take keyword options (**options), as each checks them
    options = {tune: set(DEFAULTS), study: set(DEFAULTS), run_identify: set(IdentifyConfig._fields),
               robustness_study: set(vars(parser.parse_args(["robustness", "--out", "x.json"])))
               | set(inspect.signature(robustness).parameters)}  # robustness_study(**o) is robustness(**o)
    nb = nbformat.read(path, as_version=4)
    tree = ast.parse("\n\n".join(c.source for c in nb.cells if c.cell_type == "code"), filename=path.name)
    names = _api_names(tree)
    checked = 0
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call) or (fn := _callee(node.func, names)) is None or not callable(fn):
            continue
        try:
            params = inspect.signature(fn).parameters
        except (TypeError, ValueError):  # a builtin or a class without a signature
            continue
        takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
        allowed = set(params) | options.get(fn, set())
        for kw in node.keywords:
            if kw.arg is not None and (fn in options or not takes_any):
                assert kw.arg in allowed, f"{path.name}, line {node.lineno}: {fn.__name__}() takes no keyword '{kw.arg}'"
                checked += 1
    assert checked >= 5, f"{path.name}: only {checked} keywords checked"


def _pngs(cell) -> int:
    return sum(1 for o in cell.get("outputs", []) if o.get("output_type") in ("display_data", "execute_result")
               and "image/png" in o.get("data", {}))


# identify.ipynb shares no compilation with the others: it runs from its own file
# (tests/test_notebook_identify.py), which the parallel suite can give to another worker
SHARED = [p for p in NOTEBOOKS if p.name != "identify.ipynb"]


TUNED = {}  # the autotune notebook's gains file, once it has run in this process


def _executed(path):
    """The parameter of the executing test: the autotune notebook in the default suite, the others slow."""
    return pytest.param(path, id=path.name, marks=() if path.name == "autotune.ipynb" else pytest.mark.slow)


@pytest.mark.parametrize("path", [_executed(p) for p in SHARED])
def test_runs_top_to_bottom_in_quick_mode(path, tmp_path):
    extra = {"JAXSLIDER_GAINS": TUNED["gains"]} if path.name == "robustness.ipynb" and "gains" in TUNED else {}
    run_quick(path, tmp_path, extra)
    if path.name == "autotune.ipynb":
        TUNED["gains"] = str(tmp_path / "work" / "realistic-tuned.gains.json")


def run_quick(path, tmp_path, extra_env=None):
    """Execute the notebook with JAXSLIDER_QUICK=1 (and extra_env) in a scratch folder; check its plots
    and files."""
    nb = nbformat.read(path, as_version=4)
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ)
    env.pop("MPLBACKEND", None)  # the kernel's inline backend must draw the figures
    env.update(JAXSLIDER_QUICK="1", JAXSLIDER_WORKDIR=str(work), **(extra_env or {}),
               PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p]))
    before = sorted(p.name for p in NB_DIR.iterdir())
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT, allow_errors=False,
                                     resources={"metadata": {"path": str(work)}})
    t0 = time.perf_counter()
    client.execute(env=env)  # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - t0
    print(f"{path.name}: {elapsed:.1f} s with JAXSLIDER_QUICK=1")

    errors = [i for i, c in enumerate(nb.cells) if any(o.get("output_type") == "error" for o in c.get("outputs", []))]
    assert not errors, f"{path.name}: error output in cells {errors}"
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "stream")
    assert "quick budget" in text, f"{path.name} did not report the quick budget"
    for tag in PLOTS[path.name]:
        cells = [c for c in nb.cells if tag in c.metadata.get("tags", [])]
        assert cells, f"{path.name}: no cell tagged '{tag}'"
        assert sum(_pngs(c) for c in cells) >= 1, f"{path.name}: the cell tagged '{tag}' drew no PNG"
    given = (extra_env or {}).get("JAXSLIDER_GAINS")
    for name in WRITES[path.name]:
        if given and name == "realistic-tuned.gains.json":
            continue  # the robustness notebook tunes (and writes its gains) only without a gains file
        assert (work / name).is_file(), f"{path.name} did not write {name} into its scratch folder"
    assert sorted(p.name for p in NB_DIR.iterdir()) == before, f"{path.name} wrote into notebooks/"
