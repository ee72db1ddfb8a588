"""Property-based fuzzing of the command line and the file formats (issue 13), with hypothesis.

The property everywhere: bad input gives exit code 2 and one line on stderr naming the file and
the field, no traceback, and no file created or changed; input that passes the checks is what the
other entry to the same setting accepts too (--set against the gains file), and a handful of valid
values run for real (a finite run, or the one-line divergence error, exit 1).

Fast by design: the command line is fuzzed in-process with the rollout replaced by a stub that
stops the command where the JAX work would begin (`Reached`), so no example compiles anything;
only `test_valid_gain_and_plant_values_run` runs real rollouts (gains and plant are traced: one
compilation for all its examples). The file formats are fuzzed through their loaders.

Profiles: the default ("fuzz") keeps the whole suite quick on 2 cores; HYPOTHESIS_PROFILE=long
runs 20x more examples (`HYPOTHESIS_PROFILE=long python3 -m pytest -q tests/test_fuzz.py`).
"""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jaxslider import cli
from jaxslider.commands import common
from jaxslider.gains import Gains
from jaxslider.plant import PlantParams

_COMMON = dict(deadline=None, database=None, print_blob=True, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", max_examples=150, derandomize=True, **_COMMON)  # the same examples every run
settings.register_profile("long", max_examples=800, **_COMMON)  # fresh random examples each run
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fuzz"))


class Reached(BaseException):
    """Raised by the stubbed rollout: the input passed every check (BaseException: cli.main lets it out)."""


def _stop(*args, **kwargs):
    raise Reached(args)


def _snapshot(folder) -> dict:
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in files:
            p = os.path.join(root, name)
            with open(p, "rb") as f:
                out[os.path.relpath(p, folder)] = (os.stat(p).st_mtime_ns, f.read())
        for name in dirs:
            out[os.path.relpath(os.path.join(root, name), folder) + "/"] = None
    return out


class Outcome(NamedTuple):
    rc: int | None  # None: reached the rollout
    err: str


def run_cli(argv, folder, stub=True) -> Outcome:
    """cli.main(argv) with stdout/stderr captured and the rollouts stubbed; checks that a refusal
    is one line and that nothing under folder was created or changed."""
    import contextlib
    import io
    import jaxslider.commands.simulate as sim_cmd
    robustness = sys.modules["jaxslider.robustness"] if "jaxslider.robustness" in sys.modules else None
    if robustness is None:
        import jaxslider.robustness as robustness
    saved = (sim_cmd.simulate, robustness.run_study)
    if stub:
        sim_cmd.simulate, robustness.run_study = _stop, _stop
    before = _snapshot(folder)
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli.main([str(a) for a in argv])
            except SystemExit as exc:
                rc = exc.code
    except Reached:
        rc = None
    finally:
        sim_cmd.simulate, robustness.run_study = saved
    text = err.getvalue()
    assert "Traceback" not in out.getvalue() + text and "internal error" not in text, text
    if rc == 2:
        assert text.count("\n") == 1 and text.endswith("\n"), text
        assert _snapshot(folder) == before, "a refused command changed files"
    if rc is None:
        assert _snapshot(folder) == before
    return Outcome(rc, text.strip())


# ------------------------------------------------------------------------------------------------
# Values: what a hostile but fair user types

NUMBER_TEXT = st.one_of(
    st.sampled_from(["nan", "NaN", "inf", "-inf", "+inf", "-1", "0", "-0", "1", "2", "0.5", "1e308", "-1e308",
                     "1e-308", "5e-324", "1e999", "1" * 400, "1" * 5001, "", " ", "abc", "1,2", "1,2,3", "true",
                     "false", "0x10", "1_000", "١", "1e", "--1", "None", "[1]", "{}", "1\n2"]),
    st.integers(-3, 3).map(str),  # the edges of most ranges
    st.sampled_from([100, 101, 999, 1000, 1001, 65536, 65537, 2**31, 2**63, 2**64]).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10**30, max_value=10**30).map(str),
    st.text(max_size=12),
)

SET_NAMES = ([f"gains.{n}" for n in Gains._fields] + [f"plant.{n}" for n in PlantParams._fields]
             + [f"controller.{n}" for n in common._CONTROLLER_TYPES if n != "shape"]
             + [f"shape.{n}" for n in common._SHAPE_TYPES] + [f"sim.{n}" for n in common._SIM_TYPES])


