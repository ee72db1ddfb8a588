"""Experiment design (jaxslider/excite.py, `jaxslider excite`, `simulate --excitation`; issue 15 item 3):
the multisine against numpy's FFT and Schroeder's closed form, the dither entering the loop before
the delay line, the closed loop within the limits excite reports, the real loop adding it the same
way, and identification on a quiet stage with and without it."""
from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

import jaxslider as js
from jaxslider import cli, excite, realtime
from jaxslider.identify import IdentifyConfig, identify
from jaxslider.logs import read_log
from jaxslider.stage import read_stage_file

from test_bad_input import refused

DUR = ["--duration", "0.3"]


def _short(name="realistic", duration=0.05):
    p = js.get_preset(name)
    return p._replace(config=dataclasses.replace(p.config, duration=duration))


def test_no_excitation_is_the_computation_without_it_bit_for_bit():
    gains, plant, cfg = _short()
    key = jax.random.PRNGKey(3)
    a = js.simulate(gains, plant, cfg, key)
    b = js.simulate(gains, plant, cfg, key, u_add=np.zeros(cfg.n_periods))
    for name in js.Trajectory._fields:
        assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name
    with pytest.raises(ValueError, match=r"u_add has shape \(7,\), the run has 500 control periods"):
        js.simulate(gains, plant, cfg, key, u_add=np.zeros(7))


def test_dither_enters_the_delay_line_with_the_command():
    gains, plant, cfg = _short()  # realistic: one period of delay
    assert float(plant.delay) == 1
    key = jax.random.PRNGKey(3)
    u_add = 0.05 * np.sin(np.arange(cfg.n_periods) * 0.3)
    base = js.simulate(gains, plant, cfg, key)
    traj = js.simulate(gains, plant, cfg, key, u_add=u_add)
    u, ua = np.asarray(traj.u), np.asarray(traj.u_applied)
    # what was sent reaches the coil one period later (no clipping); to an ulp, as without a dither:
    # XLA contracts the law's last multiply-add differently for the two consumers
    np.testing.assert_allclose(ua[1:], u[:-1], rtol=0, atol=1e-14 * np.max(np.abs(u)))
    # u_add[0] reaches the coil over period 1, y at period 2: until then the law's output is unchanged
    np.testing.assert_allclose(u[:2], np.asarray(base.u)[:2] + u_add[:2], rtol=0, atol=1e-15)
    assert np.max(np.abs(u[2:] - np.asarray(base.u)[2:] - u_add[2:])) > 0  # then the loop reacts


def test_multisine_has_energy_exactly_at_the_design_lines():
    n, dt = 5000, 1e-4
    h = excite.log_lines(4.0, 1000.0, 30, n, dt)
    assert h[0] == 2 and h[-1] == 500 and np.all(np.diff(h) > 0)  # 4 Hz, 1 kHz at 1/(n dt) = 2 Hz
    x = excite.multisine(h, 0.01, n)
    X = np.abs(np.fft.rfft(x)) * 2 / n  # one-sided amplitude spectrum
    np.testing.assert_allclose(X[h], 0.01, rtol=1e-12)
    others = np.delete(X, h)
    assert others.max() <= 1e-13 * X.max(), others.max()
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.01 * np.sqrt(len(h) / 2), rel=1e-12)  # Parseval


def test_schroeder_phases_are_the_closed_form_with_its_crest_factor():
    F = 31
    k = np.arange(1, F + 1)
    np.testing.assert_allclose(excite.schroeder_phases(k), -np.pi * k * (k - 1) / F, atol=1e-12)
    n = 4096
    t = np.arange(n) / n
    oracle = sum(np.cos(2 * np.pi * kk * t - np.pi * kk * (kk - 1) / F) for kk in k)  # Schroeder 1970, flat
    x = excite.multisine(k, 1.0, n)
    np.testing.assert_allclose(x, oracle, atol=1e-11)
    cf = excite.crest_factor(x)
    assert 1.4 < cf < 1.8, cf  # Schroeder's ~1.7, against sqrt(2F) = 7.9 for zero phases
    zero = sum(np.cos(2 * np.pi * kk * t) for kk in k)
    assert excite.crest_factor(zero) == pytest.approx(np.sqrt(2 * F), rel=1e-12)
    h = excite.log_lines(4.0, 1000.0, 30, 5000, 1e-4)  # sparse log-spaced lines: still well below zero phases
    assert excite.crest_factor(excite.multisine(h, 1.0, 5000)) < 0.6 * np.sqrt(2 * len(h))


