"""`jaxslider compare`: a stage file against a log (replay fit, residual spectrum, closed loop)."""
from __future__ import annotations

from .common import check_distinct_outputs, check_output


def register(sub):
    p = sub.add_parser("compare", help="compare a stage file with a log: replayed and measured y, residual spectrum, fit %%")
    p.add_argument("--log", required=True, metavar="FILE", help="log of the stage (jaxslider.log/1, .csv or .npz)")
    p.add_argument("--stage", required=True, metavar="FILE", help="stage file (jaxslider.stage/1), e.g. from identify")
    p.add_argument("--gains", metavar="FILE", help="the gains file that ran, for the closed-loop comparison")
    p.add_argument("--segment", type=int, default=500, metavar="N",
                   help="periods per replay segment, each from its own fitted initial state (default %(default)s)")
    p.add_argument("--plot", metavar="FILE.png", help="overlay, residual and spectrum figure")
    p.add_argument("--report", metavar="FILE.json", help="the report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output("--plot", args.plot, ".png")
    check_output("--report", args.report, ".json")
    check_distinct_outputs(("--plot", args.plot), ("--report", args.report), ("--log", args.log),
                           ("--stage", args.stage))
    if not 20 <= args.segment <= 100000:
        raise ValueError(f"--segment = {args.segment} must be an integer in [20, 100000] periods")
    from ..compare import compare
    res = compare(args.log, args.stage, gains=args.gains, segment=args.segment)
    print(res.text)
    res.save(plot=args.plot, report=args.report)
    written = [p for p in (args.plot, args.report) if p]
    if written:
        print("wrote " + ", ".join(written))
    return 0
