"""Where the gradient's cost comes from: value_and_grad over the forward loss for variants of the
loop, each in a fresh process. Prints figures; not a test. Supports the README's Performance
section ("what limits each figure").

    taskset -c 0 python benchmarks/grad_limits.py          # all variants, 1e4 periods x 16 (~4 min)
    python benchmarks/grad_limits.py --duration 0.5 --realizations 8 --variants base,block25,block0

Variants (the loss is `tuning.objective.batch_loss` on the realistic preset, as in bench_grad.py):
  base            the code as it is (checkpoint block 100; the RK4 stage's hand-written VJP,
                  plant._stage_bwd)
  block0, blockN  no checkpointing / checkpoint blocks of N periods
  jax_stage       the RK4 stage differentiated by JAX instead (under jax.checkpoint)
  linear_plant    the plant replaced by a linear semi-implicit Euler step (no transcendentals)
  fixed_kernel    the kernel vector without its sigma and gamma dependence (no d k / d gamma)
  linear_plant+fixed_kernel   both
The last three change what is simulated: they bound what each part costs, nothing more.
Each child times the forward loss and the gradient in turns (best of --repeat) and reports the ratio,
which is steadier than either time on a shared machine.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VARIANTS = ("base", "block0", "block25", "block250", "jax_stage", "linear_plant", "fixed_kernel",
            "linear_plant+fixed_kernel")


def _jax_stage_rule(P):
    """plant._stage differentiated by JAX under jax.checkpoint (recomputed, not stored), as before
    the hand-written stage VJP of plant._stage_bwd."""
    import jax
    return jax.checkpoint(P.derivatives, static_argnums=(4,), prevent_cse=False)


def child(args) -> dict:
    sys.path.insert(0, ROOT)
    import dataclasses

    import jax
    import jax.numpy as jnp
    P = importlib.import_module("jaxslider.plant")
    S = importlib.import_module("jaxslider.loop")
    C = importlib.import_module("jaxslider.controller")
    parts = args.variant.split("+")
    block = 100
    for part in parts:
        if part.startswith("block"):
            block = int(part[5:])
        elif part == "jax_stage":
            P._stage = _jax_stage_rule(P)
        elif part == "linear_plant":
            def linear(p, t0, x, u, dt, n_substeps, force_actuator=False):
                y, v, i = x[0], x[1], x[2]
                i1 = i + dt * (-p.R * i - p.a_hat * v + u) / p.L
                v1 = v + dt * (p.a_hat * i1 - p.k_spring * y - p.c * v) / p.m
                return jnp.stack([y + dt * v1, v1, i1])
            S.rk4_period = linear
        elif part == "fixed_kernel":
            # the Gaussian kernel at Table 1's sigma = 0.1 (scale (g(2) / sigma)^2 = 50), as a constant
            C.generalized_gaussian = lambda x, c, sigma, gamma: jax.lax.optimization_barrier(
                jnp.exp(-50.0 * ((x[0] - c[:, 0]) ** 2 + (x[1] - c[:, 1]) ** 2)))
        elif part != "base":
            raise SystemExit(f"unknown variant part '{part}' (known: {', '.join(VARIANTS)})")
    from jaxslider import get_preset
    from tuning.objective import Objective, batch_loss
    from jaxslider.uncertainty import default_spec
    from tuning.realizations import realization_set

    gains, plant, config = get_preset("realistic")
    gains = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), gains)
    cfg = dataclasses.replace(config, duration=args.duration)
    real = realization_set(default_spec("realistic"), plant, 0, args.realizations)
    obj = Objective()
    forward = jax.jit(lambda g: batch_loss(g, real, cfg, obj, 0))  # the forward is the same for any block
    grad = jax.jit(jax.value_and_grad(lambda g: batch_loss(g, real, cfg, obj, block)))
    t0 = time.perf_counter()
    value, g = jax.block_until_ready(grad(gains))
    grad_first = time.perf_counter() - t0
    jax.block_until_ready(forward(gains))
    tf, tg = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(forward(gains))
        tf.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.block_until_ready(grad(gains))
        tg.append(time.perf_counter() - t0)
    return dict(variant=args.variant, block=block, forward_s=min(tf), grad_s=min(tg), ratio=min(tg) / min(tf),
                grad_first_s=grad_first, loss=float(value), dloss_dK1=float(g.K1))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1.0, help="horizon [s] (default 1: 1e4 periods)")
    p.add_argument("--realizations", type=int, default=16)
    p.add_argument("--repeat", type=int, default=5, help="timed forward/gradient pairs (best reported)")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated (default: all)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        args.variant = args.child
        print(json.dumps(child(args)))
        return
    print(f"grad_limits: {args.duration:g} s x {args.realizations} realizations, realistic preset, "
          f"load average {os.getloadavg()[0]:.2f} at start")
    for v in args.variants.split(","):
        cmd = [sys.executable, os.path.abspath(__file__), "--child", v, "--duration", str(args.duration),
               "--realizations", str(args.realizations), "--repeat", str(args.repeat)]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if res.returncode != 0:
            sys.stderr.write(res.stderr)
            raise SystemExit(f"variant {v} failed with exit code {res.returncode}")
        r = json.loads(res.stdout.strip().splitlines()[-1])
        print(f"  {v:28s} forward {r['forward_s'] * 1e3:7.1f} ms  gradient {r['grad_s'] * 1e3:7.1f} ms  "
              f"ratio {r['ratio']:.2f}  (first gradient call {r['grad_first_s']:.1f} s; d loss / d K1 {r['dloss_dK1']:.10g})")
    print(f"grad_limits: load average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
