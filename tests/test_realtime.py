"""The numpy real loop (issue 4): same law as controller.controller_step, without jax.

Fed the measured positions of a JAX closed-loop run, `realtime.Controller` must give that run's
commands to 1e-9 relative (max |u_np - u_jax| / max |u_jax|) over whole `paper` and `realistic`
runs; short runs cover every other branch of the law.
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxslider as js
from jaxslider import kernel, realtime
from jaxslider.gainsfile import write_gains_file
from jaxslider.loop import step_inputs
from jaxslider.presets import with_controller

TOL = 1e-9
REALTIME_PY = os.path.join(os.path.dirname(js.__file__), "realtime.py")


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def gains_file(tmp_path, preset, name="g.json"):
    gains, _, cfg = preset
    path = tmp_path / name
    write_gains_file(path, gains, cfg.controller, cfg.reference, {"note": "test_realtime"})
    return path


def replay(path, y_meas, signals=("u",), ref_samples=None):
    """Step the numpy controller through y_meas; ref_samples: (r, dr, ddr) arrays to use in place
    of its own reference generator."""
    ctrl = realtime.Controller.from_json(path)
    if ref_samples is not None:
        rows = np.stack([np.asarray(a) for a in ref_samples], axis=1).tolist()
        ctrl.reference = lambda k, t: tuple(rows[k])
    ctrl.reset()
    out = {s: np.empty(len(y_meas)) for s in signals}
    for i, y in enumerate(np.asarray(y_meas)):
        ctrl.step(y)
        for s in signals:
            out[s][i] = getattr(ctrl, s)
    return out


@pytest.mark.parametrize("name", ["paper", "realistic"])
def test_whole_run_matches_the_jax_simulation(tmp_path, name):
    preset = js.get_preset(name)
    assert preset.config.n_periods == 20000
    traj = js.simulate(*preset)
    path = gains_file(tmp_path, preset)
    out = replay(path, traj.y_meas, ("u", "f_u", "s", "y_star"))
    err = rel(out["u"], traj.u)
    print(f"{name}: numpy vs JAX u relative difference {err:.3g} over {len(out['u'])} periods")
    assert err <= TOL
    # the other signals follow (looser: f_u and s hold the cancelling terms the text explains)
    assert rel(out["f_u"], traj.f_u) <= 1e-6
    assert rel(out["s"], traj.s) <= 1e-8
    # run() is reset() + step over the sequence
    ctrl = realtime.Controller.from_json(path)
    assert np.array_equal(ctrl.run(np.asarray(traj.y_meas)), out["u"])
    assert np.array_equal(ctrl.run(np.asarray(traj.y_meas)), out["u"])


def _dur(preset, seconds):
    return preset._replace(config=dataclasses.replace(preset.config, duration=seconds))


def _variant(name):
    p = js.get_preset("paper")
    shape = p.config.controller.shape
    if name == "filtered":
        return with_controller(_dur(p, 0.3), differentiator="filtered")
    if name == "literal surface":
        return with_controller(_dur(p, 0.1), surface="literal")
    if name == "static conversion":  # unstable on this plant after ~0.03 s: a short run
        return with_controller(_dur(p, 0.02), force_to_voltage="static")
    if name == "force output (nominal)":
        return _dur(js.get_preset("nominal"), 0.02)
    if name == "ideal_init plant":
        q = _dur(p, 0.3)
        return with_controller(q._replace(config=dataclasses.replace(q.config, y0=2e-5)), ideal_init="plant")
    if name == "no compensation":
        return with_controller(_dur(p, 0.3), compensation=False)
    if name in ("zoh ideal model", "zoh ideal model, plant init"):
        q = _dur(p, 0.3)
        if name.endswith("plant init"):
            return with_controller(q._replace(config=dataclasses.replace(q.config, y0=2e-5)), ideal_model="zoh",
                                   ideal_init="plant")
        return with_controller(q, ideal_model="zoh")
    if name == "filtered, sine reference":  # the filter starts on the ramp of slope -r'(0)
        q = with_controller(_dur(p, 0.3), differentiator="filtered")
        return q._replace(config=dataclasses.replace(q.config, reference=js.Reference(kind="sine", offset=5e-4)))
    if name.startswith("shape adaptation"):  # 'component' (the default) or 'pooled' kurtosis (Eq. 40)
        statistic = "pooled" if name.endswith("pooled") else "component"
        q = with_controller(_dur(p, 0.3), shape=shape._replace(adapt_sigma=True, adapt_gamma=True, statistic=statistic))
        return q._replace(gains=q.gains._replace(eta_gamma=jnp.asarray(100.0)))
    if name == "normal centres":
        return with_controller(_dur(p, 0.3), centres="normal", n_centres=50, centre_seed=3)
    if name == "sine reference":
        q = _dur(p, 0.3)
        return q._replace(config=dataclasses.replace(q.config, reference=js.Reference(kind="sine", offset=5e-4)))
    if name == "scurve reference":
        q = _dur(p, 0.2)
        return q._replace(config=dataclasses.replace(q.config, reference=js.Reference(kind="scurve")))
    if name in ("dob observer", "eso observer"):  # a whole 2 s paper run (issue 16 item 2)
        return with_controller(p, observer=name.split()[0])
    if name == "eso observer, realistic":  # delay, saturation, quantised y
        return with_controller(js.get_preset("realistic"), observer="eso")
    if name == "dob observer, filtered, plant init":
        q = with_controller(_dur(p, 0.3), observer="dob", differentiator="filtered", ideal_init="plant")
        return q._replace(config=dataclasses.replace(q.config, y0=2e-5))
    raise KeyError(name)


VARIANTS = ["filtered", "literal surface", "static conversion", "force output (nominal)", "ideal_init plant",
            "no compensation", "zoh ideal model", "zoh ideal model, plant init", "filtered, sine reference",
            "shape adaptation", "shape adaptation, pooled", "normal centres", "sine reference", "scurve reference",
            "dob observer", "eso observer", "eso observer, realistic", "dob observer, filtered, plant init"]


def _jax_reference(preset, traj):
    """The reference samples of the rollout, as XLA computed them (it contracts the S-curve's
    polynomial into fused multiply-adds, so they differ from the generator's in the last bits at
    ~1/6 of the periods; test_reference_generator_matches_reference_py bounds that difference)."""
    inp = jax.jit(step_inputs, static_argnums=1)(preset.plant, preset.config, jax.random.PRNGKey(0))
    assert np.array_equal(np.asarray(inp.r), np.asarray(traj.r))
    return inp.r, inp.dr, inp.ddr


@pytest.mark.parametrize("name", VARIANTS)
def test_every_branch_matches_the_jax_simulation(tmp_path, name):
    preset = _variant(name)
    traj = js.simulate(*preset)
    # With the exact ideal model y* = r, so e = y - r carries r's last bits into e'' and ds/dt: the
    # S-curve law is compared on the rollout's own reference samples (the sine and Eq. 45 are
    # generated bit-identically, in the phase form k (omega dt)).
    ref_samples = _jax_reference(preset, traj) if name == "scurve reference" else None
    out = replay(gains_file(tmp_path, preset), traj.y_meas, ("u", "gamma", "sigma", "delta_hat"), ref_samples)
    assert rel(out["u"], traj.u) <= TOL, rel(out["u"], traj.u)
    assert rel(out["gamma"], traj.gamma) <= 1e-12
    assert rel(out["sigma"], traj.sigma) <= 1e-12
    if name.startswith("shape adaptation"):  # Eq. 42 really moved gamma, and sigma followed the moments
        g = np.asarray(traj.gamma)
        assert g.max() - g.min() > 1.0 and np.ptp(np.asarray(traj.sigma)) > 0.1
    if name == "no compensation":
        assert np.max(np.abs(out["delta_hat"])) > 0  # estimated, not used
    if "observer" in name:
        # delta_hat is small beside the terms it is the difference of (DOB: w^2 m y ~ 1e5 x delta_hat)
        assert rel(out["delta_hat"], traj.delta_hat) <= 1e-7, rel(out["delta_hat"], traj.delta_hat)
        print(f"{name}: numpy vs JAX u {rel(out['u'], traj.u):.3g}, delta_hat {rel(out['delta_hat'], traj.delta_hat):.3g} "
              f"over {len(out['u'])} periods")


def test_realtime_does_not_import_jax(tmp_path):
    path = gains_file(tmp_path, js.get_preset("paper"))
    code = textwrap.dedent(f"""
        import importlib.util, sys
        spec = importlib.util.spec_from_file_location("realtime", {REALTIME_PY!r})
        rt = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(rt)
        c = rt.Controller.from_json({str(path)!r})
        u = [c.step(0.0) for _ in range(50)]
        st = rt.step_time(c, 200)
        bad = sorted(m for m in sys.modules if m == "jax" or m.startswith(("jax.", "jaxlib", "jaxslider")))
        print("imported:", bad)
        assert not bad, bad
        print("ok", st["mean"] > 0)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "ok True" in res.stdout


