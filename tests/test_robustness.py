"""Monte Carlo study: reproducible bit for bit (seed, chunking, devices, hosts), metrics against
direct rollouts, divergence and saturation flags, histogram quantiles, and the command line."""
import dataclasses
import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxslider.cli import main
from jaxslider.metrics import summary
from jaxslider.presets import get_preset
from jaxslider.robustness import (Configuration, StudyConfig, bin_edges, error_codes, histogram_quantiles,
                                  noise_keys, run_configuration, run_study, strip_timings, study_keys)
from jaxslider.loop import rollout
from jaxslider.uncertainty import DEFAULT_SPECS, parse_spec, stack_plants

ARGS = ["robustness", "--preset", "realistic", "--duration", "0.02", "--realizations", "7", "--chunk", "3",
        "--compare", "paper,pid", "--seed", "3", "--no-progress"]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run_cli(tmp_path, name, extra=()):
    out = tmp_path / f"{name}.json"
    rc = main(ARGS + ["--out", str(out), *extra])
    assert rc == 0
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def reference_report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("robustness")
    plot = tmp / "fig.png"
    report = _run_cli(tmp, "ref", ["--plot", str(plot)])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return report


def _cli_subprocess(tmp_path, name, extra, env_extra):
    out = tmp_path / f"{name}.json"
    env = dict(os.environ, **env_extra)
    return out, subprocess.Popen([sys.executable, "-m", "jaxslider.cli", *ARGS, "--out", str(out), *extra],
                                 cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_report_layout(reference_report):
    r = reference_report
    assert r["count"] == 7 and r["seed"] == 3 and set(r["configurations"]) == {"paper", "pid"}
    assert r["devices"] == len(jax.devices())  # --devices auto (the default): every device there is
    for c in r["configurations"].values():
        for k in ("tracking_rms", "max_abs_error", "max_abs_voltage"):
            assert set(c[k]) == {"mean", "p50", "p95", "p99", "max"}
            assert c[k]["p50"] <= c[k]["p95"] <= c[k]["p99"] <= c[k]["max"]
        assert 0 <= c["saturated_fraction"] <= 1 and c["diverged_fraction"] == 0
        assert set(c["sensitivity"]) == set(DEFAULT_SPECS["realistic"].names)
        assert len(c["envelope"]["t"]) == len(c["envelope"]["p50"]) == 200
        assert sum(c["envelope"]["n"]) == 7 * 200  # every period of every realization, once
        assert c["timings"]["per_realization_s"] > 0


def test_same_seed_same_report_bit_for_bit(tmp_path, reference_report):
    again = _run_cli(tmp_path, "again")
    assert strip_timings(again) == strip_timings(reference_report)
    other = _run_cli(tmp_path, "other", ["--seed", "4"])
    assert other["configurations"]["paper"]["tracking_rms"] != reference_report["configurations"]["paper"]["tracking_rms"]


def test_four_devices_and_two_hosts_equal_one_device_bit_for_bit(tmp_path, reference_report):
    # CPU devices are made when jax starts, hence subprocesses: 4 asked of the CLI (jax_num_cpu_devices),
    # and 2 per process forced through XLA_FLAGS (which the CLI leaves alone)
    out4, p4 = _cli_subprocess(tmp_path, "dev4", ["--devices", "4"], {})
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    hosts = [_cli_subprocess(tmp_path, "hosts", ["--devices", "4", "--coordinator", f"localhost:{port}",
                                                 "--num-processes", "2", "--process-id", str(i)],
                             {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})[1] for i in (0, 1)]
    for p in (p4, *hosts):
        _, err = p.communicate(timeout=240)
        assert p.returncode == 0, err[-2000:]
    ref = strip_timings(reference_report)
    dev4 = json.loads(out4.read_text())
    assert dev4["devices"] == 4
    assert strip_timings(dev4) == ref
    assert strip_timings(json.loads((tmp_path / "hosts.json").read_text())) == ref


def _setup(n, duration=0.02, preset="realistic", spec=None):
    gains, plant, cfg = get_preset(preset)
    cfg = dataclasses.replace(cfg, duration=duration)
    from jaxslider.uncertainty import sample_values
    k_plants, k_noise = study_keys(0)
    spec = spec or DEFAULT_SPECS[preset]
    values = sample_values(spec, plant, k_plants, n)
    return gains, stack_plants(plant, values, n), cfg, noise_keys(k_noise, n)


def test_chunked_equals_unchunked_and_matches_direct_rollouts():
    gains, plants, cfg, keys = _setup(7)
    one = run_configuration(gains, plants, cfg, keys, chunk=7)  # a single call, no padding
    for chunk in (2, 3):  # padded last chunk
        other = run_configuration(gains, plants, cfg, keys, chunk=chunk)
        for k, v in one.metrics.items():
            assert np.array_equal(v, other.metrics[k]), (chunk, k)
        assert np.array_equal(one.counts, other.counts)
    # each realization's metrics against an independent reduction of its own rollout (unbatched:
    # XLA's batched kernels round differently in the last bits, hence a tolerance here only)
    f = jax.jit(rollout, static_argnames="config")
    for i in (0, 6):
        p = jax.tree.map(lambda a: a[i], plants)
        tr = f(gains, p, dataclasses.replace(cfg, max_delay=int(p.delay)), keys[i])
        s = summary(tr)
        np.testing.assert_allclose(one.metrics["tracking_rms"][i], s["rms_error"], rtol=1e-9)
        np.testing.assert_allclose(one.metrics["max_abs_error"][i], s["max_error"], rtol=1e-9)
        np.testing.assert_allclose(one.metrics["max_abs_voltage"][i], s["max_abs_u"], rtol=1e-9)


def test_divergence_and_saturation_flags():
    # NaN/inf: dt = 2 ms is far too slow for the nominal preset's -3500 rad/s pole (test_cli_simulate).
    gains, plant, cfg = get_preset("nominal")
    cfg = dataclasses.replace(cfg, duration=1.0, controller=dataclasses.replace(cfg.controller, dt=2e-3))
    plants = stack_plants(plant, {}, 2)
    res = run_configuration(gains, plants, cfg, noise_keys(jax.random.PRNGKey(0), 2), chunk=2)
    assert res.metrics["diverged"].all() and res.counts.sum() == 0  # diverged realizations stay out of the envelope
    # bound exceeded and voltage limit hit: flags equal their definitions, realization by realization
    spec = parse_spec({"params": {"u_max": {"dist": "uniform", "low": 0.2, "high": 1.0},
                                  "m": {"dist": "normal", "std": 0.03, "relative": True}}})
    gains, plants, cfg, keys = _setup(6, spec=spec)
    study = StudyConfig(error_bound=3e-8)
    m = run_configuration(gains, plants, cfg, keys, study, chunk=3).metrics
    np.testing.assert_array_equal(m["diverged"], m["max_abs_error"] > 3e-8)
    np.testing.assert_array_equal(m["saturated"], m["max_abs_voltage"] > np.asarray(plants.u_max))
    assert 0 < m["saturated"].sum() < 6 and 0 < m["diverged"].sum() < 6


def test_histogram_quantiles_match_numpy_within_a_bin():
    study = StudyConfig()
    rng = np.random.default_rng(0)
    e = np.concatenate([rng.normal(0, 1e-7, 4000), rng.lognormal(np.log(3e-9), 1.0, 2000)])
    codes = np.asarray(error_codes(jax.numpy.asarray(e), study))
    counts = np.bincount(codes, minlength=study.n_codes)[None, :]
    qs = (0.05, 0.5, 0.95)
    got = histogram_quantiles(counts, bin_edges(study), qs)[:, 0]
    want = np.quantile(e, qs)
    width = 10 ** (1 / study.hist_per_decade)
    for g, w in zip(got, want):
        assert np.sign(g) == np.sign(w) and 1 / width <= abs(g / w) <= width, (g, w)


def test_identical_configurations_are_computed_once(tmp_path):
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.01)
    confs = [Configuration("a", "a", gains, cfg), Configuration("b", "b", gains, cfg)]
    report, raw = run_study(confs, plant, DEFAULT_SPECS["realistic"], 3, seed=0, chunk=3)
    assert report["configurations"]["b"]["same_as"] == "a"
    assert report["configurations"]["b"]["tracking_rms"] == report["configurations"]["a"]["tracking_rms"]


