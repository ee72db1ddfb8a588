"""`tune`: the whole `jaxslider tune` job as one Python call, with the command's defaults.

    from tuning import tune
    res = tune("realistic", require=["max_error<=80e-9"])
    print(res.text)                       # the report the command prints
    res.report["held_out"]["after"]       # robustness-study statistics of the tuned gains
    res.plot()                            # tuning history figure
    res.save("gains.json", plot="history.png")

Realizations come from the preset's default uncertainty spec (or `spec`), the one `jaxslider
robustness` uses; the held-out set is the study's own sample for `test_seed`, evaluated by
`robustness.run_study`, so ``jaxslider robustness --seed TEST_SEED --realizations N --gains
gains.json --compare paper,tuned`` prints the same numbers. Requirements are evaluated on the
held-out set with the definitions they were tuned with (`risk.METRICS`, after the settling time).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import time
from typing import NamedTuple

import numpy as np

from . import parallel
from .risk import (CHECK_CONFIDENCE, miss_bound, parse_requirement, parse_risk, realizations_to_check,
                   requirement_quantile, satisfied_fraction)

# Defaults of `jaxslider tune` (what fits in 5 minutes on a 2-core CPU, evaluation included)
DEFAULTS = dict(
    realizations=16, val_realizations=None, test_realizations=64, iterations=40, horizon=0.5,
    final_horizon=None, final_iterations=0, settle=0.05, chatter_weight=0.1, lr=0.1, patience=20,
    risk="mean", require=(), require_quantile=0.99, restarts=2, spread=0.5, devices="auto", seed=0,
    test_seed=None, budget=None, block=100, grad_quantizer="noise", validate_every=2,
    penalty=1.0, require_start=0.5, risk_start=0.5, optimizer="gn", prune_at=10, explore=60,
    islands=3, startup_weight="auto", stress=0.01, repair=6, boundary=10, boundary_refine=4, targets=2, search_seed=None,
)
OPTIMIZERS = ("adam", "lbfgs", "gn")
REPAIR_GAP = 1.05  # a stable pick validating more than this x the best's (unstable) starts a repair pass
EXIT_INFEASIBLE = 3


def default_frozen(config) -> tuple[str, ...]:
    """Gains not tuned by default: Delta_bar (a bound of Assumption 3, it only enters as K2 + Delta_bar,
    so K2 covers it), and gains the configuration does not use (zero gradient). The PID baseline
    keeps its differentiator's omega_f (as PID_TUNED_GAINS were tuned)."""
    if config.law == "pid":
        return ("omega_f",)
    frozen = ["Delta_bar"]
    if config.controller.differentiator != "filtered":
        frozen.append("omega_f")
    c = config.controller
    if not c.shape.adapt_gamma or c.observer != "klms":
        frozen.append("eta_gamma")
    if c.observer != "dob":
        frozen.append("omega_dob")
    if c.observer != "eso":
        frozen.append("omega_eso")
    if c.observer != "klms":  # the KLMS observer's gains and kernel do not act with the DOB or the ESO
        frozen += ["G1", "G2", "p_y", "p_eps", "sigma", "gamma0"]
    if not c.compensation:  # Delta_hat is not used: neither K* nor any observer gain acts
        frozen += [n for n in ("K_star", "G1", "G2", "p_y", "p_eps", "sigma", "gamma0", "eta_gamma", "omega_dob",
                               "omega_eso") if n not in frozen]
    if c.ideal_model == "exact" and c.ideal_init == "reference":
        frozen += ["p1", "p2", "p3"]  # the exact ideal model started on r is y* = r: its poles do not act
    return tuple(frozen)


# the kernel's x-gradient is unbounded at a centre for gamma < 1 (|d kappa/dx| ~ ||x - c||^(gamma - 1));
# for gamma >= 1 it is at most gamma g / sigma: tuning keeps gamma >= 1 (docs/model.md, choice 6)
GAMMA_MIN_TUNING = 1.0


def default_bounds(config) -> dict:
    """Bounds the controller itself imposes: gamma0 within the shape adaptation's clip, and >= 1."""
    if config.law == "pid":
        return {}
    sh = config.controller.shape
    return {"gamma0": (max(float(sh.gamma_min), GAMMA_MIN_TUNING), float(sh.gamma_max))}


def check_kernel_shape(config, gains0, bounds: dict, freeze) -> None:
    """ValueError (one line) unless every gamma the tuned loop can take is >= GAMMA_MIN_TUNING."""
    if config.law == "pid":
        return
    low = GAMMA_MIN_TUNING
    sh = config.controller.shape
    if sh.adapt_gamma and sh.gamma_min < low:
        raise ValueError(f"shape.gamma_min = {sh.gamma_min:g} with shape.adapt_gamma: tuning needs gamma >= {low:g} "
                         f"(the kernel gradient is unbounded at a centre for gamma < 1); set shape.gamma_min >= {low:g}")
    if float(gains0.gamma0) < bounds["gamma0"][0] or float(gains0.gamma0) > bounds["gamma0"][1]:
        raise ValueError(f"gamma0 = {float(gains0.gamma0):g} is outside [{bounds['gamma0'][0]:g}, {bounds['gamma0'][1]:g}] "
                         f"(shape.gamma_min or {low:g}, shape.gamma_max; tuning needs gamma >= {low:g})")
    if "gamma0" not in freeze and bounds["gamma0"][0] < low:
        raise ValueError(f"the lower bound of gamma0 = {bounds['gamma0'][0]:g}: tuning needs gamma >= {low:g} "
                         f"(the kernel gradient is unbounded at a centre for gamma < 1)")


class TuneReport(NamedTuple):
    """What `tune` returns: the gains, the run, the report and how to save them."""

    gains: object  # Gains, best on validation
    config: object  # SimConfig of the evaluation run (controller and reference go into the gains file)
    result: object  # autotune.TuneResult
    report: dict  # JSON-ready: settings, tuning summary, held-out study statistics, requirements
    text: str  # the report as `jaxslider tune` prints it
    provenance: dict  # what the gains file records

    @property
    def feasible(self) -> bool:
        return all(r["met"] for r in self.report["requirements"])

    def plot(self, path=None):
        """The tuning history figure (tuning.plots.plot_history); saved as PNG if path is given."""
        from .plots import plot_history
        r = self.report
        b = r.get("boundary") or {}
        how = (f"boundary search{' from the start' if b.get('from_start') else ''}, t = {b['t']:.3g}" if b.get("kept") else
               "the starting gains (they keep every stress corner)" if b.get("start_usable") else
               "repair pass" if (r.get("repair") or {}).get("kept") else
               "the best validated that keeps every stress corner" if (r.get("stress") or {}).get("skipped") else None)
        return plot_history(self.result.history, path, free=list(self.result.free), explored=self.result.explored,
                            selected=None if how is None else (r["tuning"]["best_validation_risk"], how),
                            title="jaxslider tune " + (f"--stage {r['stage_file']}" if r["stage_file"]
                                                       else f"--preset {r['preset']}"))

    def save(self, out: str, plot: str | None = None, report: str | None = None) -> None:
        """Write the gains file (jaxslider.gains/1) and, if asked, the history PNG and the report JSON:
        all or nothing (jaxslider.atomic.atomic_write_many)."""
        import json
        from jaxslider.atomic import atomic_write_many
        text = gains_text(self.gains, self.config, self.provenance)
        items = [(out, lambda f: f.write(text), False)]
        if plot:
            items.append((plot, lambda f: self.plot(f), True))
        if report:
            body = json.dumps(self.report, indent=1, allow_nan=False, default=float)
            items.append((report, lambda f: f.write(body), False))
        atomic_write_many(items)


