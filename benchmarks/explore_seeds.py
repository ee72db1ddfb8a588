"""Does the CMA-ES phase find the good valley for every seed? The explore phase of `jaxslider tune`
alone, for several seeds, with one search or with islands.

    python benchmarks/explore_seeds.py [--islands 3] [--generations 60] [--seeds 0 1 2 ...] [--preset realistic] [--sigma 0.3]

For each seed: the tuner's own `_explore` (tuning/autotune.py, tuning/explore.py) on that seed's 16
training realizations of the preset's default spec (smoothed quantiser, 0.5 s horizon, the default
objective: exactly what `jaxslider tune --seed S` runs before the gradient), and it prints the best
training risk, the start's, the seconds, the best risk after 25 / 50 / 100 % of the trace, and the
switching gains K2, gamma2 at the best point. On the realistic preset the good valley has training
risk 0.003-0.005 with gamma2 = 1; a search that ends near 0.016-0.018 (gamma2 or K2 at its floor, the
switching term off) has stalled, and the gradient tuner does not leave that valley
(docs/tuning.md, "A seed that stalls").
"""
from __future__ import annotations

import argparse
import dataclasses
import time

from tuning import parallel

DEFAULT_SEEDS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--islands", type=int, default=3)
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    ap.add_argument("--preset", default="realistic")
    ap.add_argument("--sigma", type=float, default=None, help="initial step [z units] (default: tune's, CMA_SIGMA0)")
    a = ap.parse_args(argv)
    parallel.request_cpu_devices("auto")
    import jax
    jax.config.update("jax_enable_x64", True)
    from jaxslider.gains import GAIN_SPECS
    from tuning import autotune as at, job
    from tuning.explore import CMA_SIGMA0
    from tuning.objective import Objective, smooth_quantiser
    from tuning.realizations import TRAIN, Realizations, realization_set
    from tuning.risk import parse_risk

    d = job.DEFAULTS
    gains0, plant, cfg = job.setup(a.preset, None, (), 0)
    spec = job.resolve_spec(None, a.preset, None)
    obj = Objective(settle=d["settle"], w_chatter=d["chatter_weight"])
    obj = dataclasses.replace(obj, startup_weight=job.startup_weight(d["startup_weight"], obj.window_start(cfg),
                                                                      cfg.n_periods))
    horizon = dataclasses.replace(cfg, duration=d["horizon"])
    transforms, start = at.make_transforms(gains0, GAIN_SPECS, job.default_bounds(cfg), job.default_frozen(cfg))
    mesh = parallel.make_mesh(parallel.n_devices("auto"))
    print(f"{a.preset}: {a.generations} generations, {a.islands} island(s), {d['realizations']} training "
          f"realizations, {len(mesh.devices.flat)} device(s)")
    for seed in a.seeds:
        train = realization_set(spec, plant, seed, d["realizations"], TRAIN, "random")
        real = Realizations(smooth_quantiser(train.plants), train.keys)
        t0 = time.perf_counter()
        zb, rec = at._explore(at.to_unconstrained(start, transforms), transforms, tuple(transforms.items()), real,
                              horizon, obj, parse_risk("mean"), mesh, parallel.DEFAULT_CHUNK, a.generations,
                              CMA_SIGMA0 if a.sigma is None else a.sigma, seed, None, a.islands)
        tr = rec["trace"]
        g = at.from_unconstrained(zb, dict(transforms))
        isl = (f"; islands {', '.join(f'{v:.4g}' for v in rec['island_risks'])}, kept {rec['island']}"
               if rec["islands"] > 1 else "")
        print(f"seed {seed}: best {rec['best_risk']:.4g} (start {rec['start_risk']:.3g}) in "
              f"{time.perf_counter() - t0:.0f} s; at 25/50/100 % {tr[len(tr) // 4 - 1]:.4g} / {tr[len(tr) // 2 - 1]:.4g} "
              f"/ {tr[-1]:.4g}; K2 {float(g.K2):.3g}, gamma2 {float(g.gamma2):.3g}{isl}", flush=True)


if __name__ == "__main__":
    main()