def test_tuned_from_a_gains_file(tmp_path, reference_report):
    gainsfile = pytest.importorskip("jaxslider.gainsfile")
    gains, _, cfg = get_preset("realistic")
    path = tmp_path / "tuned.json"
    gainsfile.write_gains_file(path, gains, cfg.controller, cfg.reference, gainsfile.default_provenance())
    report = _run_cli(tmp_path, "tuned", ["--gains", str(path), "--compare", "paper,tuned"])
    tuned = report["configurations"]["tuned"]
    assert tuned.get("same_as") == "paper"  # Table 1 written and read back: the same configuration
    assert tuned["tracking_rms"] == reference_report["configurations"]["paper"]["tracking_rms"]


def test_a_gains_file_for_another_reference_is_named(tmp_path):
    from jaxslider import gainsfile
    from jaxslider.commands.robustness import _reference_note
    gains, _, cfg = get_preset("realistic")
    same, sine = tmp_path / "same.json", tmp_path / "sine.json"
    gainsfile.write_gains_file(same, gains, cfg.controller, cfg.reference, gainsfile.default_provenance())
    other = dataclasses.replace(cfg.reference, kind="sine", freq=5.0)
    gainsfile.write_gains_file(sine, gains, cfg.controller, other, gainsfile.default_provenance())
    assert _reference_note(str(same), cfg.reference) is None
    note = _reference_note(str(sine), cfg.reference)
    assert "kind 'sine' (study: 'paper')" in note and "freq 5.0 (study: 2.0)" in note and "amplitude" not in note


