"""`jaxslider gains`, `validate`, `export` and `simulate --gains` (issue 4)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import jaxslider as js
from jaxslider import cli
from jaxslider.gainsfile import read_gains_file

sys.path.insert(0, os.path.dirname(__file__))
from test_gainsfile import BAD  # noqa: E402  (the catalogue of bad files)

# the cases whose message the commands must show (a representative of each kind of fault)
CLI_CASES = ["gamma1 out of range", "negative p1", "K* = 1", "NaN literal", "Infinity literal", "bool gain",
             "string gain", "list gain", "missing gain", "unknown gain", "unknown controller key",
             "unknown provenance key", "missing section", "other schema", "centre changed", "duplicate key",
             "truncated"]


def main(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def paper_file(tmp_path, capsys):
    path = tmp_path / "paper.json"
    code, out, err = main(capsys, "gains", "--preset", "paper", "--out", path)
    assert code == 0 and err == "" and f"wrote {path}" in out
    return path


@pytest.mark.parametrize("name", ["paper", "nominal", "realistic"])
def test_gains_writes_the_preset(tmp_path, capsys, name):
    path = tmp_path / f"{name}.json"
    assert main(capsys, "gains", "--preset", name, "--seed", 4, "--note", "hello", "--out", path)[0] == 0
    gf = read_gains_file(path)
    p = js.get_preset(name)
    assert gf.controller == p.config.controller and gf.reference == p.config.reference
    assert all(float(getattr(gf.gains, f)) == float(getattr(p.gains, f)) for f in js.Gains._fields)
    assert gf.provenance["preset"] == name and gf.provenance["seed"] == 4 and gf.provenance["note"] == "hello"


def test_gains_applies_overrides_and_refuses_what_a_file_cannot_hold(tmp_path, capsys):
    path = tmp_path / "g.json"
    code, _, _ = main(capsys, "gains", "--set", "K1=250", "--set", "controller.differentiator=filtered",
                      "--set", "shape.adapt_gamma=true", "--dt", 5e-5, "--out", path)
    assert code == 0
    gf = read_gains_file(path)
    assert float(gf.gains.K1) == 250.0 and gf.controller.differentiator == "filtered"
    assert gf.controller.shape.adapt_gamma and gf.controller.dt == 5e-5
    before = path.read_bytes()
    for bad, frag in ((["--set", "plant.m=0.1"], "plant setting is not part of a gains file"),
                      (["--set", "gamma1=1.5"], "gamma1 = 1.5 is outside its allowed range (0, 1]"),
                      (["--dt", "0"], "--dt = 0.0 must be finite and > 0")):
        code, out, err = main(capsys, "gains", *bad, "--out", path)
        assert code == 2 and frag in err and err.count("\n") == 1, err
    assert path.read_bytes() == before
    code, _, err = main(capsys, "gains", "--out", tmp_path / "absent" / "g.json")
    assert code == 2 and "does not exist" in err and err.count("\n") == 1


def test_validate_prints_a_summary(paper_file, capsys):
    code, out, err = main(capsys, "validate", paper_file)
    assert code == 0 and err == ""
    assert f"{paper_file}: valid jaxslider.gains/1" in out
    for frag in ("gamma1 0.8", "dt 0.0001 s (10000 Hz)", "surface consistent", "100 centres (grid",
                 "reference:  paper: amplitude 0.001 m, 2 Hz", "preset paper", "not tuned"):
        assert frag in out, frag


@pytest.mark.parametrize("verb", ["validate", "simulate", "export"])
@pytest.mark.parametrize("case", CLI_CASES)
def test_bad_files_are_refused_by_every_command(tmp_path, capsys, verb, case):
    text, fragments = BAD[case]
    path = tmp_path / "bad.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    before = path.read_bytes()
    argv = {"validate": ["validate", path], "simulate": ["simulate", "--gains", path, "--duration", "0.01"],
            "export": ["export", "--gains", path, "--format", "c", "--out", tmp_path / "c"]}[verb]
    code, out, err = main(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"jaxslider {verb}: error: {path}: ")
    for frag in fragments:
        assert frag in err, (frag, err)
    assert "Traceback" not in err and out == ""
    assert path.read_bytes() == before
    assert not (tmp_path / "c").exists()


def test_a_bad_file_from_a_fresh_process_gives_one_line_and_exit_2(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(BAD["gamma1 out of range"][0])
    before = path.read_bytes()
    for argv in (["validate", str(path)], ["simulate", "--gains", str(path)]):
        res = subprocess.run([sys.executable, "-m", "jaxslider.cli", *argv], capture_output=True, text=True, timeout=120)
        assert res.returncode == 2, res.stderr
        assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
        assert "gains.gamma1 = 1.5 is outside its allowed range (0, 1]" in res.stderr
    assert path.read_bytes() == before


def test_simulate_runs_the_files_gains_controller_and_reference(tmp_path, capsys, paper_file):
    obj = json.loads(paper_file.read_text())
    obj["gains"]["K1"] = 300.0
    obj["controller"]["reference"].update(kind="sine", amplitude=2e-4, freq=3.0, offset=5e-4)
    path = tmp_path / "sine.json"
    path.write_text(json.dumps(obj))
    before = path.read_bytes()
    out_npz = tmp_path / "run.npz"
    code, out, err = main(capsys, "simulate", "--gains", path, "--duration", 0.02, "--out", out_npz)
    assert code == 0, err
    run = np.load(out_npz)
    t = run["t"]
    np.testing.assert_allclose(run["r"], 5e-4 + 2e-4 * np.sin(2 * np.pi * 3.0 * t), rtol=0, atol=1e-15)
    gf = read_gains_file(path)
    p = js.get_preset("paper")
    import dataclasses
    cfg = dataclasses.replace(p.config, controller=gf.controller, reference=gf.reference, duration=0.02)
    want = js.simulate(gf.gains, p.plant, cfg)
    assert np.array_equal(run["u"], np.asarray(want.u))
    assert path.read_bytes() == before


def test_export_writes_c_that_compiles(tmp_path, capsys, paper_file):
    out_dir = tmp_path / "ctrl"
    code, out, err = main(capsys, "export", "--gains", paper_file, "--format", "c", "--out", out_dir)
    assert code == 0, err
    assert sorted(os.listdir(out_dir)) == ["jaxslider_ctrl.c", "jaxslider_ctrl.h"]
    assert "wrote " in out and "jaxslider_ctrl.c" in out
    src = (out_dir / "jaxslider_ctrl.c").read_text()
    assert "Source: paper.json" in src and "preset paper" in src
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc or gcc) on PATH")
    res = subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-O2", "-c", str(out_dir / "jaxslider_ctrl.c"),
                          "-o", str(tmp_path / "ctrl.o")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_export_refuses_unknown_format_and_unwritable_target(tmp_path, capsys, paper_file):
    with pytest.raises(SystemExit) as info:
        cli.main(["export", "--gains", str(paper_file), "--format", "rust", "--out", str(tmp_path / "x")])
    assert info.value.code == 2
    capsys.readouterr()
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, _, err = main(capsys, "export", "--gains", paper_file, "--out", blocker)
    assert code == 2 and err.count("\n") == 1
    assert blocker.read_text() == "not a folder"
