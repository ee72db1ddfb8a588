"""Gains files (issue 4): layout, strict loading, atomic saving, round trip through simulate."""
from __future__ import annotations

import copy
import dataclasses
import json
import os

import numpy as np
import pytest

import jaxslider as js
from jaxslider import gainsfile
from jaxslider.controller import ControllerConfig, dictionary
from jaxslider.gains import GAIN_SPECS, Gains
from jaxslider.gainsfile import (SCHEMA, GainsFile, GainsFileError, gains_file_dict, json_schema, read_gains_file,
                                 write_gains_file)
from jaxslider.presets import PRESETS

FIXED = {"created": "2024-05-01T12:00:00+00:00", "preset": "paper", "seed": 3, "tuning_losses": [2.5e-6, 1.25e-6],
         "note": "test"}


def preset_obj(name="paper", **prov):
    p = js.get_preset(name)
    return gains_file_dict(p.gains, p.config.controller, p.config.reference, {**FIXED, **prov})


def write_obj(path, obj):
    path.write_text(json.dumps(obj, indent=1))
    return path


# ---------------------------------------------------------------------------------------------
# round trip

@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_round_trips_to_the_identical_trajectory(tmp_path, name):
    p = js.get_preset(name)
    path = tmp_path / f"{name}.json"
    write_gains_file(path, p.gains, p.config.controller, p.config.reference, {"preset": name})
    gf = read_gains_file(path)
    assert isinstance(gf, GainsFile)
    assert gf.controller == p.config.controller and gf.reference == p.config.reference
    for f in Gains._fields:
        assert float(getattr(gf.gains, f)) == float(getattr(p.gains, f)), f
    assert gf.provenance["preset"] == name and gf.provenance["jaxslider_version"] == js.__version__
    short = lambda cfg: dataclasses.replace(cfg, duration=0.05)
    before = js.simulate(p.gains, p.plant, short(p.config))
    cfg = dataclasses.replace(p.config, controller=gf.controller, reference=gf.reference)
    after = js.simulate(gf.gains, p.plant, short(cfg))
    for f in js.Trajectory._fields:
        assert np.array_equal(np.asarray(getattr(before, f)), np.asarray(getattr(after, f))), f


def test_centres_are_written_out_and_read_back_exactly(tmp_path):
    cfg = ControllerConfig(centres="normal", centre_seed=7, n_centres=30)
    path = tmp_path / "g.json"
    p = js.get_preset("paper")
    write_gains_file(path, p.gains, cfg, p.config.reference, {})
    raw = json.loads(path.read_text())
    assert np.array_equal(np.array(raw["controller"]["kernel"]["centres"]), dictionary(cfg))
    assert read_gains_file(path).controller == cfg


def test_the_file_is_deterministic_and_readable(tmp_path):
    p = js.get_preset("realistic")
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for path in (a, b):
        write_gains_file(path, p.gains, p.config.controller, p.config.reference, FIXED)
    assert a.read_bytes() == b.read_bytes()
    text = a.read_text()
    assert text.startswith('{\n  "schema": "jaxslider.gains/1",')
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == preset_obj("realistic")


def test_schema_file_is_the_layout_and_accepts_preset_files():
    with open(gainsfile.schema_path()) as f:
        shipped = json.load(f)
    assert shipped == json_schema(), "jaxslider/gains_schema.json is stale: regenerate it from gainsfile.json_schema()"
    jsonschema = pytest.importorskip("jsonschema")
    for name in PRESETS:
        jsonschema.validate(preset_obj(name), shipped)
    bad = preset_obj()
    bad["gains"]["gamma1"] = 1.5
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, shipped)


def test_every_setting_has_a_place_in_the_file():
    gainsfile.check_layout_complete()
    assert tuple(gainsfile.GAINS_LAYOUT) == Gains._fields
    assert set(gainsfile.CONTROLLER_LAYOUT["reference"]) == {f.name for f in dataclasses.fields(js.Reference)}


