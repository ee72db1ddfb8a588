"""Options shared by the verbs that set up a rollout: preset, gains file, overrides."""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import typing

import jax.numpy as jnp

from ..controller import ControllerConfig
from ..gains import Gains, replace_gain
from ..kernel import ShapeConfig
from ..plant import PLANT_SPECS, PlantParams
from ..presets import PRESETS, Preset, get_preset
from ..loop import SimConfig
from ..reference import Reference


def add_setup_args(p: argparse.ArgumentParser, default_preset: str = "paper") -> None:
    which = p.add_mutually_exclusive_group()
    which.add_argument("--preset", default=default_preset, choices=sorted(PRESETS),
                       help="starting point (default %(default)s)")
    which.add_argument("--stage", metavar="FILE",
                       help="stage file (jaxslider.stage/1, `jaxslider stage`) instead of a preset: its plant and "
                            "the controller's nominal model, with Table 1 gains")
    p.add_argument("--gains", metavar="FILE", help="gains file (jaxslider.gains/1) to run instead of the preset's gains")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a gain (K1=0), a plant parameter (plant.m=0.08), a controller setting "
                        "(controller.differentiator=filtered, shape.adapt_gamma=true) or a run setting "
                        "(sim.n_substeps=8, reference.kind=sine); repeatable")
    p.add_argument("--magnetics", choices=("calibrated", "literal"),
                   help="scale of W' (Eq. 9): 'calibrated' stiffness k at y = 0 (the presets) or 'literal' Table 1 (PAPER-NOTES 2)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time [s]")
    p.add_argument("--dt", type=float, metavar="S", help="control period [s]")
    p.add_argument("--y0", type=float, metavar="M", help="initial position offset from r(0) [m]")
    p.add_argument("--seed", type=seed_int, default=0, help="PRNG seed for sensor noise (default %(default)s)")


MAX_SEED = 2**63 - 1  # what jax.random.PRNGKey takes


def seed_int(raw: str) -> int:
    """argparse type of --seed: an integer in [0, 2**63 - 1]."""
    try:
        v = int(raw)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{_short(raw)}' is not an integer") from None
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{_short(raw)} is outside its allowed range integer in [0, {MAX_SEED}]")
    return v


def _short(raw: str, n: int = 40) -> str:
    raw = str(raw)
    return raw if len(raw) <= n else f"{raw[:n - 3]}... ({len(raw)} characters)"


def check_output(option: str, path, suffix: str | None = None, folder: bool = False) -> None:
    """Refuse, before any work, an output path that cannot be written: empty, wrong suffix, folder
    absent or not writable, a folder where a file is wanted (folder=True: a folder to create or fill).
    The message names the option and the path as the user gave it."""
    if path is None:
        return
    path = str(path)
    if not path.strip():
        raise ValueError(f"{option} '{path}': empty path")
    if suffix and not path.endswith(suffix):
        raise ValueError(f"{option} {path}: must end in {suffix}")
    target = os.path.abspath(path)
    if folder:  # created if absent (with its parents): the nearest existing one must be a writable folder
        existing = target
        while not os.path.exists(existing):
            existing = os.path.dirname(existing)
        if not os.path.isdir(existing):
            raise ValueError(f"{option} {path}: {existing} exists and is not a folder")
        if not os.access(existing, os.W_OK | os.X_OK):
            raise ValueError(f"{option} {path}: folder {existing} is not writable")
        return
    parent = os.path.dirname(target)
    if os.path.isdir(target):
        raise ValueError(f"{option} {path}: is a folder, expected a file name")
    if not os.path.isdir(parent):
        raise ValueError(f"{option} {path}: folder {os.path.dirname(path) or parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: folder {os.path.dirname(path) or parent} is not writable")


def check_distinct_outputs(*pairs) -> None:
    """Refuse two output options naming the same file (the second write would replace the first)."""
    seen = {}
    for option, path in pairs:
        if path:
            key = os.path.realpath(path)
            if key in seen:
                raise ValueError(f"{option} {path}: the same file as {seen[key]}")
            seen[key] = option


def _parse_value(name: str, raw: str, typ):
    if typ is bool:
        low = raw.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"--set {name}: '{_short(raw)}' is not a boolean (use true or false)")
    if typ is str:
        return raw
    try:
        if typ is int:
            return int(raw)
        if typ is tuple:
            return tuple(float(x) for x in raw.split(","))
        return float(raw)
    except ValueError:
        raise ValueError(f"--set {name}: '{_short(raw)}' is not a valid {typ.__name__}") from None


def _field_types(cls) -> dict:
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, type(f.default)) for f in dataclasses.fields(cls)}


_CONTROLLER_TYPES = _field_types(ControllerConfig)
_SHAPE_TYPES = {k: type(v) for k, v in ShapeConfig()._asdict().items()}
_SIM_TYPES = {k: t for k, t in _field_types(SimConfig).items() if k not in ("controller", "reference", "forward_mode")}
_REFERENCE_TYPES = _field_types(Reference)


def _resolve(name: str) -> tuple[str, str]:
    """(namespace, field) for a --set name; bare names must be unambiguous."""
    if "." in name:
        ns, field = name.split(".", 1)
        known = {"gains": Gains._fields, "plant": PlantParams._fields, "controller": tuple(_CONTROLLER_TYPES),
                 "shape": tuple(_SHAPE_TYPES), "sim": tuple(_SIM_TYPES), "reference": tuple(_REFERENCE_TYPES)}
        if ns not in known:
            raise ValueError(f"--set {name}: unknown namespace '{ns}' (allowed: {', '.join(known)})")
        if field not in known[ns] or (ns == "controller" and field == "shape"):
            raise ValueError(f"--set {name}: unknown name '{field}' in {ns} (known: {', '.join(known[ns])})")
        return ns, field
    if name in Gains._fields:
        return "gains", name
    hits = [ns for ns, fields in (("plant", PlantParams._fields), ("controller", _CONTROLLER_TYPES),
                                  ("shape", _SHAPE_TYPES), ("sim", _SIM_TYPES)) if name in fields]
    if not hits:
        raise ValueError(f"--set {name}: unknown name (not a gain, plant, controller, shape or sim setting)")
    if len(hits) > 1:
        raise ValueError(f"--set {name}: ambiguous name, use one of {', '.join(f'{h}.{name}' for h in hits)}")
    return hits[0], name


