"""Does identification pay? Gains tuned on an identified stage, evaluated on the hidden true stage
(issue 15: within 15 % of gains tuned on the true stage itself, and against gains tuned on the
unfitted `realistic` preset).

    python3 benchmarks/identify_then_tune.py [--out DIR] [--iterations N] [--log-duration S]

1. A hidden stage far from the presets (tests/test_identify.py's TRUTH) runs Table 1 gains on the
   Eq. 45 reference for --log-duration s: `jaxslider simulate --log-out`.
2. `jaxslider identify` from the realistic preset's values with the mass known (weighed), fitting
   c, L, a_hat, w_scale and ripple_amp (the default four miss the hidden stage's larger ripple: the
   residual is then reported at 7x the sensor noise; `--fit` as given): the fitted stage and its
   uncertainty spec.
3. Four tunings, `jaxslider tune` defaults otherwise (--iterations as given):
   fitted  --stage fitted.json --spec fitted-spec.json
   oracle  --stage truth-model.json --spec fitted-spec.json: the hidden stage with the controller's
           nominal model equal to it (a perfect identification), the same relative uncertainty
   true    --stage truth.json  --spec fitted-spec.json: the hidden stage file as written, whose
           controller keeps Table 1's nominal model (but m)
   preset  --preset realistic  (its default spec, about the unfitted values)
4. Each evaluated on the hidden stage over 64 noise realizations (no parameter uncertainty: it is
   the one real stage), `jaxslider robustness --stage truth.json --spec noise-only.json --seed 1000`.
Every step is a command-line call (in process), so the figures are what the verbs give.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from tuning.parallel import request_cpu_devices  # noqa: E402

request_cpu_devices("auto")  # one XLA:CPU device per core for the tunings, before JAX starts

from jaxslider import cli  # noqa: E402
from test_identify import TRUTH  # noqa: E402


def run(*argv) -> None:
    argv = [str(a) for a in argv]
    print("$ jaxslider " + " ".join(argv), flush=True)
    t0 = time.perf_counter()
    rc = cli.main(argv)
    print(f"  ({time.perf_counter() - t0:.0f} s, exit {rc})", flush=True)
    if rc not in (0, 3):
        raise SystemExit(rc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="identify-then-tune")
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--log-duration", type=float, default=2.0)
    ap.add_argument("--fit", default="c,L,a_hat,w_scale,ripple_amp")
    a = ap.parse_args()
    d = a.out
    os.makedirs(d, exist_ok=True)
    p = lambda name: os.path.join(d, name)
    run("stage", "--preset", "realistic", *sum((["--set", s] for s in TRUTH), []), "--out", p("truth.json"))
    run("simulate", "--stage", p("truth.json"), "--duration", a.log_duration, "--seed", 7, "--log-out", p("run.npz"))
    run("stage", "--preset", "realistic", "--set", "plant.m=0.1", "--set", "controller.m=0.1", "--set",
        "plant.delay=1", "--out", p("start.json"))
    run("identify", "--log", p("run.npz"), "--stage", p("start.json"), "--out", p("fitted.json"),
        "--fit", a.fit, "--spec-out", p("fitted-spec.json"), "--report", p("identify.json"))
    with open(p("noise-only.json"), "w") as f:
        json.dump({"format": "jaxslider.uncertainty/1", "doc": "the one real stage: sensor noise only", "params": {}}, f)
    # the oracle: the hidden stage with the controller's nominal model equal to it (what a perfect
    # identification would give; the hidden stage file itself keeps Table 1's model but for m)
    from jaxslider.identify import nominal_model
    from jaxslider.stage import read_stage_file, write_stage_file
    truth = read_stage_file(p("truth.json"))
    write_stage_file(p("truth-model.json"), truth._replace(nominal=nominal_model(truth.plant, truth.actuator,
                                                                                 truth.nominal)))
    tunings = {"fitted": ["--stage", p("fitted.json"), "--spec", p("fitted-spec.json")],
               "oracle": ["--stage", p("truth-model.json"), "--spec", p("fitted-spec.json")],
               "true": ["--stage", p("truth.json"), "--spec", p("fitted-spec.json")],
               "preset": ["--preset", "realistic"]}
    for name, setup in tunings.items():
        run("tune", *setup, "--iterations", a.iterations, "--no-progress", "--out", p(f"tuned-{name}.json"),
            "--report", p(f"tune-{name}.json"))
    rows = {}
    for name in tunings:
        run("robustness", "--stage", p("truth.json"), "--spec", p("noise-only.json"), "--gains", p(f"tuned-{name}.json"),
            "--compare", "tuned", "--realizations", 64, "--seed", 1000, "--no-progress", "--out", p(f"eval-{name}.json"))
        with open(p(f"eval-{name}.json")) as f:
            rows[name] = json.load(f)["configurations"]["tuned"]
    print("\ngains tuned on ... evaluated on the hidden stage, 64 noise realizations, tracking RMS [nm]")
    print(f"{'tuned on':<10}{'mean':>9}{'p95':>9}{'worst':>9}{'mean/oracle':>13}{'p95/oracle':>12}")
    key = "tracking_rms"
    t_mean, t_p95 = rows["oracle"][key]["mean"], rows["oracle"][key]["p95"]
    for name, r in rows.items():
        s = r[key]
        print(f"{name:<10}{s['mean'] * 1e9:>9.3f}{s['p95'] * 1e9:>9.3f}{s['max'] * 1e9:>9.3f}"
              f"{s['mean'] / t_mean:>13.3f}{s['p95'] / t_p95:>12.3f}")


if __name__ == "__main__":
    main()
