"""`jaxslider identify`: fit the plant's parameters to a log (jaxslider.log/1) and write the fitted stage."""
from __future__ import annotations

from .common import check_distinct_outputs, check_output
from ..identify import DEFAULT_FIT, FITTABLE, IdentifyConfig
from ..presets import PRESETS

_D = IdentifyConfig()


def register(sub):
    p = sub.add_parser("identify", help="fit the plant to a log; write the fitted stage file and its uncertainty spec")
    p.add_argument("--log", required=True, metavar="FILE", help="log of the stage (jaxslider.log/1, .csv or .npz)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--stage", metavar="FILE", help="stage file to start from (its other parameters are kept)")
    which.add_argument("--preset", default="realistic", choices=sorted(PRESETS),
                       help="preset to start from when no --stage (default %(default)s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="change the starting stage first (plant.delay=2, plant.R=18.1); repeatable")
    p.add_argument("--fit", default=",".join(DEFAULT_FIT), metavar="NAMES",
                   help=f"parameters to fit, comma separated, from {', '.join(FITTABLE)} (default %(default)s: "
                        "with m and R measured on the bench)")
    p.add_argument("--segment", type=int, default=_D.segment, metavar="N",
                   help="periods per shooting segment, each with its own initial state (default %(default)s)")
    p.add_argument("--holdout", type=float, default=_D.holdout, metavar="F",
                   help="fraction of the log, at its end, kept out of the fit for the report (default %(default)s)")
    p.add_argument("--iterations", type=int, default=_D.iterations, metavar="N",
                   help="Levenberg-Marquardt iterations at most (default %(default)s)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="fitted stage file (jaxslider.stage/1)")
    p.add_argument("--spec-out", metavar="FILE.json",
                   help="uncertainty spec centred on the estimates with their standard errors (for tune/robustness --spec)")
    p.add_argument("--report", metavar="FILE.json", help="the report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output("--out", args.out, ".json")
    check_output("--spec-out", args.spec_out, ".json")
    check_output("--report", args.report, ".json")
    check_distinct_outputs(("--out", args.out), ("--spec-out", args.spec_out), ("--report", args.report),
                           ("--log", args.log), ("--stage", args.stage))
    for item in args.overrides:
        from .common import _resolve
        from ..stage import NOMINAL_FIELDS
        ns, field = _resolve(item.split("=", 1)[0].strip())
        if not (ns == "plant" or (ns == "controller" and field in NOMINAL_FIELDS)):
            raise ValueError(f"--set {item.split('=', 1)[0].strip()}: not part of a stage (only plant.* and the "
                             "controller's nominal model)")
    from ..identify import run_identify
    res = run_identify(args.log, stage=args.stage, preset=args.preset, overrides=args.overrides, fit=args.fit,
                       segment=args.segment, holdout=args.holdout, iterations=args.iterations)
    print(res.text)
    res.save(args.out, spec=args.spec_out, report=args.report)
    print("wrote " + ", ".join(p for p in (args.out, args.spec_out, args.report) if p))
    return 0