def gains_text(gains, config, provenance: dict) -> str:
    """The file the tuned gains are written to: a gains file (jaxslider.gains/1) for the SMC, the
    PID baseline's gains JSON (baseline.read_pid_gains) for law 'pid'."""
    if config.law == "pid":
        import json
        return json.dumps({k: float(v) for k, v in gains._asdict().items()}, indent=1) + "\n"
    from jaxslider.gainsfile import gains_file_text
    return gains_file_text(gains, config.controller, config.reference, provenance)


def setup(preset: str = "realistic", gains: str | None = None, overrides=(), seed: int = 0, duration=None, dt=None,
          stage: str | None = None):
    """(gains0, plant, config) of a preset (or a stage file), a gains file and NAME=VALUE overrides,
    validated as the CLI does."""
    from jaxslider.commands.common import setup_from_args
    return setup_from_args(_namespace(preset, stage, gains, overrides, seed, duration, dt))


def resolve_spec(spec, preset: str, stage: str | None):
    """An UncertaintySpec from a spec, a dict or a file path; None: the preset's (or a stage's) default."""
    from jaxslider import uncertainty
    from jaxslider.commands.common import default_spec_for
    if isinstance(spec, str):
        return uncertainty.load_spec(spec)
    if isinstance(spec, dict):
        return uncertainty.parse_spec(spec)
    return default_spec_for(_namespace(preset, stage)) if spec is None else spec


def _namespace(preset, stage, gains=None, overrides=(), seed=0, duration=None, dt=None):
    return argparse.Namespace(preset=preset, stage=stage, gains=gains, overrides=list(overrides), magnetics=None,
                              duration=duration, dt=dt, y0=None, seed=seed)


