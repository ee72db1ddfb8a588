"""The tuning loss along the straight line, in the tuner's unconstrained coordinates z, between the
gains of two tuners of a `tune_vs_gradient_free.py --json OUT` run (default: the gradient tuner's at
t = 0, CMA-ES's at t = 1): is the first a minimum along it, is there a ridge between them?

    python benchmarks/tune_vs_gradient_free.py --json out.json
    python benchmarks/loss_line.py out.json [--from gradient --to cma --points 25]

Training: the gradient pass's loss (the quantiser's noise model) on the 16 training realizations of
seed 0 over the 0.5 s horizon; validation: the 16 validation realizations over the full 2 s with the
true quantiser (the defaults of `jaxslider tune`, as the benchmark uses them).
"""
from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

import jaxslider  # noqa: F401  (x64, XLA flags)
import jax
import jax.numpy as jnp

from jaxslider.gains import GAIN_SPECS
from jaxslider.presets import get_preset
from jaxslider.uncertainty import default_spec
from tuning.autotune import from_unconstrained, make_transforms, to_unconstrained
from tuning.job import DEFAULTS, default_bounds, default_frozen
from tuning.objective import Objective, batch_terms, smooth_quantiser
from tuning.realizations import TRAIN, VALIDATION, Realizations, realization_set


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", help="JSON of benchmarks/tune_vs_gradient_free.py --json")
    ap.add_argument("--from", dest="a", default="gradient")
    ap.add_argument("--to", dest="b", default="cma")
    ap.add_argument("--points", type=int, default=25)
    args = ap.parse_args()
    tuners = json.load(open(args.report))["tuners"]
    gains0, plant, cfg = get_preset("realistic")
    A, B = (type(gains0)(**{k: jnp.asarray(v) for k, v in tuners[n]["gains"].items()}) for n in (args.a, args.b))
    tr, _ = make_transforms(gains0, GAIN_SPECS, default_bounds(cfg), default_frozen(cfg))
    zA, zB = to_unconstrained(A, tr), to_unconstrained(B, tr)
    spec, n, seed = default_spec("realistic"), DEFAULTS["realizations"], DEFAULTS["seed"]
    train = realization_set(spec, plant, seed, n, TRAIN, None)
    train = Realizations(smooth_quantiser(train.plants), train.keys)
    val = realization_set(spec, plant, seed, n, VALIDATION, None)
    obj = Objective(settle=DEFAULTS["settle"], w_chatter=DEFAULTS["chatter_weight"])
    short = dataclasses.replace(cfg, duration=DEFAULTS["horizon"])
    loss = lambda real, c: jax.jit(lambda z: jnp.mean(batch_terms(from_unconstrained(z, tr), real, c, obj).loss))
    f_train, f_val = loss(train, short), loss(val, cfg)
    print(f"t = 0: {args.a}'s gains, t = 1: {args.b}'s")
    for t in np.linspace(-0.1, 1.1, args.points):
        z = jax.tree.map(lambda a, b: a + t * (b - a), zA, zB)
        print(f"t {t:+.2f}  training {float(f_train(z)):.5f}  validation {float(f_val(z)):.5f}", flush=True)


if __name__ == "__main__":
    main()
