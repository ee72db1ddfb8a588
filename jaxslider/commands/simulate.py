"""`jaxslider simulate`: one closed-loop run, with and without uncertainty compensation."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np

from .common import add_setup_args, setup_from_args
from ..atomic import atomic_write
from ..metrics import summary
from ..simulate import simulate


def register(sub):
    p = sub.add_parser("simulate", help="simulate the closed loop and draw Figure 5")
    add_setup_args(p)
    p.add_argument("--no-compensation", action="store_true",
                   help="save and report the run without uncertainty compensation as the primary run")
    p.add_argument("--out", metavar="FILE.npz", help="save the primary run's signals (SI units)")
    p.add_argument("--plot", metavar="FILE.png", help="draw Figure 5 (a)-(d)")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.out and not args.out.endswith(".npz"):
        raise ValueError(f"--out {args.out}: must end in .npz")
    gains, plant, cfg = setup_from_args(args)
    key = jax.random.PRNGKey(args.seed)
    runs = {}
    for comp in (True, False):
        c = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, compensation=comp))
        runs[comp] = simulate(gains, plant, c, key)
    primary = runs[not args.no_compensation]
    print(f"preset {args.preset}: {cfg.n_periods} periods of {cfg.controller.dt:g} s, "
          f"surface {cfg.controller.surface}, differentiator {cfg.controller.differentiator}")
    print(f"{'run':<22}{'RMS |y-r| [m]':>15}{'max |y-r| [m]':>15}{'max |u| [V]':>13}")
    for comp in (True, False):
        m = summary(runs[comp])
        label = "with compensation" if comp else "without compensation"
        print(f"{label:<22}{m['rms_error']:>15.3e}{m['max_error']:>15.3e}{m['max_abs_u']:>13.4g}")
    print("(errors after the first control period)")
    if args.out:
        arrays = {k: np.asarray(v) for k, v in primary._asdict().items()}
        atomic_write(args.out, lambda f: np.savez(f, **arrays), binary=True)
        print(f"wrote {args.out}")
    if args.plot:
        atomic_write(args.plot, lambda f: _save_fig(runs, args, f), binary=True)
        print(f"wrote {args.plot}")
    return 0


def _save_fig(runs, args, f):
    from ..plotting import figure5
    figure5(runs[True], runs[False], f, title=f"jaxslider simulate --preset {args.preset}")