def tune(preset: str = "realistic", *, stage: str | None = None, gains: str | None = None, overrides=(), duration: float | None = None,
         dt: float | None = None, spec=None, sampling: str | None = None,
         freeze=None, bounds: dict | None = None, checkpoint_dir: str | None = None, resume: bool = False,
         progress: bool = True, log=print, setup_done=None, **options) -> TuneReport:
    """Tune a preset's (or a gains file's) gains; keyword `options` are `DEFAULTS`' names.

    Args:
      preset: 'paper' | 'realistic' | 'nominal'; stage: a stage file (jaxslider.stage/1) instead of the
        preset (its plant and controller model, Table 1 gains; default spec the realistic one, about
        the stage's values); gains: a gains file to start from; overrides: NAME=VALUE
        strings as `--set`; duration [s]: the evaluation run (validation, held out; default the
        preset's 2 s); dt [s]: the control period; spec: uncertainty spec (UncertaintySpec, dict or file path; default the
        preset's); sampling: 'random' | 'lhs' | 'sobol'.
      options: realizations, val_realizations, test_realizations, iterations, horizon [s],
        final_horizon [s] and final_iterations (a second stage at that horizon), settle [s],
        chatter_weight, lr, patience, risk ('mean' | 'cvar:ALPHA' | 'worst'), require ('NAME<=BOUND',
        ...), require_quantile, restarts, spread, devices ('auto' | N), seed (the training, validation and
        stress realizations, and by default the search's), search_seed (the CMA-ES phase's and the
        restarts' draws; default: seed), test_seed (default: seed),
        budget [s] (wall time of the tuning loop; a repair pass, below, takes what is left of it and at
        least a quarter of it more), block (rollout checkpoint block [periods]; a horizon of at most 50 blocks is not checkpointed),
        grad_quantizer ('noise': the quantiser's additive-noise model in gradient passes; 'round': the
        true quantiser with a straight-through derivative, as before issue 12), validate_every (iterations
        between validations on the full run; patience counts validations), penalty (rho of the
        augmented Lagrangian), require_start (fraction of the iterations run on the risk alone
        before the requirements act, so they start from that optimum), risk_start (fraction of the
        iterations run on the mean before a tail risk, cvar or worst, takes over from its optimum),
        prune_at (after this many iterations the worse half of the restarts stop; 0: never), explore
        (generations of CMA-ES on the training risk before the gradient, its best point the restarts'
        centre; 0: none; tuning/explore.py), islands (CMA-ES searches sharing the first half of those
        generations, the best then running the rest; 1: one search), startup_weight ('auto' | W in [0, 1]: weight of the mean square error
        before settle in the tracking term, objective.py; 'auto' = settle / duration, the start-up's
        share of the evaluation run, so the validation loss tracks its whole-run RMS; 0: not seen),
        stress (tail quantile q of the stress corners, every field of the spec at its q or 1 - q quantile,
        `uncertainty.stress_design`: the selection takes a validated iterate that fails none of them, the
        best it finds, `autotune(stress=)`, and the report gives the starting and tuned gains on them; 0: none),
        repair (iterations of a second pass when no validated iterate keeps every corner, or the first
        that does validates more than REPAIR_GAP x worse than the best: from the best, with the corners
        it fails as constraint realizations, `autotune(scenarios=)`; its gains are taken if they fail
        fewer corners, or none and validate better; 0: no second pass), boundary (N points on the line
        from the selection toward the best validated iterate when that one fails a corner, the best
        that keeps every corner and validates lower selected, `boundary_search`; when nothing validated,
        repair included, keeps every corner, the line from the starting gains instead, `start_anchor`;
        0: none), boundary_refine (halvings of the grid step past the boundary search's pick, or past
        S where no grid point keeps the corners, toward the next point where that one validates
        lower; 0: the grid alone), targets (2: where the best validated iterate and the second best
        both fail a corner, the repair and the boundary search run toward each and the better result
        is selected, fewer corners failed first; 1: toward the best alone).
      setup_done: (gains0, plant, config) already made (the command line validates them first).
      freeze: gains kept fixed (default `default_frozen`); bounds: {name: (low, high)} (merged over
        `default_bounds`).
      log: called with each line of progress text (None: silent).
    Returns a `TuneReport`. Raises ValueError naming the first bad setting.
    """
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"tune: unknown option '{unknown[0]}' (known: {', '.join(DEFAULTS)})")
    o = {**DEFAULTS, **options}
    risk = parse_risk(o["risk"])
    reqs = tuple(parse_requirement(r) for r in o["require"])
    check_options(o)
    parallel.request_cpu_devices(o["devices"])
    say = log or (lambda *_: None)

    import jax
    from .autotune import autotune
    from .objective import Objective
    from .realizations import TRAIN, VALIDATION, realization_set, stress_set

    gains0, plant, cfg = (setup_done if setup_done is not None
                          else setup(preset, gains, overrides, o["seed"], duration=duration, dt=dt, stage=stage))
    from jaxslider.commands.common import default_spec_for, setup_label
    where = setup_label(_namespace(preset, stage))
    spec = resolve_spec(spec, preset, stage)
    check_freeze(freeze, type(gains0)._fields)
    freeze = default_frozen(cfg) if freeze is None else tuple(freeze)
    bnds = {**default_bounds(cfg), **(bounds or {})}
    check_kernel_shape(cfg, gains0, bnds, freeze)
    obj = Objective(settle=o["settle"], w_chatter=o["chatter_weight"])
    i0 = obj.window_start(cfg)
    obj = dataclasses.replace(obj, startup_weight=startup_weight(o["startup_weight"], i0, cfg.n_periods))
    n_train, n_test = o["realizations"], o["test_realizations"]
    n_val = n_train if o["val_realizations"] is None else o["val_realizations"]
    test_seed = o["seed"] if o["test_seed"] is None else o["test_seed"]
    train = realization_set(spec, plant, o["seed"], n_train, TRAIN, sampling)
    val = realization_set(spec, plant, o["seed"], n_val, VALIDATION, sampling)
    stages = [(dataclasses.replace(cfg, duration=o["horizon"]), o["iterations"])]
    if o["final_iterations"]:
        stages.append((dataclasses.replace(cfg, duration=o["final_horizon"] or cfg.duration), o["final_iterations"]))
    for c, _ in stages:
        obj.window_start(c)
    corners = stress_set(spec, plant, o["seed"], o["stress"]) if o["stress"] else None
    n_dev = parallel.n_devices(o["devices"])
    if o["devices"] == "auto" and n_dev < parallel.cpu_cores() and jax.devices()[0].platform == "cpu":
        say(f"note: {n_dev} CPU device(s) for {parallel.cpu_cores()} cores: JAX had started before tune() could ask "
            f"for one per core; call tuning.parallel.request_cpu_devices('auto') before any JAX work")
    if risk.kind == "cvar" and (1 - risk.alpha) * n_train < 1.5:
        say(f"note: risk {risk} over {n_train} training realizations averages {risk.tail(n_train):.2g} of them "
            f"(as 'worst'); use at least {math.ceil(1.5 / (1 - risk.alpha))} realizations for a tail mean")
    if reqs and n_val < realizations_to_check(o["require_quantile"]):
        say(f"note: the requirements act through {n_val} validation realizations: all {n_val} meeting one leaves up to "
            f"{miss_bound(n_val):.0%} of plants missing it ({100 * CHECK_CONFIDENCE:g} % confidence), not "
            f"{1 - o['require_quantile']:.2g}; the held-out set is the check" + (
                f" (--val-realizations {realizations_to_check(o['require_quantile'])} would show "
                f"{o['require_quantile']:g} of plants)" if o["require_quantile"] < 1 else ""))
    free = [n for n in type(gains0)._fields if n not in freeze]
    say(f"{where}: tuning {len(free)} gains (frozen: {', '.join(freeze) or 'none'}) on {n_train} training "
        f"realizations of the {'given' if spec is not default_spec_for(_namespace(preset, stage)) else 'default'} uncertainty "
        f"spec (seed {o['seed']}" + (f", search seed {o['search_seed']}" if o["search_seed"] is not None else "")
        + f"), risk {risk}" + (f", requirements {', '.join(map(str, reqs))} at quantile "
                                                     f"{o['require_quantile']:g}" if reqs else "")
        + f"; {' then '.join(f'{k} iterations at {c.duration:g} s' for c, k in stages)}; selection on {n_val} "
        f"validation realizations over {cfg.duration:g} s; " + (f"Adam lr {o['lr']:g} (cosine decay)" if o["optimizer"] == "adam"
        else "Gauss-Newton" if o["optimizer"] == "gn" else f"L-BFGS, first step {o['lr']:g}") + f", {o['restarts']} "
        f"restart(s)" + (f" (halved after {o['prune_at']} iterations)" if o["prune_at"] and o["restarts"] > 1 else "")
        + (f" around the best of {o['explore']} CMA-ES generations"
           + (f" ({o['islands']} islands)" if o["islands"] > 1 else "") if o["explore"] else "")
        + f", {n_dev} device(s)")
    t0 = time.perf_counter()
    from jaxslider.baseline import PID_SPECS
    from jaxslider.gains import GAIN_SPECS
    common = dict(specs=PID_SPECS if cfg.law == "pid" else GAIN_SPECS, objective=obj, train=train, val=val,
                  seed=o["seed"], val_config=cfg, learning_rate=o["lr"], optimizer=_optimizer(o),
                  clip_norm=0.0 if o["optimizer"] == "lbfgs" else 1.0, freeze=freeze, bounds=bnds, patience=o["patience"],
                  rollout_checkpoint=o["block"], progress=progress, risk=risk, requirements=reqs,
                  quantile=o["require_quantile"], devices=n_dev, smooth_quantizer=o["grad_quantizer"] == "noise",
                  validate_every=o["validate_every"], rho=o["penalty"], stress=corners, log=say)
    res = autotune(gains0, plant, stages[0][0], stages=stages, checkpoint_dir=checkpoint_dir, resume=resume,
                   restarts=o["restarts"], spread=o["spread"], time_budget=o["budget"],
                   requirements_from=int(o["require_start"] * o["iterations"]) if reqs else 0,
                   risk_from=int(o["risk_start"] * o["iterations"]), prune_at=o["prune_at"], explore=o["explore"],
                   explore_islands=o["islands"], search_seed=o["search_seed"],
                   **common)
    h = res.history
    say(f"stopped after {len(h.iteration)} iterations ({res.stopped}) in {time.perf_counter() - t0:.0f} s; "
        + ("selected (the best validated that keeps every stress corner): " if res.stress_skipped else "best ")
        + f"validation risk {res.best_val_loss:.4g} at iteration {res.best_iteration} (restart {res.best_restart})"
        + (f"; the best validated, {res.val_loss_unchecked:.4g}, fails {len(res.unchecked_failed)} corner(s)"
           if res.stress_skipped else ""))

    def recover(res, say):
        """The repair pass and the boundary search toward res.unchecked_gains (the target T, a validated
        iterate failing corners): (the selection, the repair's report or None, the search's or None)."""
        repair = boundary = None
        target, target_failed = res.unchecked_gains, res.unchecked_failed  # the first pass's best, before the corners
        # no validated iterate keeps every corner, or the first that does validates more than REPAIR_GAP x worse than
        # the best: from the best, the corners it fails as constraints
        far = bool(res.stress_skipped) and res.best_val_loss > REPAIR_GAP * res.val_loss_unchecked
        if (res.stress_failed or far) and o["repair"]:
            from .realizations import Realizations
            failing = Realizations(*jax.tree.map(lambda a: np.asarray(a)[list(res.unchecked_failed)], corners))
            # under a budget the repair takes what is left of it, and at least a quarter of it
            left = None if o["budget"] is None else max(o["budget"] - (time.perf_counter() - t0), 0.25 * o["budget"])
            why = (f"the selection fails {len(res.stress_failed)} stress corner(s) and no validated iterate keeps them all"
                   if res.stress_failed else f"the first validated iterate that keeps every stress corner validates at "
                   f"{res.best_val_loss:.4g} against the best's {res.val_loss_unchecked:.4g}, which fails "
                   f"{len(res.unchecked_failed)}")
            say(f"repair: {why}; {o['repair']} iterations from the best with those corners as constraints")
            t_repair = time.perf_counter()
            fixed = autotune(res.unchecked_gains, plant, stages[-1][0], stages=((stages[-1][0], o["repair"]),),
                             time_budget=left, scenarios=failing, **common)
            kept = (len(fixed.stress_failed) < len(res.stress_failed)
                    or (not fixed.stress_failed and not res.stress_failed and fixed.best_val_loss < res.best_val_loss))
            repair = dict(iterations=int(len(fixed.history.iteration)), stopped=fixed.stopped,
                          seconds=time.perf_counter() - t_repair, scenarios=list(res.unchecked_failed),
                          failed_after=list(fixed.stress_failed), best_iteration=fixed.best_iteration, kept=kept,
                          validation_risk=fixed.best_val_loss, validation_risk_before=res.best_val_loss,
                          scenario_c=max(fixed.val_constraints[len(reqs):]))
            say(f"repair: {repair['iterations']} iterations ({fixed.stopped}) in {repair['seconds']:.0f} s; its selection "
                f"fails {len(fixed.stress_failed)} corner(s), validation risk {fixed.best_val_loss:.4g} against {res.best_val_loss:.4g}: "
                + ("kept" if kept else "not kept (no fewer, no better)"))
            if kept:  # the selection is the repair's; the history stays the first pass's (the report's "repair")
                m = len(reqs)
                res = res._replace(gains=fixed.gains, best_val_loss=fixed.best_val_loss, stress_skipped=fixed.stress_skipped,
                                   val_loss_unchecked=fixed.val_loss_unchecked, stress_failed=fixed.stress_failed,
                                   val_constraints=fixed.val_constraints[:m], multipliers=fixed.multipliers[:m],
                                   feasible=all(c <= 0 for c in fixed.val_constraints[:m]))
        boundary, t_boundary = None, time.perf_counter()
        # nothing validated keeps every corner (the repair has no gradient on a corner that diverges): the line from
        # the starting gains toward the best instead
        anchor, usable = (start_anchor(res, gains0, cfg, val, corners, n_dev, obj, risk, reqs, o["require_quantile"])
                          if o["boundary"] and corners is not None and res.stress_failed else (None, False))
        if o["boundary"] and corners is not None and target_failed and (anchor is not None or not res.stress_failed):
            base = res if anchor is None else anchor
            boundary = boundary_search(base, target, len(target_failed), o["boundary"], cfg, val, corners, n_dev, obj, risk,
                                       reqs, o["require_quantile"], capped=anchor is None or usable, refine=o["boundary_refine"])
            boundary.update(seconds=time.perf_counter() - t_boundary, from_start=anchor is not None,
                            start_failed=None if anchor is None else len(anchor.stress_failed),
                            start_usable=usable, selection_risk=float(res.best_val_loss))
            say(boundary_line(boundary))
            if boundary["kept"]:
                c = tuple(boundary["validation_c"])
                res = base._replace(gains=boundary.pop("gains"), best_val_loss=boundary["validation_risk"], val_constraints=c,
                                    feasible=all(cj <= 0 for cj in c), stress_failed=())
            elif usable:  # the starting gains keep every corner, nothing better does
                res = anchor
            boundary.pop("gains", None)
        return res, repair, boundary

    # the repair and the search from the best validated iterate, and from the second best where it fails a
    # corner too (`targets`): a near tie between the two decides their order, and both ways are taken
    first = res
    tries = [res] + ([res._replace(unchecked_gains=res.runner_up, unchecked_failed=res.runner_up_failed,
                                   val_loss_unchecked=res.runner_up_val)]
                     if o["targets"] > 1 and res.runner_up is not None else [])
    outcomes = [recover(r, say if i == 0 else (lambda line: say("target 2: " + line))) for i, r in enumerate(tries)]
    rank = lambda out: (len(out[0].stress_failed), not out[0].feasible, out[0].best_val_loss)
    pick = min(range(len(outcomes)), key=lambda i: rank(outcomes[i]))
    res, repair, boundary = outcomes[pick]
    if pick and not (repair and repair["kept"]):  # "the best validated" stays the first pass's best
        res = res._replace(unchecked_gains=first.unchecked_gains, unchecked_failed=first.unchecked_failed,
                           val_loss_unchecked=first.val_loss_unchecked)
    targets = None if len(tries) == 1 else [
        dict(validation_risk=float(r.val_loss_unchecked), failed=len(r.unchecked_failed), selected=i == pick,
             result_risk=float(out[0].best_val_loss), result_failed=len(out[0].stress_failed))
        for i, (r, out) in enumerate(zip(tries, outcomes))]
    if targets:
        say(targets_line(targets))
    t_tune = time.perf_counter() - t0

    t1 = time.perf_counter()
    held = _held_out(gains0, res.gains, plant, cfg, spec, sampling, test_seed, n_test, n_dev, obj, reqs,
                     o["require_quantile"]) if n_test else None
    start_val = None  # without a held-out set, the starting gains' validation risk is the comparison left
    if not n_test:
        from .risk import risk_value
        v0, = _terms_on([gains0], cfg, val, n_dev, obj)
        start_val = float(risk_value(np.asarray(v0.loss), risk))
    stress = (_stress(gains0, res.gains, plant, cfg, spec, o["seed"], o["stress"], n_dev, obj)
              if o["stress"] else None)
    if stress:  # the validation risks only where the rule chose (both are then finite)
        stress.update(skipped=res.stress_skipped, **(dict(validation_risk=res.best_val_loss,
                      validation_risk_unchecked=res.val_loss_unchecked) if res.stress_skipped else {}))
    t_eval = time.perf_counter() - t1
    requirements = []
    for j, r in enumerate(reqs):
        after = held["requirements"][str(r)]["after"] if held else None
        met = after["fraction"] >= o["require_quantile"] if held else res.val_constraints[j] <= 0
        requirements.append(dict(requirement=str(r), quantile=o["require_quantile"], met=bool(met),
                                 validation_c=res.val_constraints[j],
                                 held_out_fraction=after["fraction"] if held else None,
                                 before_fraction=held["requirements"][str(r)]["before"]["fraction"] if held else None,
                                 held_out_value=after["quantile_value"] if held else None))
    report = dict(format="jaxslider.tune-report/1", preset=None if stage else preset, stage_file=stage, seed=o["seed"], test_seed=test_seed,
                  duration_s=cfg.duration, dt_s=cfg.controller.dt,
                  options={k: (list(v) if isinstance(v, tuple) else v) for k, v in o.items()}, risk=str(risk),
                  devices=n_dev, frozen=list(freeze),
                  tuning=dict(iterations=int(len(h.iteration)), stopped=res.stopped, seconds=t_tune,
                              best_iteration=res.best_iteration, best_restart=res.best_restart,
                              best_validation_risk=res.best_val_loss, feasible_on_validation=res.feasible,
                              start_validation_risk=start_val,
                              validation_realizations=n_val,
                              explore=None if res.explored is None else {k: v for k, v in res.explored.items()
                                                                         if k != "trace"},
                              validation_diverged=int(h.val_diverged[res.best_iteration]) if res.best_iteration >= 0
                              else n_val),
                  held_out=held, stress=stress, repair=repair, boundary=boundary, targets=targets,
                  requirements=requirements, evaluation_seconds=t_eval,
                  gains={"before": _floats(gains0), "after": _floats(res.gains)})
    note = (f"jaxslider tune ({where}): risk {risk}, {len(h.iteration)} iterations ({res.stopped}), best on validation at "
            f"{res.best_iteration}; {n_train} training / {n_val} validation realizations, horizon {o['horizon']:g} s; "
            f"frozen: {', '.join(freeze) or 'none'}")
    if repair and repair["kept"]:
        note += f"; repair pass kept (its iteration {repair['best_iteration']})"
    if boundary and boundary["kept"]:
        note += (f"; boundary search: t = {boundary['t']:.3g} of the way " + ("from the starting gains " if boundary["from_start"]
                 else "") + "to the best validated iterate")
    elif boundary and boundary["start_usable"]:
        note += "; the starting gains kept (nothing else validated keeps every stress corner)"
    if held:
        a = held["after"]["tracking_rms"]
        note += (f"; held-out tracking RMS mean {a['mean']:.3e} m, p95 {a['p95']:.3e} m over {n_test} realizations "
                 f"(robustness --seed {test_seed})")
    provenance = {"preset": None if stage else preset, "seed": int(o["seed"]), "note": note,
                  "tuning_losses": [float(x) for x in h.train_loss if math.isfinite(x)]}
    out = TuneReport(res.gains, cfg, res, report, "", provenance)
    return out._replace(text=format_report(out))


