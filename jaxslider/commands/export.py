"""`jaxslider export`: generate controller code for the target from a gains file."""
from __future__ import annotations

import os

from ..gainsfile import gains_file_dict, read_gains_file

FORMATS = ("c",)


def register(sub):
    p = sub.add_parser("export", help="generate the controller for the target (C99) from a gains file")
    p.add_argument("--gains", required=True, metavar="FILE", help="gains file (jaxslider.gains/1)")
    p.add_argument("--format", default="c", choices=FORMATS, help="'c': jaxslider_ctrl.h and jaxslider_ctrl.c (C99)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write into (created if absent)")
    p.set_defaults(func=run)


def run(args) -> int:
    from .common import check_output
    check_output("--out", args.out, folder=True)
    gf = read_gains_file(args.gains)
    obj = gains_file_dict(gf.gains, gf.controller, gf.reference, gf.provenance)
    from ..export_c import write_c
    paths = write_c(obj, args.out, source=os.path.basename(args.gains))
    print("wrote " + ", ".join(paths))
    return 0
