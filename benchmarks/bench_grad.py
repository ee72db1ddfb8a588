"""Cost of the gradient of the tuning loss: time against the forward loss, peak memory of a long
horizon, and AD against central finite differences. Prints figures; not a test.

    python benchmarks/bench_grad.py                 # all parts (about 6 minutes on 2 CPU cores)
    python benchmarks/bench_grad.py --only memory   # one part: time | memory | fd
    python benchmarks/bench_grad.py --duration 10 --realizations 16 --block 316

Every measurement runs in a fresh Python subprocess, so the peak resident set size (getrusage
ru_maxrss) is that of one gradient alone (it includes JAX itself and compilation). Times are the
best of `--repeat` runs after a warm-up (compile) run, as wall time and as this process's CPU time
(time.process_time; less disturbed by other work on a shared machine); the forward loss and the
gradient are timed in turns. The loss is `tuning.objective.batch_loss`
on the realistic preset and `realization_set(default_spec('realistic'), plant, 0, N)`; the gradient is jax.value_and_grad of
it with rollout(..., checkpoint_every=block).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def child(args) -> dict:
    """Run one measurement in this process and return it as a dict."""
    import dataclasses
    import resource

    import jax
    import numpy as np

    sys.path.insert(0, ROOT)
    from jaxslider import get_preset
    from tuning.objective import Objective, batch_loss
    from jaxslider.uncertainty import default_spec
    from tuning.realizations import realization_set

    gains, plant, config = get_preset("realistic")
    # float64 arrays, not Python floats: the finite differences below pass arrays of the same type, so
    # the forward loss compiles once (a weakly typed leaf would compile again for every gain)
    gains = jax.tree.map(lambda a: jax.numpy.asarray(a, jax.numpy.float64), gains)
    cfg = dataclasses.replace(config, duration=args.duration)
    real = realization_set(default_spec("realistic"), plant, 0, args.realizations)
    obj = Objective()
    loss = lambda g: batch_loss(g, real, cfg, obj, args.block)
    forward = jax.jit(loss)
    grad = jax.jit(jax.value_and_grad(loss))

    def best(fn, *a):
        """(best wall time, best CPU time of this process, first call's wall time) [s]."""
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*a))
        first = time.perf_counter() - t0
        wall, cpu = [], []
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn(*a))
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        return min(wall), min(cpu), first

    out = dict(part=args.part, periods=cfg.n_periods, realizations=args.realizations, block=args.block)
    if args.part == "memory":
        fn = grad if args.what == "grad" else forward
        t0 = time.perf_counter()
        jax.block_until_ready(fn(gains))
        out.update(what=args.what, seconds=time.perf_counter() - t0,
                   peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    elif args.part == "time":
        # forward and gradient timed in turns, so that both see the same machine (a shared machine's
        # speed drifts by tens of percent over a minute, which would move their ratio)
        fns = {"forward": forward, "grad": grad}
        for name, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(gains))
            out[f"{name}_first_s"] = time.perf_counter() - t0
        times = {name: ([], []) for name in fns}
        for _ in range(args.repeat):
            for name, fn in fns.items():
                t0, c0 = time.perf_counter(), time.process_time()
                jax.block_until_ready(fn(gains))
                times[name][0].append(time.perf_counter() - t0)
                times[name][1].append(time.process_time() - c0)
        for name, (wall, cpu) in times.items():
            out[f"{name}_s"], out[f"{name}_cpu_s"] = min(wall), min(cpu)
    elif args.part == "fd":
        # the AD gradient here takes ~0.2 s, short enough for the machine's drift to move a best of
        # two by half: five times as many timed calls as the finite-difference loop gets
        reps, args.repeat = args.repeat, 5 * args.repeat
        out["grad_s"], out["grad_cpu_s"], _ = best(grad, gains)
        args.repeat = reps
        forward(gains).block_until_ready()
        names = type(gains)._fields

        def fd_gradient():
            g = {}
            for name in names:
                x = float(getattr(gains, name))
                h = 1e-6 * max(abs(x), 1e-3)
                up = forward(gains._replace(**{name: jax.numpy.asarray(x + h, jax.numpy.float64)}))
                dn = forward(gains._replace(**{name: jax.numpy.asarray(x - h, jax.numpy.float64)}))
                g[name] = (float(up) - float(dn)) / (2 * h)
            return g

        wall, cpu = [], []
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            fd_gradient()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        out["fd_s"], out["fd_cpu_s"] = min(wall), min(cpu)
        out["fd_evaluations"] = 2 * len(names)
    return out


