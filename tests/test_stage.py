"""Stage files (jaxslider/stage.py, `jaxslider stage`, `--stage`; issue 15 item 1): exact round trips,
every corruption refused by name, and a stage file running the same rollout as the preset it came from."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jaxslider import cli, stage as S
from jaxslider.plant import PLANT_SPECS, PlantParams
from jaxslider.presets import PRESETS, get_preset
from jaxslider.strictload import loads

from test_bad_input import refused, snapshot


def _floats(plant):
    return [float(v) for v in plant]


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_round_trip_is_exact(tmp_path, name):
    preset = get_preset(name)
    path = tmp_path / "s.json"
    S.write_stage_file(path, S.stage_of(preset, {"source": name}))
    back = S.stage_preset(S.read_stage_file(path))
    assert _floats(back.plant) == _floats(preset.plant)  # bit for bit (floats by repr)
    assert back.config == preset.config
    assert (np.asarray(back.gains) == np.asarray(preset.gains)).all()


def test_random_plants_round_trip_bit_for_bit(tmp_path):
    rng = np.random.default_rng(7)
    base = get_preset("realistic")
    for i in range(20):
        values = {}
        for k, r in PLANT_SPECS.items():
            lo = r.low if math.isfinite(r.low) else -1.0
            v = (lo + 1e-3) * (1 + rng.random()) + rng.random() * 10.0 ** rng.integers(-12, 3)
            values[k] = float(round(v)) if r.integer else v
        plant = PlantParams(**values)
        st = S.stage_of(base._replace(plant=plant))
        path = tmp_path / f"s{i}.json"
        S.write_stage_file(path, st)
        assert _floats(S.read_stage_file(path).plant) == _floats(plant)


def test_schema_file_is_the_layout_and_accepts_written_files(tmp_path):
    with open(S.schema_path()) as f:
        shipped = json.load(f)
    assert shipped == S.json_schema(), "jaxslider/stage_schema.json is stale: regenerate it from stage.json_schema()"
    jsonschema = pytest.importorskip("jsonschema")
    for name in PRESETS:
        jsonschema.validate(json.loads(S.stage_file_text(S.stage_of(get_preset(name)))), shipped)
    bad = json.loads(S.stage_file_text(S.stage_of(get_preset("paper"))))
    bad["plant"]["m"]["unit"] = "g"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, shipped)


def _good() -> dict:
    return json.loads(S.stage_file_text(S.stage_of(get_preset("realistic"))))


def _set(path, value):
    def edit(o):
        cur = o
        for p in path[:-1]:
            cur = cur[p]
        if value is _DELETE:
            del cur[path[-1]]
        else:
            cur[path[-1]] = value
    return edit


_DELETE = object()
CORRUPTIONS = [  # (edit of the parsed object, or raw text replacement; fragments of the one-line message)
    (_set(["schema"], "jaxslider.stage/2"), ["schema", "jaxslider.stage/1"]),
    (_set(["schema"], _DELETE), ["schema is missing"]),
    (_set(["extra"], 1), ["extra is an unknown key"]),
    (_set(["actuator"], "hydraulic"), ["actuator", "'voltage', 'force'"]),
    (_set(["plant", "m"], _DELETE), ["plant.m is missing"]),
    (_set(["plant", "mass"], {"value": 1.0, "unit": "kg"}), ["plant.mass is an unknown key"]),
    (_set(["plant", "m", "value"], -0.1), ["plant.m.value", "(0, inf)", "kg"]),
    (_set(["plant", "m", "unit"], "g"), ["plant.m.unit", "'kg'"]),
    (_set(["plant", "m"], 0.0755), ["plant.m", "\"value\""]),
    (_set(["plant", "m", "value"], None), ["plant.m.value", "null"]),
    (_set(["plant", "m", "value"], "0.0755"), ["plant.m.value", "a string"]),
    (_set(["plant", "delay", "value"], 1.5), ["plant.delay.value", "integer"]),
    (_set(["plant", "delay", "value"], 1001), ["plant.delay.value", "[0, 1000]"]),
    (_set(["plant", "noise_std", "value"], -1e-9), ["plant.noise_std.value", "[0, inf)"]),
    (_set(["nominal_model", "L", "value"], 0.0), ["nominal_model.L.value", "(0, inf)", "H"]),
    (_set(["nominal_model", "k"], _DELETE), ["nominal_model.k is missing"]),
    (_set(["provenance", "created"], "yesterday"), ["provenance.created", "ISO 8601"]),
    (_set(["provenance", "created"], "2026-12-15T04:00:00"), ["provenance.created", "time zone"]),
    (_set(["provenance", "author"], "x"), ["provenance.author is an unknown key"]),
    (('"value": 0.077765', '"value": NaN'), ["plant.m.value", "NaN", "finite"]),
    (('"m": {"value": 0.077765, "unit": "kg"},', '"m": {"value": 0.077765, "unit": "kg"}, "m": {"value": 1.0, "unit": "kg"},'),
     ["plant.m appears twice"]),
    (('"value": 0.077765', '"value": 1' + "0" * 400), ["plant.m.value", "too large"]),
    (('{', '['), ["not valid JSON"]),
]


@pytest.mark.parametrize("edit,fragments", CORRUPTIONS, ids=[f"c{i}" for i in range(len(CORRUPTIONS))])
def test_every_corruption_is_refused_by_name(tmp_path, capsys, edit, fragments):
    text = S.dumps(_good())
    if isinstance(edit, tuple):
        assert edit[0] in text
        text = text.replace(edit[0], edit[1], 1)
    else:
        obj = loads(text)
        edit(obj)
        text = json.dumps(obj)
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(S.StageFileError) as info:
        S.read_stage_file(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path))
    for frag in fragments:
        assert frag in msg, (frag, msg)
    # the command line: one line, exit 2, nothing written
    refused(capsys, ["simulate", "--stage", path, "--duration", "0.01", "--out", tmp_path / "x.npz"], "bad.json",
            fragments[0], folder=tmp_path)


def test_stage_verb_writes_what_it_is_told_and_refuses_the_rest(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert cli.main(["stage", "--preset", "paper", "--set", "plant.m=0.09", "--set", "controller.L=0.03",
                     "--note", "bench A", "--out", str(out)]) == 0
    st = S.read_stage_file(out)
    assert float(st.plant.m) == 0.09 and st.nominal["L"] == 0.03 and st.nominal["m"] == 0.0755
    assert st.provenance["note"] == "bench A" and "plant.m=0.09" in st.provenance["source"]
    assert cli.main(["stage", "--stage", str(out), "--actuator", "force", "--out", str(tmp_path / "f.json")]) == 0
    f = S.stage_preset(S.read_stage_file(tmp_path / "f.json"))
    assert f.config.force_actuator and f.config.controller.force_to_voltage == "none" and float(f.plant.m) == 0.09
    capsys.readouterr()
    before = snapshot(tmp_path)
    refused(capsys, ["stage", "--set", "controller.differentiator=filtered", "--out", out], "controller.differentiator",
            folder=tmp_path)
    refused(capsys, ["stage", "--set", "plant.L=-1", "--out", out], "plant L", "(0, inf)", folder=tmp_path)
    refused(capsys, ["stage", "--out", tmp_path / "s.toml"], "--out", ".json", folder=tmp_path)
    refused(capsys, ["simulate", "--stage", out, "--preset", "nominal"], "--preset", "--stage", folder=tmp_path)
    refused(capsys, ["simulate", "--stage", out, "--magnetics", "literal"], "--magnetics", folder=tmp_path)
    refused(capsys, ["tune", "--stage", tmp_path / "absent.json", "--out", tmp_path / "t.json"], "absent.json",
            folder=tmp_path)
    assert snapshot(tmp_path) == before


def test_a_stage_file_runs_the_rollout_of_its_preset(tmp_path):
    """simulate --stage (a stage written from realistic) and simulate --preset realistic: the same
    trajectory to the bit; robustness --stage uses the realistic spec about the stage."""
    st = tmp_path / "r.json"
    assert cli.main(["stage", "--preset", "realistic", "--out", str(st)]) == 0
    run = lambda *a, out: cli.main(["simulate", *a, "--duration", "0.05", "--seed", "3", "--out", str(out)])
    assert run("--stage", str(st), out=tmp_path / "a.npz") == 0
    assert run("--preset", "realistic", out=tmp_path / "b.npz") == 0
    a, b = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    assert set(a.files) == set(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k
    rep = {}
    for which, arg in (("stage", ["--stage", str(st)]), ("preset", ["--preset", "realistic"])):
        out = tmp_path / f"{which}.json"
        assert cli.main(["robustness", *arg, "--duration", "0.05", "--realizations", "2", "--compare", "paper",
                         "--no-progress", "--out", str(out)]) == 0
        rep[which] = json.loads(out.read_text())
    assert rep["stage"]["stage_file"] == str(st) and rep["preset"]["preset"] == "realistic"
    strip = lambda r: {k: {f: v for f, v in c.items() if f != "timings"} for k, c in r["configurations"].items()}
    assert strip(rep["stage"]) == strip(rep["preset"])


def test_tune_setup_from_a_stage_is_the_presets():
    from tuning.job import setup
    import tempfile, os
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "n.json")
        S.write_stage_file(path, S.stage_of(get_preset("nominal")))
        g, p, c = setup(stage=path)
    g0, p0, c0 = setup("nominal")
    assert c == c0 and _floats(p) == _floats(p0) and (np.asarray(g) == np.asarray(g0)).all()
