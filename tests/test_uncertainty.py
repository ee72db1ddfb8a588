"""Uncertainty specs: sampled distributions against scipy, bounds, stratification, strict validation."""
import json
import math

import jax
import numpy as np
import pytest
import scipy.stats

from jaxslider.plant import PLANT_SPECS, PlantParams
from jaxslider.presets import get_preset
from jaxslider.uncertainty import (DEFAULT_SPECS, SpecError, load_spec, parse_spec, sample_plants, sample_values)

BASE = get_preset("realistic").plant
KEY = jax.random.PRNGKey(7)


def draw(params, n=20000, method="random", key=KEY, base=BASE):
    return sample_values(parse_spec({"params": params}), base, key, n, method)


def z_mean(x, mean, std):
    """Standardised deviation of the sample mean from `mean` (sampling error units)."""
    return abs(np.mean(x) - mean) / (std / math.sqrt(x.size))


def test_relative_normal_has_the_stated_moments():
    m0 = float(BASE.m)
    x = draw({"m": {"dist": "normal", "std": 0.03, "relative": True}})["m"]
    assert z_mean(x, m0, 0.03 * m0) < 4.5
    # sample std within ~4.5 standard errors of the std (se ~ std / sqrt(2n))
    assert abs(np.std(x) / (0.03 * m0) - 1) < 4.5 / math.sqrt(2 * x.size)


def test_truncated_normal_matches_scipy_truncnorm_and_respects_bounds():
    m0 = float(BASE.m)
    x = draw({"m": {"dist": "normal", "std": 0.05, "low": 0.97, "high": 1.1, "relative": True}})["m"]
    assert x.min() >= 0.97 * m0 and x.max() <= 1.1 * m0
    a, b = (0.97 - 1) / 0.05, (1.1 - 1) / 0.05
    ref = scipy.stats.truncnorm(a, b, loc=m0, scale=0.05 * m0)
    assert z_mean(x, ref.mean(), ref.std()) < 4.5
    assert scipy.stats.kstest(x, ref.cdf).pvalue > 1e-3


def test_clip_puts_the_tail_mass_on_the_bound():
    x = draw({"dist_const": {"dist": "normal", "mean": 0.0, "std": 1e-4, "high": 1e-4, "bounds": "clip"}})["dist_const"]
    p_tail = 1 - scipy.stats.norm.cdf(1.0)
    frac = np.mean(x == 1e-4)
    assert x.max() == 1e-4
    assert abs(frac - p_tail) < 4.5 * math.sqrt(p_tail * (1 - p_tail) / x.size)


def test_lognormal_and_uniform_and_choice():
    s = draw({"noise_std": {"dist": "lognormal", "median": 2e-9, "log_std": 0.3},
              "ripple_phase": {"dist": "uniform", "low": 0.0, "high": 2 * math.pi},
              "quantum": {"dist": "choice", "values": [1e-9, 2e-9], "probs": [3, 1]}})
    logx = np.log(s["noise_std"])
    assert z_mean(logx, math.log(2e-9), 0.3) < 4.5
    assert abs(np.std(logx) / 0.3 - 1) < 4.5 / math.sqrt(2 * logx.size)
    ph = s["ripple_phase"]
    assert ph.min() >= 0 and ph.max() <= 2 * math.pi
    assert scipy.stats.kstest(ph, scipy.stats.uniform(0, 2 * math.pi).cdf).pvalue > 1e-3
    q = s["quantum"]
    assert set(np.unique(q)) == {1e-9, 2e-9}
    assert abs(np.mean(q == 1e-9) - 0.75) < 4.5 * math.sqrt(0.75 * 0.25 / q.size)


def test_integer_field_is_rounded_to_whole_periods():
    d = draw({"delay": {"dist": "uniform", "low": 0.0, "high": 3.0}}, n=4000)["delay"]
    assert np.all(d == np.round(d)) and set(np.unique(d)) <= {0.0, 1.0, 2.0, 3.0}
    # nearest integer: P(0) = P(x < 0.5) = 1/6
    assert abs(np.mean(d == 0) - 1 / 6) < 0.03


@pytest.mark.parametrize("method", ["lhs", "sobol"])
def test_qmc_designs_are_stratified_in_every_dimension(method):
    n = 256  # a power of two: Sobol's balance property
    s = draw({"ripple_phase": {"dist": "uniform", "low": 0.0, "high": 1.0},
              "dist_amp": {"dist": "uniform", "low": 0.0, "high": 2e-4},
              "m": {"dist": "normal", "std": 0.03, "relative": True}}, n=n, method=method)
    u = {"ripple_phase": s["ripple_phase"], "dist_amp": s["dist_amp"] / 2e-4,
         "m": scipy.stats.norm.cdf((s["m"] / float(BASE.m) - 1) / 0.03)}
    for name, v in u.items():
        strata = np.floor(v * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n)), (method, name)
    # and pseudo-random sampling is not stratified (sanity of the check itself)
    v = draw({"ripple_phase": {"dist": "uniform", "low": 0.0, "high": 1.0}}, n=n)["ripple_phase"]
    assert len(set(np.floor(v * n).astype(int).tolist())) < n


