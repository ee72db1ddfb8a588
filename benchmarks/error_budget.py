"""Where a gain set's tracking error comes from: the held-out realizations of the realistic preset's
default spec, rolled out with one source of error switched off at a time (docs/tuning.md, "What the
floor is made of").

    python benchmarks/error_budget.py g.json [h.json ...] [--held-out 64] [--test-seed 1000]

Each gains file (jaxslider.gains/1, e.g. `jaxslider tune --out g.json`) and Table 1 run on the same
plants as sampled, then with the sensor noise, the quantiser, the computation delay or the
disturbance forces (floor vibration, cogging ripple, dry friction, constant force) set to zero on
every plant; the rest of each plant (mass, friction, force constants, W' scale ...) as sampled.
Printed: the tracking RMS after the tuning loss's settling window (t >= 0.05 s, true quantiser:
`tuning.job.held_out_terms`' definitions) and over the whole run, mean / p95 / max [nm].
"""
from __future__ import annotations

import argparse

SOURCES = {  # PlantParams fields set to 0 on every plant
    "as sampled": {},
    "no sensor noise": dict(noise_std=0.0),
    "no sensor noise, no quantiser": dict(noise_std=0.0, quantum=0.0),
    "no sensor noise, quantiser, delay": dict(noise_std=0.0, quantum=0.0, delay=0),
    "no disturbance forces": dict(dist_amp=0.0, ripple_amp=0.0, coulomb=0.0, dist_const=0.0),
    "none of these (model mismatch only)": dict(noise_std=0.0, quantum=0.0, delay=0, dist_amp=0.0,
                                                ripple_amp=0.0, coulomb=0.0, dist_const=0.0),
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("gains", nargs="*", help="gains files (jaxslider.gains/1)")
    p.add_argument("--held-out", type=int, default=64)
    p.add_argument("--test-seed", type=int, default=1000)
    a = p.parse_args(argv)
    from tuning import parallel
    parallel.request_cpu_devices("auto")
    import dataclasses

    import jax
    import numpy as np

    from jaxslider import uncertainty
    from jaxslider.gainsfile import read_gains_file
    from tuning.autotune import _terms_map
    from tuning.job import DEFAULTS, setup
    from tuning.objective import Objective
    from tuning.realizations import max_delay, study_set

    gains0, plant, cfg = setup("realistic", seed=0, duration=None)
    sets = {"Table 1": gains0, **{f: read_gains_file(f).gains for f in a.gains}}
    n = a.held_out
    test = study_set(uncertainty.default_spec("realistic"), plant, a.test_seed, n)  # robustness --seed's plants
    cfg = dataclasses.replace(cfg, max_delay=max(cfg.max_delay, max_delay(test)))
    mesh = parallel.make_mesh(len(jax.devices()))
    idx = parallel.pad_index(n, parallel.padded(n, mesh))
    keys = np.asarray(test.keys)[idx]
    maps = {s: _terms_map(cfg, Objective(settle=s, w_chatter=DEFAULTS["chatter_weight"]), mesh, parallel.DEFAULT_CHUNK)
            for s in (DEFAULTS["settle"], 0.0)}
    print(f"held out: {n} realizations of the realistic default spec, seed {a.test_seed}, {cfg.duration:g} s, "
          f"{len(jax.devices())} device(s); tracking RMS [nm], mean / p95 / max")
    print("| gains | plants | after settling (t >= 0.05 s) | whole run |\n|---|---|---|---|")
    fmt = lambda r: f"{r.mean():.3g} / {np.percentile(r, 95):.3g} / {r.max():.3g}"
    for name, g in sets.items():
        gb = jax.tree.map(lambda v: np.full(idx.shape, float(v)), g)
        for src, zero in SOURCES.items():
            pl = test.plants._replace(**{k: np.zeros_like(np.asarray(getattr(test.plants, k))) + v
                                         for k, v in zero.items()})
            pl = jax.tree.map(lambda v: np.asarray(v)[idx], pl)
            rms = [np.asarray(f(gb, pl, keys).rms_error)[:n] * 1e9 for f in maps.values()]
            print(f"| {name} | {src} | {fmt(rms[0])} | {fmt(rms[1])} |", flush=True)


if __name__ == "__main__":
    main()
