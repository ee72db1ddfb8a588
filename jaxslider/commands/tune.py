"""`jaxslider tune`: gradient-based tuning of the gains on uncertainty realizations (tuning.job.tune).

    jaxslider tune --out gains.json                                  # realistic preset, default budget
    jaxslider tune --risk cvar:0.9 --out g.json --plot history.png   # the training tail, not the mean
    jaxslider tune --require 'max_error<=80e-9' --require 'max_voltage<=10' --out g.json   # quote: < is the shell's
    jaxslider tune --resume gains.json.ckpt --out gains.json         # continue an interrupted run

Training and validation realizations are drawn from the preset's uncertainty spec (or --spec), the
same model `jaxslider robustness` evaluates; the held-out report is that study's own sample for
--test-seed (default --seed). The best-on-validation gains are written as a gains file. Exit code
3: a requirement is not met on the held-out realizations (the best gains are still written).
"""
from __future__ import annotations

import os

from tuning.job import DEFAULTS, EXIT_INFEASIBLE, OPTIMIZERS, validation_gap

from .common import add_setup_args, seed_int


def weight(text: str):
    """--startup-weight: 'auto' or a number (checked by tuning.job.check_options)."""
    return "auto" if text == "auto" else float(text)  # argparse: "invalid weight value" (one line, exit 2)

MAX_REALIZATIONS = 4096  # per set and restart: a tuning batch is held in memory with its gradients


