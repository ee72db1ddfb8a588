"""The PID baseline against the closed form of its error dynamics, and its interface."""
import dataclasses
import json

import jax
import numpy as np
import pytest
import scipy.linalg

from jaxslider.baseline import (LAW, PID_DEFAULT_GAINS, PID_DESIGN_POLES, PID_SPECS, PID_TUNED_GAINS, PIDGains,
                                pid_gains_from_poles, read_pid_gains)
from jaxslider.presets import get_preset
from jaxslider.reference import Reference
from jaxslider.loop import control_law, rollout

_jit_rollout = jax.jit(rollout, static_argnames="config")


def closed_form_error(t, gains, m, c, k, e0):
    """e(t) of e''' + (kd + c/m) e'' + (kp + k/m) e' + ki e = 0 (nominal plant, still reference,
    feedforward of r, not y), from e(0) = e0, e'(0) = 0, int e(0) = 0: exact matrix exponential."""
    a2, a1, a0 = float(gains.kd) + c / m, float(gains.kp) + k / m, float(gains.ki)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-a0, -a1, -a2]])
    x0 = np.array([0.0, e0, 0.0])  # (int e, e, e')
    return np.array([(scipy.linalg.expm(A * ti) @ x0)[1] for ti in t])


def test_pid_error_follows_its_characteristic_polynomial_and_converges_in_dt():
    gains, plant, cfg = get_preset("nominal")  # ideal force actuator: m y'' = -c y' - k y + f_u
    pg = pid_gains_from_poles((-60.0, -100.0, -150.0))
    y0 = 1e-6
    errs = []
    for dt in (1e-3, 1e-4, 1e-5):
        c = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, dt=dt), law="pid", duration=0.1,
                                y0=y0, reference=Reference(kind="sine", amplitude=0.0, offset=5e-4))
        tr = _jit_rollout(pg, plant, c, jax.random.PRNGKey(0))
        e = np.asarray(tr.r - tr.y)
        cc = c.controller
        e_ref = closed_form_error(np.asarray(tr.t), pg, cc.m, cc.c, cc.k, -y0)
        errs.append(np.max(np.abs(e - e_ref)) / y0)
    assert errs[-1] < 2e-3
    # first order in dt (backward differences, ZOH): each tenfold smaller dt, ~tenfold smaller error
    assert 5 < errs[0] / errs[1] < 20 and 5 < errs[1] / errs[2] < 20, errs


def test_default_gains_place_the_stated_poles():
    g = PID_DEFAULT_GAINS
    roots = np.sort(np.roots([1.0, float(g.kd), float(g.kp), float(g.ki)]).real)
    np.testing.assert_allclose(roots, np.sort(PID_DESIGN_POLES), rtol=1e-9)
    assert tuple(PID_SPECS) == PIDGains._fields
    for gains in (g, PID_TUNED_GAINS):
        for name in PIDGains._fields:
            PID_SPECS[name].check(name, float(getattr(gains, name)))


@pytest.mark.parametrize("preset", ["paper", "realistic"])
def test_pid_law_runs_through_the_loop_and_fills_the_smc_outputs(preset):
    gains, plant, cfg = get_preset(preset)
    assert control_law("pid") == LAW
    c = dataclasses.replace(cfg, law="pid", duration=0.05)
    tr = _jit_rollout(PID_DEFAULT_GAINS, plant, c, jax.random.PRNGKey(0))
    for name in ("delta_hat", "s", "sigma", "gamma"):
        assert np.all(np.asarray(getattr(tr, name)) == 0), name
    np.testing.assert_array_equal(np.asarray(tr.y_ideal), np.asarray(tr.r))
    e = np.asarray(tr.y - tr.r)[1:]
    assert np.all(np.isfinite(e)) and np.max(np.abs(e)) < 1e-6  # tracks the 2 mm stroke to < 1 um


def test_pid_voltage_uses_the_smc_force_to_voltage_conversion():
    # The static conversion u = R f_u / Phi(y) + Phi(y) v: recompute it from the logged signals.
    gains, plant, cfg = get_preset("paper")
    c = dataclasses.replace(cfg, law="pid", duration=0.01,
                            controller=dataclasses.replace(cfg.controller, force_to_voltage="static"))
    tr = _jit_rollout(PID_DEFAULT_GAINS, plant, c, jax.random.PRNGKey(0))
    cc = c.controller
    y = np.asarray(tr.y_meas)
    v = np.concatenate([[0.0], np.diff(y) / cc.dt])  # the backward-difference velocity, 0 at the start
    phi = cc.a_hat - cc.b_hat * (np.cosh(cc.k_hat * y) - 1.0)
    np.testing.assert_allclose(np.asarray(tr.u), cc.R * np.asarray(tr.f_u) / phi + phi * v, rtol=1e-9, atol=1e-12)


def test_pid_gains_file(tmp_path):
    p = tmp_path / "pid.json"
    p.write_text(json.dumps({"kp": 1e6, "ki": 1e8, "kd": 2e3}))
    g = read_pid_gains(p)
    assert float(g.kp) == 1e6 and float(g.omega_f) == float(PID_DEFAULT_GAINS.omega_f)
    for bad, pattern in (({"kp": 1, "ki": 1}, "missing pid gain 'kd'"), ({"kp": 1, "ki": 1, "kd": 1, "kx": 1}, "'kx'"),
                         ({"kp": -1, "ki": 1, "kd": 1}, "pid gain kp = -1")):
        p.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=pattern):
            read_pid_gains(p)
