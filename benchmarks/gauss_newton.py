"""Does a second-order use of the gradient pay? Gauss-Newton (`--optimizer gn`, tuning/gauss_newton.py)
against L-BFGS (`--optimizer lbfgs`) from the same start, on the problem of `jaxslider tune`'s defaults.

    python benchmarks/gauss_newton.py [--start cma|table1] [--iterations 30] [--json out.json]

The problem is `benchmarks/tune_vs_gradient_free.py`'s (`problem`): preset realistic, its default
spec, 16 training realizations (seed 0), horizon 0.5 s, tune's objective (settle 0.05 s, start-up
weight 'auto', chatter weight 0.1), risk mean, tune's free gains and box. The start (`--start cma`,
default) is the best point of tune's CMA-ES phase (the hybrid's: `tuning.explore`, its default
generations and islands, seed 0), or Table 1. From it, `tuning.tune` with one restart, no CMA-ES,
no pruning, patience 0, no stress corners, no repair and no held-out set, once with each optimizer, for the same number of
iterations; each run's history gives the training risk against seconds (compilation included) and
its best validation risk (16 realizations, 2 s, true quantiser: tune's selection criterion).

It first prints what one Gauss-Newton pass (forward mode, d tangents) and one gradient (reverse
mode) cost, in forward passes of the training batch.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import tune_vs_gradient_free as T  # noqa: E402  (the shared problem)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--start", choices=("cma", "table1"), default="cma")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    s = T.parse_args(["--tuners", "hybrid"]).settings
    P = T.problem(s)  # JAX starts here, one CPU device per core
    import jax
    import numpy as np

    from tuning import autotune, parallel, tune
    from tuning.explore import explore, islands
    from tuning.job import DEFAULTS

    log = T.log
    fwd = T.BatchLoss(P, T.smoothed(P["train"]), P["cfg_train"])
    z = np.asarray(T.z_vector(P), np.float64)
    if a.start == "cma":
        row, rec = explore(lambda Z: fwd(Z)[0], islands(list(z), s["seed"], DEFAULTS["islands"]), s["explore"],
                           log=log)
        z = np.asarray(row, np.float64)
        log(f"start: CMA-ES {s['explore']} generations, training risk {rec['best_risk']:.6g}")
    start = jax.tree.map(lambda x: jax.numpy.asarray(float(x[0]), jax.numpy.float64), fwd.gains([list(z)]))

    # the cost of one pass of each kind over the training batch, in forward passes
    idx = parallel.pad_index(fwd.B, parallel.padded(fwd.B, fwd.mesh, fwd.chunk))
    plants, keys = jax.tree.map(lambda x: x[idx], fwd.plants), fwd.keys[idx]
    g1 = jax.tree.map(lambda x: float(x[0]), fwd.gains([list(z)]))
    g_el = jax.tree.map(lambda x: np.full(len(idx), x), g1)
    z_el = jax.tree.map(lambda x: np.full(len(idx), float(x)), autotune.to_unconstrained(g1, P["transforms"]))
    gn = autotune._gn_map(P["cfg_train"], P["obj"], P["free"], tuple(P["transforms"].items()), (), fwd.mesh, fwd.chunk)
    t_f = T.best_time(lambda: fwd([list(z)]))
    t_g = T.best_time(lambda: T.jacobian_map(P["cfg_train"], P["obj"], fwd.mesh, fwd.chunk)(g_el, plants, keys))
    t_gn = T.best_time(lambda: gn(z_el, plants, keys))
    print(f"cost over {fwd.B} realizations at {P['cfg_train'].duration:g} s: forward {t_f:.3f} s, gradient (reverse) "
          f"{t_g:.3f} s = {t_g / t_f:.2f} forward, Gauss-Newton pass (forward mode, {len(P['free'])} tangents) "
          f"{t_gn:.3f} s = {t_gn / t_f:.2f} forward")

    runs = {}
    for opt in ("gn", "lbfgs"):
        t0 = time.perf_counter()
        res = tune(T.PRESET, setup_done=(start, P["plant"], P["cfg"]), optimizer=opt, seed=s["seed"],
                   realizations=s["realizations"], horizon=s["horizon"], settle=s["settle"],
                   chatter_weight=s["chatter_weight"], startup_weight=s["startup_weight"], test_realizations=0,
                   explore=0, restarts=1, prune_at=0, patience=0, stress=0, repair=0, iterations=a.iterations,
                   devices=s["devices"], progress=False, log=log)
        h = res.result.history
        runs[opt] = dict(elapsed=[float(x) for x in h.elapsed], train=[float(x) for x in h.train_loss],
                         val=[float(x) for x in h.val_loss], best_val=float(res.result.best_val_loss),
                         best_iteration=int(res.result.best_iteration), seconds=time.perf_counter() - t0)
    print(f"from {a.start} (training risk {runs['gn']['train'][0]:.6g}), {a.iterations} iterations each, one restart:")
    print("| iteration | Gauss-Newton training risk | s | L-BFGS training risk | s |")
    print("|---|---|---|---|---|")
    for k in sorted(set(range(0, a.iterations, 5)) | {a.iterations - 1}):
        row = [f"{runs[o]['train'][k]:.6g} | {runs[o]['elapsed'][k]:.1f}" if k < len(runs[o]["train"]) else " | "
               for o in ("gn", "lbfgs")]
        print(f"| {k} | {row[0]} | {row[1]} |")
    for o in ("gn", "lbfgs"):
        r = runs[o]
        print(f"{o}: best training {min(r['train']):.6g}, best validation {r['best_val']:.6g} (iteration "
              f"{r['best_iteration']}), {r['seconds']:.0f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(start=a.start, forward_s=t_f, gradient_s=t_g, gn_s=t_gn, runs=runs), f, indent=1)


if __name__ == "__main__":
    main()
