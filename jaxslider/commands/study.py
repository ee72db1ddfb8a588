"""`jaxslider study`: every controller structure tuned the same way, all on the same held-out realizations.

    jaxslider study --preset disturbed --out study.json --plot study.png --gains-dir tuned/
    jaxslider study --stage my-stage.json --structures smc,smc-nocomp,pid --budget 120 --out study.json
    jaxslider study --explore 0 --budget 90 --out study.json   # gradient only, 90 s of wall time per structure
    jaxslider study --preset disturbed --warm-start --out study.json   # observers added to the tuned smc-nocomp loop

Each structure is tuned as `jaxslider tune` tunes (same defaults, spec, risk, seeds and realizations;
no wall-clock limit unless --budget, so the study is deterministic for a seed),
then all are evaluated by the robustness study on the held-out sample of --test-seed: `jaxslider
robustness --seed TEST_SEED --gains tuned/smc.json --compare tuned` with the same --preset/--stage
and --set prints the same numbers.
"""
from __future__ import annotations

import math

from .common import add_setup_args, check_distinct_outputs, check_output
from ..study import DEFAULT_BUDGET, DEFAULT_REALIZATIONS, DEFAULT_STRUCTURES, STRUCTURES


def register(sub):
    from tuning.job import DEFAULTS as d
    p = sub.add_parser("study", help="tune every controller structure the same way; compare them on held-out plants",
                       description=__doc__.splitlines()[0])
    add_setup_args(p, default_preset="realistic")
    p.add_argument("--structures", default=DEFAULT_STRUCTURES, metavar="LIST",
                   help=f"comma separated, from {', '.join(STRUCTURES)} (default %(default)s)")
    p.add_argument("--budget", type=float, default=DEFAULT_BUDGET or 0, metavar="S",
                   help="tuning wall time per structure [s], compilation and the CMA-ES phase included (default "
                        "%(default)s: no limit, --explore and --iterations only, deterministic)")
    p.add_argument("--explore", type=int, default=d["explore"], metavar="G",
                   help="generations of CMA-ES before the gradient, as tune's (default %(default)s; 0: none)")
    p.add_argument("--iterations", type=int, default=d["iterations"], metavar="K",
                   help="tuning iterations per structure at most (default %(default)s)")
    p.add_argument("--train-realizations", type=int, default=d["realizations"], metavar="N",
                   help="training and validation realizations of each tuning (default %(default)s)")
    p.add_argument("--realizations", type=int, default=DEFAULT_REALIZATIONS, metavar="N",
                   help="held-out realizations of the evaluation (default %(default)s)")
    p.add_argument("--test-seed", type=int, metavar="N", help="seed of the held-out sample, as robustness --seed (default: --seed)")
    p.add_argument("--risk", default=d["risk"], metavar="mean|cvar:ALPHA|worst", help="risk minimised (default %(default)s)")
    p.add_argument("--horizon", type=float, default=d["horizon"], metavar="S", help="tuning rollout horizon [s] (default %(default)s)")
    p.add_argument("--restarts", type=int, default=d["restarts"], metavar="N", help="starting points per structure (default %(default)s)")
    p.add_argument("--warm-start", action="store_true",
                   help="tune smc-nocomp first and start every other SMC structure from its tuned loop gains "
                        "(the observer added to the best uncompensated loop)")
    p.add_argument("--spec", metavar="FILE", help="uncertainty spec (JSON, or TOML if .toml); default: the preset's")
    p.add_argument("--sampling", choices=("random", "lhs", "sobol"), help="sampling method (default: the spec's)")
    p.add_argument("--devices", default="auto", metavar="N", help="devices to shard realizations over (default %(default)s)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="study report (JSON)")
    p.add_argument("--plot", metavar="FILE.png", help="the robustness figure of the held-out evaluation")
    p.add_argument("--gains-dir", metavar="DIR", help="write each structure's tuned gains as DIR/STRUCTURE.json")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output("--out", args.out, ".json")
    check_output("--plot", args.plot, ".png")
    check_output("--gains-dir", args.gains_dir, folder=True)
    check_distinct_outputs(("--out", args.out), ("--plot", args.plot))
    if args.gains:
        raise ValueError("--gains: a study tunes each structure from its own start (Table 1, the PID rule); "
                         "to evaluate a gains file use jaxslider robustness --gains")
    if not (math.isfinite(args.budget) and args.budget >= 0):
        raise ValueError(f"--budget = {args.budget} must be finite and >= 0 [s] (0: no limit)")
    from ..study import parse_structures, study
    parse_structures(args.structures)
    res = study(args.preset, stage=args.stage, structures=args.structures, budget=args.budget or None,
                test_realizations=args.realizations, seed=args.seed, test_seed=args.test_seed, spec=args.spec,
                sampling=args.sampling, overrides=args.overrides, duration=args.duration, dt=args.dt,
                devices=args.devices, progress=not args.no_progress, realizations=args.train_realizations,
                iterations=args.iterations, explore=args.explore, risk=args.risk, horizon=args.horizon, restarts=args.restarts, magnetics=args.magnetics, y0=args.y0,
                warm_start=args.warm_start)
    written = res.save(args.out, plot=args.plot, gains_dir=args.gains_dir)
    print(res.text)
    print("wrote " + ", ".join(written))
    return 0