def test_docs_name_every_field():
    doc = open(os.path.join(os.path.dirname(__file__), "..", "docs", "gains-format.md")).read()
    assert "## On the target" in doc

    def paths(layout, prefix=""):
        for k, v in layout.items():
            yield prefix + k
            if isinstance(v, dict):
                yield from paths(v, prefix + k + ".")
    for path in paths(gainsfile.LAYOUT):
        assert f"`{path.split('.')[-1]}`" in doc, path
    for name, spec in GAIN_SPECS.items():
        assert spec.describe() in doc, name


# ---------------------------------------------------------------------------------------------
# strict loading: every kind of bad file, refused with a one-line message naming the field

def _set(obj, dotted, value):
    *head, last = dotted.split(".")
    for k in head:
        obj = obj[k]
    obj[last] = value


def _del(obj, dotted):
    *head, last = dotted.split(".")
    for k in head:
        obj = obj[k]
    del obj[last]


def bad_case(kind, dotted, value=None):
    obj = preset_obj()
    if kind == "set":
        _set(obj, dotted, value)
    elif kind == "del":
        _del(obj, dotted)
    return json.dumps(obj, indent=1)


def _text_replace(old, new):
    text = json.dumps(preset_obj(), indent=1)
    assert text.count(old) == 1, old
    return text.replace(old, new)


def _centres_changed():
    obj = preset_obj()
    obj["controller"]["kernel"]["centres"][5][1] += 1e-12
    return json.dumps(obj)


def _centres_short():
    obj = preset_obj()
    obj["controller"]["kernel"]["centres"].pop()
    return json.dumps(obj)


