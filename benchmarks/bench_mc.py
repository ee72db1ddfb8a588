"""Throughput and memory of the Monte Carlo robustness study (one configuration).

    python benchmarks/bench_mc.py                              # 1e5 realizations, realistic, 2 s (long!)
    python benchmarks/bench_mc.py --realizations 512           # measure, and extrapolate to 1e5
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/bench_mc.py --devices 2

Prints and writes (--out) compile time, run time, realizations per second, the extrapolated time
for 1e5 realizations and the peak resident memory of the process (ru_maxrss), which stays flat in
the count: realizations are reduced to metrics inside each compiled chunk.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="realistic")
    ap.add_argument("--config", default="paper", choices=("paper", "pid"), help="controller configuration")
    ap.add_argument("--realizations", type=int, default=100_000)
    ap.add_argument("--duration", type=float, default=None, help="[s] (default: the preset's, 2 s)")
    ap.add_argument("--chunk", type=int, default=64, help="realizations per device per compiled call")
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--unroll", type=int, default=1, help="lax.scan unroll of the rollout")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="write the measurements (JSON) here")
    ap.add_argument("--report", help="also write the robustness report (JSON) here")
    args = ap.parse_args(argv)

    import jax
    import jaxslider  # noqa: F401  (float64)
    from jaxslider.baseline import PID_DEFAULT_GAINS
    from jaxslider.presets import get_preset
    from jaxslider.robustness import Configuration, run_study
    from jaxslider.uncertainty import default_spec

    gains, plant, cfg = get_preset(args.preset)
    changes = {"unroll": args.unroll}
    if args.duration is not None:
        changes["duration"] = args.duration
    cfg = dataclasses.replace(cfg, **changes)
    if args.config == "pid":
        conf = Configuration("pid", "PID", PID_DEFAULT_GAINS, dataclasses.replace(cfg, law="pid"))
    else:
        conf = Configuration("paper", "Table 1", gains, cfg)
    t0 = time.perf_counter()
    report, _ = run_study([conf], plant, default_spec(args.preset), args.realizations, args.seed, chunk=args.chunk,
                          n_devices=args.devices, progress=True)
    wall = time.perf_counter() - t0
    c = report["configurations"][conf.name]
    t = c["timings"]
    rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result = {
        "preset": args.preset, "config": conf.name, "realizations": args.realizations,
        "duration_s": cfg.duration, "periods": cfg.n_periods, "chunk": args.chunk, "devices": args.devices,
        "unroll": args.unroll, "platform": jax.devices()[0].platform, "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "compile_s": t["compile_s"], "run_s": t["run_s"], "wall_s": wall,
        "realizations_per_s": args.realizations / t["run_s"],
        "estimate_1e5_s": t["run_s"] / args.realizations * 1e5,
        "peak_rss_mib": rss_kib / 1024.0,
        "tracking_rms": c["tracking_rms"], "diverged_fraction": c["diverged_fraction"],
    }
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    if args.report:
        with open(args.report, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
