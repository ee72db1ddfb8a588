"""`jaxslider excite`: a multisine voltage dither for identification, sized on the simulated closed loop."""
from __future__ import annotations

import math

from .common import add_setup_args, check_output, setup_from_args, setup_label


def register(sub):
    p = sub.add_parser("excite", help="design a dither for identification (jaxslider.excitation/1) within the "
                                      "driver limit and a position-error limit")
    add_setup_args(p, default_preset="realistic")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="excitation file (jaxslider.excitation/1)")
    p.add_argument("--max-error", type=float, default=1e-6, metavar="M",
                   help="largest change of y the dither may cause, max |y - y_without| [m] (default %(default)g)")
    p.add_argument("--u-fraction", type=float, default=0.8, metavar="F",
                   help="largest |u| with the dither as a fraction of the driver limit u_max (default %(default)g)")
    p.add_argument("--lines", type=int, default=30, metavar="N", help="log-spaced lines of the multisine (default %(default)s)")
    p.add_argument("--f-min", type=float, metavar="HZ", help="lowest line [Hz] (default: from the stage's poles)")
    p.add_argument("--f-max", type=float, metavar="HZ", help="highest line [Hz] (default: from the stage's poles)")
    p.add_argument("--note", default="", help="free text for the file's metadata")
    p.set_defaults(func=run)


def _check(name, v, low, high, low_open=True):
    ok = v is not None and math.isfinite(v) and (v > low if low_open else v >= low) and v <= high
    if not ok:
        raise ValueError(f"{name} = {v!r} is outside its allowed range {'(' if low_open else '['}{low:g}, {high:g}]")


def run(args) -> int:
    from ..excite import design_excitation, write_excitation
    check_output("--out", args.out, ".csv")
    _check("--max-error", args.max_error, 0.0, 1e-2)
    _check("--u-fraction", args.u_fraction, 0.0, 1.0)
    _check("--lines", args.lines, 1, 1000, low_open=False)
    for name in ("f_min", "f_max"):
        if getattr(args, name) is not None:
            _check("--" + name.replace("_", "-"), getattr(args, name), 0.0, math.inf)
    preset = setup_from_args(args)
    res = design_excitation(preset, seed=args.seed, max_error=args.max_error, u_fraction=args.u_fraction,
                            n_lines=args.lines, f_lo=args.f_min, f_hi=args.f_max, stage_source=setup_label(args),
                            note=args.note)
    print(f"{setup_label(args)}: {preset.config.n_periods} periods of {preset.config.controller.dt:g} s, seed {args.seed}")
    print(res.text)
    write_excitation(args.out, res.excitation)
    print(f"wrote {args.out}")
    return 0