def apply_overrides(preset: Preset, overrides: list[str]) -> Preset:
    """Apply NAME=VALUE strings to a preset; ValueError names the first bad one."""
    gains, plant, cfg = preset
    ctrl, shape = cfg.controller, cfg.controller.shape
    ctrl_changes, shape_changes, sim_changes, ref_changes = {}, {}, {}, {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set '{item}': expected NAME=VALUE")
        name, raw = (x.strip() for x in item.split("=", 1))
        ns, field = _resolve(name)
        if ns == "gains":
            gains = replace_gain(gains, field, _parse_value(name, raw, float))
        elif ns == "plant":
            v = PLANT_SPECS[field].check(f"plant {field}", _parse_value(name, raw, float))
            plant = plant._replace(**{field: jnp.asarray(v, jnp.float64)})
        elif ns == "controller":
            ctrl_changes[field] = _parse_value(name, raw, _CONTROLLER_TYPES[field])
        elif ns == "shape":
            shape_changes[field] = _parse_value(name, raw, _SHAPE_TYPES[field])
        elif ns == "reference":
            ref_changes[field] = _parse_value(name, raw, _REFERENCE_TYPES[field])
        else:
            sim_changes[field] = _parse_value(name, raw, _SIM_TYPES[field])
    try:  # ControllerConfig and SimConfig check their settings (the same check as a gains file's)
        ctrl = dataclasses.replace(ctrl, shape=shape._replace(**shape_changes), **ctrl_changes)
        ref = dataclasses.replace(cfg.reference, **ref_changes)
        cfg = dataclasses.replace(cfg, controller=ctrl, reference=ref, **sim_changes)
    except ValueError as exc:
        raise ValueError(f"--set: {exc}") from None
    return Preset(gains, plant, cfg)


def base_setup(args) -> Preset:
    """The preset, or the stage file's plant and controller model with Table 1 gains (`stage.stage_preset`)."""
    if getattr(args, "stage", None):
        from ..stage import read_stage_file, stage_preset
        if getattr(args, "magnetics", None):
            raise ValueError(f"--magnetics {args.magnetics}: a stage file sets W' itself (plant.w_scale in {args.stage})")
        return stage_preset(read_stage_file(args.stage))
    return get_preset(args.preset)


def setup_label(args) -> str:
    """'stage FILE' or 'preset NAME', for messages and reports."""
    return f"stage {args.stage}" if getattr(args, "stage", None) else f"preset {args.preset}"


def default_spec_for(args):
    """The uncertainty spec a study or tuning uses without --spec: the preset's, or for a stage
    file the realistic preset's (its relative entries scale about the stage's own values)."""
    from ..uncertainty import REALISTIC_SPEC, default_spec
    return REALISTIC_SPEC if getattr(args, "stage", None) else default_spec(args.preset)


def setup_from_args(args) -> Preset:
    """The rollout an argument namespace describes, validated."""
    preset = base_setup(args)
    if getattr(args, "gains", None):
        from ..gainsfile import read_gains_file  # the export issue's strict loader
        gf = read_gains_file(args.gains)
        d = getattr(args, "duration", None)
        duration = {"duration": d} if d is not None and math.isfinite(d) and d > 0 else {}
        try:  # the file's settings with this run's plant and duration (the message names the file)
            config = dataclasses.replace(preset.config, controller=gf.controller, reference=gf.reference, **duration)
        except ValueError as exc:
            raise ValueError(f"{args.gains}: {exc}") from None
        preset = preset._replace(gains=gf.gains, config=config)
    if getattr(args, "magnetics", None) == "literal":
        # keep the preset's own error on W' (realistic: stiffness x1.2), rescaled to the literal Table 1 magnitude
        from ..presets import magnetic_w_scale
        ratio = magnetic_w_scale("literal") / magnetic_w_scale("calibrated")
        preset = preset._replace(plant=preset.plant._replace(w_scale=preset.plant.w_scale * ratio))
    preset = apply_overrides(preset, args.overrides)
    gains, plant, cfg = preset
    changes = {}
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.y0 is not None:
        changes["y0"] = args.y0
    if args.dt is not None:
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise ValueError(f"--dt = {args.dt} must be finite and > 0 [s]")
        changes["controller"] = dataclasses.replace(cfg.controller, dt=args.dt)
    cfg = dataclasses.replace(cfg, **changes)  # one check of duration, dt and their number of periods
    if float(plant.delay) > cfg.max_delay:
        cfg = dataclasses.replace(cfg, max_delay=int(plant.delay))
    if cfg.n_periods < 2:
        raise ValueError(f"duration = {cfg.duration:g} s is shorter than two control periods of dt = {cfg.controller.dt:g} s")
    if cfg.law != "smc":
        raise ValueError(f"--set sim.law={cfg.law}: this verb runs the SMC gains of the preset or gains file; "
                         f"the PID baseline is run by `jaxslider robustness --compare pid`")
    from ..gains import validate_gains
    from ..plant import validate_plant
    validate_gains(gains)
    validate_plant(plant)
    return Preset(gains, plant, cfg)
