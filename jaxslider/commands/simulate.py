"""`jaxslider simulate`: one closed-loop run, with and without uncertainty compensation."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np

from .common import add_setup_args, check_distinct_outputs, check_output, setup_from_args, setup_label
from ..atomic import atomic_write_many
from ..metrics import summary
from ..loop import check_run_size, simulate


def register(sub):
    p = sub.add_parser("simulate", help="simulate the closed loop and draw Figure 5")
    add_setup_args(p)
    p.add_argument("--no-compensation", action="store_true",
                   help="save and report the run without uncertainty compensation as the primary run")
    p.add_argument("--out", metavar="FILE.npz", help="save the primary run's signals (SI units)")
    p.add_argument("--plot", metavar="FILE.png", help="draw Figure 5 (a)-(d)")
    p.add_argument("--log-out", metavar="FILE", help="write the primary run as a log (jaxslider.log/1, .csv or .npz), "
                                                      "the format the real loop writes")
    p.add_argument("--excitation", metavar="FILE.csv", help="add this dither (jaxslider.excitation/1, `jaxslider "
                   "excite`) to the command in both runs; its dt and length must be the run's")
    p.set_defaults(func=run)


def run(args) -> int:
    # every output checked before the run: a bad one leaves nothing written
    check_output("--out", args.out, ".npz")
    check_output("--plot", args.plot, ".png")
    if args.log_out is not None and not args.log_out.endswith((".csv", ".npz")):
        raise ValueError(f"--log-out {args.log_out}: must end in .csv or .npz")
    check_output("--log-out", args.log_out)
    check_distinct_outputs(("--out", args.out), ("--plot", args.plot), ("--log-out", args.log_out))
    gains, plant, cfg = setup_from_args(args)
    check_run_size(cfg, 2)  # with and without compensation
    u_add = None
    if args.excitation is not None:
        from ..excite import check_matches, read_excitation
        exc = read_excitation(args.excitation)
        check_matches(exc, cfg)
        u_add = exc.u_add
    key = jax.random.PRNGKey(args.seed)
    runs = {}
    for comp in (True, False):
        c = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, compensation=comp))
        runs[comp] = simulate(gains, plant, c, key, u_add=u_add)
    primary = runs[not args.no_compensation]
    print(f"{setup_label(args)}: {cfg.n_periods} periods of {cfg.controller.dt:g} s, "
          f"surface {cfg.controller.surface}, differentiator {cfg.controller.differentiator}"
          + (f", excitation {args.excitation} added to u" if u_add is not None else ""))
    print(f"{'run':<22}{'RMS |y-r| [m]':>15}{'max |y-r| [m]':>15}{'max |u| [V]':>13}")
    for comp in (True, False):
        m = summary(runs[comp])
        label = "with compensation" if comp else "without compensation"
        print(f"{label:<22}{m['rms_error']:>15.3e}{m['max_error']:>15.3e}{m['max_abs_u']:>13.4g}")
    print("(errors after the first control period)")
    writes = []  # all or nothing (atomic_write_many)
    if args.out is not None:
        arrays = {k: np.asarray(v) for k, v in primary._asdict().items()}
        writes.append((args.out, lambda f: np.savez(f, **arrays), True))
    if args.plot is not None:
        writes.append((args.plot, lambda f: _save_fig(runs, args, f), True))
    if args.log_out is not None:
        writes.append(_log_write(args, primary, gains, plant, cfg))
    atomic_write_many(writes)
    for path, _, _ in writes:
        print(f"wrote {path}")
    return 0


def _log_write(args, traj, gains, plant, cfg):
    """(path, write, binary) of the primary run's log, checked before anything is written."""
    from ..logs import file_sha256, log_from_trajectory, log_writer
    from ..presets import Preset
    from ..stage import stage_of
    run_cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, compensation=not args.no_compensation))
    log = log_from_trajectory(traj, run_cfg, stage=stage_of(Preset(gains, plant, cfg), {"source": setup_label(args)}),
                              gains_sha256=file_sha256(args.gains) if args.gains else None, seed=args.seed)
    return (args.log_out, *log_writer(args.log_out, log))


def _save_fig(runs, args, f):
    from ..plotting import figure5
    figure5(runs[True], runs[False], f, title=f"jaxslider simulate --{setup_label(args)}")
