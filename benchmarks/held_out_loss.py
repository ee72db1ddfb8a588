"""The tuning loss of tuned gains on held-out plants: what every tuner minimises, not only its tracking RMS.

    python benchmarks/held_out_loss.py out.json [more.json ...] [--held-out 64] [--test-seed 1000]
    python benchmarks/held_out_loss.py --gains G.json [--gains H.json]          # jaxslider gains files

Reads the gains of every tuner in `tune_vs_gradient_free.py --json` files (and the corner scan's best
stable point, as NAME-stable), or jaxslider gains files, and evaluates each on the first N held-out
realizations of the realistic preset's default spec (test seed, full 2 s, true quantiser) with the
objective `jaxslider tune` uses by default (`tuning.job.DEFAULTS`: settle, chatter weight, start-up
weight 'auto'), by `tuning.job.held_out_terms`. Prints per gains: the mean loss, the mean tracking RMS
after settling, the mean chatter (RMS of u_k - u_k-1) and the chatter's share of the loss
(docs/tuning.md, "What the loss is made of at the optimum").
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def gains_of(paths: list[str], files: list[str]) -> list[tuple[str, dict]]:
    """(label, {gain: value}) of every tuner (and corner-scan point) in benchmark JSONs, then gains files."""
    out = []
    for p in paths:
        with open(p) as f:
            doc = json.load(f)
        for name, t in doc["tuners"].items():
            out.append((f"{os.path.basename(p)}:{name}", t["gains"]))
            if (t.get("corner_scan") or {}).get("gains_stable"):
                out.append((f"{os.path.basename(p)}:{name}-stable", t["corner_scan"]["gains_stable"]))
    from jaxslider.gainsfile import read_gains_file
    for p in files:
        g = read_gains_file(p).gains
        out.append((os.path.basename(p), {k: float(getattr(g, k)) for k in g._fields}))
    return out


def held_out(gains: list[dict], test_seed: int, n: int):
    """(per gains the held-out terms (`tuning.job.held_out_terms`: loss, rms_error, chatter, ... per
    realization), the Objective, the SimConfig): the first n realizations of the realistic preset's default
    spec of test_seed, 2 s, true quantiser, with `jaxslider tune`'s default objective. gains: {name: value}
    dicts (missing names keep the preset's)."""
    import jax.numpy as jnp

    from jaxslider.uncertainty import default_spec
    from tuning import parallel
    from tuning.job import DEFAULTS, held_out_terms, setup, startup_weight
    from tuning.objective import Objective
    gains0, plant, cfg = setup("realistic")
    obj = Objective(settle=DEFAULTS["settle"], w_chatter=DEFAULTS["chatter_weight"])
    obj = dataclasses.replace(obj, startup_weight=startup_weight(DEFAULTS["startup_weight"], obj.window_start(cfg),
                                                                 cfg.n_periods))
    gl = [type(gains0)(**{k: jnp.asarray(float(g.get(k, getattr(gains0, k))), jnp.float64) for k in gains0._fields})
          for g in gains]
    return held_out_terms(gl, plant, cfg, default_spec("realistic"), "random", test_seed, n,
                          parallel.n_devices("auto"), obj), obj, cfg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("json", nargs="*", help="tune_vs_gradient_free.py --json files")
    ap.add_argument("--gains", action="append", default=[], metavar="FILE", help="a jaxslider gains file (repeatable)")
    ap.add_argument("--held-out", type=int, default=64, metavar="N", help="held-out realizations (default 64)")
    ap.add_argument("--test-seed", type=int, default=1000, help="held-out seed, as robustness --seed (default 1000)")
    a = ap.parse_args(argv)
    if not a.json and not a.gains:
        ap.error("give benchmark JSON files or --gains files")
    sys.path.insert(0, ROOT)
    from tuning import parallel
    parallel.request_cpu_devices("auto")
    import numpy as np

    rows = gains_of(a.json, a.gains)
    gl = [{k: float(v[k]) for k in v} for _, v in rows]
    terms, obj, cfg = held_out(gl, a.test_seed, a.held_out)
    print(f"held out: the first {a.held_out} realizations of the realistic default spec, seed {a.test_seed}, "
          f"{cfg.duration:g} s; objective settle {obj.settle:g} s, chatter weight {obj.w_chatter:g} per V, "
          f"start-up weight {obj.startup_weight:.3g}\n")
    print("| gains | mean loss | settled tracking RMS [nm] | chatter [mV] | chatter's share of the loss |")
    print("|---|---|---|---|---|")
    for (label, _), t in zip(rows, terms):
        loss, chat = float(np.mean(t.loss)), float(np.mean(t.chatter))
        print(f"| {label} | {loss:.6f} | {np.mean(t.rms_error) * 1e9:.3f} | {chat * 1e3:.1f} | "
              f"{obj.w_chatter * chat / loss:.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
