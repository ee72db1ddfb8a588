"""Measurements of `jaxslider tune` for docs/tuning.md (issue 12). Each case runs the command line in
a fresh process (so --devices takes effect) and reads its --report JSON; every case prints the
exact commands it ran and one markdown table.

    python benchmarks/bench_tune.py devices     # defaults with --devices auto vs --devices 1
    python benchmarks/bench_tune.py seeds       # --seed 0 and --seed 1, the same held-out set
    python benchmarks/bench_tune.py risk        # --risk mean vs cvar:0.9, equal budget
    python benchmarks/bench_tune.py require     # --require max_error<=B for a ladder of bounds
    python benchmarks/bench_tune.py quantizer   # --grad-quantizer noise vs round
    python benchmarks/bench_tune.py all --json out.json
    python benchmarks/bench_tune.py risk --tune-args="--realizations 48"   # options added to every run

Held-out: --held-out realizations (default 256) of the preset's default spec with --test-seed
(default 1000, disjoint from the tuning streams of seeds 0 and 1), full 2 s runs: the numbers of
`jaxslider robustness --seed 1000 --realizations 256 --gains G --compare paper,tuned`.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time

NM = 1e9


TUNE_ARGS: list[str] = []  # --tune-args: added to every run's command line


def run_tune(extra: list[str], work: str, name: str, held_out: int, test_seed: int) -> dict:
    out = os.path.join(work, f"{name}.json")
    rep = os.path.join(work, f"{name}.report.json")
    cmd = ["jaxslider", "tune", "--no-progress", "--checkpoint-dir", "", "--test-realizations", str(held_out),
           "--test-seed", str(test_seed), "--out", out, "--report", rep, *TUNE_ARGS, *extra]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    print("$ " + shlex.join(cmd), f"  # rc {p.returncode}, {wall:.0f} s", flush=True)
    if p.returncode not in (0, 3):
        raise SystemExit(f"{name}: jaxslider tune failed ({p.returncode}): {p.stderr.strip()[-500:]}")
    r = json.load(open(rep))
    r["wall_s"], r["returncode"] = wall, p.returncode
    return r


def row(label: str, r: dict, which: str = "after") -> str:
    h = r["held_out"][which]
    t = h["tracking_rms"]
    tu = r["tuning"]
    run = (f"{tu['seconds']:.0f} | {r['wall_s']:.0f} | {tu['iterations']} ({tu['stopped']})" if which == "after"
           else "– | – | –")  # the start's row: its held-out figures only
    return (f"| {label} | {run} | {t['mean'] * NM:.1f} | "
            f"{t['p95'] * NM:.1f} | {t['p99'] * NM:.1f} | {t['max'] * NM:.1f} | {h['max_abs_error']['p99'] * NM:.0f} | "
            f"{h['max_abs_voltage']['max']:.2f} | {h['n_diverged']} |")


HEAD = ("| run | tuning [s] | whole command [s] | iterations | RMS mean [nm] | p95 | p99 | max | max\\|e\\| p99 [nm] | "
        "max\\|u\\| [V] | diverged |\n|---|---|---|---|---|---|---|---|---|---|---|")


def case_devices(a, work):
    runs = {d: run_tune(["--devices", d], work, f"dev{d}", a.held_out, a.test_seed) for d in ("auto", "1")}
    print(HEAD)
    print(row("Table 1 (start)", runs["auto"], "before"))
    for d, r in runs.items():
        print(row(f"--devices {d} ({r['devices']} device(s))", r))
    same = runs["auto"]["gains"]["after"] == runs["1"]["gains"]["after"]
    ratio = runs["auto"]["tuning"]["seconds"] / runs["1"]["tuning"]["seconds"]
    print(f"\ntuning time auto / 1 = {ratio:.2f}; tuned gains identical: {same}")
    return {"runs": runs, "time_ratio": ratio, "identical": same}


def case_seeds(a, work):
    runs = {s: run_tune(["--seed", str(s)], work, f"seed{s}", a.held_out, a.test_seed) for s in (0, 1)}
    print(HEAD)
    print(row("Table 1 (start)", runs[0], "before"))
    for s, r in runs.items():
        print(row(f"--seed {s}", r))
    m = [runs[s]["held_out"]["after"]["tracking_rms"]["mean"] for s in (0, 1)]
    print(f"\nheld-out mean RMS seed 1 / seed 0 = {m[1] / m[0]:.3f}")
    return {"runs": runs, "mean_ratio": m[1] / m[0]}


def case_risk(a, work):
    # equal budget: the same iterations and patience 0 (no early stop), so each gets the same gradients
    base = ["--patience", "0"]
    runs = {k: run_tune([*base, "--risk", k], work, k.replace(":", "_"), a.held_out, a.test_seed)
            for k in ("mean", "cvar:0.9")}
    print(HEAD)
    print(row("Table 1 (start)", runs["mean"], "before"))
    for k, r in runs.items():
        print(row(f"--risk {k}", r))
    t = lambda k, q: runs[k]["held_out"]["after"]["tracking_rms"][q]
    t1 = runs["mean"]["held_out"]["before"]["tracking_rms"]["p99"]
    print(f"\ncvar:0.9 / mean: p99 {t('cvar:0.9', 'p99') / t('mean', 'p99'):.2f}, mean "
          f"{t('cvar:0.9', 'mean') / t('mean', 'mean'):.2f}; Table 1 p99 / cvar:0.9 p99 = {t1 / t('cvar:0.9', 'p99'):.1f}")
    return {"runs": runs}


def case_require(a, work):
    out = {}
    print("| --require | rc | held-out fraction meeting it | its 99th percentile [nm] | RMS mean [nm] | p99 [nm] |")
    print("|---|---|---|---|---|---|")
    for b in a.bounds:
        r = run_tune(["--require", f"max_error<={b:g}"], work, f"req{b:g}", a.held_out, a.test_seed)
        q = r["requirements"][0]
        t = r["held_out"]["after"]["tracking_rms"]
        print(f"| max_error<={b:g} | {r['returncode']} | {q['held_out_fraction']:.3f} | {q['held_out_value'] * NM:.1f} | "
              f"{t['mean'] * NM:.1f} | {t['p99'] * NM:.1f} |", flush=True)
        out[b] = r
    return {"runs": out}


def case_quantizer(a, work):
    runs = {k: run_tune(["--grad-quantizer", k], work, f"q{k}", a.held_out, a.test_seed) for k in ("noise", "round")}
    print(HEAD)
    for k, r in runs.items():
        print(row(f"--grad-quantizer {k}", r))
    return {"runs": runs}


CASES = {"devices": case_devices, "seeds": case_seeds, "risk": case_risk, "require": case_require,
         "quantizer": case_quantizer}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", choices=[*CASES, "all"])
    p.add_argument("--held-out", type=int, default=256)
    p.add_argument("--test-seed", type=int, default=1000)
    p.add_argument("--bounds", type=lambda s: [float(x) for x in s.split(",")], default=[80e-9, 50e-9, 30e-9])
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--tune-args", default="", metavar="ARGS",
                   help="options added to every jaxslider tune run, e.g. --tune-args='--realizations 48'")
    a = p.parse_args(argv)
    TUNE_ARGS[:] = shlex.split(a.tune_args)
    import jax
    print(f"# {' '.join(sys.argv)}\n# {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, jax {jax.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    results = {}
    with tempfile.TemporaryDirectory() as work:
        for name in (CASES if a.case == "all" else [a.case]):
            print(f"\n## {name}")
            results[name] = CASES[name](a, work)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1, default=float)


if __name__ == "__main__":
    main()