def boundary_search(res, target, n_failed: int, n: int, cfg, val, corners, n_dev, obj, risk, reqs, q,
                    capped: bool = True, refine: int = 0) -> dict:
    """The selection's gains S keep every stress corner (or S are the starting gains: `start_anchor`); the
    best validated iterate T (`target`) fails some. On the chord g(t) = S^(1-t) T^t (per gain: geometric where both are > 0, else linear), t = 1/n
    ... 1, the point of least validation risk that keeps every corner (within u_max, not diverged),
    every requirement S meets on validation and misses none of the others by more than S does, if it
    validates below S (not capped: whatever its risk; for starting gains that fail corners too)
    (docs/tuning.md, "The boundary search"). Every point runs on the validation
    plants; the corners run on the candidates in order of their risk until one keeps them all, which
    selects the same point as running every point on them. Then, where the next grid point toward T
    validates lower, `refine` halvings of the step between them (the edge: a midpoint replaces the pick
    if it meets the same conditions and validates lower, else it bounds the step); with no point kept
    and S keeping every corner (capped), the same between S and t = 1/n. Returns the report's
    dict (t None where no point is kept; "gains" while kept; a point's corners_failed None where its
    corners did not run; "edge": the halvings' points)."""
    import jax.numpy as jnp
    S = res.gains
    mix = lambda a, b, t: (a if a == b else math.exp((1 - t) * math.log(a) + t * math.log(b)) if a > 0 and b > 0
                           else (1 - t) * a + t * b)
    chord = lambda t: type(S)(**{k: jnp.asarray(mix(float(getattr(S, k)), float(getattr(target, k)), t), jnp.float64)
                                 for k in S._fields})

    def candidate(v, f, cs, than):
        """Below `than` (None: any risk), no validation plant diverged, no requirement S meets broken
        and none it misses missed by more."""
        return ((than is None or f < than) and not np.any(v.diverged)
                and all(cj <= max(c0, 0) for cj, c0 in zip(cs, res.val_constraints)))
    ts = np.arange(1, n + 1) / n
    pts = [chord(t) for t in ts]
    points, candidates = [], []
    for t, g, v in zip(ts, pts, _terms_on(pts, cfg, val, n_dev, obj)):
        f, cs = _risk_and_c(v, risk, reqs, q)
        points.append(dict(t=float(t), validation_risk=f, corners_failed=None))
        if candidate(v, f, cs, res.best_val_loss if capped else None):
            candidates.append((f, len(points) - 1, cs, g))
    best = dict(t=None, validation_risk=float(res.best_val_loss), validation_c=list(res.val_constraints[:len(reqs)]))
    for f, i, cs, g in sorted(candidates, key=lambda c: c[:2]):
        points[i]["corners_failed"] = len(_failed_corners(g, cfg, corners, n_dev, obj))
        if points[i]["corners_failed"] == 0:
            best = dict(t=points[i]["t"], validation_risk=f, validation_c=cs, gains=g)
            break
    edge = []  # past the pick, or past S itself where it keeps every corner (capped) and no grid point is taken
    i = round(best["t"] * n) if best["t"] is not None else 0 if capped else None  # the next grid point's index
    if refine and i is not None and i < n and points[i]["validation_risk"] < best["validation_risk"]:
        lo, hi = best["t"] or 0.0, points[i]["t"]
        for _ in range(refine):
            t = (lo + hi) / 2
            g = chord(t)
            v, = _terms_on([g], cfg, val, n_dev, obj)
            f, cs = _risk_and_c(v, risk, reqs, q)
            edge.append(dict(t=float(t), validation_risk=f, corners_failed=None))
            if candidate(v, f, cs, best["validation_risk"]):
                edge[-1]["corners_failed"] = len(_failed_corners(g, cfg, corners, n_dev, obj))
            if edge[-1]["corners_failed"] == 0:
                lo, best = t, dict(t=float(t), validation_risk=f, validation_c=cs, gains=g)
            else:
                hi = t
    return dict(points=points, edge=edge, target_failed=n_failed, validation_risk_before=float(res.best_val_loss),
                kept=best["t"] is not None, **best)


