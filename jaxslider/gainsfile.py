"""Gains files (schema ``jaxslider.gains/1``): what a tuned controller needs to run on the stage.

    gf = read_gains_file(path)                   # strict: GainsFileError (one line) names the field
    write_gains_file(path, gains, controller, reference, provenance)   # validated, atomic

Layout, units and allowed ranges: docs/gains-format.md; JSON Schema: jaxslider/gains_schema.json
(`json_schema()` builds it from the same tables this module checks against). No pickle, no eval:
the file is parsed by `json` with NaN/Infinity literals and duplicate keys refused.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
from typing import Any, NamedTuple

import numpy as np

from . import strictload
from .atomic import atomic_write
from .controller import (CENTRES, MAX_CENTRES, DIFFERENTIATORS, FORCE_TO_VOLTAGE, IDEAL_INIT, IDEAL_MODELS, OBSERVER_CHOICES,
                         SURFACES, ControllerConfig, dictionary)
from .gains import GAIN_SPECS, Gains, make_gains
from .kernel import STATISTICS, ShapeConfig
from .ranges import Range
from .realtime import ADDED_KEYS, fill_added_keys  # noqa: F401  (the table lives with the standalone reader)
from .reference import Reference
from .strictload import HugeInt, NonFinite, StrictDict

SCHEMA = "jaxslider.gains/1"
_INF = math.inf


class GainsFileError(ValueError):
    """A gains file (or what would be written as one) is not valid; the message is one line."""


class GainsFile(NamedTuple):
    gains: Gains
    controller: ControllerConfig
    reference: Reference
    provenance: dict


# --------------------------------------------------------------------------------------------
# The layout: one table, used to check, to document and to build the JSON Schema.

class Field(NamedTuple):
    kind: str  # 'number' | 'integer' | 'bool' | 'enum' | 'pair' | 'centres' | 'string' | 'nullable-string' | 'nullable-integer' | 'numbers'
    rng: Range | None = None
    allowed: tuple = ()
    doc: str = ""


def _num(unit, low=-_INF, high=_INF, low_open=True, high_open=True, doc=""):
    return Field("number", Range(unit, low, high, low_open, high_open), doc=doc)


_POS = dict(low=0.0)
_NONNEG = dict(low=0.0, low_open=False)

GAINS_LAYOUT = {name: Field("number", spec, doc=spec.doc) for name, spec in GAIN_SPECS.items()}

CONTROLLER_LAYOUT = {
    "dt": _num("s", **_POS, doc="control period; the reference is sampled at t_k = k dt"),
    "nominal_model": {
        "m": _num("kg", **_POS, doc="nominal mass (Eq. 3, 44)"),
        "c": _num("N s/m", **_NONNEG, doc="nominal viscous friction: f0 = -c v - k y (Eq. 44)"),
        "k": _num("N/m", **_NONNEG, doc="nominal stiffness (Eq. 44)"),
    },
    "force_to_voltage": {
        "mode": Field("enum", allowed=FORCE_TO_VOLTAGE,
                      doc="'deadbeat' (exact ZOH of L di/dt = -R i - Phi v + u), 'static' (u = R i + Phi v), 'none' (output is the force)"),
        "R": _num("ohm", **_POS, doc="nominal coil resistance"),
        "L": _num("H", **_POS, doc="nominal coil inductance"),
        "a_hat": _num("N/A", **_POS, doc="nominal flux linkage at centre (Eq. 8)"),
        "b_hat": _num("N/A", **_NONNEG, doc="nominal flux fall-off (Eq. 8)"),
        "k_hat": _num("1/m", **_NONNEG, doc="nominal flux spatial rate (Eq. 8)"),
    },
    "differentiator": Field("enum", allowed=DIFFERENTIATORS,
                            doc="'difference' (backward differences) or 'filtered' (3rd-order filter, bandwidth gains.omega_f)"),
    "compensation": Field("bool", doc="subtract K* Delta_hat in f_u (Eq. 33)"),
    "observer": Field("enum", allowed=OBSERVER_CHOICES,
                      doc="observer of Delta: 'klms' (Eq. 13-25), 'dob' (Q-filter DOB, bandwidth gains.omega_dob) or 'eso' (extended state observer, bandwidth gains.omega_eso)"),
    "surface": Field("enum", allowed=SURFACES, doc="'consistent' (PAPER-NOTES 1) or 'literal' (Eq. 29 as printed)"),
    "ideal_init": Field("enum", allowed=IDEAL_INIT, doc="ideal model starts at r(0) ('reference') or at the first sample at rest ('plant')"),
    "ideal_model": Field("enum", allowed=IDEAL_MODELS,
                         doc="ideal model over a period: 'exact' (closed loop of Eq. 3 + 32, designed poles) or 'zoh' (Eq. 3 open loop, f_u* held)"),
    "kernel": {
        "recipe": Field("enum", allowed=CENTRES, doc="how the centres were made: 'grid' or 'normal' (N(0,1) draws)"),
        "n_centres": Field("integer", Range("-", 1.0, _INF, low_open=False, integer=True), doc="number of centres N (a perfect square for 'grid')"),
        "grid_extent": _num("normalised", **_POS, doc="'grid': centres span [-extent, extent]^2"),
        "centre_seed": Field("integer", Range("-", 0.0, _INF, low_open=False, integer=True), doc="'normal': numpy default_rng seed"),
        "state_offset": Field("pair", Range("m, m/s"), doc="(y, v) subtracted before scaling: x = ((y - y_c)/y_s, (v - v_c)/v_s)"),
        "state_scale": Field("pair", Range("m, m/s", 0.0), doc="(y_s, v_s) divisors of the normalisation"),
        "eps_norm": _num("-", **_NONNEG, doc="regularisation of 1/||k||^2 in Eq. 25 (0: literal)"),
        "centres": Field("centres", doc="the dictionary x~_i, N pairs [y, v] in normalised units; must equal the recipe's"),
    },
    "shape": {
        "adapt_sigma": Field("bool", doc="Step 5: sigma <- sqrt(M2)"),
        "adapt_gamma": Field("bool", doc="Step 6: Eq. 42"),
        "prior_count": _num("samples", **_NONNEG, doc="weight of the initial (sigma, gamma0) as pseudo-samples"),
        "min_rate": _num("-", 0.0, 1.0, low_open=False, high_open=False, doc="floor of the averaging rate 1/count"),
        "gamma_min": _num("-", **_POS, doc="lower clip of gamma"),
        "gamma_max": _num("-", **_POS, doc="upper clip of gamma (>= gamma_min)"),
        "statistic": Field("enum", allowed=STATISTICS,
                           doc="kurtosis of Eq. 40: 'component' (mean of each component's M4/M2^2) or 'pooled' (components as one sample)"),
    },
    "reference": {
        "kind": Field("enum", allowed=("paper", "sine", "scurve"), doc="r(t): 'paper' A(1 - cos 2 pi f t) + offset (Eq. 45), 'sine', 'scurve'"),
        "amplitude": _num("m", doc="'paper', 'sine'"),
        "freq": _num("Hz", **_NONNEG, doc="'paper', 'sine'"),
        "offset": _num("m", doc="added to r"),
        "distance": _num("m", doc="'scurve': length of the move"),
        "move_time": _num("s", **_POS, doc="'scurve': duration of the move"),
        "start": _num("s", doc="'scurve': start of the move"),
    },
}

PROVENANCE_LAYOUT = {
    "jaxslider_version": Field("string", doc="package version that wrote the file"),
    "created": Field("string", doc="creation time, ISO 8601 with time zone"),
    "preset": Field("nullable-string", doc="preset the gains started from (null: none)"),
    "seed": Field("nullable-integer", doc="PRNG seed of the tuning or simulation (null: none)"),
    "tuning_losses": Field("numbers", doc="loss per tuning iteration, finite numbers (empty: not tuned)"),
    "note": Field("string", doc="free text"),
}

LAYOUT = {"schema": Field("string", doc=f"always '{SCHEMA}'"), "gains": GAINS_LAYOUT,
          "controller": CONTROLLER_LAYOUT, "provenance": PROVENANCE_LAYOUT}

# where each ControllerConfig / ShapeConfig / Reference field lives in the file
_CONTROLLER_MAP = {
    "dt": ("dt",), "m": ("nominal_model", "m"), "c": ("nominal_model", "c"), "k": ("nominal_model", "k"),
    "R": ("force_to_voltage", "R"), "L": ("force_to_voltage", "L"), "a_hat": ("force_to_voltage", "a_hat"),
    "b_hat": ("force_to_voltage", "b_hat"), "k_hat": ("force_to_voltage", "k_hat"),
    "force_to_voltage": ("force_to_voltage", "mode"), "surface": ("surface",), "differentiator": ("differentiator",),
    "compensation": ("compensation",), "observer": ("observer",), "ideal_init": ("ideal_init",), "ideal_model": ("ideal_model",),
    "centres": ("kernel", "recipe"),
    "n_centres": ("kernel", "n_centres"), "grid_extent": ("kernel", "grid_extent"), "centre_seed": ("kernel", "centre_seed"),
    "state_offset": ("kernel", "state_offset"), "state_scale": ("kernel", "state_scale"), "eps_norm": ("kernel", "eps_norm"),
    "shape": ("shape",),
}


def check_layout_complete() -> None:
    """Raise GainsFileError if ControllerConfig, ShapeConfig or Reference has a field the file has no place for."""
    for f in dataclasses.fields(ControllerConfig):
        if f.name not in _CONTROLLER_MAP:
            raise GainsFileError(f"ControllerConfig field '{f.name}' has no place in {SCHEMA}")
    for name in ShapeConfig._fields:
        if name not in CONTROLLER_LAYOUT["shape"]:
            raise GainsFileError(f"ShapeConfig field '{name}' has no place in {SCHEMA}")
    for f in dataclasses.fields(Reference):
        if f.name not in CONTROLLER_LAYOUT["reference"]:
            raise GainsFileError(f"Reference field '{f.name}' has no place in {SCHEMA}")


# --------------------------------------------------------------------------------------------
# Strict parsing

# the strict reader's markers (jaxslider/strictload.py), under the names this module has used
_NonFinite = NonFinite
_Obj = StrictDict
_pairs = strictload._pairs


def _show(v) -> str:
    if isinstance(v, _NonFinite):
        return v.text
    if isinstance(v, float):
        return repr(v)
    try:
        text = json.dumps(v, default=str)
    except (TypeError, ValueError):
        text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _type_name(v) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if v is None:
        return "null"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "an object"
    if isinstance(v, (int, float)):
        return "a number"
    return type(v).__name__


def _fmt(v: float) -> str:
    """Short form of v, or its full repr where the short form would hide the difference."""
    short = f"{v:g}"
    return short if float(short) == v else repr(v)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_number(where: str, v, rng: Range | None) -> float:
    if isinstance(v, HugeInt):
        raise GainsFileError(f"{where} = {_show(v)} is too large{'' if rng is None else f' (allowed: {rng.describe()})'}")
    if isinstance(v, _NonFinite) or (_is_number(v) and not math.isfinite(v)):
        raise GainsFileError(f"{where} = {_show(v)} is not a finite number")
    if not _is_number(v):
        raise GainsFileError(f"{where} = {_show(v)} is {_type_name(v)}, expected a number")
    v = float(v)
    if rng is not None and not rng.contains(v):
        unit = f" [{rng.unit}]" if rng.unit and rng.unit != "-" else ""
        raise GainsFileError(f"{where} = {_fmt(v)} is outside its allowed range {rng.describe()}{unit}")
    return v


def _check_integer(where: str, v, rng: Range | None) -> int:
    if isinstance(v, HugeInt):
        raise GainsFileError(f"{where} = {_show(v)} is too large{'' if rng is None else f' (allowed: {rng.describe()})'}")
    if isinstance(v, _NonFinite) or not isinstance(v, int) or isinstance(v, bool):
        what = "a number with a fraction or exponent" if isinstance(v, (float, _NonFinite)) else _type_name(v)
        raise GainsFileError(f"{where} = {_show(v)} is {what}, expected an integer")
    if rng is not None and not rng.contains(float(v)):
        raise GainsFileError(f"{where} = {v} is outside its allowed range {rng.describe()}")
    return v


def _check_field(where: str, v, f: Field):
    if f.kind == "number":
        return _check_number(where, v, f.rng)
    if f.kind == "integer":
        return _check_integer(where, v, f.rng)
    if f.kind == "bool":
        if not isinstance(v, bool):
            raise GainsFileError(f"{where} = {_show(v)} is {_type_name(v)}, expected true or false")
        return v
    if f.kind == "enum":
        if not isinstance(v, str) or v not in f.allowed:
            raise GainsFileError(f"{where} = {_show(v)} is not allowed (allowed: {', '.join(repr(a) for a in f.allowed)})")
        return v
    if f.kind in ("string", "nullable-string"):
        if v is None and f.kind == "nullable-string":
            return None
        if not isinstance(v, str):
            raise GainsFileError(f"{where} = {_show(v)} is {_type_name(v)}, expected a string")
        return v
    if f.kind == "nullable-integer":
        return None if v is None else _check_integer(where, v, None)
    if f.kind == "pair":
        if not isinstance(v, list) or len(v) != 2:
            raise GainsFileError(f"{where} = {_show(v)} is {_type_name(v)}, expected a list of 2 numbers")
        return tuple(_check_number(f"{where}[{i}]", x, f.rng) for i, x in enumerate(v))
    if f.kind == "numbers":
        if not isinstance(v, list):
            raise GainsFileError(f"{where} = {_show(v)} is {_type_name(v)}, expected a list of numbers")
        return [_check_number(f"{where}[{i}]", x, None) for i, x in enumerate(v)]
    if f.kind == "centres":
        if not isinstance(v, list):
            raise GainsFileError(f"{where} = {_show(v)} is {_type_name(v)}, expected a list of [y, v] pairs")
        out = []
        for i, row in enumerate(v):
            if not isinstance(row, list) or len(row) != 2:
                raise GainsFileError(f"{where}[{i}] = {_show(row)} is {_type_name(row)}, expected a pair [y, v]")
            out.append([_check_number(f"{where}[{i}][{j}]", x, None) for j, x in enumerate(row)])
        return out
    raise AssertionError(f.kind)


def _check_object(where: str, obj, layout: dict) -> dict:
    """Every key of layout present, no other key, each value checked; returns plain values."""
    label = where or "the top level"
    if not isinstance(obj, dict):
        raise GainsFileError(f"{label} = {_show(obj)} is {_type_name(obj)}, expected an object")
    strictload.check_keys(obj, layout, where, GainsFileError)
    out = {}
    for key, spec in layout.items():
        w = _join(where, key)
        out[key] = _check_object(w, obj[key], spec) if isinstance(spec, dict) else _check_field(w, obj[key], spec)
    return out


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def parse_gains_dict(obj: Any) -> GainsFile:
    """Check a parsed gains-file object strictly and build the `GainsFile` it describes."""
    if not isinstance(obj, dict):
        raise GainsFileError(f"the top level = {_show(obj)} is {_type_name(obj)}, expected an object")
    if "schema" not in obj:
        raise GainsFileError(f"schema is missing (expected '{SCHEMA}')")
    if obj["schema"] != SCHEMA:
        raise GainsFileError(f"schema = {_show(obj['schema'])} is not supported (expected '{SCHEMA}')")
    fill_added_keys(obj)
    v = _check_object("", obj, LAYOUT)
    c = v["controller"]
    sh, ref = c["shape"], c["reference"]
    if sh["gamma_max"] < sh["gamma_min"]:
        raise GainsFileError(f"controller.shape.gamma_max = {_fmt(sh['gamma_max'])} is below controller.shape.gamma_min = {_fmt(sh['gamma_min'])}")
    kn = c["kernel"]
    if kn["n_centres"] > MAX_CENTRES:
        raise GainsFileError(f"controller.kernel.n_centres = {kn['n_centres']} is more than the largest allowed, {MAX_CENTRES}")
    if kn["recipe"] == "grid" and math.isqrt(kn["n_centres"]) ** 2 != kn["n_centres"]:
        raise GainsFileError(f"controller.kernel.n_centres = {kn['n_centres']} must be a perfect square with recipe 'grid'")
    strictload.check_time(v["provenance"]["created"], "provenance.created", GainsFileError)

    values = {}
    for name, path in _CONTROLLER_MAP.items():
        if name == "shape":
            continue
        cur = c
        for part in path:
            cur = cur[part]
        values[name] = cur
    try:
        cfg = ControllerConfig(shape=ShapeConfig(**sh), **values)
        reference = Reference(**ref)
    except ValueError as exc:  # the checks above cover what ControllerConfig/Reference refuse
        raise GainsFileError(f"controller: {exc}") from None

    want = dictionary(cfg)
    got = kn["centres"]
    if len(got) != want.shape[0]:
        raise GainsFileError(f"controller.kernel.centres has {len(got)} pairs, expected controller.kernel.n_centres = {want.shape[0]}")
    got = np.asarray(got, dtype=np.float64)
    bad = np.argwhere(got != want)
    if bad.size:
        i, j = (int(x) for x in bad[0])
        raise GainsFileError(f"controller.kernel.centres[{i}][{j}] = {float(got[i, j])!r} differs from the recipe's {float(want[i, j])!r} "
                             f"(the centres must be what controller.dictionary gives for recipe '{cfg.centres}')")
    return GainsFile(make_gains(**v["gains"]), cfg, reference, dict(v["provenance"]))


def read_gains_file(path) -> GainsFile:
    """Load and strictly check a gains file; raises `GainsFileError` with a one-line message."""
    path = os.fspath(path)
    try:
        obj = strictload.read_json(path)
    except strictload.StrictLoadError as exc:
        raise GainsFileError(str(exc)) from None
    try:
        return parse_gains_dict(obj)
    except GainsFileError as exc:
        raise GainsFileError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------------------------
# Writing

def controller_section(controller: ControllerConfig, reference: Reference) -> dict:
    """The "controller" object of a gains file (reference included, centres written out)."""
    check_layout_complete()
    c: dict = {}
    for name, path in _CONTROLLER_MAP.items():
        if name == "shape":
            continue
        val = getattr(controller, name)
        if isinstance(val, tuple):
            val = [float(x) for x in val]
        elif isinstance(val, float):
            val = float(val)
        cur = c
        for part in path[:-1]:
            cur = cur.setdefault(part, {})
        cur[path[-1]] = val
    c["kernel"]["centres"] = [[float(a), float(b)] for a, b in np.asarray(dictionary(controller))]
    c["shape"] = {k: (v if isinstance(v, (bool, str)) else float(v)) for k, v in controller.shape._asdict().items()}
    c["reference"] = {f.name: getattr(reference, f.name) for f in dataclasses.fields(Reference)}
    c["reference"] = {k: (v if isinstance(v, str) else float(v)) for k, v in c["reference"].items()}
    # key order as documented
    return _ordered(c, CONTROLLER_LAYOUT)


def _ordered(d: dict, layout: dict) -> dict:
    return {k: (_ordered(d[k], layout[k]) if isinstance(layout[k], dict) and isinstance(d.get(k), dict) else d[k])
            for k in layout if k in d} | {k: v for k, v in d.items() if k not in layout}


def _plain_float(x):
    """float(x) for numpy/jax scalars and Python numbers; anything else unchanged (the check names it)."""
    if isinstance(x, (bool, str)) or x is None:
        return x
    try:
        return float(x)
    except (TypeError, ValueError):
        return x


def default_provenance() -> dict:
    from . import __version__
    return {"jaxslider_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "preset": None, "seed": None, "tuning_losses": [], "note": ""}


def gains_file_dict(gains: Gains, controller: ControllerConfig, reference: Reference, provenance: dict) -> dict:
    """The JSON object of a gains file. provenance: any of the keys of PROVENANCE_LAYOUT (the rest
    default: this package's version, the current UTC time, no preset, no seed, no losses, no note)."""
    prov = default_provenance()
    for k, v in (provenance or {}).items():
        if k not in PROVENANCE_LAYOUT:
            raise GainsFileError(f"provenance.{k} is an unknown key (known in provenance: {', '.join(PROVENANCE_LAYOUT)})")
        prov[k] = v
    losses = prov.get("tuning_losses")
    if not isinstance(losses, (str, dict)) and hasattr(losses, "__iter__"):  # list, tuple, numpy or jax array
        prov["tuning_losses"] = [_plain_float(x) for x in losses]
    seed = prov.get("seed")
    if not isinstance(seed, (bool, int, type(None))) and hasattr(seed, "__index__"):  # numpy / jax integer
        prov["seed"] = int(seed)
    return {"schema": SCHEMA,
            "gains": {name: float(getattr(gains, name)) for name in Gains._fields},
            "controller": controller_section(controller, reference),
            "provenance": prov}


def dumps(obj: dict) -> str:
    """JSON text of a gains-file object: 2-space indent, number lists on one line, centres one pair a line.

    Floats are written with repr, so every value reads back exactly; NaN/inf refused."""
    return _dump(obj, 0) + "\n"


def _dump(v, level: int) -> str:
    pad = "  " * (level + 1)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f"{pad}{json.dumps(k)}: {_dump(x, level + 1)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + "  " * level + "}"
    if isinstance(v, list) and v and all(isinstance(x, list) for x in v):
        return "[\n" + ",\n".join(pad + _dump(x, level + 1) for x in v) + "\n" + "  " * level + "]"
    return json.dumps(v, allow_nan=False, separators=(", ", ": "))