@pytest.mark.parametrize("method", ["random", "lhs", "sobol"])
def test_same_key_same_sample_and_other_key_other_sample(method):
    spec = DEFAULT_SPECS["realistic"]
    a = sample_values(spec, BASE, KEY, 64, method)
    b = sample_values(spec, BASE, KEY, 64, method)
    c = sample_values(spec, BASE, jax.random.PRNGKey(8), 64, method)
    for k in a:
        assert np.array_equal(a[k], b[k])
    assert not np.array_equal(a["m"], c["m"])


@pytest.mark.parametrize("preset", ["paper", "nominal", "realistic"])
def test_default_specs_give_valid_plants(preset):
    base = get_preset(preset).plant
    plants = sample_plants(base, KEY, 500, DEFAULT_SPECS[preset])
    spec = DEFAULT_SPECS[preset]
    for f in PlantParams._fields:
        v = np.asarray(getattr(plants, f))
        assert v.shape == (500,), f
        assert all(PLANT_SPECS[f].contains(float(x)) for x in v[:50]), f
        if f not in spec.names:
            assert np.all(v == float(getattr(base, f))), f


def test_sample_plants_default_spec_is_the_realistic_one():
    a = sample_plants(BASE, KEY, 16)
    b = sample_plants(BASE, KEY, 16, DEFAULT_SPECS["realistic"])
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("params,field", [
    ({"mass": {"dist": "normal", "std": 0.1}}, "mass"),
    ({"m": {"dist": "gauss", "std": 0.1}}, "m"),
    ({"m": {"dist": "normal", "std": -0.1}}, "m"),
    ({"m": {"dist": "normal"}}, "m"),
    ({"c": {"dist": "uniform", "low": 2.0, "high": 1.0}}, "c"),
    ({"c": {"dist": "uniform", "low": 1.0, "high": 1.0}}, "c"),
    ({"c": {"dist": "normal", "std": 1.0, "low": 3.0, "high": 1.0}}, "c"),
    ({"R": {"dist": "lognormal", "log_std": -1}}, "R"),
    ({"R": {"dist": "normal", "std": 1, "sd": 1}}, "R"),
    ({"R": {"dist": "normal", "std": "big"}}, "R"),
    ({"R": {"dist": "normal", "std": 1, "bounds": "cut"}}, "R"),
    ({"L": {"dist": "normal", "std": 0.01, "relative": "yes"}}, "L"),
    ({"delay": {"dist": "choice", "values": [0.5, 1]}}, "delay"),
    ({"delay": {"dist": "choice", "values": [0, 1], "probs": [1, -1]}}, "delay"),
    ({"quantum": {"dist": "choice", "values": []}}, "quantum"),
])
def test_bad_spec_is_refused_with_one_line_naming_the_field(params, field):
    with pytest.raises(SpecError) as exc:
        parse_spec({"params": params})
    msg = str(exc.value)
    assert "\n" not in msg and f"{field}" in msg and msg.startswith("spec")


def test_spec_refusals_that_need_the_base_plant():
    with pytest.raises(SpecError, match=r"spec m: .*outside the allowed range"):  # m < 0 drawn
        draw({"m": {"dist": "normal", "std": 0.5, "relative": True}}, n=1000)
    with pytest.raises(SpecError, match=r"spec dist_const: relative to a nominal value of 0"):
        draw({"dist_const": {"dist": "normal", "std": 0.1, "relative": True}}, n=10)
    with pytest.raises(SpecError, match=r"spec m: the bounds"):
        draw({"m": {"dist": "normal", "std": 0.01, "low": 5, "high": 6, "relative": True}}, n=10)


def test_top_level_refusals():
    with pytest.raises(SpecError, match="unknown top-level key 'sampler'"):
        parse_spec({"params": {}, "sampler": "lhs"})
    with pytest.raises(SpecError, match="spec sampling: 'halton'"):
        parse_spec({"params": {}, "sampling": "halton"})
    with pytest.raises(SpecError, match="spec params"):
        parse_spec({"sampling": "lhs"})
    with pytest.raises(SpecError, match="spec format"):
        parse_spec({"format": "other/2", "params": {}})


def test_spec_files_json_and_toml_round_trip(tmp_path):
    spec = DEFAULT_SPECS["realistic"]
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(spec.to_dict()))
    assert load_spec(p) == spec
    t = tmp_path / "spec.toml"
    t.write_text('sampling = "lhs"\n[params.m]\ndist = "normal"\nstd = 0.03\nrelative = true\n'
                 '[params.delay]\ndist = "choice"\nvalues = [1, 2]\nprobs = [0.9, 0.1]\n')
    s = load_spec(t)
    assert s.sampling == "lhs" and s.names == ("m", "delay") and s.get("m").std == 0.03
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SpecError, match="bad.json: not valid JSON"):
        load_spec(bad)
