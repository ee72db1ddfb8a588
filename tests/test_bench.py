"""`jaxslider bench --quick --json` (issue 7): the harness runs end to end and every figure it
reports is a finite positive number. Their sizes are benchmark results, not test assertions.
The harness's run (~40 s of compilation) is a benchmark's smoke test, marked slow as
tests/test_bench_tuners.py is: python3 -m pytest -m slow tests/test_bench.py"""
import json
import math

import numpy as np
import pytest

import jaxslider as js
from jaxslider import bench
from jaxslider.cli import main

FIGURES = ("rollout_steps_per_s", "rollout_compile_s", "mc_realization_steps_per_s", "grad_over_forward",
           "grad_peak_rss_gib", "ad_over_fd_speedup", "scan_over_numpy_loop", "scan_over_python_float_loop",
           "numpy_loop_steps_per_s", "python_float_loop_steps_per_s", "realtime_step_us",
           "float32_rollout_steps_per_s", "float32_max_abs_dy_m", "float32_rms_error_diff_m")


@pytest.fixture(scope="module")
def report():
    import contextlib
    import io
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["bench", "--quick", "--json"])
    assert rc == 0, err.getvalue()
    assert "Traceback" not in err.getvalue()
    return json.loads(out.getvalue())  # one JSON object and nothing else on stdout


@pytest.mark.slow
def test_every_figure_is_finite_and_positive(report):
    for key in FIGURES:
        v = report[key]
        assert isinstance(v, float) and math.isfinite(v) and v > 0, (key, v)
    for row in report["mc"]:
        assert math.isfinite(row["steps_per_s"]) and row["steps_per_s"] > 0, row
        assert row["finite_fraction"] == 1.0, row  # the paper realizations do not diverge
    assert report["quick"] is True
    # the batches ran on one device, and (a child process) on one CPU device per core
    devices = {row["devices"] for row in report["mc"]}
    assert devices == ({1, report["machine"]["nproc"]} if report["machine"]["nproc"] > 1 else {1})
    assert report["mc_best_devices"] in devices
    assert set(report["goals"]) == set(bench.GOALS)
    assert report["machine"]["nproc"] >= 1


@pytest.mark.slow
def test_the_loops_compared_are_the_same_closed_loop(report):
    # the numpy plant + realtime controller follow the JAX rollout to rounding (the SMC law amplifies
    # last-bit differences, so not to the last bit): the speed ratio compares the same computation
    assert report["numpy_loop_max_abs_dy_m"] < 1e-12
    assert report["python_float_loop_max_abs_dy_m"] < 1e-12
    # float32 loses accuracy but tracks: the error stays far below the 2 mm stroke
    assert report["float32_max_abs_dy_m"] < 1e-5


def test_numpy_plant_matches_plant_py():
    # the benchmark's numpy RK4 is plant.rk4_period (same equations), with every extra force on
    import jax.numpy as jnp
    from jaxslider.plant import rk4_period
    from jaxslider.presets import plant_params
    p = plant_params(ripple_amp=2e-4, ripple_phase=0.3, coulomb=5e-5, dist_const=1e-4, dist_amp=1e-4, dist_freq=20.0)
    x = np.array([3e-4, 2e-3, 0.05])
    want = np.asarray(rk4_period(p, jnp.asarray(0.0123), jnp.asarray(x), jnp.asarray(1.7), 1e-4, 4))
    for scalar in (False, True):
        got = np.asarray(bench.NumpyPlant(p, 4, scalar=scalar).period(0.0123, x if not scalar else tuple(x), 1.7, 1e-4))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)


@pytest.mark.slow
def test_table_prints_every_goal(report):
    text = bench.table(report)
    for key in bench.GOALS:
        assert key in text
