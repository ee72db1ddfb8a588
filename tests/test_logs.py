"""Logs (jaxslider/logs.py, `simulate --log-out`; issue 15 item 2): exact round trips in both forms,
the simulation's own signals in the log, and every corruption refused by name."""
from __future__ import annotations

import json

import numpy as np
import pytest

from jaxslider import cli
from jaxslider.logs import COLUMNS, Log, LogFileError, check_log, read_log, write_log

from test_bad_input import refused

DUR = ["--duration", "0.03"]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    d = tmp_path_factory.mktemp("log")
    assert cli.main(["simulate", "--preset", "realistic", *DUR, "--seed", "5", "--out", str(d / "traj.npz"),
                     "--log-out", str(d / "run.csv")]) == 0
    assert cli.main(["simulate", "--preset", "realistic", *DUR, "--seed", "5", "--log-out", str(d / "run.npz")]) == 0
    return d


def test_log_holds_the_simulated_signals_exactly_in_both_forms(simulated):
    traj = np.load(simulated / "traj.npz")
    for name in ("run.csv", "run.npz"):
        log = read_log(simulated / name)
        assert len(log) == 300 and log.dt == 1e-4 and log.meta["source"] == "simulate" and log.meta["seed"] == 5
        for c in log.signals:
            assert np.array_equal(log.signals[c], traj[c]), (name, c)  # CSV at 17 digits is exact
        assert log.meta["stage"]["plant"]["m"]["value"] == pytest.approx(0.0755 * 1.03)
    np.testing.assert_array_equal(log.signals["t"], np.arange(300) * 1e-4)


def test_write_read_round_trip_is_bit_for_bit(tmp_path, simulated):
    log = read_log(simulated / "run.npz")
    rng = np.random.default_rng(0)
    signals = {c: rng.standard_normal(len(log)) * 10.0 ** rng.integers(-12, 3) for c in log.signals if c != "t"}
    signals["t"] = log.signals["t"] + 5.0
    log = Log(signals, log.meta)
    for suffix in (".csv", ".npz"):
        write_log(tmp_path / f"x{suffix}", log)
        back = read_log(tmp_path / f"x{suffix}")
        assert back.meta == log.meta
        for c in log.signals:
            assert np.array_equal(back.signals[c], log.signals[c]), (suffix, c)


def _with(log, signals=None, meta=None, drop=()):
    s = {k: v for k, v in log.signals.items() if k not in drop}
    s.update(signals or {})
    return Log(s, {**log.meta, **(meta or {})})


def test_every_bad_log_is_refused_by_name(tmp_path, simulated):
    log = read_log(simulated / "run.npz")
    n = len(log)
    t_bad = log.signals["t"].copy()
    t_bad[7] += 0.5e-4
    y_nan = log.signals["y_meas"].copy()
    y_nan[3] = np.nan
    cases = [
        (_with(log, drop=("u",)), ["column 'u' is missing"]),
        (_with(log, signals={"y_true": np.zeros(n)}), ["column 'y_true' is unknown"]),
        (_with(log, signals={"y_meas": y_nan}), ["column 'y_meas' row 3", "finite"]),
        (_with(log, signals={"t": t_bad}), ["column 't' row 7", "meta.dt"]),
        (_with(log, signals={"r": np.zeros(n - 1)}), ["column 'r' has"]),
        (_with(log, meta={"dt": -1.0}), ["meta.dt"]),
        (_with(log, meta={"u_unit": "mV"}), ["meta.u_unit", "'V', 'N'"]),
        (_with(log, meta={"schema": "jaxslider.log/2"}), ["meta.schema", "jaxslider.log/1"]),
        (_with(log, meta={"gains_sha256": "abc"}), ["meta.gains_sha256", "64"]),
        (_with(log, meta={"created": "2026-12-15T04:00:00"}), ["meta.created", "time zone"]),
        (Log(log.signals, {**log.meta, "operator": "x"}), ["meta.operator is an unknown key"]),
        (_with(log, meta={"stage": {**log.meta["stage"], "actuator": "hydraulic"}}), ["meta.stage", "actuator"]),
        (Log({k: v[:1] for k, v in log.signals.items()}, log.meta), ["at least 2"]),
    ]
    for bad, fragments in cases:
        with pytest.raises(LogFileError) as info:
            check_log(bad)
        for frag in fragments:
            assert frag in str(info.value), (frag, str(info.value))
        with pytest.raises(LogFileError):  # and nothing is written
            write_log(tmp_path / "w.csv", bad)
        assert not (tmp_path / "w.csv").exists()


def test_bad_log_files_are_refused_by_name(tmp_path, simulated):
    text = (simulated / "run.csv").read_text()
    lines = text.splitlines(keepends=True)
    cases = {
        "noschema.csv": ("".join(lines[1:]), "line 1"),
        "nometa.csv": (lines[0] + "".join(lines[2:]), "line 2"),
        "ragged.csv": ("".join(lines[:5]) + "1,2\n" + "".join(lines[5:]), "line 6: 2 values"),
        "word.csv": ("".join(lines[:4]) + lines[4].replace("0.0001,", "abc,", 1) + "".join(lines[5:]), "'abc'"),
        "dupcol.csv": ("".join(lines[:2]) + lines[2].replace("t,r,", "t,t,", 1) + "".join(lines[3:]), "'t' appears twice"),
        "badmeta.csv": (lines[0] + "# meta: {\"dt\": 1e-4, \"dt\": 2e-4}\n" + "".join(lines[2:]), "meta.dt appears twice"),
        "run.txt": (text, ".csv or .npz"),
    }
    for name, (body, frag) in cases.items():
        (tmp_path / name).write_text(body)
        with pytest.raises(LogFileError, match=None) as info:
            read_log(tmp_path / name)
        msg = str(info.value)
        assert frag in msg and "\n" not in msg, (name, msg)
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (tmp_path / "obj.npz").write_bytes((tmp_path / "obj.npy").read_bytes())
    with pytest.raises(LogFileError, match="obj.npz"):
        read_log(tmp_path / "obj.npz")


def test_simulate_log_out_refuses_before_running(tmp_path, capsys):
    refused(capsys, ["simulate", *DUR, "--log-out", tmp_path / "run.txt"], "--log-out", ".csv or .npz", folder=tmp_path)
    refused(capsys, ["simulate", *DUR, "--out", tmp_path / "a.npz", "--log-out", tmp_path / "a.npz"], "--log-out",
            "same file", folder=tmp_path)
    refused(capsys, ["simulate", *DUR, "--log-out", tmp_path / "absent" / "run.csv"], "--log-out", "does not exist",
            folder=tmp_path)