def _write_text(f, text: str) -> None:
    f.write(text)


def gains_file_text(gains: Gains, controller: ControllerConfig, reference: Reference, provenance: dict) -> str:
    """The gains file's text, validated as `read_gains_file` would read it (GainsFileError names the field)."""
    obj = gains_file_dict(gains, controller, reference, provenance)
    parse_gains_dict(obj)  # names the first bad field (NaN, range, type, centres)
    text = dumps(obj)
    back = parse_gains_dict(strictload.loads(text))
    if back.controller != controller or back.reference != reference:
        raise GainsFileError("the controller settings would not read back identically")
    return text


def write_gains_file(path, gains: Gains, controller: ControllerConfig, reference: Reference, provenance: dict) -> None:
    """Validate (as `read_gains_file` would) and write atomically: on any failure the target is
    left as it was (absent or intact), never truncated."""
    text = gains_file_text(gains, controller, reference, provenance)
    atomic_write(path, lambda f: _write_text(f, text))


# --------------------------------------------------------------------------------------------
# JSON Schema (jaxslider/gains_schema.json is json_schema(); a test keeps them equal)

def _range_schema(rng: Range) -> dict:
    s: dict = {}
    if math.isfinite(rng.low):
        s["exclusiveMinimum" if rng.low_open else "minimum"] = rng.low
    if math.isfinite(rng.high):
        s["exclusiveMaximum" if rng.high_open else "maximum"] = rng.high
    return s