def _risk_and_c(v, risk, reqs, q) -> tuple[float, list[float]]:
    """The validation risk of per-realization terms v and each requirement's c = ln(Q_q / bound) (risk.py)."""
    import jax.numpy as jnp
    from .risk import risk_value
    return (float(risk_value(jnp.asarray(v.loss), risk)),
            [math.log(max(requirement_quantile(getattr(v, r.field), q), 1e-300) / r.bound) for r in reqs])


def _failed_corners(g, cfg, corners, n_dev, obj) -> tuple[int, ...]:
    """The stress corners gains g saturate (|u| > u_max) or diverge on (indices into `corners`)."""
    c, = _terms_on([g], cfg, corners, n_dev, obj)
    bad = np.asarray(c.diverged) | ~(np.asarray(c.max_abs_u) <= np.asarray(corners.plants.u_max))
    return tuple(int(i) for i in np.flatnonzero(bad))


def start_anchor(res, gains0, cfg, val, corners, n_dev, obj, risk, reqs, q):
    """(`res` with the starting gains selected: their validation risk and requirements' c, `stress_failed`
    the corners they fail; whether they could be selected: every corner kept, no validation plant
    diverged). For a run where no validated iterate keeps every stress corner and the repair could not
    either (a corner that diverges gives it no gradient: autotune's `scenarios`): the line from the
    starting gains toward the best validated iterate (`boundary_search`; docs/tuning.md, "The boundary
    search from the starting gains")."""
    v, = _terms_on([gains0], cfg, val, n_dev, obj)
    f, cs = _risk_and_c(v, risk, reqs, q)
    failed = _failed_corners(gains0, cfg, corners, n_dev, obj)
    return (res._replace(gains=gains0, best_val_loss=f, val_constraints=tuple(cs), stress_failed=failed,
                         feasible=all(c <= 0 for c in cs)), not failed and not np.any(v.diverged))


