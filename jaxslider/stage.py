"""Stage files (schema ``jaxslider.stage/1``): one physical stage, the plant and the controller's model of it.

    stage = read_stage_file(path)                     # strict: StageFileError (one line) names the field
    write_stage_file(path, stage)                     # validated, atomic
    preset = stage_preset(stage)                      # Table 1 gains, this plant, matching run settings
    stage = stage_of(preset, provenance)              # a preset (after --set) as a stage

A stage file holds every `PlantParams` field (mechanics, electrics, magnetics, ripple, friction,
disturbance, driver limit, sensor, delay), how the plant is driven (``actuator``: 'voltage', the
coil of Eq. 6-7, or 'force', the ideal force actuator of the nominal preset) and the controller's
nominal model (m, c, k of Eq. 3/44; R, L, a_hat, b_hat, k_hat of the force-to-voltage conversion).
Each number is written as ``{"value": x, "unit": "kg"}``: SI, the unit must be the one listed
(a file in grams is refused, not converted). ``u_max`` null means no driver limit.
Layout, units and allowed ranges: docs/stage-format.md; JSON Schema: jaxslider/stage_schema.json
(`json_schema()`, built from the same tables). The file is parsed by the one strict reader
(`strictload`): duplicate keys, NaN/Infinity literals and unknown keys are refused.
"""
from __future__ import annotations

import datetime
import json
import math
import os
from typing import NamedTuple

import jax.numpy as jnp

from . import strictload
from .atomic import atomic_write
from .controller import CONTROLLER_SPECS, ControllerConfig
from .gainsfile import Field, GainsFileError, _check_field, _check_object, _field_schema, _show, _type_name
from .gains import PAPER_GAINS, make_gains
from .plant import PLANT_SPECS, PlantParams, validate_plant
from .presets import Preset
from .loop import SimConfig

SCHEMA = "jaxslider.stage/1"
ACTUATORS = ("voltage", "force")
NOMINAL_FIELDS = ("m", "c", "k", "R", "L", "a_hat", "b_hat", "k_hat")  # ControllerConfig's model of the stage

_PLANT_DOC = {
    "m": "moving mass (Eq. 6)", "c": "viscous friction (Eq. 6)", "R": "coil resistance (Eq. 7)",
    "L": "coil inductance (Eq. 7)", "a_hat": "flux linkage at centre (Eq. 8)", "b_hat": "flux linkage fall-off (Eq. 8)",
    "k_hat": "flux linkage spatial rate (Eq. 8)", "l_y": "coil length along y (Eq. 9)",
    "w_scale": "prefactor of the magnetic force W' (Eq. 9; PAPER-NOTES 2)",
    "k_spring": "spring of the ideal-force plant only (actuator 'force')",
    "ripple_amp": "force ripple / cogging amplitude", "ripple_pitch": "its spatial period", "ripple_phase": "its phase",
    "coulomb": "smooth Coulomb friction level", "coulomb_v": "velocity scale of its tanh smoothing",
    "cable_k": "cable carrier's position-dependent force -cable_k y",
    "dist_const": "constant external force", "dist_amp": "sinusoidal external force amplitude",
    "dist_freq": "its frequency", "u_max": "driver voltage limit (null: none)",
    "noise_std": "position sensor noise standard deviation", "quantum": "position sensor resolution (0: none)",
    "delay": "computation delay, whole control periods",
}
_NOMINAL_DOC = {"m": "nominal mass (Eq. 3, 44)", "c": "nominal viscous friction (Eq. 44)",
                "k": "nominal stiffness (Eq. 44)", "R": "nominal coil resistance", "L": "nominal coil inductance",
                "a_hat": "nominal flux linkage at centre (Eq. 8)", "b_hat": "nominal flux fall-off (Eq. 8)",
                "k_hat": "nominal flux spatial rate (Eq. 8)"}

PROVENANCE_LAYOUT = {
    "jaxslider_version": Field("string", doc="package version that wrote the file"),
    "created": Field("string", doc="creation time, ISO 8601 with time zone"),
    "source": Field("string", doc="where the values came from: a preset and its --set overrides, an identification, ..."),
    "note": Field("string", doc="free text"),
}


class StageFileError(ValueError):
    """A stage file (or what would be written as one) is not valid; the message is one line."""


class Stage(NamedTuple):
    plant: PlantParams  # every field () float64, SI (units: PLANT_SPECS)
    actuator: str  # 'voltage' | 'force'
    nominal: dict  # {NOMINAL_FIELDS: float}: the controller's model of the stage, SI
    provenance: dict