def test_kernel_matches_kernel_py_including_on_a_centre(tmp_path):
    cfg = js.ControllerConfig(n_centres=9, grid_extent=1.5)  # centres on -1.5, 0, 1.5
    p = js.get_preset("paper")
    path = tmp_path / "g.json"
    write_gains_file(path, p.gains, cfg, p.config.reference, {})
    ctrl = realtime.Controller.from_json(path)
    rng = np.random.default_rng(0)
    points = [(0.0, 0.0), (1.5, -1.5)] + [tuple(x) for x in rng.normal(size=(20, 2))]
    for sigma, gamma in ((0.1, 2.0), (0.7, 1.0), (0.3, 0.45), (1.3, 6.0)):
        for x0, x1 in points:
            got = ctrl._kernel(x0, x1, sigma, gamma).copy()
            want = np.asarray(kernel.generalized_gaussian(jnp.array([x0, x1]), jnp.asarray(ctrl.centres), sigma, gamma))
            # exp(-q) with q up to ~700 carries q ulps; XLA flushes subnormal results to zero
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=np.finfo(float).tiny)
    assert ctrl._kernel(0.0, 0.0, 0.1, 2.0)[4] == 1.0


def test_special_functions_match_kernel_py():
    for g in (0.3, 0.5, 1.0, 1.7, 2.0, 3.3, 8.0):
        assert realtime.kurtosis(g) == pytest.approx(float(kernel.kurtosis(g)), rel=1e-13)
        assert realtime.dkurtosis_dinvgamma(g) == pytest.approx(float(kernel.dkurtosis_dinvgamma(g)), rel=1e-12)
        assert realtime.shape_factor(g) == pytest.approx(float(kernel.shape_factor(g)), rel=1e-14)
    for x in (-2.5, -1e-3, 0.0, 1e-300, 0.3, 7.0):
        for pw in (0.7, 0.8, 1.0):
            assert realtime.signed_power(x, pw) == pytest.approx(np.sign(x) * abs(x) ** pw, rel=1e-14)
    for n in range(1, 9):
        assert realtime.ipow(0.37, n) == pytest.approx(0.37**n, rel=1e-15)