def run_child(part, args, **extra) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--child", part, "--duration", str(extra.get("duration", args.duration)),
           "--realizations", str(extra.get("realizations", args.realizations)), "--block", str(extra.get("block", args.block)),
           "--repeat", str(args.repeat), "--what", extra.get("what", "grad")]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        sys.stderr.write(res.stderr)
        raise SystemExit(f"child {part} failed with exit code {res.returncode}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", choices=("time", "memory", "fd"), help="run one part only")
    p.add_argument("--duration", type=float, default=10.0, help="horizon of the time and memory parts [s] (default 10)")
    p.add_argument("--realizations", type=int, default=16, help="realizations (default 16)")
    p.add_argument("--block", type=int, default=100, help="checkpoint block [periods] (default %(default)s)")
    p.add_argument("--plain-duration", type=float, default=1.0,
                   help="horizon of the comparison without checkpointing [s] (default 1; 0: skip)")
    p.add_argument("--fd-duration", type=float, default=0.5, help="horizon of the AD vs FD part [s] (default 0.5, the tuning default)")
    p.add_argument("--fd-realizations", type=int, default=8, help="realizations of the AD vs FD part (default 8)")
    p.add_argument("--fd-block", type=int, default=100, help="checkpoint block of the AD vs FD part (default 100)")
    p.add_argument("--repeat", type=int, default=2, help="timed runs after the warm-up (best is reported)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--what", default="grad", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        args.part = args.child
        print(json.dumps(child(args)))
        return
    print(f"bench_grad: {os.cpu_count()} CPU cores, load average {os.getloadavg()[0]:.2f} (1 min) at start")
    parts = [args.only] if args.only else ["time", "memory", "fd"]
    if "time" in parts:
        r = run_child("time", args)
        print(f"[time]   {r['periods']} periods x {r['realizations']} realizations, block {r['block']}: "
              f"forward {r['forward_s']:.2f} s, gradient {r['grad_s']:.2f} s: ratio {r['grad_s'] / r['forward_s']:.2f} "
              f"wall, {r['grad_cpu_s'] / r['forward_cpu_s']:.2f} CPU time (goal <= 3); first calls (with compilation) "
              f"{r['forward_first_s']:.1f} s and {r['grad_first_s']:.1f} s")
    if "memory" in parts:
        f = run_child("memory", args, what="forward")
        g = run_child("memory", args, what="grad")
        print(f"[memory] {g['periods']} periods x {g['realizations']} realizations, block {g['block']}: "
              f"peak RSS of a fresh process computing the gradient {g['peak_rss_mib']:.0f} MiB (goal <= 2048), "
              f"the forward loss alone {f['peak_rss_mib']:.0f} MiB")
        if args.plain_duration > 0:
            c = run_child("memory", args, what="grad", block=args.block, duration=args.plain_duration)
            p = run_child("memory", args, what="grad", block=0, duration=args.plain_duration)
            print(f"[memory] for comparison, {p['periods']} periods x {p['realizations']} realizations: gradient "
                  f"{c['peak_rss_mib']:.0f} MiB with block {args.block}, {p['peak_rss_mib']:.0f} MiB without checkpointing")
    if "fd" in parts:
        r = run_child("fd", args, duration=args.fd_duration, realizations=args.fd_realizations, block=args.fd_block)
        print(f"[fd]     {r['periods']} periods x {r['realizations']} realizations: AD gradient {r['grad_s']:.2f} s, "
              f"central differences over all gains ({r['fd_evaluations']} forward losses, one after the other) "
              f"{r['fd_s']:.2f} s: AD {r['fd_s'] / r['grad_s']:.1f}x faster wall, "
              f"{r['fd_cpu_s'] / r['grad_cpu_s']:.1f}x CPU time (goal >= 10)")
    print(f"bench_grad: load average {os.getloadavg()[0]:.2f} (1 min) at end")


if __name__ == "__main__":
    main()