def targets_line(targets: list) -> str:
    """The report's line for the two targets of the repair and the boundary search (`tune`'s `targets`)."""
    a, b = targets
    won, lost = (b, a) if b["selected"] else (a, b)
    end = lambda t: f"{t['result_risk']:.4g}" + (f" (failing {t['result_failed']} corner(s))" if t["result_failed"] else "")
    return (f"targets: the repair and the boundary search ran toward the best validated iterate ({a['validation_risk']:.4g}, "
            f"failing {a['failed']} corner(s)) and toward the second best ({b['validation_risk']:.4g}, failing "
            f"{b['failed']}): the {'second' if b['selected'] else 'first'}'s result selected, validation risk "
            f"{end(won)} against {end(lost)}")


def boundary_line(b: dict) -> str:
    """The report's line for a boundary search (`boundary_search`)."""
    ran = sum(p["corners_failed"] is not None for p in b["points"])
    start, usable = b.get("from_start"), b.get("start_usable")
    where = ("the starting gains (" + ("which keep every corner" if usable else f"which fail {b['start_failed']} corner(s)"
                                       if b["start_failed"] else "which diverge on a validation plant")
             + "; no validated iterate, repair included, kept every corner)" if start else "the selection")
    before = (f"{b['validation_risk_before']:.4g} for the starting gains and {b['selection_risk']:.4g} for the "
              "selection it replaces, which fails corners"
              if start else f"{b['validation_risk_before']:.4g}")
    return (f"boundary search: {len(b['points'])} points on the line from {where} toward the best validated "
            f"iterate (which fails {b['target_failed']} corner(s)), the corners run on {ran} of them"
            + (f", then {len(b['edge'])} halvings of the step past "
               + ("the pick" if any(p["corners_failed"] == 0 for p in b["points"]) else "the line's start")
               if b.get("edge") else "") + ": "
            + (f"t = {b['t']:.3g} keeps every corner and validates at {b['validation_risk']:.4g} against "
               f"{before}: selected" if b["kept"] else
               "none keeps every corner" + (" and validates better" if usable or not start else "") + ": "
               + ("the starting gains are selected" if usable else "the selection stands"))
            + (f" ({b['seconds']:.0f} s)" if "seconds" in b else ""))


def _optimizer(o: dict):
    """The optimizer of --optimizer (None: autotune's default, Adam with a cosine decay over the
    iterations); L-BFGS takes --lr as its first step [z units] and the gradient unclipped; gn: Gauss-Newton
    on the residuals (gauss_newton.py; --lr unused)."""
    if o["optimizer"] == "adam":
        return None
    if o["optimizer"] == "gn":
        from .gauss_newton import GaussNewton
        return GaussNewton()
    from .lbfgs import lbfgs
    return lbfgs(first_step=float(o["lr"]))


def held_out_terms(gains_list, plant, cfg, spec, sampling, test_seed, n, n_dev, obj) -> list:
    """Per-realization `objective.Terms` (numpy, (n,) leaves) of each gains on the study's sample, with
    the tuning's definitions (window after obj.settle, true quantiser), sharded over n_dev devices
    by the tuner's own validation program (`autotune._terms_map`: compiled once per setting)."""
    from .realizations import study_set
    return _terms_on(gains_list, cfg, study_set(spec, plant, test_seed, n, sampling), n_dev, obj)


def _terms_on(gains_list, cfg, real, n_dev, obj) -> list:
    """Per-realization `objective.Terms` (numpy, (n,) leaves) of each gains on the realizations `real`."""
    import jax
    from .autotune import _terms_map
    from .realizations import max_delay
    n = int(np.shape(real.keys)[0])
    c2 = dataclasses.replace(cfg, max_delay=max(cfg.max_delay, max_delay(real)))
    mesh = parallel.make_mesh(n_dev)
    fmap = _terms_map(c2, obj, mesh, parallel.DEFAULT_CHUNK)
    idx = parallel.pad_index(n, parallel.padded(n, mesh))
    plants, keys = jax.tree.map(lambda a: np.asarray(a)[idx], real.plants), np.asarray(real.keys)[idx]
    out = []
    for g in gains_list:
        t = fmap(jax.tree.map(lambda a: np.full(idx.shape, float(a)), g), plants, keys)
        out.append(jax.tree.map(lambda a: np.asarray(a)[:n], t))
    return out


def settled_rms_stats(terms) -> dict:
    """The study's statistics (mean, p50, p95, p99, max; robustness.stats, finite values) of the
    tracking RMS after the settling window [m]."""
    from jaxslider import robustness
    return robustness.stats(terms.rms_error)


def _held_out(gains0, gains, plant, cfg, spec, sampling, test_seed, n, n_dev, obj, reqs, q) -> dict:
    """Study statistics of Table 1 (before) and tuned (after) gains on the study's sample, the tracking
    RMS after the settling window (the tuning loss's window) and the requirement fractions with the
    tuning definitions."""
    from jaxslider import robustness
    confs = [robustness.Configuration("before", "starting gains", gains0, cfg),
             robustness.Configuration("after", "tuned gains", gains, cfg)]
    study, _ = robustness.run_study(confs, plant, spec, n, test_seed, n_devices=n_dev, method=sampling)
    out = {}
    for name in ("before", "after"):
        c = study["configurations"][name]
        out[name] = {k: c[k] for k in ("tracking_rms", "max_abs_error", "max_abs_voltage", "saturated_fraction",
                                       "diverged_fraction", "n_diverged")}
    out["count"], out["seed"] = n, test_seed
    out["requirements"] = {}
    terms = dict(zip(("before", "after"), held_out_terms([gains0, gains], plant, cfg, spec, sampling, test_seed, n,
                                                         n_dev, obj)))
    for name, t in terms.items():
        out[name]["tracking_rms_settled"] = settled_rms_stats(t)
        out[name]["chatter"] = robustness.stats(t.chatter)  # [V], the loss's second term
        out[name]["loss_mean"] = float(np.mean(t.loss))
    out["settle_s"], out["chatter_weight"] = obj.settle, obj.w_chatter
    if reqs:
        for r in reqs:
            out["requirements"][str(r)] = {}
            for name, t in terms.items():
                g = np.where(t.diverged, np.inf, getattr(t, r.field))
                out["requirements"][str(r)][name] = dict(fraction=satisfied_fraction(g, r),
                                                         quantile_value=requirement_quantile(g, q))
    return out