def test_band_comes_from_the_stage():
    band = excite.design_band(_short(duration=0.5))
    poles = band["poles"]
    p = js.get_preset("realistic").plant
    assert poles["electrical"] == pytest.approx(float(p.R) / (2 * np.pi * float(p.L)))
    assert poles["ideal model 1"] == pytest.approx(250 / (2 * np.pi))  # 10 s^2 + 5000 s + 625000: double -250
    assert sorted([poles["surface 1"], poles["surface 2"]]) == pytest.approx([1500 / (2 * np.pi), 3500 / (2 * np.pi)])
    assert band["f_lo"] == pytest.approx(250 / (2 * np.pi) / 10) and band["f_hi"] == 1000.0  # Nyquist / 5


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    d = tmp_path_factory.mktemp("exc")
    assert cli.main(["excite", "--preset", "realistic", *DUR, "--seed", "2", "--max-error", "5e-7",
                     "--out", str(d / "e.csv")]) == 0
    assert cli.main(["gains", "--preset", "realistic", "--out", str(d / "g.json")]) == 0
    return d


def test_closed_loop_with_the_dither_stays_within_the_reported_limits(designed):
    exc = excite.read_excitation(designed / "e.csv")
    lv = exc.meta["levels"]
    gains, plant, cfg = _short(duration=0.3)
    key = jax.random.PRNGKey(2)
    base = js.simulate(gains, plant, cfg, key)
    traj = js.simulate(gains, plant, cfg, key, u_add=exc.u_add)
    max_u = float(np.max(np.abs(np.asarray(traj.u))))
    added = float(np.max(np.abs(np.asarray(traj.y) - np.asarray(base.y))))
    assert max_u == pytest.approx(lv["max_abs_u"], rel=1e-12) and max_u <= lv["u_limit"] == 0.8 * float(plant.u_max)
    assert added == pytest.approx(lv["added_error"], rel=1e-12) and added <= lv["max_error_limit"] == 5e-7
    assert added > 0.5 * 5e-7  # sized up to the limit, not far below it
    X = np.abs(np.fft.rfft(exc.u_add)) * 2 / len(exc)  # the file's dither: the lines of its metadata
    lines = np.rint(np.asarray(exc.meta["frequencies"]) * len(exc) * exc.dt).astype(int)
    np.testing.assert_allclose(X[lines], exc.meta["amplitude"], rtol=1e-9)
    assert np.delete(X, lines).max() < 1e-9 * X.max()


def test_simulate_and_the_real_loop_add_the_dither_the_same_way(designed):
    d = designed
    assert cli.main(["simulate", "--preset", "realistic", "--gains", str(d / "g.json"), *DUR, "--seed", "2",
                     "--excitation", str(d / "e.csv"), "--log-out", str(d / "run.npz")]) == 0
    log, exc = read_log(d / "run.npz"), excite.read_excitation(d / "e.csv")
    ctrl = realtime.Controller.from_json(d / "g.json")
    ctrl.start_log(len(log))
    for y, ua in zip(log.signals["y_meas"], exc.u_add):
        ctrl.step(y, ua)
    u = ctrl.log().signals["u"]
    assert np.max(np.abs(u - log.signals["u"])) <= 1e-9 * np.max(np.abs(log.signals["u"]))
    # the logged u is what was sent: it reaches the coil one period later
    np.testing.assert_allclose(log.signals["u_applied"][1:], log.signals["u"][:-1], rtol=0, atol=1e-14)


