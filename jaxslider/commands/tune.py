"""`jaxslider tune`: gradient-descent tuning of the gains on uncertainty realizations.

    jaxslider tune --out gains.json                       # realistic preset, the default budget
    jaxslider tune --freeze p1,p2,p3 --iterations 50 --out g.json --plot history.png
    jaxslider tune --resume gains.json.ckpt --out gains.json   # continue an interrupted run

The gains are tuned on `--realizations` training realizations (perturbed plants and sensor-noise
keys of `--seed`, tuning/sampling.py) over a `--horizon`-second run, selected on `--val-realizations`
validation realizations (another stream of the same seed), and reported before and after on the
full `--duration` run for the training, validation and `--test-realizations` held-out realizations
(a third stream). The best-on-validation gains are written as a gains file.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np

from .common import add_setup_args, setup_from_args

# Defaults: what fits in 5 minutes on a 2-core CPU, evaluation on the full run included.
DEFAULT_HORIZON = 0.5  # [s] one period of the Eq. 45 reference
DEFAULT_REALIZATIONS = 8
DEFAULT_TEST_REALIZATIONS = 16
DEFAULT_ITERATIONS = 150
DEFAULT_LR = 0.03
DEFAULT_PATIENCE = 40
DEFAULT_BLOCK = 100  # rollout checkpoint block [periods] of the tuning rollouts


def default_frozen(config) -> tuple[str, ...]:
    """Gains not tuned by default: Delta_bar (a bound of Assumption 3, it only enters as K2 + Delta_bar,
    so K2 covers it), and gains the configuration does not use (zero gradient)."""
    frozen = ["Delta_bar"]
    if config.controller.differentiator != "filtered":
        frozen.append("omega_f")
    if not config.controller.shape.adapt_gamma:
        frozen.append("eta_gamma")
    return tuple(frozen)


def register(sub):
    p = sub.add_parser("tune", help="tune the gains by gradient descent on uncertainty realizations")
    add_setup_args(p, default_preset="realistic")
    p.add_argument("--realizations", type=int, default=DEFAULT_REALIZATIONS, metavar="N",
                   help="training realizations (default %(default)s)")
    p.add_argument("--val-realizations", type=int, metavar="N", help="validation realizations (default: as --realizations)")
    p.add_argument("--test-realizations", type=int, default=DEFAULT_TEST_REALIZATIONS, metavar="N",
                   help="held-out realizations of the final report (default %(default)s; 0: none)")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS, metavar="K", help="optimizer steps (default %(default)s)")
    p.add_argument("--horizon", type=float, default=DEFAULT_HORIZON, metavar="S",
                   help="simulated time of each tuning rollout [s] (default %(default)s; --duration is the evaluation run)")
    p.add_argument("--settle", type=float, default=0.05, metavar="S",
                   help="start of the evaluation window of the loss [s] (default %(default)s)")
    p.add_argument("--chatter-weight", type=float, default=0.1, metavar="W",
                   help="loss per V of RMS period-to-period change of u, against 1 per um of RMS error (default %(default)s)")
    p.add_argument("--lr", type=float, default=DEFAULT_LR, help="Adam learning rate in unconstrained coordinates (default %(default)s)")
    p.add_argument("--patience", type=int, default=DEFAULT_PATIENCE,
                   help="stop after this many iterations without a better validation loss (default %(default)s; 0: never)")
    p.add_argument("--freeze", metavar="NAME,...",
                   help="gains kept fixed (default: Delta_bar and the gains the controller does not use; '' for none)")
    p.add_argument("--checkpoint-dir", metavar="DIR", help="where to checkpoint (default: OUT.ckpt; '' for none)")
    p.add_argument("--resume", metavar="DIR", help="continue the run checkpointed in DIR (same settings)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the tuning history")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="FILE.json", help="gains file to write (best on validation)")
    p.set_defaults(func=run)


def _positive_int(name, v, low=1):
    if v is None or v < low:
        raise ValueError(f"{name} = {v} must be an integer >= {low}")
    return v


def run(args) -> int:
    # cheap checks first: no JAX work before the input is known good
    if not args.out.endswith(".json"):
        raise ValueError(f"--out {args.out}: must end in .json")
    if args.plot and not args.plot.endswith(".png"):
        raise ValueError(f"--plot {args.plot}: must end in .png")
    n_train = _positive_int("--realizations", args.realizations)
    n_val = _positive_int("--val-realizations", n_train if args.val_realizations is None else args.val_realizations)
    n_test = _positive_int("--test-realizations", args.test_realizations, 0)
    iterations = _positive_int("--iterations", args.iterations)
    patience = _positive_int("--patience", args.patience, 0)
    for name, v in (("--horizon", args.horizon), ("--lr", args.lr)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v} must be finite and > 0")
    if not (math.isfinite(args.chatter_weight) and args.chatter_weight >= 0):
        raise ValueError(f"--chatter-weight = {args.chatter_weight} must be finite and >= 0")
    if not (math.isfinite(args.settle) and 0 <= args.settle < args.horizon):
        raise ValueError(f"--settle = {args.settle} must be >= 0 and shorter than --horizon = {args.horizon} [s]")
    for name, folder in (("--out", args.out), ("--plot", args.plot)):
        if folder and not os.path.isdir(os.path.dirname(os.path.abspath(folder))):
            raise ValueError(f"{name} {folder}: folder does not exist")

    from ..gains import Gains
    if args.freeze is not None:
        freeze = tuple(n.strip() for n in args.freeze.split(",") if n.strip())
        for n in freeze:
            if n not in Gains._fields:
                raise ValueError(f"--freeze: unknown gain '{n}' (known: {', '.join(Gains._fields)})")
    if args.resume is not None:
        if not os.path.isfile(os.path.join(args.resume, "checkpoint.npz")):
            raise ValueError(f"--resume {args.resume}: no checkpoint.npz there")
        ckpt_dir = args.resume
    elif args.checkpoint_dir is not None:
        ckpt_dir = args.checkpoint_dir or None
    else:
        ckpt_dir = args.out + ".ckpt"

    gains0, plant, cfg = setup_from_args(args)
    if args.freeze is None:
        freeze = default_frozen(cfg)
    from tuning.objective import Objective
    obj = Objective(settle=args.settle, w_chatter=args.chatter_weight)
    obj.window_start(cfg)  # the evaluation run must be longer than the settling time
    tune_cfg = dataclasses.replace(cfg, duration=args.horizon)
    obj.window_start(tune_cfg)

    import jax
    from tuning.autotune import autotune
    from tuning.sampling import TEST, TRAIN, VALIDATION, realization_set

    sets = {"train": realization_set(plant, args.seed, n_train, TRAIN),
            "validation": realization_set(plant, args.seed, n_val, VALIDATION)}
    if n_test:
        sets["test"] = realization_set(plant, args.seed, n_test, TEST)
    n_free = len(Gains._fields) - len(set(freeze))
    print(f"preset {args.preset}: tuning {n_free} gains (frozen: {', '.join(freeze) or 'none'}) on {n_train} training "
          f"realizations (seed {args.seed}), {tune_cfg.n_periods} periods ({args.horizon:g} s) each; "
          f"selection on {n_val} validation realizations; Adam lr {args.lr:g}, {iterations} iterations, patience {patience}")
    if ckpt_dir:
        os.makedirs(ckpt_dir, exist_ok=True)
        print(f"checkpoints in {ckpt_dir} (resume with --resume {ckpt_dir})")
    t0 = time.perf_counter()
    try:
        res = autotune(gains0, plant, tune_cfg, objective=obj, train=sets["train"], val=sets["validation"],
                       seed=args.seed, iterations=iterations, learning_rate=args.lr, freeze=freeze,
                       patience=patience, checkpoint_dir=ckpt_dir, resume=args.resume is not None,
                       rollout_checkpoint=DEFAULT_BLOCK, progress=not args.no_progress)
    except KeyboardInterrupt:
        if ckpt_dir:
            print(f"interrupted: resume with --resume {ckpt_dir}")
        raise
    t_tune = time.perf_counter() - t0
    h = res.history
    print(f"stopped after {len(h.iteration)} iterations ({res.stopped}) in {t_tune:.0f} s; best validation loss "
          f"at iteration {res.best_iteration}")

    # before / after on the full run, every set in one batch (one compilation)
    t1 = time.perf_counter()
    rows = _evaluate({"before": gains0, "after": res.gains}, sets, cfg, obj)
    t_eval = time.perf_counter() - t1
    b = res.best_iteration
    horizon_loss = {("train", "before"): h.train_loss[0], ("train", "after"): h.train_loss[b],
                    ("validation", "before"): h.val_loss[0], ("validation", "after"): h.val_loss[b]}
    print(f"\n{'set':<11}{'gains':<8}{'loss':>10}{'loss':>10}{'mean RMS':>11}{'p95 RMS':>11}{'max|y-r|':>11}"
          f"{'max |u|':>9}{'chatter':>9}{'diverged':>10}")
    print(f"{'':<19}{f'{args.horizon:g} s':>10}{f'{cfg.duration:g} s':>10}{'[m]':>11}{'[m]':>11}{'[m]':>11}"
          f"{'[V]':>9}{'[V]':>9}")
    for (name, which), m in rows.items():
        hl = horizon_loss.get((name, which))
        hl = f"{hl:10.4g}" if hl is not None else f"{'-':>10}"
        print(f"{name:<11}{which:<8}{hl}{m['loss']:10.4g}{m['mean_rms']:11.3e}{m['p95_rms']:11.3e}{m['max_error']:11.3e}"
              f"{m['max_abs_u']:9.3g}{m['chatter']:9.3g}{m['diverged']:>6d}/{m['n']}")
    u_max = float(plant.u_max)
    print(f"(loss: tuning objective, tuning/objective.py; RMS of y - r after {args.settle:g} s; driver limit "
          f"{u_max:g} V; chatter: RMS of the period-to-period change of u; the evaluation took {t_eval:.0f} s)")

    from ..gainsfile import write_gains_file
    test = rows.get(("test", "after"))
    note = (f"jaxslider tune: {len(h.iteration)} iterations, best on validation at {b}; {n_train} training / {n_val} "
            f"validation realizations, horizon {args.horizon:g} s, chatter weight {args.chatter_weight:g}; "
            f"frozen: {', '.join(freeze) or 'none'}")
    if test:
        note += f"; held-out mean RMS {test['mean_rms']:.3e} m over {test['n']} realizations of {cfg.duration:g} s"
    write_gains_file(args.out, res.gains, cfg.controller, cfg.reference,
                     {"preset": args.preset, "seed": int(args.seed),
                      "tuning_losses": [float(x) for x in h.train_loss if math.isfinite(x)], "note": note})
    print(f"wrote {args.out}")
    if args.plot:
        from ..atomic import atomic_write
        from tuning.plots import plot_history
        atomic_write(args.plot, lambda f: plot_history(h, f, free=list(res.free),
                                                       title=f"jaxslider tune --preset {args.preset}"), binary=True)
        print(f"wrote {args.plot}")
    return 0


def _evaluate(gains_by_label: dict, sets: dict, cfg, obj) -> dict:
    """{(set, label): summary} of full-run `Terms` for every set and gains."""
    import jax
    import jax.numpy as jnp
    from tuning.objective import batch_terms
    from tuning.sampling import Realizations

    names = list(sets)
    sizes = [sets[n].keys.shape[0] for n in names]
    batch = jax.tree.map(lambda *a: jnp.concatenate(a), *[sets[n] for n in names])
    batch = Realizations(*batch)
    f = jax.jit(lambda g: batch_terms(g, batch, cfg, obj))
    out = {}
    per_label = {label: jax.tree.map(np.asarray, f(g)) for label, g in gains_by_label.items()}
    for name, lo, hi in zip(names, np.cumsum([0] + sizes[:-1]), np.cumsum(sizes)):
        for label in gains_by_label:
            t = jax.tree.map(lambda a: a[lo:hi], per_label[label])
            out[(name, label)] = summarize(t)
    return {k: out[k] for k in sorted(out, key=lambda k: (names.index(k[0]), list(gains_by_label).index(k[1])))}


def summarize(t) -> dict:
    """Scalars of a batch of `Terms`: mean and p95 of the RMS error over the realizations not diverged."""
    ok = ~np.asarray(t.diverged)
    rms = np.asarray(t.rms_error)[ok]
    return dict(loss=float(np.mean(t.loss)), mean_rms=float(np.mean(rms)) if rms.size else math.nan,
                p95_rms=float(np.percentile(rms, 95)) if rms.size else math.nan,
                max_error=float(np.max(np.asarray(t.max_error)[ok])) if rms.size else math.nan,
                max_abs_u=float(np.max(t.max_abs_u)), chatter=float(np.mean(t.chatter)),
                diverged=int(np.sum(~ok)), n=int(ok.size))
