"""Tracing, compilation and run time of the tuning gradient (per-realization jacobian rows of the
loss, `tuning.objective.realization_jacobian`, vmapped) on the realistic preset, in one fresh process.

    python benchmarks/compile_time.py [--realizations 16] [--horizon 0.5] [--block 0]

Prints trace + lower [s], XLA compile [s] and the fastest of 5 runs [s]. Compilation is paid once
per program and process: by every `jaxslider tune`, notebook kernel and test process.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jaxslider  # noqa: F401  (x64, XLA flags)
import jax

from jaxslider.presets import get_preset
from jaxslider.uncertainty import DEFAULT_SPEC
from tuning.objective import Objective, realization_jacobian
from tuning.realizations import TRAIN, realization_set


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realizations", type=int, default=16)
    ap.add_argument("--horizon", type=float, default=0.5, help="[s]")
    ap.add_argument("--block", type=int, default=0, help="rollout checkpoint block [periods] (0: none)")
    a = ap.parse_args()
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=a.horizon)
    real = realization_set(DEFAULT_SPEC, plant, 0, a.realizations, TRAIN, None)
    obj = Objective()
    f = jax.jit(jax.vmap(lambda p, k: realization_jacobian(gains, p, k, cfg, obj, (), a.block)))
    t0 = time.perf_counter()
    lowered = f.lower(real.plants, real.keys)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(compiled(real.plants, real.keys))
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(real.plants, real.keys))
        runs.append(time.perf_counter() - t)
    print(f"{a.realizations} realizations x {a.horizon:g} s, block {a.block}: trace + lower {t1 - t0:.2f} s, "
          f"compile {t2 - t1:.2f} s, run {min(runs):.3f} s; loss[0] = {float(out[0].loss[0])!r}")


if __name__ == "__main__":
    main()
