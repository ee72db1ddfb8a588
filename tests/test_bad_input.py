"""Bad input, item by item (issue 13): one line on stderr naming the field, exit code 2, no traceback,
nothing created or changed. Each test failed on the code before the issue's fixes.

In-process (`jaxslider.cli.main`); every refusal here happens before any JAX work, except the two
short runs of item 16 (a robustness study whose realizations all diverge)."""
from __future__ import annotations

import dataclasses
import json
import os
import warnings
from typing import NamedTuple

import numpy as np
import pytest

from jaxslider import cli
from jaxslider.controller import ControllerConfig
from jaxslider.kernel import ShapeConfig
from jaxslider.loop import SimConfig

DUR = ["--duration", "0.05"]


def snapshot(folder) -> dict:
    """{relative path: (size, mtime_ns, bytes)} of every file under folder."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = os.path.join(root, name)
            rel = os.path.relpath(p, folder)
            if os.path.isdir(p):
                out[rel + "/"] = None
            else:
                st = os.stat(p)
                with open(p, "rb") as f:
                    out[rel] = (st.st_size, st.st_mtime_ns, f.read())
    return out


def refused(capsys, argv, *fragments, folder=None):
    """Run the CLI; assert exit 2, one stderr line holding every fragment, no traceback, no file
    created or changed under folder. Returns the line."""
    before = snapshot(folder) if folder is not None else None
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        rc = exc.code
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    assert "Traceback" not in out + err and "internal error" not in err, err
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])
    if folder is not None:
        assert snapshot(folder) == before
    return lines[0]


@pytest.fixture(scope="module")
def gains_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("g") / "paper.json"
    assert cli.main(["gains", "--preset", "paper", "--out", str(path)]) == 0
    return path


def edited(src, dst, edit):
    obj = json.loads(src.read_text())
    edit(obj)
    dst.write_text(json.dumps(obj, indent=1))
    return dst


# 1 ------------------------------------------------------------------------------------------------
def test_1_robustness_help(capsys):
    for flag in ("--help", "-h"):
        with pytest.raises(SystemExit) as info:
            cli.main(["robustness", flag])
        assert info.value.code == 0
        out, err = capsys.readouterr()
        assert "--bound" in out and "1e-3)" in out and err == ""


def test_1_top_level_help_names_every_verb_and_exit_code(capsys):
    """`jaxslider --help`: a whole sentence of what the tool is, every verb, and each exit code a verb
    can return (the description was once a docstring's first line, cut mid-sentence)."""
    from tuning.job import EXIT_INFEASIBLE
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "linear-motor stage." in out
    for verb in cli.VERBS:
        assert f"    {verb}" in out, verb
    for code in (0, 1, 2, EXIT_INFEASIBLE, cli.EXIT_INTERNAL, 130):
        assert f"{code} " in out.split("exit codes:")[1], code


# 2 ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["0", "-1", "1000000", "1.5", "true"])
def test_2_unroll_is_checked(tmp_path, capsys, value):
    refused(capsys, ["simulate", *DUR, "--set", f"sim.unroll={value}", "--out", tmp_path / "x.npz"], "sim.unroll",
            folder=tmp_path)
    with pytest.raises(ValueError, match="sim.unroll"):
        SimConfig(unroll=0)


def test_2_other_run_settings_are_checked(capsys, tmp_path):
    for setting, name in (("sim.n_substeps=0", "sim.n_substeps"), ("sim.n_substeps=100000", "sim.n_substeps"),
                          ("sim.max_delay=-1", "sim.max_delay"), ("sim.max_delay=10000000", "sim.max_delay")):
        refused(capsys, ["simulate", *DUR, "--set", setting], name, folder=tmp_path)


# 3 ------------------------------------------------------------------------------------------------
def test_3_too_many_periods_is_refused(tmp_path, capsys):
    line = refused(capsys, ["simulate", *DUR, "--dt", "1e-12", "--out", tmp_path / "x.npz"], "dt", "periods",
                   folder=tmp_path)
    assert "5e+10" in line


def test_3_run_size_is_checked_before_allocating(tmp_path, capsys, monkeypatch):
    import jaxslider.loop as sim
    monkeypatch.setattr(sim, "memory_limit", lambda: 2**30)  # 1 GiB, whatever this machine has
    # 5e6 periods x 2 runs x 20 signals x 8 bytes = 1.49 GiB
    line = refused(capsys, ["simulate", *DUR, "--dt", "1e-8", "--out", tmp_path / "x.npz"], "5000000 periods",
                   "GiB", folder=tmp_path)
    assert "1.49 GiB" in line and "1 GiB" in line
    cfg = SimConfig(duration=0.05, controller=ControllerConfig(dt=1e-8))
    with pytest.raises(ValueError, match="would hold 5000000 periods x 64 run"):
        sim.check_run_size(cfg, 64, limit=2**30)
    sim.check_run_size(cfg, 1, limit=2**30)  # 0.75 GiB fits


# 4 ------------------------------------------------------------------------------------------------
def test_4_gains_file_with_tiny_dt(tmp_path, capsys, gains_file):
    bad = edited(gains_file, tmp_path / "dt.json", lambda o: o["controller"].update(dt=1e-300))
    refused(capsys, ["simulate", *DUR, "--gains", bad, "--out", tmp_path / "x.npz"], "dt.json", "controller.dt",
            "periods", folder=tmp_path)
    refused(capsys, ["robustness", *DUR, "--gains", bad, "--realizations", "2", "--out", tmp_path / "r.json"],
            "dt.json", "controller.dt", "periods", folder=tmp_path)


# 5 ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["1", "1,2,3", "nan,0", "1,inf"])
def test_5_state_offset_and_scale(tmp_path, capsys, value):
    refused(capsys, ["simulate", *DUR, "--set", f"controller.state_offset={value}"], "controller.state_offset",
            folder=tmp_path)
    refused(capsys, ["simulate", *DUR, "--set", f"controller.state_scale={value}"], "controller.state_scale",
            folder=tmp_path)


# 6 ------------------------------------------------------------------------------------------------
def test_6_pid_law_with_smc_gains(tmp_path, capsys):
    refused(capsys, ["simulate", *DUR, "--set", "sim.law=pid"], "sim.law", folder=tmp_path)
    from jaxslider import get_preset, simulate
    gains, plant, cfg = get_preset("paper")
    with pytest.raises(ValueError, match="sim.law = 'pid' runs PIDGains"):
        simulate(gains, plant, dataclasses.replace(cfg, law="pid", duration=0.01))


# 7 ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", ["123456789012345678901234567890", "-1", "1.5", "1" * 5001])
def test_7_seed_range(tmp_path, capsys, seed):
    refused(capsys, ["simulate", *DUR, "--seed", seed], "--seed", folder=tmp_path)


# 8, 10 ---------------------------------------------------------------------------------------------
class Z(NamedTuple):
    a: np.ndarray
    b: np.ndarray


@pytest.fixture
def checkpoint(tmp_path):
    """A valid checkpoint of a two-field problem, and what load_checkpoint is given with it."""
    import jax.numpy as jnp
    import optax
    from tuning.checkpoint import HIST_SCALARS, empty_history, save_checkpoint
    z = Z(jnp.asarray(0.5), jnp.asarray(-1.0))
    opt = optax.adam(0.1).init(z)
    meta = {"settings": "these", "n": 3}
    state = dict(k=2, best_val=1.5, best_iter=1, best={"a": 1.0, "b": 2.0}, since=0, stopped="", elapsed=3.0)
    hist = empty_history(Z._fields)
    for i in range(2):
        for k in HIST_SCALARS:
            hist[k].append(float(i))
        for k in Z._fields:
            hist["gains"][k].append(1.0)
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, meta, z, opt, state, hist)
    return path, (meta, z, opt, Z._fields)


