"""Identification (jaxslider/identify.py, `jaxslider identify`; issue 15 item 4) against known truth:
logs simulated by `jaxslider simulate --log-out` from stages far from the presets, with sensor noise,
the quantiser and one period of delay, fitted from the realistic preset's values."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslider import cli
from jaxslider.identify import IdentifyConfig, _coords, _make_jacobian, applied_input, identify
from jaxslider.logs import read_log
from jaxslider.plant import rk4_period
from jaxslider.presets import get_preset
from jaxslider.stage import read_stage_file

from test_bad_input import refused

# far from every preset: heavier payload, three times the air-film damping, a weaker magnet, a
# softer magnetic spring, more ripple, 3 nm noise, 1 nm quantum, one period of delay
TRUTH = ["plant.m=0.1", "plant.c=0.35", "plant.L=0.022", "plant.a_hat=27.5", "plant.w_scale=-1.5e-6",
         "plant.ripple_amp=5e-4", "plant.noise_std=3e-9", "plant.quantum=1e-9", "plant.delay=1",
         "controller.m=0.1"]  # m is known (weighed): the controller and the fit both use it


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    d = tmp_path_factory.mktemp("id")
    assert cli.main(["stage", "--preset", "realistic", *sum((["--set", s] for s in TRUTH), []),
                     "--out", str(d / "truth.json")]) == 0
    assert cli.main(["simulate", "--stage", str(d / "truth.json"), "--duration", "0.5", "--seed", "11",
                     "--log-out", str(d / "run.npz")]) == 0
    assert cli.main(["stage", "--preset", "realistic", "--set", "plant.m=0.1", "--set", "plant.delay=1",
                     "--out", str(d / "start.json")]) == 0
    return d


def test_rk4_forward_mode_form_is_the_same_integrator():
    p = get_preset("realistic").plant
    x = jnp.array([1e-3, 2e-3, 1e-2])
    a = rk4_period(p, 0.1, x, 0.7, 1e-4, 4)
    b = rk4_period(p, 0.1, x, 0.7, 1e-4, 4, forward_mode=True)
    np.testing.assert_array_equal(a, b)
    jax.jvp(lambda x: rk4_period(p, 0.1, x, 0.7, 1e-4, 4, forward_mode=True), (x,), (x,))  # forward mode goes through


def test_residual_jacobian_matches_central_differences(experiment):
    log = read_log(experiment / "run.npz")
    start = read_stage_file(experiment / "start.json")
    fit = ("c", "L", "a_hat", "w_scale", "ripple_amp")
    coords = _coords(start.plant, fit)
    normal, cost = _make_jacobian(start.plant, coords, log.dt, 4, False)
    ua = applied_input(log.signals["u"], 1, 10.0)
    idx = np.arange(100, 300)[None, :]
    x0 = jnp.asarray([[log.signals["y_meas"][100], 0.0, 0.0]])
    data = (x0, jnp.asarray(log.signals["t"][idx]), jnp.asarray(ua[idx]), jnp.asarray(log.signals["y_meas"][idx]), 1.0)
    z, s = np.full(len(fit), 0.01), np.zeros((1, 3))
    _, AtA, AtB, BtB, Atr, Btr, r = normal(z, s, *data)
    # J^T r from the normal terms against -0.5 d(cost)/dz by central differences (cost = sum r^2)
    for j in range(len(fit)):
        h = 1e-6
        e = np.zeros(len(fit))
        e[j] = h
        fd = -(float(cost(z + e, s, *data)[0]) - float(cost(z - e, s, *data)[0])) / (4 * h)
        assert float(Atr[j]) == pytest.approx(fd, rel=1e-5), fit[j]
    for a in range(3):
        h = 1e-6
        e = np.zeros((1, 3))
        e[0, a] = h
        fd = -(float(cost(z, s + e, *data)[0]) - float(cost(z, s - e, *data)[0])) / (4 * h)
        assert float(Btr[0, a]) == pytest.approx(fd, rel=1e-5, abs=1e-9 * abs(fd) + 1e-12)


FIT = ("c", "L", "a_hat", "w_scale", "ripple_amp")  # with m known: every parameter the truth changes


@pytest.fixture(scope="module")
def identified(experiment):
    """`jaxslider identify` of the experiment: (fitted stage, spec, report) paths."""
    out, spec, rep = experiment / "fitted.json", experiment / "spec.json", experiment / "rep.json"
    assert cli.main(["identify", "--log", str(experiment / "run.npz"), "--stage", str(experiment / "start.json"),
                     "--fit", ",".join(FIT), "--out", str(out), "--spec-out", str(spec), "--report", str(rep)]) == 0
    return out, spec, rep


def test_known_stage_is_recovered_within_three_standard_errors(experiment, identified):
    truth = read_stage_file(experiment / "truth.json")
    start = read_stage_file(experiment / "start.json")
    r = json.loads(identified[2].read_text())
    for name in FIT:
        true, est, se = float(getattr(truth.plant, name)), r["estimates"][name], r["std_errors"][name]
        start_err = abs(float(getattr(start.plant, name)) - true)
        assert abs(est - true) <= 3 * se, (name, true, est, se)
        assert 3 * se < 0.5 * start_err or start_err == 0, (name, se, start_err)  # and informative
    assert r["noise_std_m"] == pytest.approx(3e-9, rel=0.1)  # the sensor's noise, from the residual
    assert r["held_out"]["fit_percent"] >= 95 and r["held_out"]["residual_rms_m"] < 4e-9
    assert not any("not determined" in w for w in r["warnings"])
    # the fitted stage: estimates in the plant and in the controller's nominal model
    fitted = read_stage_file(identified[0])
    assert float(fitted.plant.L) == r["estimates"]["L"] and fitted.nominal["L"] == r["estimates"]["L"]


def test_inseparable_parameters_are_reported(experiment):
    """y is exactly unchanged when m, c, W' and every force scale by a and R, L by 1/a (the current
    scales by a): fitted together with every force, m, R and the rest are reported as not determined,
    with an infinite standard error."""
    log = read_log(experiment / "run.npz")
    fit = ("m", "c", "R", "L", "a_hat", "w_scale", "ripple_amp", "coulomb")  # every force of this stage
    res = identify(log, read_stage_file(experiment / "start.json"), fit, IdentifyConfig(segment=500))
    undetermined = [w for w in res.report["warnings"] if w.startswith("not determined")]
    assert len(undetermined) == 1 and all(n in undetermined[0] for n in ("m", "R", "L", "w_scale"))
    assert np.isinf(res.std_errors["m"]) and np.isinf(res.std_errors["R"])


def test_cli_writes_stage_spec_and_report_that_tune_and_robustness_take(experiment, identified, tmp_path, capsys):
    out, spec, rep = identified
    report = json.loads(rep.read_text())
    s = json.loads(spec.read_text())
    assert s["params"]["L"]["std"] == pytest.approx(report["std_errors"]["L"] / report["estimates"]["L"])
    assert cli.main(["robustness", "--stage", str(out), "--spec", str(spec), "--realizations", "2", "--duration",
                     "0.02", "--compare", "paper", "--no-progress", "--out", str(tmp_path / "r.json")]) == 0
    capsys.readouterr()
    base = ["identify", "--log", experiment / "run.npz", "--out", tmp_path / "x.json"]
    refused(capsys, [*base, "--fit", "c,delay"], "fit", "'delay'", folder=tmp_path)
    refused(capsys, [*base, "--fit", "c,c"], "fit", "twice", folder=tmp_path)
    refused(capsys, [*base, "--segment", "10"], "segment", "[20, 100000]", folder=tmp_path)
    refused(capsys, [*base, "--segment", "6000"], "fewer than one segment", folder=tmp_path)
    refused(capsys, [*base, "--holdout", "1"], "holdout", folder=tmp_path)
    refused(capsys, [*base, "--set", "controller.differentiator=filtered"], "not part of a stage", folder=tmp_path)
    refused(capsys, ["identify", "--log", tmp_path / "absent.npz", "--out", tmp_path / "x.json"], "absent.npz",
            folder=tmp_path)
    refused(capsys, [*base[:-1], experiment / "run.npz"], "--out", folder=tmp_path)
    force = tmp_path / "force.json"
    assert cli.main(["stage", "--preset", "nominal", "--out", str(force)]) == 0
    capsys.readouterr()
    refused(capsys, [*base, "--stage", force, "--fit", "c"], "u is in V", "'force'", folder=tmp_path)


def test_compare_tells_the_true_stage_from_a_wrong_one(experiment, tmp_path, capsys):
    """jaxslider compare (issue 15 item 5): the stage that made the log replays it to the sensor's
    noise (white residual) and, with its controller, reproduces the logged u exactly (same noise
    seed); the starting stage leaves a residual far above the noise."""
    from jaxslider.compare import compare
    true = compare(experiment / "run.npz", experiment / "truth.json")
    r = true.report["replay"]
    assert 0.9 < r["residual_over_noise"] < 1.1 and r["fit_percent"] > 99.99
    assert r["psd_peak_over_white"] < 3  # no structure left in the residual's spectrum
    assert true.report["closed_loop"]["u_fit_percent"] == pytest.approx(100, abs=1e-6)
    wrong = compare(experiment / "run.npz", experiment / "start.json")
    assert wrong.report["replay"]["residual_over_noise"] > 20
    assert cli.main(["compare", "--log", str(experiment / "run.npz"), "--stage", str(experiment / "truth.json"),
                     "--plot", str(tmp_path / "c.png"), "--report", str(tmp_path / "c.json")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 10000 and json.loads((tmp_path / "c.json").read_text())["replay"]
    capsys.readouterr()
    refused(capsys, ["compare", "--log", experiment / "run.npz", "--stage", experiment / "truth.json", "--plot",
                     tmp_path / "c.svg"], "--plot", ".png", folder=tmp_path)
    refused(capsys, ["compare", "--log", experiment / "run.npz", "--stage", tmp_path / "none.json"], "none.json",
            folder=tmp_path)


def test_y_cannot_tell_the_mechanical_from_the_electrical_scale(experiment):
    """The invariance behind the default fit (m and R measured): m, c, W' and every force times a,
    R and L over a, leave the replayed y unchanged (the current scales by a)."""
    from jaxslider.identify import replay
    from jaxslider.stage import Stage
    truth = read_stage_file(experiment / "truth.json")
    base = replay(read_log(experiment / "run.npz"), truth, 500)
    p = truth.plant
    for a in (1.1, 1.3):
        q = p._replace(m=p.m * a, c=p.c * a, w_scale=p.w_scale * a, ripple_amp=p.ripple_amp * a,
                       coulomb=p.coulomb * a, dist_const=p.dist_const * a, dist_amp=p.dist_amp * a, R=p.R / a, L=p.L / a)
        scaled = replay(read_log(experiment / "run.npz"), Stage(q, truth.actuator, truth.nominal, {}), 500)
        np.testing.assert_allclose(scaled.y_sim, base.y_sim, rtol=0, atol=1e-13)  # 1e-4 nm: the fits stopping
    moved = replay(read_log(experiment / "run.npz"), Stage(p._replace(m=p.m * 1.1), truth.actuator, truth.nominal, {}),
                   500)
    assert moved.residual_rms > 5 * base.residual_rms  # m alone is seen


def test_a_missing_force_is_reported_from_the_residual(experiment, identified):
    """Fitting without ripple_amp (the hidden stage has 2.5x the start's ripple) leaves a coloured
    residual far above the noise: reported; with it the residual is white and nothing is said."""
    log = read_log(experiment / "run.npz")
    res = identify(log, read_stage_file(experiment / "start.json"), ("c", "L", "a_hat", "w_scale"),
                   IdentifyConfig(segment=500))
    assert res.report["residual_lag1_autocorrelation"] > 0.9
    assert any(w.startswith("the residual is not white") for w in res.report["warnings"])
    good = json.loads(identified[2].read_text())
    assert abs(good["residual_lag1_autocorrelation"]) < 0.1 and not any("residual" in w for w in good["warnings"])