def test_a_dither_lowers_the_standard_errors_on_a_quiet_stage(tmp_path):
    truth = ["plant.m=0.1", "plant.c=0.35", "plant.L=0.022", "plant.a_hat=27.5", "plant.w_scale=-1.5e-6",
             "plant.ripple_amp=5e-4", "plant.noise_std=2e-10", "plant.quantum=0", "plant.delay=1", "controller.m=0.1"]
    stage = tmp_path / "quiet.json"
    assert cli.main(["stage", "--preset", "realistic", *sum((["--set", s] for s in truth), []), "--out", str(stage)]) == 0
    run = ["--stage", str(stage), "--duration", "0.5", "--seed", "11"]
    assert cli.main(["excite", *run, "--out", str(tmp_path / "e.csv")]) == 0
    assert cli.main(["simulate", *run, "--log-out", str(tmp_path / "plain.npz")]) == 0
    assert cli.main(["simulate", *run, "--excitation", str(tmp_path / "e.csv"), "--log-out", str(tmp_path / "dither.npz")]) == 0
    fit = ("c", "L", "a_hat", "w_scale", "ripple_amp")
    start = read_stage_file(stage)  # the errors where the information is evaluated: at the truth
    se = {k: identify(read_log(tmp_path / f"{k}.npz"), start, fit, IdentifyConfig()).std_errors
          for k in ("plain", "dither")}
    ratio = {p: se["plain"][p] / se["dither"][p] for p in fit}
    print("SE without / with the dither:", json.dumps({p: round(r, 2) for p, r in ratio.items()}))
    assert all(r > 1 for r in ratio.values()), ratio
    assert ratio["L"] > 10 and ratio["c"] > 2 and ratio["a_hat"] > 2, ratio  # the electrical pole and the damping


def test_bad_excitations_are_refused_by_name(designed, tmp_path, capsys):
    good = (designed / "e.csv").read_text().splitlines()
    meta = json.loads(good[1][len("# meta: "):])

    def variant(name, lines):
        p = tmp_path / f"{name}.csv"
        p.write_text("\n".join(lines) + "\n")
        return p

    def with_meta(**kw):
        return [good[0], "# meta: " + json.dumps({**meta, **kw}), *good[2:]]

    cases = {
        "schema": ([good[0].replace("/1", "/2"), *good[1:]], "line 1 must be '# jaxslider.excitation/1'"),
        "dt": (with_meta(dt=-1e-4), "meta.dt = -0.0001 must be a number > 0"),
        "freq": (with_meta(frequencies=[10.0, 6000.0]), "meta.frequencies must be a non-empty list"),
        "phases": (with_meta(phases="random"), "meta.phases = 'random' is not allowed"),
        "unknown": (with_meta(extra=1), "meta.extra is an unknown key"),
        "columns": ([*good[:2], "t,u", *good[3:]], "columns t,u (expected exactly t,u_add)"),
        "nan": ([*good[:3], "0,nan", *good[4:]], "column 'u_add' row 0: nan is not a finite number"),
        "time": ([*good[:4], "0.5,0", *good[5:]], "column 't' row 1"),
    }
    for name, (lines, fragment) in cases.items():
        path = variant(name, lines)
        with pytest.raises(excite.ExcitationFileError, match=None) as info:
            excite.read_excitation(path)
        msg = str(info.value)
        assert fragment in msg and str(path) in msg and "\n" not in msg, (name, msg)
    # the run must be the excitation's: length and dt, both named
    refused(capsys, ["simulate", "--preset", "realistic", "--duration", "0.2", "--excitation", designed / "e.csv",
                     "--log-out", tmp_path / "x.csv"], "--excitation", "3000 periods", "the run has 2000", folder=tmp_path)
    refused(capsys, ["simulate", "--preset", "realistic", "--duration", "0.6", "--dt", "2e-4", "--excitation",
                     designed / "e.csv"], "meta.dt = 0.0001 s", "controller.dt = 0.0002 s", folder=tmp_path)
    refused(capsys, ["simulate", "--preset", "realistic", *DUR, "--excitation", tmp_path / "nan.csv"], "nan.csv",
            "row 0", folder=tmp_path)
    for option, value, fragment in (("--max-error", "0", "(0, 0.01]"), ("--u-fraction", "1.5", "(0, 1]"),
                                    ("--lines", "0", "[1, 1000]"), ("--f-min", "-3", "(0, inf]")):
        refused(capsys, ["excite", *DUR, option, value, "--out", tmp_path / "o.csv"], option, fragment, folder=tmp_path)
    refused(capsys, ["excite", *DUR, "--f-min", "2000", "--out", tmp_path / "o.csv"], "band", "f_lo < f_hi",
            folder=tmp_path)
    refused(capsys, ["excite", *DUR, "--out", tmp_path / "o.txt"], "--out", ".csv", folder=tmp_path)
