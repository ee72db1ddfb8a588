"""`jaxslider gains`: write a preset's gains file (schema jaxslider.gains/1)."""
from __future__ import annotations

import dataclasses
import math

from .common import _resolve, apply_overrides, check_output, seed_int
from ..gains import validate_gains
from ..gainsfile import SCHEMA, write_gains_file
from ..presets import PRESETS, get_preset


def register(sub):
    p = sub.add_parser("gains", help=f"write a preset's gains file ({SCHEMA})")
    p.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="starting point (default %(default)s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a gain (K1=0), a controller setting (controller.differentiator=filtered) or a "
                        "shape setting (shape.adapt_gamma=true) before writing; repeatable")
    p.add_argument("--dt", type=float, metavar="S", help="control period [s]")
    p.add_argument("--seed", type=seed_int, help="PRNG seed to record in the provenance")
    p.add_argument("--note", default="", help="free text to record in the provenance")
    p.add_argument("--out", required=True, metavar="FILE", help="gains file to write (atomically)")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output("--out", args.out)
    for item in args.overrides:
        name = item.split("=", 1)[0].strip()
        if "=" in item and _resolve(name)[0] in ("plant", "sim"):
            ns = _resolve(name)[0]
            raise ValueError(f"--set {name}: a {ns} setting is not part of a gains file (only gains, controller and shape settings)")
    gains, _, cfg = apply_overrides(get_preset(args.preset), args.overrides)
    ctrl = cfg.controller
    if args.dt is not None:
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise ValueError(f"--dt = {args.dt} must be finite and > 0 [s]")
        ctrl = dataclasses.replace(ctrl, dt=args.dt)
    validate_gains(gains)
    write_gains_file(args.out, gains, ctrl, cfg.reference,
                     {"preset": args.preset, "seed": args.seed, "note": args.note})
    print(f"wrote {args.out}: preset {args.preset}, dt {ctrl.dt:g} s, {ctrl.n_centres} centres, "
          f"reference {cfg.reference.kind}")
    return 0