# --------------------------------------------------------------------------------------------
# Checking

def _error(fn, *args):
    """fn(*args), with the shared checks' GainsFileError (the same one-line messages) as StageFileError."""
    try:
        return fn(*args)
    except GainsFileError as exc:
        raise StageFileError(str(exc)) from None


def _quantity(where: str, v, rng, nullable: bool = False) -> float:
    """A {"value": x, "unit": u} entry: u must be rng.unit exactly, x in rng (null where nullable: inf)."""
    if not isinstance(v, dict) or set(v) != {"value", "unit"} or getattr(v, "duplicate", None) is not None:
        raise StageFileError(f"{where} = {_show(v)} is not an object {{\"value\": ..., \"unit\": \"{rng.unit}\"}}")
    if v["unit"] != rng.unit:
        raise StageFileError(f"{where}.unit = {_show(v['unit'])} is not allowed (this quantity is in '{rng.unit}', SI: "
                             "convert the value)")
    if v["value"] is None and nullable:
        return math.inf
    return float(_error(_check_field, f"{where}.value", v["value"], Field("integer" if rng.integer else "number", rng)))


def _section(where: str, obj, specs: dict, nullable=()) -> dict:
    if not isinstance(obj, dict):
        raise StageFileError(f"{where} = {_show(obj)} is {_type_name(obj)}, expected an object")
    strictload.check_keys(obj, specs, where, StageFileError)
    return {k: _quantity(f"{where}.{k}", obj[k], rng, k in nullable) for k, rng in specs.items()}


_TOP = ("schema", "actuator", "plant", "nominal_model", "provenance")
_NOMINAL_SPECS = {k: CONTROLLER_SPECS[k] for k in NOMINAL_FIELDS}


def parse_stage_dict(obj) -> Stage:
    """Check a parsed stage-file object strictly and build the `Stage` it describes."""
    if not isinstance(obj, dict):
        raise StageFileError(f"the top level = {_show(obj)} is {_type_name(obj)}, expected an object")
    if "schema" not in obj:
        raise StageFileError(f"schema is missing (expected '{SCHEMA}')")
    if obj["schema"] != SCHEMA:
        raise StageFileError(f"schema = {_show(obj['schema'])} is not supported (expected '{SCHEMA}')")
    strictload.check_keys(obj, _TOP, "", StageFileError)
    actuator = obj["actuator"]
    if not isinstance(actuator, str) or actuator not in ACTUATORS:
        raise StageFileError(f"actuator = {_show(actuator)} is not allowed (allowed: 'voltage', 'force')")
    plant = _section("plant", obj["plant"], PLANT_SPECS, nullable=("u_max",))
    nominal = _section("nominal_model", obj["nominal_model"], _NOMINAL_SPECS)
    prov = _error(_check_object, "provenance", obj["provenance"], PROVENANCE_LAYOUT)
    strictload.check_time(prov["created"], "provenance.created", StageFileError)
    p = PlantParams(**{k: jnp.asarray(plant[k], jnp.float64) for k in PlantParams._fields})
    return Stage(p, actuator, nominal, dict(prov))


def read_stage_file(path) -> Stage:
    """Load and strictly check a stage file; raises `StageFileError` with a one-line message naming the file."""
    path = os.fspath(path)
    try:
        obj = strictload.read_json(path)
    except strictload.StrictLoadError as exc:
        raise StageFileError(str(exc)) from None
    try:
        return parse_stage_dict(obj)
    except StageFileError as exc:
        raise StageFileError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------------------------
# Writing

