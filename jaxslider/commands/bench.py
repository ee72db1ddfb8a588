"""`jaxslider bench`: the simulator's speed on this machine (issue 7; see jaxslider/bench.py).

    jaxslider bench            # table, a few minutes on 2 cores
    jaxslider bench --json     # one JSON object
    jaxslider bench --quick    # small horizons and batches (under a minute): checks the harness
"""
from __future__ import annotations

import json
import sys


def register(sub):
    p = sub.add_parser("bench", help="measure rollout, Monte Carlo, gradient and real-time loop speed")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--quick", action="store_true", help="small horizons and batches (tests the harness only)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..bench import run as run_bench, table
    progress = lambda msg: print(f"jaxslider bench: {msg} ...", file=sys.stderr, flush=True)
    res = run_bench(quick=args.quick, progress=progress)
    print(json.dumps(res, indent=1) if args.json else table(res))
    return 0