def _entries(path) -> dict:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _rewrite(path, arrays) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_8_10_valid_checkpoint_loads(checkpoint):
    from tuning.checkpoint import load_checkpoint
    path, args = checkpoint
    z, opt, state, hist = load_checkpoint(path, *args)
    assert float(z.a) == 0.5 and state["k"] == 2 and len(hist["iteration"]) == 2


CORRUPTIONS = {
    "empty": (lambda p, e: p.write_bytes(b""), "empty or truncated"),
    "truncated": (lambda p, e: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "truncated"),
    "garbage": (lambda p, e: p.write_bytes(b"\x80\x04garbage" * 10), "checkpoint.npz"),
    "pickle": (lambda p, e: np.save(open(p, "wb"), np.array([{"x": 1}], dtype=object), allow_pickle=True), "pickled"),
    "z 3x3": (lambda p, e: _rewrite(p, {**e, "z.a": np.zeros((3, 3))}), "'z.a' has shape (3, 3)"),
    "z int": (lambda p, e: _rewrite(p, {**e, "z.a": np.asarray(1)}), "'z.a' has dtype int64"),
    "z nan": (lambda p, e: _rewrite(p, {**e, "z.a": np.asarray(np.nan)}), "'z.a'"),
    "no meta": (lambda p, e: _rewrite(p, {k: v for k, v in e.items() if k != "meta"}), "entry 'meta' is missing"),
    "no state": (lambda p, e: _rewrite(p, {k: v for k, v in e.items() if k != "state"}), "entry 'state' is missing"),
    "meta not JSON": (lambda p, e: _rewrite(p, {**e, "meta": np.asarray("{not json")}), "'meta' is not valid JSON"),
    "meta differs": (lambda p, e: _rewrite(p, {**e, "meta": np.asarray('{"n": 4, "settings": "these"}')}),
                     "different 'n'"),
    "state without best": (lambda p, e: _rewrite(p, {**e, "state": np.asarray(json.dumps(
        {"k": 2, "best_val": 1.5, "best_iter": 1, "since": 0, "stopped": "", "elapsed": 3.0}))}), "no 'best'"),
    "state k string": (lambda p, e: _rewrite(p, {**e, "state": np.asarray(json.dumps(
        {"k": "2", "best_val": 1.5, "best_iter": 1, "best": {"a": 1.0, "b": 2.0}, "since": 0, "stopped": "",
         "elapsed": 3.0}))}), "k = \"2\""),
    "opt leaf shape": (lambda p, e: _rewrite(p, {**e, "opt.1": np.zeros(4)}), "'opt.1' has shape (4,)"),
    "opt leaf missing": (lambda p, e: _rewrite(p, {k: v for k, v in e.items() if k != "opt.0"}), "optimizer entries"),
    "hist length": (lambda p, e: _rewrite(p, {**e, "hist.train_loss": np.zeros(5)}), "'hist.train_loss' has 5"),
    "no format": (lambda p, e: _rewrite(p, {k: v for k, v in e.items() if k != "format"}), "entry 'format'"),
}


