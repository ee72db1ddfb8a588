"""How low can the held-out tail go? Each of the worst held-out plants tuned on its own.

    python benchmarks/tail_floor.py --gains gains.json [--compare other.json] [--target M] [--held-out 256]
                                    [--test-seed 1000] [--worst 8 | --sample N [--mean-target M]]
                                    [--iterations 40] [--restarts 2] [--explore 0] [--optimizer gn]

For any one gain set g and any plant i, RMS_i(g) >= F_i = min over gains of RMS_i. So the p-th
quantile over plants of RMS_i(g) is at least the p-th quantile of the floors F_i: a tail target
below the floors of more plants than the quantile allows is out of reach of every common gain set.
This script estimates F_i for the K worst plants of `gains` on the held-out set (test seed, full
run): for each, `tuning.tune` on a spec that fixes every field at that plant's value (only the
sensor noise sequence varies), started from `gains`, 4 training and 4 validation noise draws,
held out on 16 other draws, with no chatter term in its loss by default (`--chatter-weight`: tune's
0.1 trades tracking RMS for a smoother u, and the floor asked about is the RMS's). Both the tuned RMS and `before` (`gains` on the same 16 draws) are
achieved by some gain set, so their minimum is an upper estimate of F_i; how tight it is, nothing
here says. `--compare` evaluates another gains file on the same held-out plants: where it beats the
estimate on a plant, the estimate is not the floor.

It prints the held-out quantiles of `gains`, the Spearman rank correlation of tracking RMS with
each sampled field (the study's `sensitivity`), and per worst plant: its RMS under `gains`, its
own tuned RMS, the RMS under `gains` with the plant's sensor noise level at the spec's median and
at 0 (the 1 nm quantiser kept; 16 noise sequences, the same for the three levels: how much of the
plant's RMS its sensor noise makes), and the fields where it lies furthest out in the held-out
sample (its quantile there).

`--sample N` asks the same of the mean: the mean over plants of RMS_i(g) is at least the mean of the
floors F_i, so N plants drawn at random from the held-out set (not the worst; seeded by the test
seed) are each tuned on their own, and the mean of their floor estimates (with its standard error
over the sample) is set against `--mean-target` (e.g. 0.67 x a CMA-ES run's held-out mean) and the
mean of `gains` on the same plants. Upper estimates again: it can show a mean target out of reach
only as evidence, where per-plant tuning cannot reach it either.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from jaxslider import presets, robustness, uncertainty
from jaxslider.atomic import atomic_write
from jaxslider.gainsfile import read_gains_file
from tuning import parallel, tune


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gains", required=True, help="gains file (the tuned gains whose tail is asked about)")
    ap.add_argument("--compare", help="another gains file, evaluated on the same held-out plants")
    ap.add_argument("--held-out", type=int, default=256)
    ap.add_argument("--test-seed", type=int, default=1000)
    pick = ap.add_mutually_exclusive_group()
    pick.add_argument("--worst", type=int, default=8, help="worst held-out plants tuned on their own")
    pick.add_argument("--sample", type=int, help="instead, this many held-out plants drawn at random (the mean's floor)")
    ap.add_argument("--mean-target", type=float, help="with --sample: a held-out mean target [m]")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--restarts", type=int, default=2, help="the per-plant tuning's restarts")
    ap.add_argument("--explore", type=int, default=0, help="the per-plant tuning's CMA-ES generations (default 0: none)")
    ap.add_argument("--optimizer", default="gn", help="the per-plant tuning's optimiser (default gn, tune's)")
    ap.add_argument("--chatter-weight", type=float, default=0.0,
                    help="the per-plant tuning's chatter weight (default 0: the floor of the tracking RMS itself)")
    ap.add_argument("--target", type=float, help="p99 target [m] (default 0.7 x the p99 under --gains)")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)

    parallel.request_cpu_devices("auto")  # before JAX starts: one CPU device per core
    t0 = time.perf_counter()
    pre, gf = presets.get_preset("realistic"), read_gains_file(a.gains)
    base, config = pre.plant, dataclasses.replace(pre.config, controller=gf.controller)
    spec = uncertainty.default_spec("realistic")
    confs = [robustness.Configuration("tuned", a.gains, gf.gains, config)]
    if a.compare:
        other = read_gains_file(a.compare)
        confs.append(robustness.Configuration("compare", a.compare, other.gains,
                                              dataclasses.replace(pre.config, controller=other.controller)))
    report, raw = robustness.run_study(confs, base, spec, a.held_out, a.test_seed, n_devices=len(jax.devices()))
    rms = np.asarray(raw["metrics"]["tuned"]["tracking_rms"])
    cmp_rms = np.asarray(raw["metrics"]["compare"]["tracking_rms"]) if a.compare else None
    q = dict(mean=float(np.mean(rms)), p95=float(np.quantile(rms, 0.95)), p99=float(np.quantile(rms, 0.99)),
             max=float(np.max(rms)))
    print(f"held out {a.held_out} (test seed {a.test_seed}, {config.duration} s) under {a.gains}: tracking RMS "
          + ", ".join(f"{k} {v * 1e9:.3f} nm" for k, v in q.items()))
    sens = report["configurations"]["tuned"]["sensitivity"]
    ranked = sorted(((abs(v), k, v) for k, v in sens.items() if v is not None), reverse=True)
    print("Spearman rank correlation with tracking RMS: "
          + ", ".join(f"{k} {v:+.2f}" for _, k, v in ranked[:6]))

    sampled = {k: np.asarray(v) for k, v in raw["plants"].items()}
    if a.sample:
        worst = np.sort(np.random.default_rng(a.test_seed).choice(a.held_out, size=a.sample, replace=False))
    else:
        worst = np.argsort(rms)[::-1][:a.worst]
    share = noise_share(confs[0], base, spec, sampled, worst, a.test_seed)
    rows = []
    for i in worst:
        values = {k: float(v[i]) for k, v in sampled.items()}
        one = {"doc": f"held-out plant {int(i)} of test seed {a.test_seed}",
               "params": {k: {"dist": "choice", "values": [v]} for k, v in values.items()}}
        rep = tune("realistic", gains=a.gains, spec=one, realizations=4, val_realizations=4, test_realizations=16,
                   test_seed=a.test_seed + 1 + int(i), explore=a.explore, restarts=a.restarts, iterations=a.iterations,
                   optimizer=a.optimizer, patience=0, repair=0, stress=0, chatter_weight=a.chatter_weight, progress=False,
                   log=lambda s: None)
        held = rep.report["held_out"]
        before = held["before"]["tracking_rms"]["mean"]
        after = held["after"]["tracking_rms"]["mean"]
        quant = {k: float(np.mean(v < v[i]) + 0.5 * np.mean(v == v[i])) for k, v in sampled.items()}
        unlike = sorted(((abs(quant[k] - 0.5), k) for k in values), reverse=True)[:3]
        row = dict(plant=int(i), rms=float(rms[i]), own_before=before, own_after=after, floor=min(before, after),
                   noise=share[int(i)],
                   compare=None if cmp_rms is None else float(cmp_rms[i]),
                   fields={k: values[k] for _, k in unlike}, quantiles={k: quant[k] for _, k in unlike})
        rows.append(row)
        print(f"plant {int(i):3d}: RMS {rms[i] * 1e9:.3f} nm under the gains (16 fresh noise draws: "
              f"{before * 1e9:.3f}), tuned on its own {after * 1e9:.3f} nm"
              + ("" if cmp_rms is None else f", under --compare {cmp_rms[i] * 1e9:.3f} nm")
              + f"; the gains with noise_std at the spec's median {share[int(i)]['median'] * 1e9:.3f}, at 0 "
              f"{share[int(i)]['zero'] * 1e9:.3f} nm; "
              + ", ".join(f"{k} = {values[k]:.3g} (quantile {quant[k]:.2f})" for _, k in unlike), flush=True)
    floors = np.array([r["floor"] for r in rows])
    summary = {}
    if a.sample:
        under, se = float(np.mean(rms[worst])), float(np.std(floors, ddof=1) / np.sqrt(floors.size))
        summary = dict(sample_mean_under_gains=under, mean_floor_estimate=float(np.mean(floors)), standard_error=se,
                       mean_target=a.mean_target)
        print(f"{floors.size} random plants: mean RMS under the gains {under * 1e9:.3f} nm, mean of the floor "
              f"estimates {np.mean(floors) * 1e9:.3f} +- {se * 1e9:.3f} nm (standard error over the sample)"
              + ("" if a.mean_target is None else
                 f"; mean target {a.mean_target * 1e9:.3f} nm: {np.mean(floors > a.mean_target):.2f} of the plants' "
                 f"estimates lie above it"))
    n_above = int(np.sum(rms > np.quantile(rms, 0.99)))
    bound = 0.7 * q["p99"] if a.target is None else a.target
    if not a.sample:
        print(f"p99 target {bound * 1e9:.3f} nm: {int(np.sum(floors > bound))} of the {len(rows)} worst plants have a "
              f"floor estimate above it ({n_above} of {a.held_out} may lie above a p99)")
    if cmp_rms is not None:
        beaten = sum(r["compare"] < r["floor"] for r in rows)
        print(f"--compare: mean {np.mean(cmp_rms) * 1e9:.3f} nm (on the picked plants {np.mean(cmp_rms[worst]) * 1e9:.3f}), "
              f"p99 {np.quantile(cmp_rms, 0.99) * 1e9:.3f} nm; below the floor estimate on {beaten} of "
              f"the {len(rows)} plants (there the estimate is not the floor)")
    print(f"({time.perf_counter() - t0:.0f} s)")
    if a.json:
        doc = dict(gains=a.gains, held_out=a.held_out, test_seed=a.test_seed, quantiles=q, sensitivity=sens, worst=rows,
                   compare=a.compare, target=bound, picked="sample" if a.sample else "worst", **summary)
        atomic_write(a.json, lambda f: json.dump(doc, f, indent=1))


def noise_share(conf, base, spec, sampled, worst, test_seed, draws=16):
    """How much of each worst plant's RMS is sensor noise: `conf`'s gains on each plant of `worst`
    (indices into `sampled`) with noise_std as drawn, at the spec's median and at 0 (the 1 nm
    quantiser kept), `draws` noise sequences each (the same sequences for the three).
    Returns {plant: {"drawn", "median", "zero"}}: mean tracking RMS [m] over the draws."""
    median = float(dict(spec.params)["noise_std"].median)
    levels = {"drawn": None, "median": median, "zero": 0.0}
    idx = np.repeat(np.asarray(worst), draws)
    values = {k: np.concatenate([v[idx] if lv is None or k != "noise_std" else np.full(idx.size, lv)
                                 for lv in levels.values()]) for k, v in sampled.items()}
    n = idx.size * len(levels)
    _, raw = robustness.run_study([conf], base, spec, n, test_seed + 1, n_devices=len(jax.devices()), sampled=values)
    r = np.asarray(raw["metrics"][conf.name]["tracking_rms"]).reshape(len(levels), len(worst), draws).mean(axis=2)
    return {int(i): {name: float(r[j, w]) for j, name in enumerate(levels)} for w, i in enumerate(worst)}


if __name__ == "__main__":
    main()
