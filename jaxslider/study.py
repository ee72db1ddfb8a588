"""`study`: which controller structure should run on this stage? Each structure tuned by the same
tuner with the same budget, spec, risk and seeds, then all evaluated on the same held-out
realizations by the robustness study.

    from jaxslider.study import study
    res = study("disturbed", structures="smc,smc-nocomp,smc-dob,pid", warm_start=True)
    print(res.text)                          # one table: RMS mean, p95, p99, worst, max |e|, max |u|, saturated
    res.report["evaluation"]                 # a jaxslider.robustness/1 report of the tuned structures
    res.save("study.json", plot="study.png", gains_dir="tuned/")   # tuned/<structure>.json, one per structure

The study only orchestrates: tuning is `tuning.job.tune` (as `jaxslider tune`), the evaluation is
`robustness.run_study` (as `jaxslider robustness`), so ``jaxslider robustness --seed TEST_SEED
--realizations N --gains tuned/smc.json --compare tuned`` with the study's --preset/--stage and
--set gives its numbers for `smc` bit for bit (``--pid-gains tuned/pid.json --compare pid`` for the PID).

By default every structure is tuned as `jaxslider tune` tunes it, to its iteration counts, with no
wall-clock limit: the study is deterministic for a seed. A `budget` [s] per structure gives each the
same wall time instead, where structures with cheap and costly iterations should be compared at
equal cost; where it stops then depends on the machine's speed and load.
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Callable, NamedTuple

# structure -> (description, change of the preset's (gains, SimConfig)); the SMC structures keep the
# preset's gains (Table 1) as their start, the PID starts from its pole-placement rule (baseline.py)


def _controller(**changes):
    def make(gains, cfg):
        return gains, dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, **changes))
    return make


def _shape(**changes):
    def make(gains, cfg):
        c = cfg.controller
        return gains, dataclasses.replace(cfg, controller=dataclasses.replace(c, shape=c.shape._replace(**changes)))
    return make


def _pid(gains, cfg):
    from .baseline import PID_DEFAULT_GAINS, validate_pid_gains
    return validate_pid_gains(PID_DEFAULT_GAINS), dataclasses.replace(cfg, law="pid")


class Structure(NamedTuple):
    description: str
    make: Callable  # (gains, SimConfig) -> (starting gains, SimConfig) of the structure


STRUCTURES = {
    "smc": Structure("SMC with KLMS compensation, fixed Gaussian kernel (the preset's controller, Eq. 13-37)",
                     lambda g, c: (g, c)),
    "smc-nocomp": Structure("SMC without compensation (K* Delta_hat off, Eq. 33)", _controller(compensation=False)),
    "smc-filtered": Structure("SMC with KLMS, the filtered (state-variable) differentiator", _controller(differentiator="filtered")),
    "smc-adaptive": Structure("SMC with KLMS, generalized Gaussian kernel: sigma and gamma adapted (Section 5.3)",
                              _shape(adapt_sigma=True, adapt_gamma=True)),
    "smc-adaptive-pooled": Structure("smc-adaptive with the pooled shape statistic (before issue 14)",
                                     _shape(adapt_sigma=True, adapt_gamma=True, statistic="pooled")),
    "smc-dob": Structure("SMC with a disturbance observer (Q-filter, bandwidth omega_dob) for Delta_hat",
                         _controller(observer="dob")),
    "smc-eso": Structure("SMC with an extended state observer (bandwidth omega_eso) for Delta_hat",
                         _controller(observer="eso")),
    "pid": Structure("PID with acceleration feedforward (baseline.py), from its pole-placement rule", _pid),
}
DEFAULT_STRUCTURES = "smc,smc-nocomp,smc-filtered,smc-adaptive,smc-dob,smc-eso,pid"
# what a warm start takes from the tuned smc-nocomp: the loop's gains (ideal model, surface, reaching
# law); the observer's gains and K* stay the structure's own start (Table 1), as does omega_f
LOOP_GAINS = ("p1", "p2", "p3", "p4", "p5", "K1", "K2", "gamma1", "gamma2", "Delta_bar")
# no wall-clock limit by default: every structure is tuned as `jaxslider tune` tunes it (its CMA-ES islands,
# then Gauss-Newton, the repair and the boundary search), deterministic for a seed. Under a 90 s budget the
# 60 CMA-ES generations left 1-5 gradient iterations (107-140 s per SMC structure on `disturbed`, 2-core
# CPU); without them the gradient from Table 1 left the SMC loops at 383-805 nm against 19 nm
# (docs/observers.md, "With jaxslider tune's own tuner")
DEFAULT_BUDGET = None  # [s] of tuning per structure
DEFAULT_REALIZATIONS = 256  # held out, as `jaxslider robustness`
# the tuner's options a study passes on (the same for every structure); the others keep tune's defaults
TUNE_OPTIONS = ("realizations", "iterations", "horizon", "risk", "lr", "restarts", "patience", "settle",
                "chatter_weight", "grad_quantizer", "optimizer", "explore", "islands", "stress", "repair", "boundary",
                "boundary_refine", "targets")


def parse_structures(raw) -> list[str]:
    """The structure names of 'a,b,c' (or a list), checked: known, none twice, at least one."""
    names = [x.strip() for x in raw.split(",") if x.strip()] if isinstance(raw, str) else list(raw)
    if not names:
        raise ValueError("--structures: empty list")
    for n in names:
        if n not in STRUCTURES:
            raise ValueError(f"--structures: unknown structure '{n}' (allowed: {', '.join(STRUCTURES)})")
    if len(set(names)) != len(names):
        raise ValueError(f"--structures: '{next(n for n in names if names.count(n) > 1)}' is listed twice")
    return names


class StudyReport(NamedTuple):
    """What `study` returns: the tuned gains and configurations, the JSON report, the table, plot and save."""

    gains: dict  # structure -> tuned gains (Gains or PIDGains)
    configs: dict  # structure -> SimConfig it runs
    report: dict  # JSON-ready: settings, per-structure tuning, "evaluation" (a jaxslider.robustness/1 report)
    provenance: dict  # structure -> what its gains file records

    @property
    def text(self) -> str:
        from tuning.job import stress_lines
        from .commands.robustness import _table
        r = self.report
        lines = [f"study on {r['stage_file'] or r['preset']}: {len(r['structures'])} structures tuned ({r['budget']}), "
                 f"held out: {r['evaluation']['count']} realizations (robustness --seed {r['test_seed']}), "
                 f"{r['evaluation']['duration_s']:g} s" + ("; the SMC structures started from the tuned smc-nocomp loop"
                                                           if r["warm_start"] else ""), _table(r["evaluation"]), "",
                 f"after the {next(iter(r['structures'].values()))['held_out']['settle_s']:g} s settling window "
                 f"(--settle; the table above includes the start-up), the same plants:",
                 f"{'structure':<20}{'RMS mean':>10}{'p95':>9}{'p99':>9}{'worst':>9}{'chatter mean':>14}{'p99':>9}"
                 f"   (nm; chatter: RMS of u_k - u_k-1, V)"]
        nm = lambda x, w=9: f"{'-':>{w}}" if x is None else f"{x * 1e9:>{w}.3g}"
        v = lambda x, w=9: f"{'-':>{w}}" if x is None else f"{x:>{w}.3g}"
        for name, s in r["structures"].items():
            t, c = s["held_out"]["tracking_rms_settled"], s["held_out"]["chatter"]
            lines.append(f"{name:<20}{nm(t['mean'], 10)}{nm(t['p95'])}{nm(t['p99'])}{nm(t['max'])}{v(c['mean'], 14)}"
                         f"{v(c['p99'])}")
        lines += ["",
                  f"{'structure':<20}{'tuned':>6}{'iter.':>7}{'stopped':>12}{'seconds':>9}{'best val. risk':>16}"
                  f"{'stress corners failed':>23}"]
        for name, s in r["structures"].items():
            t, st = s["tuning"], s.get("stress")
            lines.append(f"{name:<20}{len(s['free']):>6}{t['iterations']:>7}{t['stopped']:>12}{t['seconds']:>9.0f}"
                         f"{t['best_validation_risk']:>16.4g}"
                         + (f"{len(st['after']['failed']):>16} of {st['count']:<4}" if st else f"{'-':>23}"))
        lines += [f"{name}: {line}" for name, s in r["structures"].items() if s.get("stress")
                  for line in stress_lines(s)[1:]]
        return "\n".join(lines)

    def plot(self, path=None):
        """The robustness figure of the held-out evaluation (CDF, error envelope, sensitivity)."""
        from .commands.robustness import StudyResult
        r = self.report
        title = f"jaxslider study --{'stage ' + r['stage_file'] if r['stage_file'] else 'preset ' + r['preset']}"
        return StudyResult(r["evaluation"], {}, title, 0.0).plot(path)

    def save(self, out: str, plot: str | None = None, gains_dir: str | None = None) -> list:
        """Write the report (JSON), and if asked the figure (PNG) and each structure's tuned gains as
        gains_dir/<structure>.json (a gains file; the PID's gains JSON): all or nothing. Returns the paths."""
        from tuning.job import gains_text
        from .atomic import atomic_write_many
        body = json.dumps(self.report, indent=1, allow_nan=False)
        items = [(out, lambda f: f.write(body + "\n"), False)]
        if plot:
            items.append((plot, lambda f: self.plot(f), True))
        if gains_dir:
            os.makedirs(gains_dir, exist_ok=True)
            for name, g in self.gains.items():
                text = gains_text(g, self.configs[name], self.provenance[name])
                items.append((os.path.join(gains_dir, f"{name}.json"), lambda f, t=text: f.write(t), False))
        atomic_write_many(items)
        return [p for p, _, _ in items]


def study(preset: str = "realistic", *, stage: str | None = None, structures=DEFAULT_STRUCTURES,
          budget: float | None = DEFAULT_BUDGET, test_realizations: int = DEFAULT_REALIZATIONS,
          seed: int = 0, test_seed: int | None = None, spec=None, sampling: str | None = None, overrides=(),
          duration: float | None = None, dt: float | None = None, magnetics: str | None = None,
          y0: float | None = None, warm_start: bool = False, devices="auto", chunk: int = 32,
          progress: bool = True, log=print, **tune_options) -> StudyReport:
    """Tune every structure the same way, evaluate all on the same held-out realizations.

    Args:
      preset: a preset name, or stage: a stage file (jaxslider.stage/1), as `jaxslider tune`;
        overrides: NAME=VALUE strings (`--set`) applied before each structure's change.
      structures: 'a,b,...' or a list of `STRUCTURES` names.
      warm_start: smc-nocomp is tuned first (added if not listed) and every other SMC structure starts
        from its tuned loop gains (`LOOP_GAINS`) with its own observer gains: the observer is added to
        the best uncompensated loop. Each structure still has its own budget.
      budget: wall time of each structure's tuning [s] (compilation included; None: no limit);
        tune_options: the tuner's `TUNE_OPTIONS` (realizations: training and validation count,
        iterations, horizon [s], risk 'mean' | 'cvar:ALPHA' | 'worst', lr, restarts, ...), the same for
        every structure, defaults those of `jaxslider tune`.
      test_realizations: held-out count; seed: of the training and validation realizations and the
        noise; test_seed: of the held-out sample (default seed; a stream disjoint from training's).
      spec: uncertainty spec (UncertaintySpec, dict or path; default the preset's, as robustness);
        sampling: 'random' | 'lhs' | 'sobol'; duration [s], dt [s]: the evaluation run; magnetics,
        y0 [m]: as the command line's --magnetics, --y0.
      devices: 'auto' (one CPU device per core) or N; chunk: realizations per device per call.
    Returns a `StudyReport`. Raises ValueError naming the first bad argument.
    """
    names = parse_structures(structures)
    if warm_start:
        names = ["smc-nocomp"] + [n for n in names if n != "smc-nocomp"]
    unknown = sorted(set(tune_options) - set(TUNE_OPTIONS))
    if unknown:
        raise ValueError(f"study: unknown option '{unknown[0]}' (known: {', '.join(TUNE_OPTIONS)})")
    from tuning import parallel
    from tuning.job import DEFAULTS, _floats, _namespace, check_options, resolve_spec, tune
    from tuning.risk import parse_risk
    n_train = tune_options.get("realizations", DEFAULTS["realizations"])
    if isinstance(n_train, bool) or not isinstance(n_train, int) or n_train < 1:
        raise ValueError(f"--train-realizations = {n_train!r} must be an integer >= 1")
    o = {**DEFAULTS, **tune_options, "budget": budget, "devices": devices, "seed": seed}
    parse_risk(o["risk"])
    check_options(o)
    for name, v, low in (("--realizations", test_realizations, 1), ("--chunk", chunk, 2)):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{name} = {v!r} must be an integer >= {low}")
    parallel.request_cpu_devices(devices)
    from . import robustness
    from .commands.common import setup_from_args
    from .commands.robustness import _finite_or_none
    test_seed = seed if test_seed is None else test_seed
    ns = _namespace(preset, stage, None, overrides, seed, duration, dt)
    ns.magnetics, ns.y0 = magnetics, y0
    gains, plant, cfg = setup_from_args(ns)
    spec = resolve_spec(spec, preset, stage)
    starts = {n: STRUCTURES[n].make(gains, cfg) for n in names}  # every structure's settings checked first
    n_dev = parallel.n_devices(devices)
    say = log or (lambda *_: None)
    tuned, configs, entries, provenance = {}, {}, {}, {}
    for name in names:
        g0, c = starts[name]
        if warm_start and name != "smc-nocomp" and c.law == "smc":
            g0 = g0._replace(**{k: getattr(tuned["smc-nocomp"], k) for k in LOOP_GAINS})
        say(f"[{name}] {STRUCTURES[name].description}")
        rep = tune(preset, stage=stage, spec=spec, sampling=sampling, setup_done=(g0, plant, c), progress=progress,
                   log=say, test_realizations=0, devices=devices, seed=seed, budget=budget,
                   **{k: o[k] for k in TUNE_OPTIONS})
        t = rep.report["tuning"]
        tuned[name], configs[name] = rep.gains, c
        provenance[name] = {**rep.provenance, "note": f"jaxslider study, structure {name}: " + rep.provenance["note"]}
        entries[name] = dict(description=STRUCTURES[name].description, law=c.law, free=[n for n in type(g0)._fields
                                                                                      if n not in rep.report["frozen"]],
                             tuning={k: t[k] for k in ("iterations", "stopped", "seconds", "best_iteration",
                                                       "best_validation_risk", "validation_diverged")},
                             gains={"start": _floats(g0), "tuned": _floats(rep.gains)},
                             stress=rep.report["stress"], repair=rep.report["repair"],
                             boundary=rep.report["boundary"], targets=rep.report["targets"])
    say(f"evaluation: {test_realizations} held-out realizations (seed {test_seed}) x {len(names)} structures")
    confs = [robustness.Configuration(n, STRUCTURES[n].description, tuned[n], configs[n]) for n in names]
    evaluation, _ = robustness.run_study(confs, plant, spec, test_realizations, test_seed, chunk=chunk, n_devices=n_dev,
                                         method=sampling, progress=progress)
    from tuning.job import held_out_terms, settled_rms_stats
    from tuning.objective import Objective
    obj = Objective(settle=o["settle"], w_chatter=o["chatter_weight"])
    for n in names:  # the RMS after --settle and the loss's chatter term on the same plants: the start-up left out
        t, = held_out_terms([tuned[n]], plant, configs[n], spec, sampling, test_seed, test_realizations, n_dev, obj)
        entries[n]["held_out"] = dict(settle_s=obj.settle, tracking_rms_settled=settled_rms_stats(t),
                                      chatter=robustness.stats(t.chatter))
    report = dict(format="jaxslider.study/1", preset=None if stage else preset, stage_file=stage,
                  overrides=list(overrides), seed=seed, test_seed=test_seed,
                  budget=f"{budget:g} s each" if budget else (f"{o['explore']} CMA-ES generations, " if o["explore"] else "")
                  + f"{o['iterations']} iterations each",
                  budget_s=budget, warm_start=warm_start, tune_options={k: o[k] for k in TUNE_OPTIONS}, devices=n_dev,
                  structures=entries, evaluation=evaluation)
    return StudyReport(tuned, configs, _finite_or_none(report), provenance)