@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_8_10_corrupt_checkpoint_is_refused_in_one_line(checkpoint, case):
    from tuning.checkpoint import load_checkpoint
    path, args = checkpoint
    corrupt, fragment = CORRUPTIONS[case]
    corrupt(path, _entries(path))
    with pytest.raises(ValueError) as info:
        load_checkpoint(path, *args)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)) and fragment in msg, msg
    assert "allow_pickle" not in msg


def test_8_tune_resume_from_an_empty_checkpoint(tmp_path, capsys):
    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "checkpoint.npz").write_bytes(b"")
    refused(capsys, ["tune", "--out", tmp_path / "t.json", "--iterations", "1", "--realizations", "1", "--horizon",
                     "0.02", "--settle", "0.005", "--duration", "0.03", "--no-progress", "--resume", ck],
            "checkpoint.npz", "empty or truncated", folder=tmp_path)


# 9 ------------------------------------------------------------------------------------------------
def test_9_ctrl_c_during_start_up(capsys, monkeypatch):
    def interrupted(name, *a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli.importlib, "import_module", interrupted)
    rc = cli.main(["tune", "--out", "x.json"])
    out, err = capsys.readouterr()
    assert rc == 130 and err == "jaxslider tune: interrupted\n" and "Traceback" not in out + err


