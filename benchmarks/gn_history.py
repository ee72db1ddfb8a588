"""The default `jaxslider tune` run of one seed, iteration by iteration: what the Gauss-Newton phase
does after the CMA-ES phase (docs/tuning.md, "Where the gradient earns its time").

    python benchmarks/gn_history.py SEED [NAME=VALUE ...]      # e.g. iterations=80 patience=5

NAME=VALUE: `tuning.tune` options (`tuning.job.DEFAULTS`' names; integers and floats as such), e.g.
test_realizations=256 test_seed=1000 for a held-out evaluation (default: none). Prints the CMA-ES
phase's best training risk, then per iteration of the selected restart the training risk (0.5 s, the
quantiser's noise model), the validation risk (2 s, true quantiser; nan where not validated), the
gradient norm in z and the wall time; then the selection, the tuning seconds and, when held out,
its tracking RMS mean / p95 / p99.
"""
from __future__ import annotations

import sys


def _value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def main(seed: int, options: dict) -> None:
    from tuning.parallel import request_cpu_devices
    request_cpu_devices("auto")  # before any JAX work, as the command does
    from tuning import tune
    rep = tune("realistic", seed=seed, **{"test_realizations": 0, **options}, progress=False)
    h, t = rep.result.history, rep.report["tuning"]
    print(f"seed {seed}: CMA-ES phase's best training risk {t['explore']['best_risk']:.6g}")
    print("iteration  training  validation  |grad_z|  s")
    for k in range(len(h.iteration)):
        print(f"{k:9d}  {h.train_loss[k]:.6g}  {h.val_loss[k]:.6g}  {h.grad_norm[k]:.3g}  {h.elapsed[k]:.1f}")
    print(f"selected: validation risk {t['best_validation_risk']:.6g} at iteration {t['best_iteration']}; "
          f"stopped: {t['stopped']} after {t['iterations']} iterations; tuning {t['seconds']:.0f} s")
    if rep.report["held_out"]:
        rms = rep.report["held_out"]["after"]["tracking_rms"]
        print("held out: tracking RMS mean / p95 / p99 "
              + " / ".join(f"{rms[q] * 1e9:.3f}" for q in ("mean", "p95", "p99")) + " nm")


if __name__ == "__main__":
    main(int(sys.argv[1]), {k: _value(v) for k, v in (a.split("=", 1) for a in sys.argv[2:])})
