"""The default `jaxslider tune` run of one seed, iteration by iteration: what the Gauss-Newton phase
does after the CMA-ES phase (docs/tuning.md, "Where the gradient earns its time").

    python benchmarks/gn_history.py SEED

Prints the CMA-ES phase's best training risk, then per iteration of the selected restart the
training risk (0.5 s, the quantiser's noise model), the validation risk (2 s, true quantiser; nan
where not validated) and the gradient norm in z; then the selection. No held-out evaluation.
"""
from __future__ import annotations

import sys


def main(seed: int) -> None:
    from tuning.parallel import request_cpu_devices
    request_cpu_devices("auto")  # before any JAX work, as the command does
    from tuning import tune
    rep = tune("realistic", seed=seed, test_realizations=0, progress=False)
    h, t = rep.result.history, rep.report["tuning"]
    print(f"seed {seed}: CMA-ES phase's best training risk {t['explore']['best_risk']:.6g}")
    print("iteration  training  validation  |grad_z|")
    for k in range(len(h.iteration)):
        print(f"{k:9d}  {h.train_loss[k]:.6g}  {h.val_loss[k]:.6g}  {h.grad_norm[k]:.3g}")
    print(f"selected: validation risk {t['best_validation_risk']:.6g} at iteration {t['best_iteration']}")


if __name__ == "__main__":
    main(int(sys.argv[1]))
