"""The closed loop (jaxslider/loop.py, presets.py) against the error dynamics the design
prescribes (python-control and closed forms), the paper's claims, and NaN reporting."""
import dataclasses
import functools
import math
import re

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxslider  # noqa: F401  (enables float64)
from jaxslider import presets
from jaxslider.reference import Reference
from jaxslider.loop import RolloutError, Trajectory, _rollout_jit, first_nonfinite, simulate

Y0 = 1e-5  # initial offset [m]
DTS = (1e-4, 5e-5, 2.5e-5)
STILL = Reference(kind="sine", amplitude=0.0, offset=3e-4)  # r = 3e-4 m, constant
SHORT = 0.02  # [s]: both error poles (-1500, -3500; -250 double) have decayed by then
KEY = jax.random.PRNGKey(0)


def _own_first_nonfinite(traj):
    """Earliest period with any non-finite signal, and the set of signals bad there (or None)."""
    firsts = {}
    for name in Trajectory._fields:
        bad = ~np.isfinite(np.asarray(getattr(traj, name)))
        if bad.any():
            firsts[name] = int(np.flatnonzero(bad)[0])
    if not firsts:
        return None
    k = min(firsts.values())
    return k, {n for n, kk in firsts.items() if kk == k}


def _all_finite(traj):
    return _own_first_nonfinite(traj) is None


@functools.lru_cache(maxsize=None)
def nominal_setup(ideal_init, dt, ideal_model="exact"):
    """Nominal plant (Delta = 0), compensation and switching off, constant reference, offset Y0."""
    p = presets.with_controller(presets.nominal(), compensation=False, dt=dt, ideal_init=ideal_init,
                                ideal_model=ideal_model)
    z = jnp.asarray(0.0, jnp.float64)  # strongly typed like the preset gains: no retrace
    gains = p.gains._replace(K1=z, K2=z, Delta_bar=z)
    cfg = dataclasses.replace(p.config, y0=Y0, duration=SHORT, reference=STILL)
    return gains, p.plant, cfg


@functools.lru_cache(maxsize=None)
def nominal_run(ideal_init, dt, ideal_model="exact"):
    return simulate(*nominal_setup(ideal_init, dt, ideal_model))


def test_plant_error_follows_designed_dynamics():
    """e = y - y* obeys e'' + p5 e' + p4 e = 0 from e(0) = Y0, e'(0) = 0 (Eq. 33 with Delta = 0)."""
    errs = []
    for dt in DTS:
        gains, _, _ = nominal_setup("reference", dt)
        tr = nominal_run("reference", dt)
        t = np.asarray(tr.t)
        sys = control.ss([[0.0, 1.0], [-float(gains.p4), -float(gains.p5)]], [[0.0], [0.0]], [[1.0, 0.0]], [[0.0]])
        oracle = np.asarray(control.initial_response(sys, T=t, X0=[Y0, 0.0]).outputs)
        e = np.asarray(tr.y - tr.y_ideal)
        assert np.all(np.asarray(tr.y_ideal) == STILL.offset)  # ideal model at rest at r
        errs.append(np.max(np.abs(e - oracle)))
    errs = np.array(errs)
    # First order in dt (backward-difference e' and the zero-order hold): halving dt halves the error.
    ratios = errs[:-1] / errs[1:]
    assert np.all((ratios > 1.8) & (ratios < 2.4)), (errs, ratios)
    assert errs[-1] < 0.025 * Y0, errs  # ~700 dt Y0: 1.8 % of Y0 at 25 us


@pytest.mark.parametrize("ideal_model", ["exact", "zoh"])
def test_ideal_model_follows_designed_dynamics(ideal_model):
    """e* = y* - r obeys p3 e*'' + p2 e*' + p1 e* = 0 from e*(0) = Y0 (ideal model starts at the sample):
    to rounding with 'exact' (the closed loop discretised exactly), to first order in dt with 'zoh'
    (Eq. 3 open loop with f_u* held: discrete poles at -226 and -284 rad/s instead of -250, -250)."""
    errs, plant_errs = [], []
    for dt in DTS:
        gains, _, _ = nominal_setup("plant", dt, ideal_model)
        tr = nominal_run("plant", dt, ideal_model)
        t = np.asarray(tr.t)
        p1, p2, p3 = float(gains.p1), float(gains.p2), float(gains.p3)
        assert p2**2 == pytest.approx(4 * p1 * p3)  # Table 1: a double pole at -p2 / (2 p3) = -250
        a = p2 / (2 * p3)
        oracle = Y0 * (1 + a * t) * np.exp(-a * t)  # e*(0) = Y0, e*'(0) = 0
        es = np.asarray(tr.y_ideal - tr.r)
        errs.append(np.max(np.abs(es - oracle)))
        plant_errs.append(np.max(np.abs(np.asarray(tr.y - tr.y_ideal))))
    errs, plant_errs = np.array(errs), np.array(plant_errs)
    if ideal_model == "exact":
        assert np.all(errs < 1e-12 * Y0), errs
        # the plant starts on the ideal model and Delta = 0, but its force is held over the period
        # while the ideal model's is not: e = y - y* is first order in dt (~1.8e-4 Y0 at 100 us)
        ratios = plant_errs[:-1] / plant_errs[1:]
        assert np.all((ratios > 1.8) & (ratios < 2.2)) and plant_errs[0] < 5e-4 * Y0, (plant_errs, ratios)
    else:
        ratios = errs[:-1] / errs[1:]
        assert np.all((ratios > 1.8) & (ratios < 2.2)), (errs, ratios)
        assert errs[-1] < 2e-3 * Y0, errs
        # both the plant and this ideal model hold f over the period: e = y - y* stays 0 up to the
        # difference between RK4 and the exact ZOH (~(h sqrt(k/m))^5): far below 1e-6 Y0
        assert np.all(plant_errs < 1e-6 * Y0), plant_errs