def test_unexpected_error_is_one_line_with_its_own_code(capsys, monkeypatch):
    import jaxslider.commands.validate as v
    monkeypatch.setattr(v, "read_gains_file", lambda path: 1 / 0)
    rc = cli.main(["validate", "x.json"])
    _, err = capsys.readouterr()
    assert rc == cli.EXIT_INTERNAL and err.count("\n") == 1 and "ZeroDivisionError" in err and "Traceback" not in err


# 11 -----------------------------------------------------------------------------------------------
SAME_PATH = [("controller.grid_extent=-1", "controller.grid_extent"),
             ("controller.grid_extent=nan", "controller.grid_extent"),
             ("controller.centre_seed=-1", "controller.centre_seed"),
             ("controller.n_centres=99", "controller.n_centres"),
             ("controller.n_centres=1000000", "controller.n_centres"),
             ("controller.eps_norm=-1", "controller.eps_norm"),
             ("controller.m=0", "controller.m"),
             ("shape.min_rate=2", "shape.min_rate"),
             ("shape.prior_count=-1", "shape.prior_count"),
             ("shape.gamma_min=0", "shape.gamma_min")]


@pytest.mark.parametrize("setting,field", SAME_PATH)
def test_11_one_validation_path(tmp_path, capsys, setting, field):
    refused(capsys, ["simulate", *DUR, "--set", setting], field, folder=tmp_path)
    refused(capsys, ["gains", "--set", setting, "--out", tmp_path / "g.json"], field, folder=tmp_path)
    name, value = setting.split("=")
    ns, key = name.split(".")
    value = float(value) if key not in ("centre_seed", "n_centres") else int(value)
    with pytest.raises(ValueError, match=field):
        if ns == "shape":
            ControllerConfig(shape=ShapeConfig()._replace(**{key: value}))
        else:
            ControllerConfig(**{key: value})


def test_11_unknown_shape_statistic(tmp_path, capsys):
    refused(capsys, ["simulate", *DUR, "--set", "shape.statistic=radial"],
            "shape.statistic = 'radial' is unknown", "component, pooled", folder=tmp_path)
    refused(capsys, ["gains", "--set", "shape.statistic=radial", "--out", tmp_path / "g.json"], "shape.statistic", folder=tmp_path)


def test_11_gamma_min_above_gamma_max(tmp_path, capsys):
    refused(capsys, ["simulate", *DUR, "--set", "shape.gamma_min=5", "--set", "shape.gamma_max=1"],
            "shape.gamma_max", "shape.gamma_min", folder=tmp_path)


# 13 -----------------------------------------------------------------------------------------------
def test_13_huge_integer_in_gains_file(tmp_path, capsys, gains_file):
    text = gains_file.read_text().replace('"n_centres": 100', '"n_centres": ' + "1" * 5001)
    bad = tmp_path / "big.json"
    bad.write_text(text)
    line = refused(capsys, ["validate", bad], "big.json", "controller.kernel.n_centres", "too large", folder=tmp_path)
    assert "int_max_str_digits" not in line and len(line) < 300
    bad.write_text(gains_file.read_text().replace('"p1": 625000.0', '"p1": ' + "9" * 400))
    refused(capsys, ["validate", bad], "gains.p1", "too large", folder=tmp_path)


