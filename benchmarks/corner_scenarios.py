"""The stress corners as constraints in the Gauss-Newton phase from its start, against the default's
corners in the selection only (docs/tuning.md, "The corners inside the Gauss-Newton phase").

    python benchmarks/corner_scenarios.py SEED [NAME=VALUE ...] [--held-out 256] [--test-seed 1000] [--out DIR]
                                          [--arms default,scenarios]

Arm "default" is `tuning.tune("realistic", seed=SEED, NAME=VALUE ...)`. Arm "scenarios" is the same
run in which the first pass's `autotune` also gets every stress corner as a scenario (`autotune(
scenarios=)`: |u| <= its u_max on each corner, one augmented-Lagrangian multiplier each, active from
iteration 0), as the repair pass gets the corners it fails. The CMA-ES phase is the same in both (its
risk is over the training realizations only); the Gauss-Newton iterations and validations run on 16 +
32 realizations instead of 16. Both then go through the same selection, repair and boundary search.

Prints per arm: tuning seconds; the best validated risk of the first pass (before the corner check);
the corners that point fails; the selection's validation risk and how it was reached; on the held-out
realizations (test seed, 2 s) the mean loss and the tracking RMS mean / p95 / p99 [nm]. Writes each
arm's gains file to DIR. Run it alone on the machine.
"""
from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def with_corner_scenarios(autotune):
    """autotune, with every stress corner as a scenario on a call that has stress corners and no
    scenarios of its own (the first pass; the repair pass brings its own)."""
    def run(*args, **kw):
        if kw.get("scenarios") is None and kw.get("stress") is not None:
            kw["scenarios"] = kw["stress"]
            print(f"first pass: {len(kw['stress'].keys)} stress corners as scenarios", flush=True)
        return autotune(*args, **kw)
    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seed", type=int)
    ap.add_argument("options", nargs="*", metavar="NAME=VALUE", help="tuning.tune options")
    ap.add_argument("--held-out", type=int, default=256, metavar="N")
    ap.add_argument("--test-seed", type=int, default=1000)
    ap.add_argument("--out", default=".", metavar="DIR")
    ap.add_argument("--arms", default="default,scenarios", help="which arms to run (default: both)")
    a = ap.parse_args(argv)
    sys.path[:0] = [ROOT, os.path.join(ROOT, "benchmarks")]
    from gn_history import _value  # NAME=VALUE as gn_history.py reads it
    options = {k: _value(v) for k, v in (o.split("=", 1) for o in a.options)}
    from tuning import parallel
    parallel.request_cpu_devices("auto")
    import numpy as np

    import importlib

    from tuning import tune
    at = importlib.import_module("tuning.autotune")  # tune() imports autotune from it at each call
    from held_out_loss import held_out

    common = dict(seed=a.seed, test_seed=a.test_seed, test_realizations=a.held_out, progress=False, **options)
    arms = a.arms.split(",")
    rows = [("default", tune("realistic", **common))] if "default" in arms else []
    if "scenarios" in arms:
        original = at.autotune
        at.autotune = with_corner_scenarios(original)
        try:
            rows.append(("scenarios", tune("realistic", **common)))
        finally:
            at.autotune = original
    gains = [{k: float(getattr(r.gains, k)) for k in r.gains._fields} for _, r in rows]
    terms = held_out(gains, a.test_seed, a.held_out)[0]
    print(f"seed {a.seed}, options {options or 'none'}; held out: {a.held_out} realizations, test seed {a.test_seed}, 2 s\n")
    print("| arm | tuning s | best validated risk (first pass) | corners it fails | selected's validation risk (how) | "
          "held-out loss | RMS mean / p95 / p99 [nm] |")
    print("|---|---|---|---|---|---|---|")
    for (name, r), tt in zip(rows, terms):
        tu, rms, res = r.report["tuning"], r.report["held_out"]["after"]["tracking_rms"], r.result
        how = ("boundary" if (r.report.get("boundary") or {}).get("kept") else
               "repair" if (r.report.get("repair") or {}).get("kept") else
               f"walk rank {res.stress_skipped}" if res.stress_skipped else "the best")
        print(f"| {name} | {tu['seconds']:.0f} | {float(np.nanmin(res.history.val_loss_all)):.6f} | "
              f"{len(res.unchecked_failed)} | {tu['best_validation_risk']:.6f} ({how}) | {float(np.mean(tt.loss)):.6f} | "
              f"{rms['mean'] * 1e9:.3f} / {rms['p95'] * 1e9:.3f} / {rms['p99'] * 1e9:.3f} |")
        r.save(os.path.join(a.out, f"corners_seed{a.seed}_{name}.json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
