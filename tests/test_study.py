"""`jaxslider study` (issue 16 item 3): every structure tuned the same way, evaluated on the same
held-out realizations; the evaluation is `jaxslider robustness` on the written gains bit for bit,
and the study is deterministic for a seed. Tiny budgets: what is checked is the orchestration
(the tuner and the study have their own tests)."""
from __future__ import annotations

import json

import pytest

from jaxslider import cli
from jaxslider.study import STRUCTURES, parse_structures, study
from test_bad_input import refused

# optimizer: Gauss-Newton, as tune's default; explore 0: the orchestration is checked, not the CMA-ES phase;
# settle: one control period, the robustness study's skip (test_settled_window_of_one_period_is_robustness_rms)
SMALL = dict(budget=None, iterations=2, horizon=0.02, settle=1e-4, duration=0.04, realizations=2, restarts=1,
             test_realizations=4, progress=False, log=None, repair=0, boundary=0, optimizer="gn", explore=0)  # repair, boundary: tests/test_stress.py


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    # two SMC structures (warm start); the PID's study runs in notebooks/robustness.ipynb (tests/test_notebooks.py)
    res = study("realistic", structures="smc-dob", warm_start=True, **SMALL)
    d = tmp_path_factory.mktemp("study")
    written = res.save(str(d / "s.json"), plot=str(d / "s.png"), gains_dir=str(d / "g"))
    assert written == [str(d / p) for p in ("s.json", "s.png", "g/smc-nocomp.json", "g/smc-dob.json")]
    return res, d


def test_report_table_and_files(two):
    res, d = two
    r = json.loads((d / "s.json").read_text())
    assert r["format"] == "jaxslider.study/1" and list(r["structures"]) == ["smc-nocomp", "smc-dob"]
    assert r["evaluation"]["format"] == "jaxslider.robustness/1" and r["evaluation"]["count"] == 4
    for name, s in r["structures"].items():
        assert s["tuning"]["iterations"] == 2 and s["tuning"]["stopped"] == "iterations"
        assert s["gains"]["tuned"] != s["gains"]["start"], name  # the tuner moved them
    nocomp = r["structures"]["smc-nocomp"]
    assert "K_star" not in nocomp["free"] and "G1" not in nocomp["free"]  # Delta_hat unused: its gains frozen
    # warm start: smc-dob starts from the tuned smc-nocomp loop, with its own observer gains (Table 1's)
    dob, tuned_loop = r["structures"]["smc-dob"]["gains"]["start"], nocomp["gains"]["tuned"]
    assert all(dob[k] == tuned_loop[k] for k in ("p4", "p5", "K1", "K2", "gamma1", "gamma2"))
    assert dob["K1"] != nocomp["gains"]["start"]["K1"] and dob["K_star"] == nocomp["gains"]["start"]["K_star"]
    assert (d / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("smc-nocomp", "smc-dob"):
        assert any(line.startswith(name) for line in res.text.splitlines())


def test_settled_window_of_one_period_is_robustness_rms(two):
    # the study's settled table comes from the tuner's validation program (tuning.job.held_out_terms), the
    # robustness table from robustness.run_study: with the window after one period (dt = 1e-4 s), as the
    # robustness metrics skip one period, two code paths give the same RMS on the same plants and noise
    res, _ = two
    for name, s in res.report["structures"].items():
        settled, rob = s["held_out"]["tracking_rms_settled"], res.report["evaluation"]["configurations"][name]["tracking_rms"]
        for k in ("mean", "p50", "p95", "p99", "max"):
            assert settled[k] == pytest.approx(rob[k], rel=1e-9), (name, k)
        assert s["held_out"]["settle_s"] == 1e-4 and s["held_out"]["chatter"]["mean"] > 0
    assert "after the 0.0001 s settling window" in res.text


def test_evaluation_is_robustness_bit_for_bit(two, capsys):
    _, d = two
    rc = cli.main(["robustness", "--preset", "realistic", "--duration", "0.04", "--realizations", "4",
                   "--gains", str(d / "g/smc-dob.json"), "--compare", "tuned", "--out", str(d / "r.json"),
                   "--no-progress"])
    capsys.readouterr()
    assert rc == 0
    rob = json.loads((d / "r.json").read_text())["configurations"]
    ev = json.loads((d / "s.json").read_text())["evaluation"]["configurations"]
    strip = lambda c: {k: v for k, v in c.items() if k not in ("label", "timings")}
    assert strip(ev["smc-dob"]) == strip(rob["tuned"])


def test_deterministic_for_a_seed_and_independent_of_the_others(two):
    res, _ = two
    again = study("realistic", structures=["smc-nocomp"], **SMALL)  # alone: no structure after it
    assert again.report["structures"]["smc-nocomp"]["gains"] == res.report["structures"]["smc-nocomp"]["gains"]
    a, b = (x.report["evaluation"]["configurations"]["smc-nocomp"] for x in (again, res))
    assert a["tracking_rms"] == b["tracking_rms"] and a["max_abs_voltage"] == b["max_abs_voltage"]


def test_structure_names_are_checked():
    assert parse_structures(" smc , pid ") == ["smc", "pid"]
    for bad, frag in (("", "empty"), ("smc,foo", "unknown structure 'foo'"), ("pid,pid", "'pid' is listed twice")):
        with pytest.raises(ValueError, match=frag):
            parse_structures(bad)
    with pytest.raises(ValueError, match="unknown option 'lr_decay'"):
        study(structures="pid", lr_decay=1)
    # each structure is a valid change of the preset (the configuration checks run on each)
    from jaxslider.presets import get_preset
    g, _, c = get_preset("disturbed")
    for name, s in STRUCTURES.items():
        g0, c0 = s.make(g, c)
        assert c0.law == ("pid" if name == "pid" else "smc")
    from tuning.job import default_frozen
    g0, c0 = STRUCTURES["pid"].make(g, c)
    assert [n for n in g0._fields if n not in default_frozen(c0)] == ["kp", "ki", "kd"]  # the PID tunes these


@pytest.mark.parametrize("argv, frag", [
    (["--gains", "x.json"], "--gains: a study tunes each structure from its own start"),
    (["--structures", "smc,fancy"], "unknown structure 'fancy'"),
    (["--budget", "-1"], "--budget = -1.0 must be finite and >= 0"),
    (["--budget", "nan"], "--budget = nan must be finite"),
    (["--explore", "-1"], "--explore = -1 must be an integer >= 0"),
    (["--train-realizations", "0"], "--train-realizations = 0 must be an integer >= 1"),
    (["--realizations", "0"], "--realizations = 0 must be an integer >= 1"),
    (["--risk", "cvar:1.5"], "cvar:ALPHA"),
    (["--set", "reference.kind=zigzag"], "reference kind 'zigzag' is unknown"),
])
def test_bad_input_is_refused_before_tuning(tmp_path, capsys, argv, frag):
    refused(capsys, ["study", *argv, "--out", tmp_path / "s.json", "--gains-dir", tmp_path / "g"], frag, folder=tmp_path)