def _field_schema(f: Field) -> dict:
    unit = f" [{f.rng.unit}]" if f.rng is not None and f.rng.unit not in ("", "-") else ""
    desc = {"description": f.doc + unit} if (f.doc or unit) else {}
    if f.kind == "number":
        return {"type": "number", **_range_schema(f.rng), **desc}
    if f.kind == "integer":
        return {"type": "integer", **_range_schema(f.rng), **desc}
    if f.kind == "bool":
        return {"type": "boolean", **desc}
    if f.kind == "enum":
        return {"enum": list(f.allowed), **desc}
    if f.kind == "string":
        return {"type": "string", **desc}
    if f.kind == "nullable-string":
        return {"type": ["string", "null"], **desc}
    if f.kind == "nullable-integer":
        return {"type": ["integer", "null"], **desc}
    if f.kind == "pair":
        return {"type": "array", "items": {"type": "number", **_range_schema(f.rng)}, "minItems": 2, "maxItems": 2, **desc}
    if f.kind == "numbers":
        return {"type": "array", "items": {"type": "number"}, **desc}
    if f.kind == "centres":
        return {"type": "array", "minItems": 1,
                "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}, **desc}
    raise AssertionError(f.kind)


def _object_schema(layout: dict) -> dict:
    return {"type": "object", "additionalProperties": False, "required": list(layout),
            "properties": {k: (_object_schema(v) if isinstance(v, dict) else _field_schema(v)) for k, v in layout.items()}}


def json_schema() -> dict:
    s = _object_schema(LAYOUT)
    s["properties"]["schema"] = {"const": SCHEMA, "description": "format name and version"}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": SCHEMA,
            "description": "jaxslider gains file: gains, controller settings (with the reference), provenance. "
                           "Cross-field rules the schema cannot say (checked by read_gains_file): grid n_centres is a "
                           "perfect square, centres equal controller.dictionary of the recipe, gamma_max >= gamma_min, "
                           "provenance.created is ISO 8601 with a time zone; NaN/Infinity literals are refused.",
            **s}


def schema_path() -> str:
    return os.path.join(os.path.dirname(__file__), "gains_schema.json")