def test_reference_generator_matches_reference_py():
    dt = 1e-4
    k = np.arange(0, 20000, 7)
    for ref in (js.Reference(), js.Reference(kind="sine", amplitude=2e-4, freq=5.0, offset=1e-4),
                js.Reference(kind="scurve", distance=-1e-3, move_time=0.3, start=0.05)):
        gen = realtime.ReferenceGen(dataclasses.asdict(ref), dt)
        got = np.array([gen(int(i), int(i) * dt) for i in k])
        want = ref(jnp.asarray(k * dt))
        for j, w in enumerate((want.r, want.dr, want.ddr)):
            w = np.asarray(w)
            assert np.max(np.abs(got[:, j] - w)) <= 1e-13 * max(np.max(np.abs(w)), 1e-30)


def test_step_time_is_reported(tmp_path, capsys):
    ctrl = realtime.Controller.from_json(gains_file(tmp_path, js.get_preset("paper")))
    st = realtime.print_step_time(ctrl, 500)
    line = capsys.readouterr().out
    assert "realtime step over 500 periods: mean" in line and "us" in line
    assert 0 < st["median"] <= st["p99"] <= st["max"] and st["n_steps"] == 500
    assert ctrl.k_count == 0  # left reset


def test_step_does_not_allocate_arrays(tmp_path):
    ctrl = realtime.Controller.from_json(gains_file(tmp_path, js.get_preset("paper")))
    buffers = (ctrl.w, ctrl._kx, ctrl._b)
    ids = [id(b) for b in buffers]
    for i in range(100):
        ctrl.step(1e-3 * np.sin(i * 1e-3))
    assert [id(b) for b in (ctrl.w, ctrl._kx, ctrl._b)] == ids
    import tracemalloc
    tracemalloc.start()
    ctrl.step(1e-3)
    before = tracemalloc.take_snapshot()
    for i in range(200):
        ctrl.step(1e-3 * np.cos(i * 1e-3))
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 20_000, grown  # nothing that scales with the number of steps or centres


def test_bad_files_are_refused(tmp_path):
    path = gains_file(tmp_path, js.get_preset("paper"))
    text = path.read_text()
    bad = tmp_path / "bad.json"
    bad.write_text(text.replace('"jaxslider.gains/1"', '"jaxslider.gains/9"'))
    with pytest.raises(ValueError, match="expected 'jaxslider.gains/1'"):
        realtime.Controller.from_json(bad)
    bad.write_text(text.replace('"K1": 500.0', '"K1": NaN'))
    with pytest.raises(ValueError, match="NaN"):
        realtime.Controller.from_json(bad)
    bad.write_text(text.replace('"K1": 500.0,', ''))
    with pytest.raises(ValueError, match="gains.K1 is missing"):
        realtime.Controller.from_json(bad)