def register(sub):
    d = DEFAULTS
    p = sub.add_parser("tune", help="tune the gains by gradient descent on uncertainty realizations",
                       description=__doc__.splitlines()[0])
    add_setup_args(p, default_preset="realistic")
    p.add_argument("--spec", metavar="FILE", help="uncertainty spec (JSON, or TOML if .toml); default: the preset's")
    p.add_argument("--sampling", choices=("random", "lhs", "sobol"), help="sampling method (default: the spec's)")
    p.add_argument("--realizations", type=int, default=d["realizations"], metavar="N",
                   help="training realizations (default %(default)s)")
    p.add_argument("--val-realizations", type=int, metavar="N", help="validation realizations (default: as --realizations)")
    p.add_argument("--test-realizations", type=int, default=d["test_realizations"], metavar="N",
                   help="held-out realizations of the final report (default %(default)s; 0: none)")
    p.add_argument("--test-seed", type=int, metavar="N", help="seed of the held-out sample, as robustness --seed (default: --seed)")
    p.add_argument("--risk", default=d["risk"], metavar="mean|cvar:ALPHA|worst",
                   help="risk over realizations that is minimised (default %(default)s; measured: cvar:0.9 on the "
                        "default 16 realizations did not tighten the held-out tail on 3 of 4 runs, docs/tuning.md)")
    p.add_argument("--require", action="append", default=[], metavar="NAME<=BOUND",
                   help="requirement per realization: rms, max_error [m], max_voltage [V], chatter [V]; repeatable")
    p.add_argument("--require-quantile", type=float, default=d["require_quantile"], metavar="Q",
                   help="fraction of plants on which each requirement must hold (default %(default)s)")
    p.add_argument("--require-start", type=float, default=d["require_start"], metavar="F",
                   help="fraction of --iterations run on the risk alone before the requirements act (default %(default)s)")
    p.add_argument("--risk-start", type=float, default=d["risk_start"], metavar="F",
                   help="fraction of --iterations run on the mean before a tail risk (cvar, worst) takes over (default %(default)s)")
    p.add_argument("--penalty", type=float, default=d["penalty"], metavar="RHO",
                   help="augmented-Lagrangian penalty of the requirements (default %(default)s)")
    p.add_argument("--restarts", type=int, default=d["restarts"], metavar="N",
                   help="starting points run side by side: the start and N - 1 around it (default %(default)s)")
    p.add_argument("--prune-at", type=int, default=d["prune_at"], metavar="K",
                   help="after K iterations the worse half of the restarts stop (default %(default)s; 0: never)")
    p.add_argument("--explore", type=int, default=d["explore"], metavar="G",
                   help="generations of CMA-ES (forward losses) before the gradient; its best point is the restarts' "
                        "centre (default %(default)s; 0: none)")
    p.add_argument("--islands", type=int, default=d["islands"], metavar="N",
                   help="N CMA-ES searches share the first half of the generations, the best of them runs the rest "
                        "(default %(default)s; 1: one search, which stalls for 3 of 10 seeds; docs/tuning.md)")
    p.add_argument("--search-seed", type=seed_int, metavar="N",
                   help="seed of the CMA-ES phase and the restarts' draws, apart from the realizations' --seed "
                        "(default: --seed)")
    p.add_argument("--stress", type=float, default=d["stress"], metavar="Q",
                   help="stress corners, every field of the spec at its Q or 1 - Q quantile: the best validated gains "
                        "that fail none are selected, and reported on them (default %(default)s; 0: none)")
    p.add_argument("--repair", type=int, default=d["repair"], metavar="K",
                   help="when no validated iterate keeps every stress corner, or none within 5 %% of the best's validation "
                        "risk: K more iterations from the best with the corners it fails as constraints (default "
                        "%(default)s; 0: none)")
    p.add_argument("--boundary", type=int, default=d["boundary"], metavar="N",
                   help="when the best validated iterate fails a stress corner: N points on the line from the selection "
                        "(from the starting gains if no validated iterate, repair included, keeps every corner) toward it, "
                        "the best-validating one that keeps every corner selected (default %(default)s; 0: none)")
    p.add_argument("--boundary-refine", type=int, default=d["boundary_refine"], metavar="K",
                   help="K halvings of the boundary search's step past its pick (past its start where no point keeps the "
                        "corners), toward the next point where that one validates lower: the edge to 1/(N 2^K) "
                        "(default %(default)s; 0: the N points alone)")
    p.add_argument("--targets", type=int, default=d["targets"], metavar="K",
                   help="2: where the best validated iterate and the second best both fail a stress corner, the repair "
                        "and the boundary search run toward each and the better result is selected (a near tie between "
                        "the two no longer decides the gains); 1: toward the best alone (default %(default)s)")
    p.add_argument("--devices", default=d["devices"], metavar="N",
                   help="devices to shard realizations over; results do not depend on it (default %(default)s: "
                        "one CPU device per core)")
    p.add_argument("--iterations", type=int, default=d["iterations"], metavar="K", help="optimizer steps at --horizon (default %(default)s)")
    p.add_argument("--horizon", type=float, default=d["horizon"], metavar="S",
                   help="simulated time of each tuning rollout [s] (default %(default)s; --duration is the evaluation run)")
    p.add_argument("--final-iterations", type=int, default=d["final_iterations"], metavar="K",
                   help="further steps at --final-horizon (default %(default)s)")
    p.add_argument("--final-horizon", type=float, metavar="S", help="horizon of the final steps [s] (default: --duration)")
    p.add_argument("--grad-quantizer", choices=("noise", "round"), default=d["grad_quantizer"],
                   help="sensor quantiser in gradient passes: its additive-noise model (q^2/12) or the true rounding "
                        "with a straight-through derivative (default %(default)s; evaluations always round)")
    p.add_argument("--validate-every", type=int, default=d["validate_every"], metavar="K",
                   help="iterations between validations on the full run (default %(default)s)")
    p.add_argument("--budget", type=float, metavar="S", help="stop tuning after this wall time [s]")
    p.add_argument("--settle", type=float, default=d["settle"], metavar="S",
                   help="start of the evaluation window of the loss [s] (default %(default)s)")
    p.add_argument("--startup-weight", type=weight, default=d["startup_weight"], metavar="W",
                   help="weight in [0, 1] of the mean square error before --settle in the tracking term; auto: "
                        "settle / duration, the start-up's share of the evaluation run, so the validation loss "
                        "tracks the whole-run RMS the held-out report shows; 0: not seen (default %(default)s)")
    p.add_argument("--chatter-weight", type=float, default=d["chatter_weight"], metavar="W",
                   help="loss per V of RMS period-to-period change of u, against 1 per um of RMS error (default %(default)s)")
    p.add_argument("--optimizer", choices=OPTIMIZERS, default=d["optimizer"],
                   help="adam (cosine-decayed rate), lbfgs (quasi-Newton; tuning/lbfgs.py) or gn (Gauss-Newton on the "
                        "loss's residuals, forward-mode Jacobians; tuning/gauss_newton.py) (default %(default)s)")
    p.add_argument("--lr", type=float, default=d["lr"], help="Adam learning rate in unconstrained coordinates, "
                                                              "cosine decay to 3 %%; L-BFGS: its first step; "
                                                              "unused by gn (default %(default)s)")
    p.add_argument("--patience", type=int, default=d["patience"],
                   help="stop after this many validations (every --validate-every iterations) without a better validation "
                        "risk (default %(default)s; 0: never)")
    p.add_argument("--freeze", metavar="NAME,...",
                   help="gains kept fixed (default: Delta_bar and the gains the controller does not use; '' for none)")
    p.add_argument("--checkpoint-dir", metavar="DIR", help="where to checkpoint (default: OUT.ckpt; '' for none)")
    p.add_argument("--resume", metavar="DIR", help="continue the run checkpointed in DIR (same settings)")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="multi-host: jax.distributed coordinator address")
    p.add_argument("--num-processes", type=int, metavar="N", help="multi-host: process count")
    p.add_argument("--process-id", type=int, metavar="I", help="multi-host: this process's index")
    p.add_argument("--report", metavar="FILE.json", help="also write the report as JSON")
    p.add_argument("--plot", metavar="FILE.png", help="draw the tuning history")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="FILE.json", help="gains file to write (best on validation)")
    p.set_defaults(func=run)