# 14 -----------------------------------------------------------------------------------------------
def test_14_duplicate_keys_in_json_spec(tmp_path, capsys):
    spec = tmp_path / "dup.json"
    spec.write_text('{"params": {"m": {"dist": "normal", "std": 0.01, "std": 0.5, "relative": true}}}')
    refused(capsys, ["robustness", *DUR, "--spec", spec, "--realizations", "2", "--out", tmp_path / "r.json"],
            "dup.json", "params.m.std appears twice", folder=tmp_path)
    spec.write_text('{"params": {"m": {"dist": "normal", "std": ' + "1" * 5001 + '}}}')
    refused(capsys, ["robustness", *DUR, "--spec", spec, "--realizations", "2", "--out", tmp_path / "r.json"],
            "dup.json", "std", "too large", folder=tmp_path)


# 15 -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,fragment", [
    (["simulate", "--dt"], "jaxslider simulate: error: argument --dt: expected one argument"),
    (["simulate", "--dt", "abc"], "invalid float value: 'abc'"),
    (["simulate", "--bogus"], "jaxslider simulate: error: unrecognized arguments: --bogus"),
    (["simulate", "--preset", "nope"], "argument --preset: invalid choice"),
    ([], "the following arguments are required: VERB"),
    (["nope"], "invalid choice: 'nope'"),
    (["export"], "the following arguments are required: --gains, --out"),
    (["simulate", "--dt", "-1e-4"], "--dt = -0.0001 must be finite and > 0"),
    (["simulate", "--duration", "-1e-3"], "duration = -0.001 must be finite and > 0"),
    (["simulate", "--dt", "-inf"], "--dt = -inf"),
    (["gains", "--dt", "-1e-4", "--out", "g.json"], "--dt = -0.0001"),
    (["robustness", "--devices", "abc", "--out", "r.json"], "--devices = 'abc' must be 'auto' or an integer >= 1"),
    (["robustness", "--devices", "0", "--out", "r.json"], "--devices = '0' must be 'auto' or an integer >= 1"),
    (["tune", "--devices", "abc", "--out", "g.json"], "--devices = 'abc' must be 'auto' or an integer >= 1"),
])
def test_15_argparse_errors_are_one_line_and_negative_numbers_are_values(tmp_path, capsys, argv, fragment):
    refused(capsys, argv, fragment, folder=tmp_path)


# 16 -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["simulate", *DUR, "--out", ""], ["simulate", *DUR, "--plot", ""],
    ["robustness", *DUR, "--out", ""], ["robustness", *DUR, "--out", "r.json", "--samples", ""],
    ["gains", "--out", ""], ["export", "--gains", "GAINS", "--out", ""],
])
def test_16_empty_output_path(tmp_path, capsys, monkeypatch, gains_file, argv):
    monkeypatch.chdir(tmp_path)
    argv = [str(gains_file) if a == "GAINS" else a for a in argv]
    refused(capsys, argv, "''", "empty path", folder=tmp_path)


def test_16_unwritable_folder_names_the_users_path(tmp_path, capsys, monkeypatch):
    real_access = os.access
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode: False if os.fspath(p) == str(ro) else real_access(p, mode))
    line = refused(capsys, ["simulate", *DUR, "--out", ro / "x.npz"], f"--out {ro / 'x.npz'}", "not writable",
                   folder=tmp_path)
    assert ".tmp-" not in line


def test_16_atomic_write_errors_name_the_target(tmp_path, monkeypatch):
    import tempfile

    from jaxslider.atomic import atomic_write

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".tmp-abc123.json"))
    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(OSError) as info:
        atomic_write(tmp_path / "out.json", lambda f: f.write("{}"))
    assert str(tmp_path / "out.json") in str(info.value) and ".tmp-" not in str(info.value)