# (text of the bad file, fragments the message must contain)
BAD = {
    "gamma1 out of range": (bad_case("set", "gains.gamma1", 1.5), ["gains.gamma1 = 1.5 is outside its allowed range (0, 1]"]),
    "negative p1": (bad_case("set", "gains.p1", -625000.0), ["gains.p1 = -625000", "(0, inf)"]),
    "K* = 1": (bad_case("set", "gains.K_star", 1), ["gains.K_star = 1", "(0, 1)"]),
    "K* = 0": (bad_case("set", "gains.K_star", 0.0), ["gains.K_star = 0", "(0, 1)"]),
    "NaN literal": (_text_replace('"K1": 500.0', '"K1": NaN'), ["gains.K1 = NaN is not a finite number"]),
    "Infinity literal": (_text_replace('"K2": 200.0', '"K2": Infinity'), ["gains.K2 = Infinity is not a finite number"]),
    "-Infinity literal": (_text_replace('"dt": 0.0001', '"dt": -Infinity'), ["controller.dt = -Infinity is not a finite number"]),
    "overflowing number": (_text_replace('"p5": 5000.0', '"p5": 1e999'), ["gains.p5 = inf is not a finite number"]),
    "bool gain": (bad_case("set", "gains.p2", True), ["gains.p2 = true is a boolean, expected a number"]),
    "string gain": (bad_case("set", "gains.p2", "5000"), ["gains.p2", "is a string, expected a number"]),
    "list gain": (bad_case("set", "gains.p2", [5000.0]), ["gains.p2", "is a list, expected a number"]),
    "null gain": (bad_case("set", "gains.p2", None), ["gains.p2 = null is null, expected a number"]),
    "missing gain": (bad_case("del", "gains.p5"), ["gains.p5 is missing"]),
    "unknown gain": (bad_case("set", "gains.p6", 1.0), ["gains.p6 is an unknown key"]),
    "missing section": (bad_case("del", "provenance"), ["provenance is missing"]),
    "unknown top-level key": (bad_case("set", "extra", 1), ["extra is an unknown key"]),
    "missing controller key": (bad_case("del", "controller.kernel.n_centres"), ["controller.kernel.n_centres is missing"]),
    "unknown controller key": (bad_case("set", "controller.kernel.foo", 1), ["controller.kernel.foo is an unknown key"]),
    "unknown reference key": (bad_case("set", "controller.reference.phase", 0.0), ["controller.reference.phase is an unknown key"]),
    "missing reference key": (bad_case("del", "controller.reference.freq"), ["controller.reference.freq is missing"]),
    "unknown provenance key": (bad_case("set", "provenance.author", "x"), ["provenance.author is an unknown key"]),
    "bool as string": (bad_case("set", "controller.shape.adapt_gamma", "yes"), ["controller.shape.adapt_gamma", "expected true or false"]),
    "number as bool": (bad_case("set", "controller.compensation", 1), ["controller.compensation = 1", "expected true or false"]),
    "unknown enum": (bad_case("set", "controller.surface", "printed"), ["controller.surface = \"printed\" is not allowed", "'consistent', 'literal'"]),
    "unknown reference kind": (bad_case("set", "controller.reference.kind", "square"), ["controller.reference.kind", "'paper', 'sine', 'scurve'"]),
    "dt zero": (bad_case("set", "controller.dt", 0.0), ["controller.dt = 0 is outside its allowed range (0, inf) [s]"]),
    "negative mass": (bad_case("set", "controller.nominal_model.m", -0.1), ["controller.nominal_model.m = -0.1", "(0, inf) [kg]"]),
    "float count": (bad_case("set", "controller.kernel.n_centres", 100.0), ["controller.kernel.n_centres = 100.0", "expected an integer"]),
    "non-square grid": (bad_case("set", "controller.kernel.n_centres", 99), ["controller.kernel.n_centres = 99 must be a perfect square"]),
    "short pair": (bad_case("set", "controller.kernel.state_scale", [1e-3]), ["controller.kernel.state_scale", "list of 2 numbers"]),
    "zero scale": (bad_case("set", "controller.kernel.state_scale", [1e-3, 0.0]), ["controller.kernel.state_scale[1] = 0 is outside"]),
    "centre changed": (_centres_changed(), ["controller.kernel.centres[5][1]", "differs from the recipe's"]),
    "centre missing": (_centres_short(), ["controller.kernel.centres has 99 pairs", "n_centres = 100"]),
    "centre not a pair": (bad_case("set", "controller.kernel.centres", [[0.0, 1.0, 2.0]]), ["controller.kernel.centres[0]", "pair"]),
    "gamma range inverted": (bad_case("set", "controller.shape.gamma_max", 0.2), ["controller.shape.gamma_max = 0.2 is below controller.shape.gamma_min"]),
    "unknown shape statistic": (bad_case("set", "controller.shape.statistic", "radial"), ["controller.shape.statistic = \"radial\" is not allowed", "'component', 'pooled'"]),
    "float seed": (bad_case("set", "provenance.seed", 1.5), ["provenance.seed = 1.5", "expected an integer"]),
    "bad loss": (bad_case("set", "provenance.tuning_losses", [1.0, "x"]), ["provenance.tuning_losses[1]", "expected a number"]),
    "bad time": (bad_case("set", "provenance.created", "yesterday"), ["provenance.created = \"yesterday\" is not an ISO 8601 time"]),
    "other schema": (bad_case("set", "schema", "jaxslider.gains/2"), ["schema = \"jaxslider.gains/2\" is not supported (expected 'jaxslider.gains/1')"]),
    "no schema": (bad_case("del", "schema"), ["schema is missing (expected 'jaxslider.gains/1')"]),
    "duplicate key": (_text_replace('"p3": 10.0,', '"p3": 10.0, "p3": 11.0,'), ["gains.p3 appears twice"]),
    "not an object": ("[1, 2, 3]", ["the top level", "expected an object"]),
    "section not an object": (bad_case("set", "gains", [1.0]), ["gains = [1.0] is a list, expected an object"]),
    "truncated": (json.dumps(preset_obj(), indent=1)[:300], ["not valid JSON"]),
    "empty": ("", ["not valid JSON"]),
    "not UTF-8": (b"\xff\xfe{}", ["not UTF-8"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_is_refused_with_the_field_named(tmp_path, case):
    text, fragments = BAD[case]
    path = tmp_path / "bad.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    before = path.read_bytes()
    with pytest.raises(GainsFileError) as info:
        read_gains_file(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    for frag in fragments:
        assert frag in msg, (frag, msg)
    assert path.read_bytes() == before
    assert isinstance(info.value, ValueError)


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(GainsFileError, match="cannot read"):
        read_gains_file(tmp_path / "absent.json")


def test_a_hand_written_integer_is_accepted_as_a_number(tmp_path):
    obj = preset_obj()
    obj["gains"]["p3"] = 10
    obj["controller"]["nominal_model"]["k"] = 2
    obj["controller"]["nominal_model"]["k"] = 2
    gf = read_gains_file(write_obj(tmp_path / "g.json", obj))
    assert float(gf.gains.p3) == 10.0 and gf.controller.k == 2.0


# ---------------------------------------------------------------------------------------------
# saving: validated first, atomic

def test_write_refuses_bad_values_and_leaves_the_old_file(tmp_path):
    p = js.get_preset("paper")
    path = tmp_path / "g.json"
    write_gains_file(path, p.gains, p.config.controller, p.config.reference, FIXED)
    before = path.read_bytes()
    for name, value in (("gamma1", 1.5), ("K1", float("nan")), ("p2", float("inf"))):
        bad = p.gains._replace(**{name: np.float64(value)})
        with pytest.raises(GainsFileError, match=f"gains.{name} = "):
            write_gains_file(path, bad, p.config.controller, p.config.reference, FIXED)
        assert path.read_bytes() == before
    with pytest.raises(GainsFileError, match="provenance.author is an unknown key"):
        write_gains_file(path, p.gains, p.config.controller, p.config.reference, {"author": "me"})
    with pytest.raises(GainsFileError, match="provenance.tuning_losses\\[0\\] = nan"):
        write_gains_file(path, p.gains, p.config.controller, p.config.reference, {"tuning_losses": [float("nan")]})
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["g.json"]


@pytest.mark.parametrize("exc", [OSError("No space left on device"), KeyboardInterrupt()])
def test_interrupted_save_leaves_the_old_file_intact(tmp_path, monkeypatch, exc):
    p = js.get_preset("paper")
    path = tmp_path / "g.json"
    write_gains_file(path, p.gains, p.config.controller, p.config.reference, FIXED)
    before = path.read_bytes()

    def half_then_fail(f, text):
        f.write(text[: len(text) // 2])
        f.flush()
        raise exc

    monkeypatch.setattr(gainsfile, "_write_text", half_then_fail)
    tuned = p.gains._replace(K1=np.float64(600.0))
    with pytest.raises(type(exc)):
        write_gains_file(path, tuned, p.config.controller, p.config.reference, FIXED)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["g.json"]  # no temporary file left behind
    fresh = tmp_path / "new.json"
    with pytest.raises(type(exc)):
        write_gains_file(fresh, tuned, p.config.controller, p.config.reference, FIXED)
    assert not fresh.exists()
    monkeypatch.undo()
    write_gains_file(path, tuned, p.config.controller, p.config.reference, FIXED)
    assert float(read_gains_file(path).gains.K1) == 600.0


def test_provenance_defaults(tmp_path):
    p = js.get_preset("nominal")
    obj = gains_file_dict(p.gains, p.config.controller, p.config.reference, {})
    prov = obj["provenance"]
    assert prov["jaxslider_version"] == js.__version__ and prov["preset"] is None and prov["tuning_losses"] == []
    assert prov["created"].endswith("+00:00")
    obj2 = copy.deepcopy(obj)
    gf = gainsfile.parse_gains_dict(obj2)
    assert gf.controller.force_to_voltage == "none"
    assert obj["schema"] == SCHEMA


def test_a_file_written_before_a_key_was_added_reads_as_it_ran(tmp_path):
    """controller.shape.statistic and controller.ideal_model were added to jaxslider.gains/1 later
    (issue 14 items 3, 4): a file without them ran the pooled statistic and the open-loop ZOH ideal
    model, and is read so (here and by the numpy real loop); other missing keys are refused."""
    from jaxslider import realtime
    obj = preset_obj("paper")
    del obj["controller"]["shape"]["statistic"], obj["controller"]["ideal_model"]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(obj))
    gf, ctl = read_gains_file(path), realtime.Controller.from_json(path)
    assert gf.controller.shape.statistic == ctl.statistic == "pooled"
    assert gf.controller.ideal_model == ctl.ideal_model == "zoh"
    obj["controller"]["shape"]["statistic"] = "component"
    obj["controller"]["ideal_model"] = "exact"
    path.write_text(json.dumps(obj))
    assert read_gains_file(path).controller.shape.statistic == "component"
    assert read_gains_file(path).controller.ideal_model == "exact"