def run(args) -> int:
    # cheap checks first: no JAX work before the input is known good
    from .common import check_output
    for name, path, ext in (("--out", args.out, ".json"), ("--plot", args.plot, ".png"), ("--report", args.report, ".json")):
        check_output(name, path, ext)
    check_output("--checkpoint-dir", args.checkpoint_dir or None, folder=True)
    for name, v, high in (("--realizations", args.realizations, MAX_REALIZATIONS),
                          ("--val-realizations", args.val_realizations, MAX_REALIZATIONS),
                          ("--test-realizations", args.test_realizations, 1 << 20),
                          ("--restarts", args.restarts, 64), ("--iterations", args.iterations, 10**6),
                          ("--final-iterations", args.final_iterations, 10**6)):
        if v is not None and v > high:
            raise ValueError(f"{name} = {v} must be <= {high}")
    freeze = None if args.freeze is None else tuple(n.strip() for n in args.freeze.split(",") if n.strip())
    if args.resume is not None:
        if not os.path.isfile(os.path.join(args.resume, "checkpoint.npz")):
            raise ValueError(f"--resume {args.resume}: no checkpoint.npz there")
        ckpt_dir = args.resume
    elif args.checkpoint_dir is not None:
        ckpt_dir = args.checkpoint_dir or None
    else:
        ckpt_dir = args.out + ".ckpt"
    options = dict(realizations=args.realizations, val_realizations=args.val_realizations,
                   test_realizations=args.test_realizations, iterations=args.iterations, horizon=args.horizon,
                   final_horizon=args.final_horizon, final_iterations=args.final_iterations, settle=args.settle,
                   chatter_weight=args.chatter_weight, lr=args.lr, optimizer=args.optimizer, patience=args.patience, risk=args.risk,
                   require=tuple(args.require), require_quantile=args.require_quantile, restarts=args.restarts,
                   devices=args.devices, seed=args.seed, test_seed=args.test_seed, budget=args.budget,
                   grad_quantizer=args.grad_quantizer, validate_every=args.validate_every, penalty=args.penalty,
                   require_start=args.require_start, risk_start=args.risk_start,
                   prune_at=args.prune_at, explore=args.explore, islands=args.islands, startup_weight=args.startup_weight,
                   stress=args.stress, repair=args.repair, boundary=args.boundary, boundary_refine=args.boundary_refine,
                   targets=args.targets, search_seed=args.search_seed)
    from tuning.job import check_freeze, check_options
    check_freeze(freeze)
    from tuning.risk import parse_requirement, parse_risk
    parse_risk(args.risk)
    for r in args.require:
        parse_requirement(r)
    check_options({**DEFAULTS, **options})
    multi = (args.coordinator, args.num_processes, args.process_id)
    if any(v is not None for v in multi) and not all(v is not None for v in multi):
        raise ValueError("multi-host needs all of --coordinator, --num-processes and --process-id")
    if args.coordinator and not (args.num_processes >= 1 and 0 <= args.process_id < args.num_processes):
        raise ValueError(f"--process-id = {args.process_id} must be in [0, --num-processes = {args.num_processes})")
    from tuning import parallel
    parallel.request_cpu_devices(args.devices)  # before JAX starts
    import jax
    if args.coordinator:
        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
        if args.devices not in ("auto", str(len(jax.devices()))):
            raise ValueError(f"--devices {args.devices}: a multi-host run must use every device ({len(jax.devices())} "
                             f"over {jax.process_count()} processes)")
    main_process = jax.process_index() == 0
    from .common import setup_from_args
    preset = setup_from_args(args)
    say = print if main_process else None
    spec = None
    if args.spec:
        from ..uncertainty import load_spec
        spec = load_spec(args.spec)
    if ckpt_dir and main_process:  # the folder is made with the first checkpoint: a refusal below leaves nothing
        print(f"checkpoints in {ckpt_dir} (resume with --resume {ckpt_dir})")
    from tuning.job import tune
    try:
        rep = tune(args.preset, stage=args.stage, spec=spec, sampling=args.sampling, freeze=freeze, checkpoint_dir=ckpt_dir,
                   resume=args.resume is not None, progress=not args.no_progress, setup_done=preset, log=say,
                   **options)
    except KeyboardInterrupt:
        if ckpt_dir:
            print(f"interrupted: resume with --resume {ckpt_dir}")
        raise
    if not main_process:  # the other hosts computed the same result; process 0 reports and writes
        return 0
    print(rep.text)
    t = rep.report["tuning"]
    if t["validation_diverged"] == t["validation_realizations"]:
        from ..loop import RolloutError
        from .common import setup_label
        raise RolloutError(f"every validation realization diverged with every gains tried; nothing written to "
                           f"{args.out} (start from gains that are stable: jaxslider simulate --{setup_label(args)})")
    rep.save(args.out, plot=args.plot, report=args.report)
    print("wrote " + ", ".join(p for p in (args.out, args.plot, args.report) if p))
    unmet = [q for q in rep.report["requirements"] if not q["met"]]
    if unmet:
        q = unmet[0]
        where = (f"{q['held_out_fraction']:.3f} of the held-out realizations meet it (asked: {q['quantile']:g}); the "
                 f"tuned gains' value at that quantile is {q['held_out_value']:.3g}"
                 + validation_gap(q, t["validation_realizations"]) if q["held_out_fraction"] is not None
                 else f"on validation c = {q['validation_c']:+.3g} (> 0)")
        print(f"jaxslider tune: requirement {q['requirement']} not met: {where}; the best gains found were written",
              flush=True)
        return EXIT_INFEASIBLE
    return 0