def default_provenance(source: str = "", note: str = "") -> dict:
    from . import __version__
    return {"jaxslider_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "source": source, "note": note}


def stage_dict(stage: Stage) -> dict:
    """The JSON object of a stage file (numbers as {"value", "unit"}; u_max = inf as null)."""
    def q(v, rng):
        v = float(v)
        return {"value": None if math.isinf(v) and v > 0 else (int(v) if rng.integer and v == int(v) else v),
                "unit": rng.unit}
    return {"schema": SCHEMA, "actuator": stage.actuator,
            "plant": {k: q(getattr(stage.plant, k), PLANT_SPECS[k]) for k in PlantParams._fields},
            "nominal_model": {k: q(stage.nominal[k], rng) for k, rng in _NOMINAL_SPECS.items()},
            "provenance": {**default_provenance(), **stage.provenance}}


def dumps(obj) -> str:
    """JSON text: 2-space indent, one quantity ({"value", "unit"}) per line; floats by repr (exact)."""
    def dump(v, level):
        if isinstance(v, dict) and set(v) != {"value", "unit"}:
            pad = "  " * (level + 1)
            items = [f"{pad}{json.dumps(k)}: {dump(x, level + 1)}" for k, x in v.items()]
            return "{\n" + ",\n".join(items) + "\n" + "  " * level + "}"
        return json.dumps(v, allow_nan=False, separators=(", ", ": "))
    return dump(obj, 0) + "\n"


def stage_file_text(stage: Stage) -> str:
    """The stage file's text, checked as `read_stage_file` would read it and read back bit for bit."""
    obj = stage_dict(stage)
    back = parse_stage_dict(strictload.loads(dumps(obj)))  # names the first bad field
    same = all(float(getattr(back.plant, k)) == float(getattr(stage.plant, k)) for k in PlantParams._fields)
    if not (same and back.nominal == {k: float(stage.nominal[k]) for k in NOMINAL_FIELDS}):
        raise StageFileError("the stage would not read back identically")
    return dumps(obj)


def write_stage_file(path, stage: Stage) -> None:
    """Validate (as `read_stage_file` would) and write atomically: on failure the target is left as it was."""
    text = stage_file_text(stage)
    atomic_write(path, lambda f: f.write(text))


# --------------------------------------------------------------------------------------------
# Stages and presets

def stage_of(preset: Preset, provenance: dict | None = None) -> Stage:
    """The stage a preset (after any --set) simulates: its plant, actuator and controller model."""
    _, plant, cfg = preset
    validate_plant(plant)
    nominal = {k: float(getattr(cfg.controller, k)) for k in NOMINAL_FIELDS}
    prov = {**default_provenance(), **(provenance or {})}
    return Stage(PlantParams(*(jnp.asarray(float(v), jnp.float64) for v in plant)),
                 "force" if cfg.force_actuator else "voltage", nominal, prov)


def stage_preset(stage: Stage) -> Preset:
    """Table 1 gains on this stage: the controller's model is the stage's nominal model, its
    force-to-voltage conversion the default one (deadbeat) on a voltage stage and none on a force
    stage, the delay line as long as the plant's delay. stage_preset(stage_of(p)) == p for the presets."""
    force = stage.actuator == "force"
    ctrl = ControllerConfig(**stage.nominal, force_to_voltage="none" if force else "deadbeat")
    cfg = SimConfig(controller=ctrl, force_actuator=force, max_delay=int(stage.plant.delay))
    return Preset(make_gains(**PAPER_GAINS), stage.plant, cfg)


# --------------------------------------------------------------------------------------------
# JSON Schema (jaxslider/stage_schema.json is json_schema(); a test keeps them equal)

def _quantity_schema(name: str, rng, doc: str, nullable: bool = False) -> dict:
    value = _field_schema(Field("integer" if rng.integer else "number", rng))
    if nullable:
        value = {"anyOf": [value, {"type": "null"}]}
    return {"type": "object", "additionalProperties": False, "required": ["value", "unit"],
            "description": f"{doc} [{rng.unit}]",
            "properties": {"value": value, "unit": {"const": rng.unit}}}


def json_schema() -> dict:
    def section(specs, docs, nullable=()):
        return {"type": "object", "additionalProperties": False, "required": list(specs),
                "properties": {k: _quantity_schema(k, rng, docs[k], k in nullable) for k, rng in specs.items()}}
    prov = {"type": "object", "additionalProperties": False, "required": list(PROVENANCE_LAYOUT),
            "properties": {k: _field_schema(f) for k, f in PROVENANCE_LAYOUT.items()}}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": SCHEMA,
            "description": "jaxslider stage file: the plant (every PlantParams field), how it is driven, and the "
                           "controller's nominal model; SI, each number with its unit. Checked beyond the schema by "
                           "read_stage_file: provenance.created is ISO 8601 with a time zone; NaN/Infinity literals "
                           "and duplicate keys are refused.",
            "type": "object", "additionalProperties": False, "required": list(_TOP),
            "properties": {"schema": {"const": SCHEMA, "description": "format name and version"},
                           "actuator": {"enum": list(ACTUATORS), "description": "'voltage': the coil (Eq. 6-7); "
                                        "'force': an ideal force actuator (the nominal preset)"},
                           "plant": section(PLANT_SPECS, _PLANT_DOC, ("u_max",)),
                           "nominal_model": section(_NOMINAL_SPECS, _NOMINAL_DOC),
                           "provenance": prov}}


def schema_path() -> str:
    return os.path.join(os.path.dirname(__file__), "stage_schema.json")
