"""Smoke test of benchmarks/tune_vs_gradient_free.py (issue 12's gradient vs gradient-free comparison):
a --quick run ends with a held-out table that has a row per tuner. Not a measurement: --in-process
lets the tuners share compilations so the run stays short (the benchmark itself runs each tuner in
a fresh process)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "benchmarks", "tune_vs_gradient_free.py")


@pytest.mark.slow  # a benchmark's smoke test (~60 s): python3 -m pytest -m slow tests/test_bench_tuners.py
def test_quick_run_has_a_row_per_tuner(tmp_path):
    pytest.importorskip("cma")
    pytest.importorskip("optuna")
    out = tmp_path / "bench.json"
    p = subprocess.run([sys.executable, SCRIPT, "--quick", "--in-process", "--json", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = [line for line in p.stdout.splitlines() if line.startswith("| ")]
    names = [r.split("|")[1].strip() for r in rows[1:]]
    assert names == ["Table 1", "gradient", "hybrid", "cma", "optuna"], p.stdout
    assert p.stdout.startswith("command: ") and "jax " in p.stdout and "nproc " in p.stdout
    assert "gradient / cma: after settling mean" in p.stdout and "hybrid / cma: after settling mean" in p.stdout
    doc = json.loads(out.read_text())
    assert set(doc["tuners"]) == {"gradient", "hybrid", "cma", "optuna"}
    assert set(doc["held_out"]["configurations"]) == {"table1", "gradient", "hybrid", "cma", "optuna"}
    h = doc["tuners"]["hybrid"]  # CMA-ES's generations, then the gradient from their best point
    assert h["explore"]["generations"] == 3 and h["forward_evals"] == h["explore"]["evaluations"] and h["gradients"] >= 1
    g = doc["tuners"]["gradient"]
    for name in ("cma", "optuna"):  # the gradient-free tuners searched and selected on validation
        r = doc["tuners"][name]
        assert r["steps"] >= 1 and r["forward_evals"] > 1 and r["validations"] >= 1
        assert r["train_best"] <= r["train_start"]
        # the same problem as the gradient tuner's: its loss at the start on training and validation
        assert r["train_start"] == pytest.approx(g["train_start"], rel=1e-9)
        assert r["history"]["val"][0] == pytest.approx(g["history"]["val"][0], rel=1e-9)