# ---- the paper preset: Figure 5's claims --------------------------------------------------

@functools.lru_cache(maxsize=None)
def paper_run(compensation):
    return simulate(*presets.with_controller(presets.paper(), compensation=compensation))


@pytest.mark.parametrize("comp", [True, False])
def test_paper_preset_tracks(comp):
    tr = paper_run(comp)
    assert _all_finite(tr)
    assert len(tr.t) == 20000  # 2 s at 10 kHz
    e = np.asarray(tr.y - tr.r)[1:]
    assert np.max(np.abs(e)) <= 1e-6  # "perfect tracking": below 1 um after the first period
    # The estimate is bounded by the quantity it estimates: 10 x max |Delta| leaves room for the
    # observer's transient overshoot, and is far below the paper's literal blow-up (1e8 N).
    assert np.max(np.abs(np.asarray(tr.delta_hat))) <= 10 * np.max(np.abs(np.asarray(tr.delta)))


def test_paper_compensation_does_not_hurt():
    rms = {c: float(np.sqrt(np.mean(np.asarray(paper_run(c).y - paper_run(c).r)[1:] ** 2))) for c in (True, False)}
    assert rms[True] <= rms[False], rms


def test_delta_zero_in_nominal_nonzero_in_paper():
    p = presets.nominal()
    cfg = dataclasses.replace(p.config, duration=0.5)  # one period of Eq. 45
    tr = simulate(p.gains, p.plant, cfg)
    dt, k = cfg.controller.dt, float(p.plant.k_spring)
    # Nominal plant m y'' = -c y' - k y + f_u exactly, so m dv = -c dy - k int y dt + f_u dt over a
    # period and the measured delta = k ((y0 + y1)/2 - (1/dt) int y dt) is the trapezoid error
    # <= k dt^2 / 12 max|y''| (RK4's error and rounding are ~1e-15 N).
    a_max = np.max(np.abs(np.diff(np.asarray(tr.v)))) / dt
    bound = k * dt**2 / 12 * a_max
    d = np.max(np.abs(np.asarray(tr.delta)))
    assert d <= 1.2 * bound + 1e-13, (d, bound)
    assert d <= 1e-8
    # the paper plant (coil dynamics, nonlinear flux and W') is not the nominal model
    assert np.max(np.abs(np.asarray(paper_run(True).delta)[1:])) > 1e-5


# ---- the paper's literal dictionary (PAPER-NOTES 3) ----------------------------------------

def _literal_dictionary(eps_norm):
    return presets.with_controller(presets.paper(), centres="normal", state_scale=(1.0, 1.0),
                                   state_offset=(0.0, 0.0), eps_norm=eps_norm)


def _bounded(tr):
    e = np.asarray(tr.y - tr.r)[1:]
    return (np.max(np.abs(np.asarray(tr.delta_hat))) <= 10 * np.max(np.abs(np.asarray(tr.delta)))
            and np.max(np.abs(e)) <= 1e-6)


def _assert_reported(setup, tr):
    """simulate raises RolloutError naming the first non-finite signal and its time."""
    k, names = _own_first_nonfinite(tr)
    dt = setup[2].controller.dt
    with pytest.raises(RolloutError) as info:
        simulate(*setup)
    msg = str(info.value)
    named = re.search(r"signal '(\w+)'", msg)
    assert named and named.group(1) in names, (msg, names)
    when = re.search(r"t = ([0-9.eE+-]+) s", msg)
    assert when and float(when.group(1)) == pytest.approx(k * dt, rel=1e-5, abs=1e-12), (msg, k)
    assert first_nonfinite(tr) == (named.group(1), k)


def test_literal_dictionary_regularised_stays_bounded():
    setup = _literal_dictionary(1e-3)
    tr = simulate(*setup)
    assert _all_finite(tr) and _bounded(tr)


def test_literal_dictionary_unregularised_bounded_or_reported():
    setup = _literal_dictionary(0.0)
    tr = _rollout_jit(*setup, KEY)  # the same compiled rollout simulate uses
    if _own_first_nonfinite(tr) is None:
        assert first_nonfinite(tr) is None
        tr2 = simulate(*setup)
        assert _bounded(tr2)
    else:
        _assert_reported(setup, tr)


def test_divergence_is_reported_with_signal_and_time():
    gains, plant, cfg = nominal_setup("reference", DTS[0])
    gains = gains._replace(p5=jnp.asarray(-1e8, jnp.float64))  # anti-damping: grows ~1e4x per period
    setup = (gains, plant, cfg)
    tr = _rollout_jit(gains, plant, cfg, KEY)
    bad = _own_first_nonfinite(tr)
    assert bad is not None and bad[0] < cfg.n_periods
    _assert_reported(setup, tr)


def test_the_loop_module_and_the_simulate_function_are_both_reachable():
    """Issue 14 item 7: the module was `jaxslider/simulate.py`, shadowed by the function that the
    package exports under the same name, so `import jaxslider.simulate` gave the function."""
    import importlib
    import types

    import jaxslider
    loop = importlib.import_module("jaxslider.loop")
    assert isinstance(loop, types.ModuleType) and loop.simulate is jaxslider.simulate
    assert callable(jaxslider.simulate) and not isinstance(jaxslider.simulate, types.ModuleType)
    for name in ("rollout", "SimConfig", "Trajectory", "RolloutError"):
        assert getattr(jaxslider, name) is getattr(loop, name)