def format_report(rep: TuneReport) -> str:
    r = rep.report
    lines = []
    held = r["held_out"]
    if held:
        lines.append(f"\nheld out: {held['count']} realizations of the uncertainty spec, {rep.config.duration:g} s "
                     f"(= jaxslider robustness --seed {held['seed']} --realizations {held['count']})")
        lines.append(f"{'gains':<8}{'RMS mean':>11}{'p95':>11}{'p99':>11}{'max':>11}{'max|y-r| p99':>14}"
                     f"{'max|u|':>9}{'saturated':>11}{'diverged':>10}")
        lines.append(f"{'':<8}{'[m]':>11}{'[m]':>11}{'[m]':>11}{'[m]':>11}{'[m]':>14}{'[V]':>9}")
        for name in ("before", "after"):
            h = held[name]
            t = h["tracking_rms"]
            fmt = lambda v, w=11: f"{v:{w}.3e}" if v is not None else f"{'-':>{w}}"
            lines.append(f"{name:<8}{fmt(t['mean'])}{fmt(t['p95'])}{fmt(t['p99'])}{fmt(t['max'])}"
                         f"{fmt(h['max_abs_error']['p99'], 14)}"
                         f"{(h['max_abs_voltage']['max'] or math.nan):9.3g}{h['saturated_fraction']:11.3f}"
                         f"{h['n_diverged']:>6d}/{held['count']}")
        for name in ("before", "after"):
            t = held[name].get("tracking_rms_settled")
            if t:
                lines.append(f"{name:<8}RMS after the {held['settle_s']:g} s settling window (the loss's): mean / p95 / "
                             f"p99 / max " + " / ".join("-" if t[k] is None else f"{t[k]:.3e}"
                                                       for k in ("mean", "p95", "p99", "max")) + " m")
        for name in ("before", "after"):
            c, loss = held[name].get("chatter"), held[name].get("loss_mean")
            if c and c["mean"] is not None and loss is not None:
                part = held["chatter_weight"] * c["mean"]
                lines.append(f"{name:<8}chatter (RMS of u_k - u_k-1 after {held['settle_s']:g} s): mean / p99 "
                             f"{c['mean']:.3e} / {c['p99']:.3e} V; mean loss {loss:.4g}, of which chatter "
                             f"{part:.4g} ({part / loss:.0%}, weight {held['chatter_weight']:g} per V)")
    lines += held_out_warnings(r) + stress_lines(r)
    for q in r["requirements"]:
        met = "met" if q["met"] else "NOT met"
        where = (f"held out: {q['held_out_fraction']:.3f} of realizations meet it, their {100 * q['quantile']:g}th "
                 f"percentile {q['held_out_value']:.3g}" if q["held_out_fraction"] is not None else "no held-out set")
        lines.append(f"requirement {q['requirement']} on {q['quantile']:.3g} of plants: {met} ({where}; "
                     f"validation c = {q['validation_c']:+.3g})" + validation_gap(q, r["tuning"]["validation_realizations"]))
    lines.append(f"(tuning {r['tuning']['seconds']:.0f} s, evaluation {r['evaluation_seconds']:.0f} s; RMS of y - r "
                 f"after one period as in jaxslider robustness; requirements after {r['options']['settle']:g} s)")
    return "\n".join(lines)


def validation_gap(q: dict, n_val: int) -> str:
    """'' unless requirement q (a report entry) holds on the validation realizations and not held out: then
    why (n_val too few to show its quantile, `realizations_to_check`) and what it gives there."""
    if q["met"] or q["held_out_fraction"] is None or not q["validation_c"] <= 0:
        return ""
    r = parse_requirement(q["requirement"])
    return (f"; it holds on the {n_val} validation realizations (their {100 * q['quantile']:g}th percentile "
            f"{r.bound * math.exp(q['validation_c']):.3g} {r.unit}), too few to show {q['quantile']:g} of plants "
            f"({realizations_to_check(q['quantile'])} would): ask a tighter bound or more --val-realizations")


COMMON_MIN = 8


def _stress(gains0, gains, plant, cfg, spec, seed, q, n_dev, obj) -> dict | None:
    """The starting (before) and tuned (after) gains on the spec's stress corners (`realizations.stress_set`;
    the tuner's selection already prefers gains that fail none, `autotune(stress=)`):
    per gains the corners where |u| exceeds the driver's u_max or the run diverges, their common
    levels (the fields at the same end of their range in all of them, when at least COMMON_MIN fail:
    of k corners a field shares its level by chance with probability 2^(1 - k)) and the worst tracking RMS
    after the settling window [m]. None for a spec without fields."""
    from jaxslider import uncertainty
    from .realizations import stress_set
    corners = stress_set(spec, plant, seed, q)
    if corners is None:
        return None
    levels = uncertainty.stress_design(len(spec.params))
    names = [name for name, _ in spec.params]
    u_max = np.asarray(corners.plants.u_max)
    out = dict(quantile=q, count=int(levels.shape[0]))
    for label, t in zip(("before", "after"), _terms_on([gains0, gains], cfg, corners, n_dev, obj)):
        bad = np.asarray(t.diverged) | ~(np.asarray(t.max_abs_u) <= u_max)
        idx = np.flatnonzero(bad)
        common = [dict(field=names[j], level="high" if levels[idx[0], j] > 0 else "low",
                       value=float(np.asarray(getattr(corners.plants, names[j]))[idx[0]]),
                       nominal=float(getattr(plant, names[j])) if d.relative else None)
                  for j, (_, d) in enumerate(spec.params) if idx.size >= COMMON_MIN and np.all(levels[idx, j] == levels[idx[0], j])]
        rms = np.where(bad, np.nan, np.asarray(t.rms_error))
        out[label] = dict(failed=idx.tolist(), common=common,
                          worst_rms=float(np.nanmax(rms)) if not bad.all() else None,
                          max_abs_voltage=float(np.nanmax(np.where(np.isfinite(t.max_abs_u), t.max_abs_u, np.nan)))
                          if np.isfinite(t.max_abs_u).any() else None)
    return out


def stress_lines(report: dict) -> list[str]:
    """The stress corners' lines of the report (a report dict of `tune`; [] without corners)."""
    s = report.get("stress")
    if not s:
        return []
    q, n = s["quantile"], s["count"]
    end = lambda c: f"{100 * (q if c['level'] == 'low' else 1 - q):g} %"
    val = lambda c: f"{c['value'] / c['nominal']:.3g} x nominal" if c["nominal"] else f"{c['value']:.4g}"
    fails = lambda g: (f"saturate or diverge on {len(g['failed'])} of the {n} stress corners" + (", all with " + " and ".join(
        f"{c['field']} at {end(c)} ({val(c)})" for c in g["common"]) if g["common"] else ""))
    head = (f"stress corners: {n} plants, each field of the spec at its {100 * q:g} % or {100 * (1 - q):g} % quantile, "
            f"every pair of fields in all four combinations (uncertainty.stress_design)")
    a, b = s["after"], s["before"]
    before = "the starting gains " + (fails(b) if b["failed"] else "keep all within u_max")
    skipped = (f" (the selection went {s['skipped']} iterate(s) down its validation order, the better ones it "
               f"checked failing some: validation risk {s['validation_risk']:.4g} against the best's "
               f"{s['validation_risk_unchecked']:.4g})" if s.get("skipped") else "")
    rp = report.get("repair")
    repair = [f"repair pass: the best validated iterate failed {len(rp['scenarios'])} corner(s) (and no other kept them "
              f"all, or none within {REPAIR_GAP:g} x its validation risk); {rp['iterations']} iterations from it with "
              f"those corners as constraints gave gains that fail "
              f"{len(rp['failed_after'])} (validation risk {rp['validation_risk']:.4g} against {rp['validation_risk_before']:.4g}): "
              + ("selected" if rp["kept"] else "not selected")] if rp else []
    if report.get("boundary"):
        repair.append(boundary_line(report["boundary"]))
    if report.get("targets"):
        repair.append(targets_line(report["targets"]))
    if not a["failed"]:
        return [f"{head}: the tuned gains keep all within u_max{skipped}, worst tracking RMS {a['worst_rms']:.3e} m; "
                f"{before}"] + repair
    return [f"{head}; {before}"] + repair + [
            f"warning: the tuned gains {fails(a)}: check that the stage cannot reach them "
            f"(narrow the spec) or choose another structure (jaxslider study)"]