def _field(name: str) -> str:
    return name.split(".", 1)[1]


@pytest.mark.parametrize("name", SET_NAMES)
@given(value=NUMBER_TEXT)
@settings(max_examples=max(12, settings.default.max_examples // 12))  # per name
def test_set_values_are_refused_in_one_line_or_reach_the_run(name, value):
    """Every --set name with hostile values: refused naming the name, or accepted by the run's checks;
    a controller or shape setting the run accepts, a gains file accepts too (one validation path)."""
    with tempfile.TemporaryDirectory() as d:
        r = run_cli(["simulate", "--duration", "0.01", "--set", f"{name}={value}", "--out", f"{d}/x.npz"], d)
        assert r.rc in (None, 2), r
        if r.rc == 2:
            assert _field(name) in r.err, r.err
        ns = name.split(".")[0]
        if ns in ("gains", "controller", "shape"):
            g = run_cli(["gains", "--set", f"{name}={value}", "--out", f"{d}/g.json"], d, stub=False)
            # the gains verb writes its file exactly when simulate accepts the setting (or refuses only
            # the run it makes: too few or too many control periods of dt for the duration)
            assert g.rc in (0, 2), g
            assert (g.rc == 0) == (r.rc is None or "periods" in r.err), (r, g)
            if g.rc == 0:
                from jaxslider.gainsfile import read_gains_file
                read_gains_file(f"{d}/g.json")
        if ns == "sim" and r.rc is None:
            assert _sim_setting_valid(_field(name), value), (name, value)


def _sim_setting_valid(field: str, raw: str) -> bool:
    """The documented ranges of the run settings (an oracle independent of loop.py's checks)."""
    import jaxslider.loop as sim
    bounds = {"n_substeps": (1, sim.MAX_SUBSTEPS), "max_delay": (0, sim.MAX_DELAY), "unroll": (1, sim.MAX_UNROLL)}
    if field in bounds:
        lo, hi = bounds[field]
        return lo <= int(raw) <= hi
    if field == "duration":
        return math.isfinite(float(raw)) and float(raw) > 0
    if field == "y0":
        return math.isfinite(float(raw))
    if field == "law":
        return raw.strip() == "smc"
    return True


OPTIONS = {
    "simulate": ["--duration", "--dt", "--y0", "--seed"],
    "robustness": ["--duration", "--dt", "--y0", "--seed", "--realizations", "--chunk", "--bound", "--devices"],
    "gains": ["--dt", "--seed"],
}
_OPTION_FIELD = {"--duration": "duration", "--dt": "dt", "--y0": "y0", "--seed": "--seed"}


@given(verb=st.sampled_from(sorted(OPTIONS)), data=st.data(), value=NUMBER_TEXT)
def test_numeric_options(verb, data, value):
    """Numeric options with hostile values: one line naming the option, or the run is reached."""
    option = data.draw(st.sampled_from(OPTIONS[verb]))
    with tempfile.TemporaryDirectory() as d:
        out = {"simulate": f"{d}/x.npz", "robustness": f"{d}/r.json", "gains": f"{d}/g.json"}[verb]
        extra = {"simulate": ["--duration", "0.01"], "robustness": ["--duration", "0.01", "--realizations", "2"],
                 "gains": []}[verb]
        argv = [verb, *extra, f"{option}={value}" if value.startswith("-") else option, *(
            [] if value.startswith("-") else [value]), "--out", out]
        r = run_cli(argv, d, stub=verb != "gains")
        assert r.rc in (None, 0, 2), r
        if r.rc == 2:
            assert _OPTION_FIELD.get(option, option) in r.err or option in r.err, r.err


@given(values=st.fixed_dictionaries({}, optional={
    "K1": st.floats(0, 2000), "gamma1": st.floats(0.05, 1.0), "K_star": st.floats(0.01, 0.99),
    "p_eps": st.floats(0.1, 50), "plant.m": st.floats(0.01, 1.0), "plant.noise_std": st.floats(0, 1e-6)}))
@settings(max_examples=max(6, settings.default.max_examples // 25))
def test_valid_gain_and_plant_values_run(values):
    """A few valid values, for real: a finite run (exit 0, files written) or a divergence (exit 1, one line)."""
    with tempfile.TemporaryDirectory() as d:
        sets = [x for k, v in values.items() for x in ("--set", f"{k}={v!r}")]
        r = run_cli(["simulate", "--preset", "paper", "--duration", "0.01", *sets, "--out", f"{d}/x.npz"], d,
                    stub=False)
        assert r.rc in (0, 1), r
        if r.rc == 0:
            with np.load(f"{d}/x.npz") as f:
                assert np.all(np.isfinite(f["y"]))
        else:
            assert r.err.count("\n") == 0 and "diverged" in r.err


# ------------------------------------------------------------------------------------------------
# File formats: mutations of a valid file

def _leaf_paths(obj, path=()):
    """Every (path, value) of a JSON object, objects and lists included."""
    yield path, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaf_paths(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):  # the first few items of a long list (centres) are enough
            yield from _leaf_paths(v, path + (i,))


HOSTILE_JSON = st.sampled_from(["null", "true", "\"text\"", "[]", "{}", "[1, 2, 3]", "NaN", "Infinity", "-Infinity",
                                "-1", "0", "1e308", "-1e308", "1e-320", "1" * 400, "1" * 5001, "0.5", "2",
                                "99", "1.5", "[1e999]", "\"\"", "{\"a\": 1}"])


def _dump_with(obj, path, replacement: str | None, duplicate: bool = False) -> str:
    """JSON text of obj with the value at path replaced by raw JSON text (None: the key deleted;
    duplicate: the key written twice)."""
    def dump(o, p):
        if p == path and replacement is not None and not duplicate:
            return replacement
        if isinstance(o, dict):
            items = []
            for k, v in o.items():
                sub = p + (k,)
                if sub == path and replacement is None and not duplicate:
                    continue
                items.append(f"{json.dumps(k)}: {dump(v, sub)}")
                if sub == path and duplicate:
                    items.append(f"{json.dumps(k)}: {replacement or dump(v, sub)}")
            return "{" + ", ".join(items) + "}"
        if isinstance(o, list):
            return "[" + ", ".join(dump(v, p + (i,)) for i, v in enumerate(o)) + "]"
        return json.dumps(o)
    return dump(obj, ())


def _names(path) -> list[str]:
    return [str(k) for k in path if isinstance(k, str)]


MUTATION = st.sampled_from(["delete", "duplicate", "retype", "truncate", "flip"])


def _mutate(obj, data) -> tuple[bytes, tuple, str]:
    paths = [p for p, _ in _leaf_paths(obj) if p]
    path = data.draw(st.sampled_from(paths), label="path")
    kind = data.draw(MUTATION, label="mutation")
    text = _dump_with(obj, (), None).encode()
    if kind == "truncate":
        return text[:data.draw(st.integers(0, len(text) - 1), label="at")], path, kind
    if kind == "flip":
        i = data.draw(st.integers(0, len(text) - 1), label="at")
        return text[:i] + bytes([data.draw(st.integers(0, 255), label="byte")]) + text[i + 1:], path, kind
    if kind == "delete" and isinstance(path[-1], int):
        kind = "retype"
    if kind == "delete":
        return _dump_with(obj, path, None).encode(), path, kind
    if kind == "duplicate":
        if isinstance(path[-1], int):
            path = path[:-1]
        if not path or isinstance(path[-1], int):
            kind = "retype"
        else:
            return _dump_with(obj, path, data.draw(st.one_of(st.none(), HOSTILE_JSON)), duplicate=True).encode(), \
                path, kind
    return _dump_with(obj, path, data.draw(HOSTILE_JSON, label="value")).encode(), path, kind


@pytest.fixture(scope="module")
def gains_obj():
    from jaxslider import get_preset
    from jaxslider.gainsfile import gains_file_dict
    g, _, cfg = get_preset("paper")
    return json.loads(json.dumps(gains_file_dict(g, cfg.controller, cfg.reference, {"preset": "paper"})))


@given(data=st.data())
@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
def test_gains_file_mutations(gains_obj, data):
    """validate (and simulate --gains) on a mutated gains file: valid, or one line naming file and field."""
    raw, path, kind = _mutate(gains_obj, data)
    with tempfile.TemporaryDirectory() as d:
        f = os.path.join(d, "g.json")
        with open(f, "wb") as fh:
            fh.write(raw)
        r = run_cli(["validate", f], d)
        assert r.rc in (0, 2), r
        if r.rc == 2:
            assert r.err.startswith(f"jaxslider validate: error: {f}: "), r.err
            if kind in ("delete", "duplicate", "retype") and _names(path):
                named = _names(path)
                # the mutated key, or (a cross-field rule) the field it is checked against
                assert any(n in r.err for n in named) or "centres" in r.err, (path, r.err)
        else:
            s = run_cli(["simulate", "--gains", f, "--duration", "0.01", "--out", f"{d}/x.npz"], d)
            assert s.rc in (None, 2), s


@pytest.fixture(scope="module")
def spec_obj():
    from jaxslider.uncertainty import REALISTIC_SPEC
    return json.loads(json.dumps(REALISTIC_SPEC.to_dict()))


@given(data=st.data())
@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
def test_uncertainty_spec_mutations(spec_obj, data):
    """robustness --spec on a mutated spec (loaded and sampled; the study stubbed): reached, or one
    line naming the file and, for a parameter's entry, the parameter."""
    raw, path, kind = _mutate(spec_obj, data)
    with tempfile.TemporaryDirectory() as d:
        f = os.path.join(d, "spec.json")
        with open(f, "wb") as fh:
            fh.write(raw)
        r = run_cli(["robustness", "--spec", f, "--duration", "0.01", "--realizations", "4", "--compare", "paper",
                     "--out", f"{d}/r.json"], d)
        assert r.rc in (None, 2), r
        if r.rc == 2:
            assert r.err.startswith(f"jaxslider robustness: error: {f}: "), r.err
            if kind in ("delete", "duplicate", "retype") and len(_names(path)) >= 2 and path[0] == "params":
                assert path[1] in r.err, (path, r.err)  # the parameter is named


class Z(NamedTuple):
    a: np.ndarray
    b: np.ndarray


def _checkpoint(folder):
    import jax.numpy as jnp
    import optax
    from tuning.checkpoint import HIST_SCALARS, empty_history, save_checkpoint
    z = Z(jnp.asarray(0.5), jnp.asarray(-1.0))
    opt = optax.adam(0.1).init(z)
    meta = {"settings": "these"}
    state = dict(k=1, best_val=1.5, best_iter=0, best={"a": 1.0, "b": 2.0}, since=0, stopped="", elapsed=3.0)
    hist = empty_history(Z._fields)
    for k in HIST_SCALARS:
        hist[k].append(0.0)
    for k in Z._fields:
        hist["gains"][k].append(1.0)
    path = os.path.join(folder, "checkpoint.npz")
    save_checkpoint(path, meta, z, opt, state, hist)
    return path, (meta, z, opt, Z._fields)


CKPT_VALUES = st.sampled_from([np.asarray("text"), np.asarray("{}"), np.asarray("[1]"), np.asarray(1.0),
                               np.zeros(3), np.zeros((3, 3)), np.asarray(1, np.int64), np.asarray(np.nan),
                               np.asarray(True), np.zeros(0), np.asarray('{"k": -1}')])


@given(data=st.data())
def test_checkpoint_mutations(data):
    """load_checkpoint on a mutated checkpoint: loads, or ValueError in one line naming the file."""
    from tuning.checkpoint import load_checkpoint
    with tempfile.TemporaryDirectory() as d:
        path, args = _checkpoint(d)
        with np.load(path) as f:
            entries = {k: f[k] for k in f.files}
        kind = data.draw(st.sampled_from(["delete", "retype", "truncate", "flip"]), label="mutation")
        name = data.draw(st.sampled_from(sorted(entries)), label="entry")
        if kind in ("delete", "retype"):
            if kind == "delete":
                entries.pop(name)
            else:
                entries[name] = data.draw(CKPT_VALUES, label="value")
            with open(path, "wb") as f:
                np.savez(f, **entries)
        else:
            raw = open(path, "rb").read()
            i = data.draw(st.integers(0, len(raw) - 1), label="at")
            raw = raw[:i] if kind == "truncate" else raw[:i] + bytes([raw[i] ^ data.draw(st.integers(1, 255))]) + raw[i + 1:]
            with open(path, "wb") as f:
                f.write(raw)
        try:
            load_checkpoint(path, *args)
        except ValueError as exc:
            msg = str(exc)
            assert "\n" not in msg and msg.startswith(path) and "allow_pickle" not in msg, msg
            if kind in ("delete", "retype") and name not in ("format",):
                assert (name.split(".")[0] in msg or "optimizer" in msg
                        or (name == "meta" and "written with a different" in msg)), (name, msg)
