"""Logs (jaxslider/logs.py, `simulate --log-out`; issue 15 item 2): exact round trips in both forms,
the simulation's own signals in the log, and every corruption refused by name."""
from __future__ import annotations


import numpy as np
import pytest

from jaxslider import cli
from jaxslider.logs import Log, LogFileError, check_log, read_log, write_log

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


# --------------------------------------------------------------------------------------------
# The real loop's recorder (realtime.Controller.start_log / log / write_log)

REALTIME_PY = __import__("os").path.join(__import__("os").path.dirname(cli.__file__), "realtime.py")


@pytest.fixture(scope="module")
def simulated_with_gains(tmp_path_factory):
    d = tmp_path_factory.mktemp("rt")
    assert cli.main(["gains", "--preset", "realistic", "--out", str(d / "g.json")]) == 0
    assert cli.main(["simulate", "--preset", "realistic", "--gains", str(d / "g.json"), *DUR, "--seed", "5",
                     "--log-out", str(d / "sim.csv")]) == 0
    return d


def test_realtime_log_holds_what_simulate_logs_for_the_same_run(simulated_with_gains):
    from jaxslider import realtime
    from jaxslider.logs import file_sha256
    d = simulated_with_gains
    sim = read_log(d / "sim.csv")
    ctrl = realtime.Controller.from_json(d / "g.json")
    ctrl.start_log(len(sim))
    for y in sim.signals["y_meas"]:  # the real loop fed the measurements of the simulated run
        ctrl.step(y)
    ctrl.write_log(d / "rt.csv", note="fed the simulated y_meas")
    rt = read_log(d / "rt.csv")
    assert rt.meta["source"] == "realtime" and rt.meta["u_unit"] == "V" and rt.meta["note"] == "fed the simulated y_meas"
    assert rt.meta["gains_sha256"] == sim.meta["gains_sha256"] == file_sha256(d / "g.json")
    assert rt.dt == sim.dt and len(rt) == len(sim) == 300
    for c in ("t", "r", "y_meas"):  # t_k = k dt and Eq. 45 are generated bit-identically
        assert np.array_equal(rt.signals[c], sim.signals[c]), c
    for c in ("u", "f_u", "y_ideal", "delta_hat", "s"):
        a, b = rt.signals[c], sim.signals[c]
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b)), (c, np.max(np.abs(a - b)) / np.max(np.abs(b)))
    assert sorted(rt.signals) == sorted(realtime.Controller.LOG_COLUMNS)


def test_recorder_refuses_to_overrun_its_buffer(simulated_with_gains):
    from jaxslider import realtime
    ctrl = realtime.Controller.from_json(simulated_with_gains / "g.json")
    with pytest.raises(realtime.RealtimeLogError, match="nothing recorded"):
        ctrl.log()
    for bad in (1, 2.5, True, -3):
        with pytest.raises(realtime.RealtimeLogError, match="n_periods"):
            ctrl.start_log(bad)
    ctrl.start_log(3)
    for _ in range(3):
        ctrl.step(0.0)
    with pytest.raises(realtime.RealtimeLogError, match=r"log buffer full: start_log\(3\) holds 3 periods, period 3"):
        ctrl.step(0.0)
    assert ctrl.k_count == 3 and len(ctrl.log()) == 3  # the refused period changed nothing
    ctrl.reset()  # empties the log: the next step is period 0 again
    ctrl.step(0.0)
    ctrl.step(0.0)
    assert len(ctrl.log()) == 2 and ctrl.log().signals["t"][0] == 0.0


def test_recording_allocates_nothing_per_step(simulated_with_gains):
    import tracemalloc
    from jaxslider import realtime
    ctrl = realtime.Controller.from_json(simulated_with_gains / "g.json")
    ctrl.start_log(1000)
    ctrl.step(1e-3)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(500):
        ctrl.step(1e-3 * np.cos(i * 1e-3))
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 20_000, grown  # 500 recorded periods x 8 columns would be 32 kB if rows were allocated


def test_stand_alone_realtime_py_writes_a_log_the_package_reads(simulated_with_gains, tmp_path):
    import subprocess
    import sys
    import textwrap
    d = simulated_with_gains
    code = textwrap.dedent(f"""
        import importlib.util, sys
        spec = importlib.util.spec_from_file_location("realtime", {REALTIME_PY!r})
        rt = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(rt)
        c = rt.Controller.from_json({str(d / "g.json")!r})
        c.start_log(50)
        for _ in range(50):
            c.step(0.0)
        c.write_log({str(tmp_path / "alone.npz")!r})
        try:
            c.write_log({str(tmp_path / "alone.csv")!r})
        except rt.RealtimeLogError as exc:
            print("refused:", exc)
        bad = sorted(m for m in sys.modules if m == "jax" or m.startswith(("jax.", "jaxlib", "jaxslider")))
        assert not bad, bad
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "writes .npz logs only" in res.stdout and not (tmp_path / "alone.csv").exists()
    log = read_log(tmp_path / "alone.npz")  # checked by the package's strict reader
    assert len(log) == 50 and log.meta["source"] == "realtime" and log.meta["jaxslider_version"].endswith("(stand-alone)")
