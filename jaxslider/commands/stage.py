"""`jaxslider stage`: write a stage file (schema jaxslider.stage/1) from a preset or another stage file."""
from __future__ import annotations

from .common import _resolve, apply_overrides, base_setup, check_output, setup_label
from ..presets import PRESETS
from ..stage import ACTUATORS, NOMINAL_FIELDS, SCHEMA, stage_of, write_stage_file


def register(sub):
    p = sub.add_parser("stage", help=f"write a stage file ({SCHEMA}) to edit: a preset's plant and controller model")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--preset", default="realistic", choices=sorted(PRESETS), help="starting point (default %(default)s)")
    which.add_argument("--stage", metavar="FILE", help="a stage file to start from instead")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a plant parameter (plant.m=0.09) or the controller's nominal model "
                        f"(controller.{'|'.join(NOMINAL_FIELDS)}); repeatable")
    p.add_argument("--actuator", choices=ACTUATORS,
                   help="'voltage' (the coil, Eq. 6-7) or 'force' (an ideal force actuator); default the starting point's")
    p.add_argument("--note", default="", help="free text to record in the provenance")
    p.add_argument("--out", required=True, metavar="FILE", help="stage file to write (atomically)")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output("--out", args.out, ".json")
    for item in args.overrides:
        name = item.split("=", 1)[0].strip()
        if "=" in item:
            ns, field = _resolve(name)
            if not (ns == "plant" or (ns == "controller" and field in NOMINAL_FIELDS)):
                raise ValueError(f"--set {name}: not part of a stage file (only plant.* and the controller's nominal "
                                 f"model: {', '.join('controller.' + f for f in NOMINAL_FIELDS)})")
    base = base_setup(args)
    if args.actuator is not None:  # the conversion follows the actuator, so that the overrides check passes
        import dataclasses
        cfg = base.config
        force = args.actuator == "force"
        ctrl = dataclasses.replace(cfg.controller, force_to_voltage="none" if force else "deadbeat")
        base = base._replace(config=dataclasses.replace(cfg, controller=ctrl, force_actuator=force))
    preset = apply_overrides(base, args.overrides)
    source = setup_label(args) + "".join(f" --set {o}" for o in args.overrides)
    stage = stage_of(preset, {"source": source, "note": args.note})
    write_stage_file(args.out, stage)
    print(f"wrote {args.out}: {source}, actuator {stage.actuator}")
    return 0