def held_out_warnings(report: dict) -> list[str]:
    """A line for each way the tuned gains fail on held-out plants that the selection did not see:
    driver saturation, divergence, a mean loss above the starting gains' (a report dict of `tune`). Without
    a held-out set, a validation risk above the starting gains' is the one warning left."""
    held, tuning = report["held_out"], report["tuning"]
    s = report.get("stress") or {}
    corners = s and s["before"]["failed"] and not s["after"]["failed"]
    why = (f": the selection keeps every stress corner, the starting gains fail {len(s['before']['failed'])} of "
           f"{s['count']}, and no stable iterate found did better" if corners else "")
    advice = (": tune longer (--iterations, --restarts, --repair)" + (", or keep the starting gains if the stage cannot "
              "reach those corners" if why else ", or keep the starting gains"))
    if not held:
        a, b = tuning.get("best_validation_risk"), tuning.get("start_validation_risk")
        return [] if a is None or b is None or not a > b else [
            f"warning: the tuned gains do worse than the starting gains on the {tuning['validation_realizations']} "
            f"validation realizations (no held-out set), risk {a:.4g} against {b:.4g}{why}{advice}"]
    a, n = held["after"], held["count"]
    n_val = tuning["validation_realizations"]
    out = []
    if a["saturated_fraction"] > 0:
        out.append(f"warning: the tuned gains saturate the driver on {round(a['saturated_fraction'] * n)} of {n} held-out "
                   f"realizations ({a['saturated_fraction']:.3f}); the selection saw {n_val} validation realizations: "
                   f"tune on more (--realizations, --val-realizations) or check with jaxslider robustness")
    if a["n_diverged"] > 0:
        out.append(f"warning: the tuned gains diverge on {a['n_diverged']} of {n} held-out realizations")
    b = held.get("before") or {}
    if a.get("loss_mean") is not None and b.get("loss_mean") is not None and a["loss_mean"] > b["loss_mean"]:
        rms = lambda side: "-" if side["tracking_rms"]["mean"] is None else f"{side['tracking_rms']['mean']:.3e}"
        out.append(f"warning: the tuned gains do worse than the starting gains on the held-out plants, mean loss "
                   f"{a['loss_mean']:.4g} against {b['loss_mean']:.4g} (tracking RMS mean {rms(a)} against {rms(b)} m)"
                   f"{why}{advice}")
    return out


def check_freeze(freeze, fields=None) -> None:
    """ValueError naming the first name of freeze that is not a gain of `fields` (default: the SMC's)."""
    if fields is None:
        from jaxslider.gains import Gains
        fields = Gains._fields
    for n in freeze or ():
        if n not in fields:
            raise ValueError(f"--freeze: unknown gain '{n}' (known: {', '.join(fields)})")


def _floats(gains) -> dict:
    return {k: float(v) for k, v in gains._asdict().items()}


def startup_weight(option, i0: int, n_periods: int) -> float:
    """The objective's startup_weight for the option: 'auto' is i0 / n_periods, the start-up's share
    of the evaluation run (validation, held out), so the loss's tracking term on that run is its
    whole-run RMS; a number is used as given."""
    return i0 / n_periods if option == "auto" else float(option)


def check_options(o: dict) -> None:
    """ValueError (one line, naming the option as on the command line) for the first bad value of o (DEFAULTS keys)."""
    def integer(name, low):
        v = o[name]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise ValueError(f"--{name.replace('_', '-')} = {v!r} must be an integer >= {low}")
    for name, low in (("realizations", 1), ("test_realizations", 0), ("iterations", 1), ("patience", 0),
                      ("final_iterations", 0), ("restarts", 1), ("block", 0), ("validate_every", 1),
                      ("prune_at", 0), ("explore", 0), ("islands", 1), ("repair", 0), ("boundary", 0),
                      ("boundary_refine", 0), ("targets", 1)):
        integer(name, low)
    if o["targets"] > 2:
        raise ValueError(f"--targets = {o['targets']!r} must be 1 or 2")
    if o["val_realizations"] is not None:
        integer("val_realizations", 1)
    if o["search_seed"] is not None:
        integer("search_seed", 0)
    for name in ("horizon", "lr"):
        if not (isinstance(o[name], (int, float)) and math.isfinite(o[name]) and o[name] > 0):
            raise ValueError(f"--{name} = {o[name]!r} must be finite and > 0")
    for name in ("final_horizon", "budget"):
        v = o[name]
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} = {v!r} must be finite and > 0 [s]")
    if not (math.isfinite(o["chatter_weight"]) and o["chatter_weight"] >= 0):
        raise ValueError(f"--chatter-weight = {o['chatter_weight']!r} must be finite and >= 0")
    if not (isinstance(o["penalty"], (int, float)) and math.isfinite(o["penalty"]) and o["penalty"] > 0):
        raise ValueError(f"--penalty = {o['penalty']!r} must be finite and > 0")
    if not (isinstance(o["stress"], (int, float)) and not isinstance(o["stress"], bool)
            and (o["stress"] == 0 or 0 < o["stress"] < 0.5)):
        raise ValueError(f"--stress = {o['stress']!r} must be 0 (no check) or a quantile in (0, 0.5)")
    if not (math.isfinite(o["spread"]) and o["spread"] >= 0):
        raise ValueError(f"--spread = {o['spread']!r} must be finite and >= 0")
    if not (math.isfinite(o["settle"]) and 0 <= o["settle"] < o["horizon"]):
        raise ValueError(f"--settle = {o['settle']!r} must be >= 0 and shorter than --horizon = {o['horizon']!r} [s]")
    w = o["startup_weight"]
    if w != "auto" and not (isinstance(w, (int, float)) and not isinstance(w, bool) and 0 <= w <= 1):
        raise ValueError(f"--startup-weight = {w!r} must be 'auto' or a number in [0, 1]")
    if o["optimizer"] not in OPTIMIZERS:
        raise ValueError(f"--optimizer = {o['optimizer']!r} is unknown (allowed: {', '.join(OPTIMIZERS)})")
    if o["grad_quantizer"] not in ("noise", "round"):
        raise ValueError(f"--grad-quantizer = {o['grad_quantizer']!r} is unknown (allowed: noise, round)")
    for name in ("require_start", "risk_start"):
        if not (isinstance(o[name], (int, float)) and 0 <= o[name] < 1):
            raise ValueError(f"--{name.replace('_', '-')} = {o[name]!r} must be in [0, 1)")
    if not (0 < o["require_quantile"] <= 1):
        raise ValueError(f"--require-quantile = {o['require_quantile']!r} must be in (0, 1]")
    if o["devices"] != "auto" and not (str(o["devices"]).isdigit() and int(o["devices"]) >= 1):
        raise ValueError(f"--devices = {o['devices']!r} must be 'auto' or an integer >= 1")