def test_16_all_diverged_plot_without_warning(tmp_path, capsys):
    out, plot = tmp_path / "r.json", tmp_path / "p.png"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a matplotlib UserWarning fails the test
        rc = cli.main(["robustness", "--duration", "0.02", "--realizations", "2", "--compare", "paper", "--bound",
                       "1e-15", "--no-progress", "--out", str(out), "--plot", str(plot)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "every realization diverged: paper" in captured.err and "Warning" not in captured.err
    assert plot.stat().st_size > 0 and json.loads(out.read_text())["configurations"]["paper"]["diverged_fraction"] == 1


# 17 -----------------------------------------------------------------------------------------------
def test_17_outputs_checked_before_the_run(tmp_path, capsys):
    refused(capsys, ["simulate", *DUR, "--out", tmp_path / "new.npz", "--plot", tmp_path / "nodir" / "p.png"],
            "--plot", "nodir", "does not exist", folder=tmp_path)
    refused(capsys, ["robustness", *DUR, "--realizations", "2", "--out", tmp_path / "r.json", "--plot",
                     tmp_path / "nodir" / "x.png"], "--plot", "nodir", folder=tmp_path)
    refused(capsys, ["robustness", *DUR, "--realizations", "2", "--out", tmp_path / "r.json", "--samples",
                     tmp_path / "nodir" / "s.npz"], "--samples", "nodir", folder=tmp_path)
    (tmp_path / "adir.npz").mkdir()
    refused(capsys, ["simulate", *DUR, "--out", tmp_path / "adir.npz"], "is a folder", folder=tmp_path)


# 18 -----------------------------------------------------------------------------------------------
def test_18_export_all_or_nothing(tmp_path, capsys, gains_file):
    out = tmp_path / "c"
    assert cli.main(["export", "--gains", str(gains_file), "--out", str(out)]) == 0
    capsys.readouterr()
    (out / "jaxslider_ctrl.h").write_text("old header\n")
    (out / "jaxslider_ctrl.c").unlink()
    (out / "jaxslider_ctrl.c").mkdir()  # the second file cannot be written
    refused(capsys, ["export", "--gains", gains_file, "--out", out], "jaxslider_ctrl.c", folder=tmp_path)
    assert (out / "jaxslider_ctrl.h").read_text() == "old header\n"


def test_18_atomic_write_many_puts_back_what_it_replaced(tmp_path, monkeypatch):
    from jaxslider import atomic
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old a")
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if os.fspath(dst) == str(b):
            raise OSError(28, "No space left on device")
        return real(src, dst)
    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError, match="cannot write .*b.txt"):
        atomic.atomic_write_many([(a, lambda f: f.write("new a"), False), (b, lambda f: f.write("new b"), False)])
    assert a.read_text() == "old a" and not b.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no temporary or backup left


# Issue 14 item 5: the controller's output must be what the plant takes -------------------------
@pytest.mark.parametrize("preset,mode,plant_takes", [("realistic", "none", "voltage-driven"),
                                                    ("paper", "none", "voltage-driven"),
                                                    ("nominal", "deadbeat", "ideal force actuator"),
                                                    ("nominal", "static", "ideal force actuator")])
def test_mismatched_actuator_settings_are_refused_everywhere(tmp_path, capsys, preset, mode, plant_takes):
    """On main 'none' on a voltage plant applied newtons as volts, and 'deadbeat' on the nominal
    force actuator scored a voltage that drives nothing; both ran silently."""
    refused(capsys, ["simulate", "--preset", preset, *DUR, "--set", f"controller.force_to_voltage={mode}",
                     "--out", tmp_path / "x.npz"], "controller.force_to_voltage", plant_takes, folder=tmp_path)
    other = "paper" if preset == "nominal" else "nominal"  # a gains file written for the other plant
    assert cli.main(["gains", "--preset", other, "--out", str(tmp_path / "g.json")]) == 0
    for verb, out in (("simulate", "x.npz"), ("robustness", "r.json"), ("tune", "t.json")):
        extra = ["--realizations", "2"] if verb == "robustness" else ["--iterations", "1"] if verb == "tune" else []
        refused(capsys, [verb, "--preset", preset, *DUR, "--gains", tmp_path / "g.json", *extra,
                         "--out", tmp_path / out], "g.json", "controller.force_to_voltage", folder=tmp_path)
    from jaxslider import get_preset
    cfg = get_preset(preset).config
    with pytest.raises(ValueError, match=f"controller.force_to_voltage = '{mode}'.*{plant_takes}"):
        dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, force_to_voltage=mode))