@pytest.mark.parametrize("extra,pattern", [
    (["--compare", "paper,foo"], r"unknown configuration 'foo'"),
    (["--compare", "tuned"], r"--compare tuned needs --gains"),
    (["--realizations", "0"], r"--realizations = 0"),
    (["--chunk", "x"], r"--chunk 'x'"),
    (["--chunk", "1"], r"--chunk = 1 must be >= 2"),
    (["--devices", "64"], r"--devices 64: only \d+ device"),
    (["--spec", "SPEC"], r"spec m: std = -0.1 must be >= 0"),
    (["--spec", "MISSING"], r"nope.json"),
    (["--sampling", "lhs", "--spec", "OUTSIDE"], r"spec m: .* outside the allowed range"),
])
def test_bad_input_is_refused_with_one_line(tmp_path, capsys, extra, pattern):
    import re
    (tmp_path / "spec.json").write_text(json.dumps({"params": {"m": {"dist": "normal", "std": -0.1}}}))
    (tmp_path / "outside.json").write_text(json.dumps({"params": {"m": {"dist": "normal", "std": 0.5,
                                                                        "relative": True}}}))
    extra = [{"SPEC": str(tmp_path / "spec.json"), "MISSING": str(tmp_path / "nope.json"),
              "OUTSIDE": str(tmp_path / "outside.json")}.get(x, x) for x in extra]
    out = tmp_path / "never.json"
    args = [a for a in ARGS if a != "--no-progress"]
    rc = main(args + ["--realizations", "64", "--out", str(out)] + extra if "--realizations" not in extra
              else args + ["--out", str(out)] + extra)
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert re.search(pattern, lines[0]), lines[0]
    assert not out.exists()


def test_python_function_is_the_verb(tmp_path):
    """robustness_study(...) gives the report `jaxslider robustness` writes, bit for bit (timings
    aside), with the same defaults; save() writes what the verb writes."""
    from jaxslider import cli
    from jaxslider.robustness import robustness_study, strip_timings
    args = dict(realizations=3, duration=0.02, compare="paper,pid", seed=4)
    res = robustness_study("realistic", no_progress=True, log=None, **args)
    out = tmp_path / "cli.json"
    assert cli.main(["robustness", "--preset", "realistic", "--realizations", "3", "--duration", "0.02", "--compare",
                     "paper,pid", "--seed", "4", "--no-progress", "--out", str(out)]) == 0
    assert strip_timings(json.loads(out.read_text())) == strip_timings(res.report)
    assert "paper" in res.text and "pid" in res.text
    written = res.save(str(tmp_path / "py.json"), plot=str(tmp_path / "py.png"))
    assert written == [str(tmp_path / "py.json"), str(tmp_path / "py.png")] and (tmp_path / "py.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="unknown option 'realisations'"):
        robustness_study(realisations=3)
    with pytest.raises(ValueError, match="--realizations"):
        robustness_study(realizations=0)


def test_dob_and_eso_configurations_change_only_the_observer():
    from jaxslider.commands.robustness import _configurations
    pre = get_preset("disturbed")
    confs = _configurations(None, pre, ["paper", "dob", "eso"])
    assert [c.config.controller.observer for c in confs] == ["klms", "dob", "eso"]
    assert all(c.gains is pre.gains for c in confs)
    for c in confs[1:]:
        assert c.config == dataclasses.replace(pre.config, controller=dataclasses.replace(
            pre.config.controller, observer=c.name))
