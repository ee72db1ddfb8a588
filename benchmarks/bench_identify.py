"""Identification benchmarks (issue 15): are the standard errors calibrated, and how fast is it?

    python3 benchmarks/bench_identify.py coverage [--seeds 40] [--duration 0.5]
    python3 benchmarks/bench_identify.py speed [--duration 10]

coverage: one hidden stage (tests/test_identify.py's TRUTH, far from the presets), one closed-loop
log per noise seed (`simulate` with Table 1 gains and the Eq. 45 reference), identified from the
realistic preset's values with the default fit (c, L, a_hat, w_scale) plus ripple_amp (the truth
has more ripple than the start). Prints, per parameter, the fraction of seeds whose estimate lies
within 2 and 3 standard errors of the truth (calibrated: about 0.95 and 0.997), and the mean and
spread of (estimate - truth) / SE (calibrated: 0 and 1).

speed: a log of `--duration` s at 10 kHz, 13 parameters (every fittable field of a voltage stage
but k_spring), timed: the whole `identify` call, compile included, and the fit alone.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from jaxslider.commands.common import apply_overrides  # noqa: E402
from jaxslider.identify import IdentifyConfig, identify  # noqa: E402
from jaxslider.logs import log_from_trajectory  # noqa: E402
from jaxslider.loop import simulate  # noqa: E402
from jaxslider.presets import get_preset  # noqa: E402
from jaxslider.stage import stage_of  # noqa: E402

from test_identify import TRUTH  # noqa: E402  (the hidden stage of the tests)

START = ["plant.m=0.1", "plant.delay=1"]
FIT = ("c", "L", "a_hat", "w_scale", "ripple_amp")
FIT13 = ("m", "c", "R", "L", "a_hat", "b_hat", "k_hat", "w_scale", "ripple_amp", "ripple_phase", "coulomb",
         "dist_const", "dist_amp")


def experiment(duration: float, seed: int):
    import dataclasses
    truth = apply_overrides(get_preset("realistic"), TRUTH)
    cfg = dataclasses.replace(truth.config, duration=duration, max_delay=1)
    traj = simulate(truth.gains, truth.plant, cfg, jax.random.PRNGKey(seed))
    log = log_from_trajectory(traj, cfg, stage=stage_of(truth), seed=seed)
    return truth, log, stage_of(apply_overrides(get_preset("realistic"), START))


def coverage(seeds: int, duration: float) -> None:
    z = {n: [] for n in FIT}
    t0 = time.perf_counter()
    for seed in range(seeds):
        truth, log, start = experiment(duration, seed)
        res = identify(log, start, FIT, IdentifyConfig())
        for n in FIT:
            z[n].append((res.estimates[n] - float(getattr(truth.plant, n))) / res.std_errors[n])
        print(f"seed {seed}: " + " ".join(f"{n} {z[n][-1]:+.2f}" for n in FIT), flush=True)
    print(f"\n{seeds} seeds, {duration:g} s logs, {time.perf_counter() - t0:.0f} s")
    print(f"{'parameter':<12}{'within 2 SE':>12}{'within 3 SE':>12}{'mean z':>9}{'std z':>8}")
    for n in FIT:
        a = np.abs(np.asarray(z[n]))
        print(f"{n:<12}{np.mean(a <= 2):>12.3f}{np.mean(a <= 3):>12.3f}{np.mean(z[n]):>+9.2f}{np.std(z[n]):>8.2f}")
    allz = np.abs(np.concatenate([np.asarray(v) for v in z.values()]))
    print(f"{'all':<12}{np.mean(allz <= 2):>12.3f}{np.mean(allz <= 3):>12.3f}")


def speed(duration: float) -> None:
    t0 = time.perf_counter()
    truth, log, start = experiment(duration, 0)
    t1 = time.perf_counter()
    res = identify(log, start, FIT13, IdentifyConfig())
    t2 = time.perf_counter()
    print(f"log of {len(log)} periods simulated in {t1 - t0:.1f} s")
    print(f"identify, {len(FIT13)} parameters: {t2 - t1:.1f} s in all (compile included), fit loop "
          f"{res.report['seconds']:.1f} s, {res.report['iterations']} iterations, {res.report['segments']} segments")
    print(res.text.splitlines()[-1] if res.report["warnings"] else "no warnings")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("coverage", "speed"))
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--duration", type=float)
    a = ap.parse_args()
    if a.what == "coverage":
        coverage(a.seeds, a.duration or 0.5)
    else:
        speed(a.duration or 10.0)


if __name__ == "__main__":
    main()
