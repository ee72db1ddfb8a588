"""The ablation the hybrid tuner owes: from the CMA-ES phase's end, Gauss-Newton or more CMA-ES, for the same seconds.

    python benchmarks/ablation_gn.py SEED [--search-seed K] [--held-out 256] [--test-seed 1000] [--out DIR]

Arm "gn" is the default `jaxslider tune --seed SEED` (60 CMA-ES generations in 3 islands, then
Gauss-Newton's 40 iterations from 2 restarts). Arm "cma" is the same run in which the kept island's
CMA-ES search, its covariance and step size as they are at generation 60, goes on for as many seconds
as arm "gn" spent after the CMA-ES phase (`history.elapsed[-1] - explore seconds`: Gauss-Newton's
compile, iterations and validations), then takes one Gauss-Newton iteration (`--iterations 1`: its
start, the continued search's best, is validated as iteration 0). Both then go through the same
selection (stress corners, repair, boundary search).

Prints per arm: tuning seconds; the seconds after the CMA-ES phase's 60 generations; the best
validation risk in the first pass's history (before the stress corners, the repair and the boundary
search); the selection's validation risk; and on the held-out realizations (test seed, 2 s) the mean
loss and the tracking RMS mean / p95 / p99 [nm]. Writes each arm's gains file to DIR (default: the
current directory). Run it alone: arm "cma"'s budget is wall time.

The two arms run in one process, so arm "cma" finds the rollouts compiled: its one Gauss-Newton
iteration costs seconds, where arm "gn"'s seconds after generation 60 include Gauss-Newton's compile
(cold). That favours CMA-ES.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def continuing(seconds: float, record: dict):
    """A stand-in for tuning.explore.explore that runs it, then goes on with the island it kept for
    `seconds` more of wall time, generation by generation; `record` gets the extra generations."""
    import math

    import numpy as np

    import tuning.explore as ex
    explore = ex.explore

    def run(risk_rows, searches, generations, log=None):
        searches = list(searches) if not isinstance(searches, ex.CMASearch) else [searches]
        best, rec = explore(risk_rows, searches, generations, log)
        search, t0, gens = searches[rec["island"]], time.perf_counter(), 0
        record.update(at_60=rec["best_risk"], explore_seconds=rec["seconds"])
        while time.perf_counter() - t0 < seconds:
            rows = search.ask()
            search.tell(rows, np.asarray(risk_rows(rows), np.float64))
            gens += 1
        record.update(extra_generations=gens, extra_seconds=time.perf_counter() - t0, best_risk=search.best[0])
        rec = dict(rec, generations=rec["generations"] + gens, best_risk=search.best[0],
                   seconds=rec["seconds"] + time.perf_counter() - t0)
        return list(search.best[1]) if math.isfinite(search.best[0]) else best, rec
    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seed", type=int)
    ap.add_argument("--search-seed", type=int, default=None, metavar="K", help="tune's --search-seed (default: SEED)")
    ap.add_argument("--held-out", type=int, default=256, metavar="N")
    ap.add_argument("--test-seed", type=int, default=1000)
    ap.add_argument("--out", default=".", metavar="DIR")
    a = ap.parse_args(argv)
    sys.path.insert(0, ROOT)
    from tuning import parallel
    parallel.request_cpu_devices("auto")
    import numpy as np

    import tuning.explore as ex
    from tuning import tune
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    from held_out_loss import held_out

    common = dict(seed=a.seed, search_seed=a.search_seed, test_seed=a.test_seed, test_realizations=a.held_out,
                  progress=False)
    rows = []
    rep = tune("realistic", **common)
    h, t = rep.result.history, rep.report["tuning"]
    after_cma = float(h.elapsed[-1]) - t["explore"]["seconds"]
    rows.append(("gn", rep, after_cma, t["explore"]["best_risk"]))
    rec: dict = {}
    original = ex.explore
    ex.explore = continuing(after_cma, rec)
    try:
        rep_b = tune("realistic", iterations=1, **common)
    finally:
        ex.explore = original
    hb = rep_b.result.history
    rows.append(("cma", rep_b, float(hb.elapsed[-1]) - rec["explore_seconds"], rec["best_risk"]))
    gains = [{k: float(getattr(r.gains, k)) for k in r.gains._fields} for _, r, _, _ in rows]
    terms = held_out(gains, a.test_seed, a.held_out)[0]
    label = f"seed {a.seed}" + ("" if a.search_seed is None else f", search seed {a.search_seed}")
    print(f"{label}: the CMA-ES phase's best training risk at generation 60: {rec['at_60']:.6g}; "
          f"arm cma ran {rec['extra_generations']} more generations in {rec['extra_seconds']:.1f} s "
          f"(best training risk {rec['best_risk']:.6g})")
    print(f"held out: {a.held_out} realizations, test seed {a.test_seed}, 2 s\n")
    print("| arm | tuning s | s after generation 60 | best validated risk | selected's validation risk | "
          "held-out loss | RMS mean / p95 / p99 [nm] |")
    print("|---|---|---|---|---|---|---|")
    for (name, r, s_after, _), tt in zip(rows, terms):
        tu, rms = r.report["tuning"], r.report["held_out"]["after"]["tracking_rms"]
        unchecked = float(np.nanmin(r.result.history.val_loss_all))  # the first pass's, every restart
        print(f"| {name} | {tu['seconds']:.0f} | {s_after:.0f} | {unchecked:.6f} | {tu['best_validation_risk']:.6f} | "
              f"{float(np.mean(tt.loss)):.6f} | {rms['mean'] * 1e9:.3f} / {rms['p95'] * 1e9:.3f} / "
              f"{rms['p99'] * 1e9:.3f} |")
        tag = "" if a.search_seed is None else f"_search{a.search_seed}"
        r.save(os.path.join(a.out, f"ablation_seed{a.seed}{tag}_{name}.json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
