"""Evidence that gradients pay (issue 12): the gradient tuner against gradient-free optimisers at
the same wall-clock budget, on the same loss and realizations, held-out results side by side.

    python benchmarks/tune_vs_gradient_free.py                         # the full comparison (minutes)
    python benchmarks/tune_vs_gradient_free.py --quick                 # smoke run (tiny problem, 5 s budget)
    python benchmarks/tune_vs_gradient_free.py --budget 120 --tuners gradient,cma --json out.json
    python benchmarks/tune_vs_gradient_free.py --tuners gradient,hybrid,cma --settle 0   # loss over the whole run
    python benchmarks/tune_vs_gradient_free.py --tuners gradient,hybrid,cma --startup-weight 0  # start-up not seen
    python benchmarks/tune_vs_gradient_free.py --tuners hybrid,cma --chatter-weight 0.02 --boundary 10  # another loss
    pip install -e '.[bench]'                                          # optuna (cma is a dependency)

The problem is the one `jaxslider tune` solves with its defaults (`tuning.tune`, preset realistic,
its default uncertainty spec): the same training realizations (`realization_set(spec, plant,
seed, N, TRAIN)`, N = `tuning.job.DEFAULTS['realizations']`, 16), quantiser replaced by its additive-noise model, `smooth_quantiser`), horizon
0.5 s, `Objective(settle=0.05, w_chatter=0.1, startup_weight=0.025)` (tune's 'auto'), risk mean, the same free gains
(`tuning.job.default_frozen`) and bounds (`default_bounds`) in the same unconstrained coordinates z
(`autotune.make_transforms`), the start at the preset's gains (Table 1).

Tuners:
    gradient  `tuning.tune(..., explore=0)`: the gradient alone, otherwise tune's defaults (Gauss-Newton,
              2 restarts, 40 iterations, patience 20), no held-out evaluation of its own (test_realizations=0)
    hybrid    `tuning.tune(...)`: its default 60 generations of CMA-ES in 3 islands (tuning/explore.py, as the
              cma tuner below, on the same training loss), then the gradient tuner with its defaults from the
              best point found, inside the same budget (`--explore G` sets the generations)
    cma       `tuning.explore.CMASearch`: `cma.CMAEvolutionStrategy(z0, sigma0, {'seed': seed + 1, 'verbose': -9})`
              (sigma0: `--cma-sigma`, default tune's own CMA_SIGMA0 = 1.0; 0.3 until 2026-12-24), default
              population (4 + 3 ln 16 = 12), ask/tell; if it stops before the budget it restarts
              from its best point with twice the population (IPOP) -- cma's seed 0 means "the clock",
              hence seed + 1
    optuna    optuna's TPE sampler (multivariate, seed), over the box z0 +- 3 per gain, Table 1
              enqueued as the first trial, ask/tell in batches that fill one group of devices x
              chunk elements (constant liar inside a batch)
Both gradient-free tuners minimise the mean training loss over z, forward only, evaluating their
candidates as one batch of (candidate x realization) elements with per-element gains, sharded over
every device by `tuning.parallel.element_map` as autotune's validation is (so they use every core,
as the gradient tuner does). A diverged realization counts with the objective's penalty loss.

Equal budget. `--budget auto` (default) runs the gradient tuner first (without it, the hybrid) and
gives every other tuner T = its tuning seconds (the report's `tuning.seconds`: the tuning loop, from after the realizations
are drawn to the selected gains, compilation and validation included). Every tuner runs in a fresh
Python process (nothing compiled by one is reused by another) and its clock starts at the same
point: compilation counts for everyone. A gradient-free tuner does not start a generation (or
batch) that it does not expect to finish, with the validation it may need, inside T, so it ends at
or just under T; the gradient tuner checks its budget after each iteration (it stops at its
iterations or patience under `auto`). `--budget S` gives S to all (the gradient tuner as
`tune(budget=S)`).

Selection, the same rule for all: the candidate with the best risk on the same N validation
realizations (VALIDATION stream, the full 2 s run, true quantiser), as `tune` selects. The gradient
tuner validates the gains of every iteration; a gradient-free tuner validates its best-so-far
candidate (lowest training loss) whenever it has changed, at most once per 12 candidates (CMA-ES:
once per generation), and the start (Table 1) first, as the gradient tuner's iteration 0 does --
inside its budget. Then, as `tune --stress` (`--stress Q`, default tune's 0.01; 0: off), if the
selected gains fail a stress corner of the spec (|u| > u_max or diverged), the first validated
candidate in that order that fails none (`autotune._stress_pick`; its seconds count). `--scan-corners`
then runs every validated point of a gradient-free tuner on the corners (outside its budget) and holds
out the best-ranked stable one as well, if the walk missed it: how much of a comparison hangs on the
walk. `--tuner-seed K` changes the search's seeds and not the problem's: the gradient-free optimisers', and
the hybrid's CMA-ES phase and restarts (`tune(search_seed=K)`).

Loss evaluations are counted in forward-equivalents: one = the training loss of one candidate
(N realizations, 0.5 s, forward). The gradient worker measures, after its run and outside the
budget, what one gradient (its jacobian pass, rollout checkpoint block 100) and one validation
(N realizations, 2 s) cost in those units, and every tuner's count uses those ratios.

Held out: Table 1 and every tuner's selected gains on `--held-out` realizations of the default spec
for `--test-seed` (`jaxslider.robustness.run_study`, full run), i.e. the numbers of
``jaxslider robustness --seed TEST_SEED --realizations N --gains G``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TUNERS = ("gradient", "hybrid", "cma", "optuna")
PRESET = "realistic"
# the problem of `jaxslider tune`'s defaults (tuning.job.DEFAULTS: 16 realizations, 0.5 s, settle 0.05 s,
# chatter weight 0.1, risk mean); --quick: a smoke run that finishes in seconds
FULL = dict(duration=None, horizon=None, realizations=None, settle=None, chatter_weight=None, budget="auto",
            held_out=256, explore=None)
QUICK = dict(duration=0.05, horizon=0.02, realizations=2, settle=0.005, chatter_weight=0.1, budget=5.0,
             held_out=8, explore=3)
OPTUNA_BOX = 3.0  # half-width of optuna's search box around z0, per unconstrained coordinate
VALIDATE_EVERY = 12  # candidates between validations of a gradient-free tuner's best-so-far (CMA's popsize at d = 16)


def tune_defaults() -> dict:
    from tuning.job import DEFAULTS
    return DEFAULTS


def smoothed(real):
    """The training realizations as the gradient tuner's gradient passes see them (its default
    quantiser treatment: the additive-noise model, `smooth_quantiser`)."""
    from tuning.objective import smooth_quantiser
    from tuning.realizations import Realizations
    if tune_defaults().get("grad_quantizer", "noise") != "noise":
        return real
    return Realizations(smooth_quantiser(real.plants), real.keys)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# The problem (the same in every process)


def problem(s: dict):
    """Everything the tuners share, from the settings dict `s` (JSON-able): JAX starts here."""
    import dataclasses

    from tuning import parallel
    parallel.request_cpu_devices(s["devices"])
    from jaxslider import uncertainty
    from jaxslider.gains import GAIN_SPECS
    from tuning.autotune import make_transforms, to_unconstrained
    from tuning.job import default_bounds, default_frozen, setup, startup_weight
    from tuning.objective import Objective
    from tuning.realizations import TRAIN, VALIDATION, max_delay, realization_set

    gains0, plant, cfg = setup(PRESET, seed=s["seed"], duration=s["duration"])
    spec = uncertainty.default_spec(PRESET)
    obj = Objective(settle=s["settle"], w_chatter=s["chatter_weight"])
    obj = dataclasses.replace(obj, startup_weight=startup_weight(s.get("startup_weight", 0.0), obj.window_start(cfg),
                                                                 cfg.n_periods))
    train = realization_set(spec, plant, s["seed"], s["realizations"], TRAIN)
    val = realization_set(spec, plant, s["seed"], s["realizations"], VALIDATION)
    freeze = default_frozen(cfg)
    bounds = default_bounds(cfg)
    transforms, start = make_transforms(gains0, GAIN_SPECS, bounds, freeze)
    z0 = to_unconstrained(start, transforms)
    delay = max(max_delay(train), max_delay(val))  # as autotune widens its configs
    widen = lambda c: c if c.max_delay >= delay else dataclasses.replace(c, max_delay=delay)
    return dict(gains0=gains0, plant=plant, cfg=cfg, spec=spec, obj=obj, train=train, val=val, freeze=freeze,
                bounds=bounds, transforms=transforms, start=start, z0=z0, free=tuple(transforms),
                cfg_train=widen(dataclasses.replace(cfg, duration=s["horizon"])), cfg_val=widen(cfg),
                n_dev=parallel.n_devices(s["devices"]))


def terms_map(config, obj, mesh, chunk):
    """ElementMap of realization_terms per (gains, plant, key) element: autotune's own (cached per setting,
    so in one process the tuners share compilations), or an equal one if autotune no longer has it."""
    from tuning import autotune, parallel
    if hasattr(autotune, "_terms_map"):
        return autotune._terms_map(config, obj, mesh, chunk)
    from tuning.objective import realization_terms
    return parallel.element_map(lambda g, p, k: realization_terms(g, p, k, config, obj), mesh, chunk)


def jacobian_map(config, obj, mesh, chunk):
    """The gradient tuner's own jacobian ElementMap (tune: no requirement rows, its block)."""
    from tuning import autotune, parallel
    if hasattr(autotune, "_jacobian_map"):
        return autotune._jacobian_map(config, obj, (), tune_defaults()["block"], mesh, chunk)
    from tuning.objective import realization_jacobian
    block = tune_defaults()["block"]
    return parallel.element_map(lambda g, p, k: realization_jacobian(g, p, k, config, obj, (), block), mesh, chunk)


class BatchLoss:
    """Mean loss of candidate z vectors over a set of realizations, as one sharded batch of
    (candidate x realization) elements with per-element gains (tuning.parallel.element_map)."""

    def __init__(self, P: dict, real, config):
        import jax
        import numpy as np

        from tuning import parallel
        from tuning.risk import parse_risk
        self.P, self.np = P, np
        self.mesh = parallel.make_mesh(P["n_dev"])
        self.chunk = parallel.DEFAULT_CHUNK
        self.map = terms_map(config, P["obj"], self.mesh, self.chunk)
        self.plants = jax.tree.map(np.asarray, real.plants)
        self.keys = np.asarray(real.keys)
        self.B = int(self.keys.shape[0])
        self.risk = parse_risk("mean")

    def gains(self, Z):
        """Gains pytree with (n,) numpy leaves for the (n, d) z rows (frozen gains at their start)."""
        import jax.numpy as jnp

        from tuning.autotune import from_unconstrained
        np, P = self.np, self.P
        Z = np.asarray(Z, np.float64).reshape(-1, len(P["free"]))
        cols = {n: Z[:, i] for i, n in enumerate(P["free"])}
        z = type(P["z0"])(**{n: jnp.asarray(cols[n]) if n in cols else jnp.full(len(Z), float(v))
                             for n, v in P["z0"]._asdict().items()})
        g = from_unconstrained(z, P["transforms"])
        return type(g)(**{k: np.asarray(v, np.float64) for k, v in g._asdict().items()})

    def terms(self, Z):
        """Per-element terms ((n, B) numpy leaves) of the candidates."""
        import jax

        from tuning import parallel
        np = self.np
        g = self.gains(Z)
        n, B = int(np.shape(g.p1)[0]), self.B
        E = n * B
        idx = parallel.pad_index(E, parallel.padded(E, self.mesh, self.chunk))
        cand, per = np.repeat(np.arange(n), B)[idx], np.tile(np.arange(B), n)[idx]
        terms = self.map(jax.tree.map(lambda a: a[cand], g), jax.tree.map(lambda a: a[per], self.plants),
                         self.keys[per])
        return jax.tree.map(lambda a: np.asarray(a)[:E].reshape(n, B), terms)

    def __call__(self, Z):
        """(risk (n,), diverged realizations (n,)) of the candidates."""
        import jax.numpy as jnp

        from tuning.risk import risk_value
        t = self.terms(Z)
        return self.np.asarray(risk_value(jnp.asarray(t.loss), self.risk), self.np.float64), t.diverged.sum(axis=1)

    def failures(self, Z):
        """(n,) realizations on which each candidate exceeds u_max or diverges (the stress check's rule)."""
        t = self.terms(Z)
        return (t.diverged | ~(t.max_abs_u <= self.plants.u_max[None, :])).sum(axis=1)


def z_vector(P) -> list:
    return [float(getattr(P["z0"], n)) for n in P["free"]]


def floats(gains) -> dict:
    return {k: float(v) for k, v in gains._asdict().items()}


# ---------------------------------------------------------------------------------------------
# Tuners (each in its own process by default)


def run_gradient(s: dict, budget, explore: int = 0) -> dict:
    """`tuning.tune` with its defaults on this problem (with explore > 0: that many CMA-ES generations
    first, the hybrid); then (outside the budget, gradient alone) what a gradient and a validation cost
    in forward-equivalents."""
    P = problem(s)
    from tuning import tune
    res = tune(PRESET, setup_done=(P["gains0"], P["plant"], P["cfg"]), seed=s["seed"], realizations=s["realizations"],
               horizon=s["horizon"], settle=s["settle"], chatter_weight=s["chatter_weight"], test_realizations=0,
               startup_weight=s.get("startup_weight", 0.0),
               devices=s["devices"], budget=None if budget is None else float(budget), explore=explore, progress=False,
               stress=s.get("stress", 0), boundary=s.get("boundary", 0), search_seed=s.get("tuner_seed"), log=log)
    h, rep = res.result.history, res.report
    n_it = int(len(h.iteration))
    # a gradient (and a validation) per running restart and iteration: NaN marks a pruned restart
    n_grad, n_valid = int((~_isnan(h.train_loss_all)).sum()), int((~_isnan(h.val_loss_all)).sum())
    cost = measure_costs(P) if s.get("measure_costs", True) and not explore else dict(gradient=math.nan,
                                                                                       validation=math.nan)
    ex = rep["tuning"].get("explore") or {}
    return dict(tuner="hybrid" if explore else "gradient", seconds=rep["tuning"]["seconds"], stopped=res.result.stopped,
                gains=floats(res.gains),  # restart 0 starts at Table 1 (the hybrid: its CMA-ES phase evaluates it first)
                train_start=float(ex["start_risk"] if ex else h.train_loss_all[0, 0]),
                train_best=float(min(h.train_loss)),
                val_best=float(res.result.best_val_loss), val_diverged=rep["tuning"]["validation_diverged"],
                steps=n_it, step_unit="iterations", gradients=n_grad, forward_evals=ex.get("evaluations", 0),
                validations=n_valid, explore=ex or None,
                best_step=int(res.result.best_iteration), cost=cost, stress_skipped=res.result.stress_skipped,
                history=dict(elapsed=h.elapsed.tolist(), train=h.train_loss.tolist(), val=h.val_loss.tolist()))


def _isnan(a):
    import numpy as np
    return np.isnan(np.asarray(a, np.float64))


def best_time(f, repeat: int = 5) -> float:
    """The least of `repeat` timings [s] of f(), after one call (its compilation)."""
    f()
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def measure_costs(P, repeat: int = 5) -> dict:
    """Seconds of one training forward (1 candidate x B realizations, horizon), one gradient (tune's
    jacobian pass, smoothed quantiser, block 100) and one validation (B realizations, full run),
    each the best of `repeat` after a compile, and the latter two in forward-equivalents."""
    import jax
    import numpy as np

    from tuning import parallel
    train = smoothed(P["train"])
    fwd, val = BatchLoss(P, train, P["cfg_train"]), BatchLoss(P, P["val"], P["cfg_val"])
    jac = jacobian_map(P["cfg_train"], P["obj"], fwd.mesh, fwd.chunk)  # tune's compiled program: no new compile
    B = fwd.B
    idx = parallel.pad_index(B, parallel.padded(B, fwd.mesh, fwd.chunk))
    g = jax.tree.map(lambda a: np.repeat(a, len(idx)), fwd.gains([z_vector(P)]))
    z = [z_vector(P)]

    best = lambda f: best_time(f, repeat)
    t_f = best(lambda: fwd(z))
    t_g = best(lambda: jac(g, jax.tree.map(lambda a: a[idx], fwd.plants), fwd.keys[idx]))
    t_v = best(lambda: val(z))
    return dict(forward_s=t_f, gradient_s=t_g, validation_s=t_v, gradient=t_g / t_f, validation=t_v / t_f)


class _Search:
    """ask() -> list of z rows; tell(rows, losses)."""


class OptunaSearch(_Search):
    def __init__(self, z0, seed, names, batch):
        import warnings

        import optuna
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
        self.names, self.batch = names, batch
        self.dist = {n: optuna.distributions.FloatDistribution(v - OPTUNA_BOX, v + OPTUNA_BOX)
                     for n, v in zip(names, z0)}
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=batch > 1)
        self.study = optuna.create_study(direction="minimize", sampler=sampler)
        self.study.enqueue_trial(dict(zip(names, z0)))

    def ask(self):
        self.trials = [self.study.ask(self.dist) for _ in range(self.batch)]
        return [[float(t.params[n]) for n in self.names] for t in self.trials]

    def tell(self, rows, losses):
        for t, v in zip(self.trials, losses):
            self.study.tell(t, float(v))


def run_gradient_free(name: str, s: dict, budget: float) -> dict:
    """Minimise the mean training loss over z with `name`'s optimiser for `budget` seconds; select on
    validation (module docstring)."""
    import numpy as np
    P = problem(s)
    t0 = time.perf_counter()  # as tune's clock: realizations drawn, everything after counts
    elapsed = lambda: time.perf_counter() - t0
    train = smoothed(P["train"])
    fwd, val = BatchLoss(P, train, P["cfg_train"]), BatchLoss(P, P["val"], P["cfg_val"])
    z0 = z_vector(P)
    if name == "cma":
        from tuning.explore import CMASearch
        search = CMASearch(z0, s.get("tuner_seed", s["seed"]), s["cma_sigma"])
    else:  # candidates per batch: enough to fill one group of devices x chunk elements
        search = OptunaSearch(z0, s.get("tuner_seed", s["seed"]), list(P["free"]), max(1, -(-fwd.mesh.devices.size * fwd.chunk // fwd.B)))
    st = dict(evals=0, validations=0, steps=0, best_train=math.inf, best_row=None, validated=True, since=0,
              best_val=math.inf, val_row=z0, val_div=None, val_step=-1)
    validated, rows_v = [], []  # [0, risk, step, row index, risk] of every validation (tune's stress-check order)
    hist = dict(elapsed=[], evals=[], train=[], val=[])
    t_val = [0.0]

    def validate(step):
        t1 = time.perf_counter()
        v, d = val([st["best_row"]])
        t_val[0] = time.perf_counter() - t1
        st["validations"] += 1
        st["validated"], st["since"] = True, 0
        if math.isfinite(v[0]):
            validated.append([0, float(v[0]), step, len(rows_v), float(v[0])])
            rows_v.append(list(st["best_row"]))
        if math.isfinite(v[0]) and v[0] < st["best_val"]:
            st.update(best_val=float(v[0]), val_row=st["best_row"], val_div=int(d[0]), val_step=step)

    def record():
        hist["elapsed"].append(elapsed())
        hist["evals"].append(st["evals"])
        hist["train"].append(st["best_train"])
        hist["val"].append(st["best_val"])

    # step 0: the start, on training and validation (as the gradient tuner's iteration 0)
    L, _ = fwd([z0])
    st.update(evals=1, best_train=float(L[0]), best_row=z0, train_start=float(L[0]))
    validate(0)
    record()
    t_step = 0.0
    stopped = "budget"
    # a step starts only if it and one validation (its new best, or the last one's) should end inside the
    # budget; the first always runs, as the gradient tuner checks its budget after an iteration
    while st["steps"] == 0 or elapsed() + t_step + t_val[0] <= budget:
        t1 = time.perf_counter()
        rows = search.ask()
        L, _ = fwd(rows)
        search.tell(rows, L)
        t_step = time.perf_counter() - t1
        st["evals"] += len(rows)
        st["steps"] += 1
        st["since"] += len(rows)
        i = int(np.argmin(L))
        if L[i] < st["best_train"]:
            st.update(best_train=float(L[i]), best_row=rows[i], validated=False)
        if not st["validated"] and st["since"] >= VALIDATE_EVERY:
            validate(st["steps"])
        record()
    if not st["validated"]:  # the last best-so-far, inside the reserve kept for it
        validate(st["steps"])
        record()
    skipped = 0
    if s.get("stress", 0) and validated:  # tune's selection rule: the best validated that fails no stress corner
        from tuning.autotune import _stress_pick
        from tuning.realizations import stress_set
        import dataclasses

        from tuning.realizations import max_delay
        c_set = stress_set(P["spec"], P["plant"], s["seed"], s["stress"])
        cfg = P["cfg_val"]
        corners = BatchLoss(P, c_set, cfg if cfg.max_delay >= max_delay(c_set)
                            else dataclasses.replace(cfg, max_delay=max_delay(c_set)))
        pick, skipped = _stress_pick(validated, lambda e: tuple(rows_v[e[3]]),
                                     lambda es: corners.failures([rows_v[e[3]] for e in es]))
        if skipped:
            st.update(best_val=pick[1], val_row=rows_v[pick[3]], val_step=pick[2])
    seconds = elapsed()
    scan = None
    if s.get("stress", 0) and s.get("scan_corners") and validated:  # outside the budget: every validated point
        order, seen = [], set()  # _stress_pick's order: distinct gains, best validation first
        for e in sorted(validated):
            if tuple(rows_v[e[3]]) not in seen:
                seen.add(tuple(rows_v[e[3]]))
                order.append(e)
        fails = [int(f) for i in range(0, len(order), 8)
                 for f in corners.failures([rows_v[e[3]] for e in order[i:i + 8]])]
        scan = dict(points=[dict(rank=i, step=e[2], val=e[1], failed=f) for i, (e, f) in enumerate(zip(order, fails))])
        stable = next((i for i, f in enumerate(fails) if f == 0), None)
        if stable is not None:
            scan.update(stable_rank=stable, gains_stable={k: float(v[0]) for k, v in
                                                          val.gains([rows_v[order[stable][3]]])._asdict().items()})
        log(f"   {name} corner scan: {sum(f == 0 for f in fails)} of {len(fails)} validated points keep every corner; "
            f"best-ranked stable: {'none' if stable is None else f'rank {stable} (validation {order[stable][1]:.4g})'}")
    gains = val.gains([st["val_row"]])
    return dict(tuner=name, seconds=seconds, stopped=stopped, gains={k: float(v[0]) for k, v in gains._asdict().items()},
                train_start=st["train_start"], train_best=st["best_train"], val_best=st["best_val"],
                val_diverged=st["val_div"], steps=st["steps"], step_unit="generations" if name == "cma" else "batches",
                gradients=0, forward_evals=st["evals"], validations=st["validations"], best_step=st["val_step"],
                popsize=getattr(search, "popsize", None), batch=getattr(search, "batch", None), stress_skipped=skipped,
                restarts=getattr(search, "restarts", None), tuner_seed=s.get("tuner_seed", s["seed"]), corner_scan=scan,
                history=hist)


def run_tuner(name: str, s: dict, budget) -> dict:
    if name in ("gradient", "hybrid"):
        return run_gradient(s, budget, explore=s["explore"] if name == "hybrid" else 0)
    return run_gradient_free(name, s, float(budget))


def worker_main(path: str) -> int:
    with open(path) as f:
        job = json.load(f)
    out = run_tuner(job["tuner"], job["settings"], job["budget"])
    with open(job["out"], "w") as f:
        json.dump(out, f)
    return 0


def spawn(name: str, s: dict, budget, tmp: str) -> dict:
    """Run one tuner in a fresh Python process (nothing compiled is shared) and return its result."""
    job = os.path.join(tmp, f"{name}.job.json")
    out = os.path.join(tmp, f"{name}.out.json")
    with open(job, "w") as f:
        json.dump(dict(tuner=name, settings=s, budget=budget, out=out), f)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH")) if p)}
    p = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", job], env=env, cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f"tuner {name}: worker exited with {p.returncode}")
    with open(out) as f:
        return json.load(f)


# ---------------------------------------------------------------------------------------------
# Held out and the table


def held_out(s: dict, results: dict) -> dict:
    import dataclasses

    import jax.numpy as jnp

    from jaxslider import robustness
    P = problem(s)
    G = type(P["gains0"])
    confs = [robustness.Configuration("table1", "Table 1", P["gains0"], P["cfg"])]
    for name, r in results.items():
        confs.append(robustness.Configuration(name, name, G(**{k: jnp.asarray(v, jnp.float64) for k, v in r["gains"].items()}),
                                              P["cfg"]))
        scan = r.get("corner_scan") or {}
        if scan.get("gains_stable") and scan.get("stable_rank") != r.get("stress_skipped"):  # the scan found another point
            confs.append(robustness.Configuration(name + "-stable", name + " (corner scan)", G(**{
                k: jnp.asarray(v, jnp.float64) for k, v in scan["gains_stable"].items()}), P["cfg"]))
    t0 = time.perf_counter()
    study, _ = robustness.run_study(confs, P["plant"], P["spec"], s["held_out"], s["test_seed"], n_devices=P["n_dev"])
    from tuning.job import held_out_terms, settled_rms_stats
    settled = held_out_terms([c.gains for c in confs], P["plant"], P["cfg"], P["spec"], None, s["test_seed"],
                             s["held_out"], P["n_dev"],  # "after settling": tune's default window, whatever --settle
                             dataclasses.replace(P["obj"], settle=s["settle"] if s["quick"] else tune_defaults()["settle"]))
    out = {}
    for (name, c), t in zip(study["configurations"].items(), settled):
        out[name] = {k: c[k] for k in ("tracking_rms", "max_abs_error", "max_abs_voltage", "saturated_fraction",
                                       "diverged_fraction", "n_diverged")}
        out[name]["n_saturated"] = int(round(c["saturated_fraction"] * s["held_out"]))
        out[name]["tracking_rms_settled"] = settled_rms_stats(t)  # after the loss's settling window
    return dict(count=s["held_out"], seed=s["test_seed"], duration_s=P["cfg"].duration, seconds=time.perf_counter() - t0,
                configurations=out)


def fwd_equivalents(r: dict, cost: dict) -> float:
    return r["forward_evals"] + r["gradients"] * cost.get("gradient", math.nan) + r["validations"] * cost.get(
        "validation", math.nan)


def table(results: dict, held: dict, cost: dict) -> list[str]:
    nm = lambda v: "-" if v is None else f"{v * 1e9:.1f}"
    lines = ["| tuner | wall s | loss evaluations | fwd-eq total | training loss start → best | validation best | "
             "held-out RMS mean / p95 / p99 / max [nm] | the same after settling | saturated / diverged |",
             "|---|---|---|---|---|---|---|---|---|"]
    n = held["count"]
    rows = [("Table 1", None, "table1")] + [(k, r, k) for k, r in results.items()] + [
        (f"{k[:-7]}: best corner-stable validated point (scan, rank {results[k[:-7]]['corner_scan']['stable_rank']})",
         None, k) for k in held["configurations"] if k.endswith("-stable")]
    for label, r, key in rows:
        h = held["configurations"][key]
        t = h["tracking_rms"]
        ts = h["tracking_rms_settled"]
        stats = (f"{nm(t['mean'])} / {nm(t['p95'])} / {nm(t['p99'])} / {nm(t['max'])} | "
                 f"{nm(ts['mean'])} / {nm(ts['p95'])} / {nm(ts['p99'])} / {nm(ts['max'])}")
        sd = f"{h['n_saturated']} / {h['n_diverged']} of {n}"
        if r is None:
            lines.append(f"| {label} | - | - | - | - | - | {stats} | {sd} |")  # stats: two cells
            continue
        if r["gradients"]:
            evals = (f"{r['forward_evals']} forward + " if r["forward_evals"] else "") + (
                f"{_n(r['gradients'], 'gradient')} (× {cost.get('gradient', math.nan):.2f} fwd-eq) "
                f"+ {_n(r['validations'], 'validation')}")
        else:
            evals = f"{r['forward_evals']} forward + {_n(r['validations'], 'validation')}"
        lines.append(f"| {label} | {r['seconds']:.1f} | {evals} | {fwd_equivalents(r, cost):.0f} | "
                     f"{r['train_start']:.4g} → {r['train_best']:.4g} ({r['train_start'] / r['train_best']:.1f}×) | "
                     f"{r['val_best']:.4g} | {stats} | {sd} |")
    return lines


def _n(k: int, word: str) -> str:
    return f"{k} {word}{'' if k == 1 else 's'}"


def ratios(held: dict, results: dict) -> dict:
    """{'a / b': {statistic: a's / b's}} of held-out tracking RMS, for a in gradient, hybrid and every other b."""
    out = {}
    for a in ("gradient", "hybrid"):
        if a not in results:
            continue
        for k in held["configurations"]:
            if k in (a, "table1") or (a == "hybrid" and k == "gradient"):
                continue
            out[f"{a} / {k}"] = r = {}
            for metric, prefix in (("tracking_rms", ""), ("tracking_rms_settled", "settled_")):
                g, o = held["configurations"][a][metric], held["configurations"][k][metric]
                r.update({prefix + q: (g[q] / o[q] if g[q] is not None and o[q] else None)
                          for q in ("mean", "p95", "p99", "max")})
    return out


def machine() -> dict:
    import jax

    from jaxslider.robustness import cpu_cores
    d = dict(nproc=cpu_cores(), cpu_count=os.cpu_count(), platform=platform.platform(), python=platform.python_version(),
             jax=jax.__version__, devices=[str(x) for x in jax.devices()])
    for mod in ("cma", "optuna"):
        try:
            d[mod] = __import__(mod).__version__
        except ImportError:
            d[mod] = None
    try:
        d["git"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                  timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        d["git"] = None
    return d


# ---------------------------------------------------------------------------------------------
# Main


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", default=None, help="seconds per tuner, or 'auto': the gradient tuner's own time (without it the hybrid's; default)")
    p.add_argument("--held-out", type=int, default=None, metavar="N", help="held-out realizations (default 256)")
    p.add_argument("--seed", type=int, default=0, help="training / validation seed and optimisers' seeds (default 0)")
    p.add_argument("--test-seed", type=int, default=1000, help="held-out seed, as robustness --seed (default 1000)")
    p.add_argument("--tuners", default=",".join(TUNERS), help=f"comma-separated subset of {','.join(TUNERS)}")
    p.add_argument("--explore", type=int, default=None, metavar="G",
                   help="CMA-ES generations of the hybrid before its gradient phase (default tune's, --quick 3)")
    p.add_argument("--devices", default="auto", help="devices per tuner: 'auto' (one CPU device per core) or N")
    p.add_argument("--startup-weight", type=lambda t: t if t == "auto" else float(t), default=None, metavar="W",
                   help="the loss's weight of the start-up (t < settle) for every tuner: auto (settle / duration, "
                        "tune's default) or a number in [0, 1]")
    p.add_argument("--settle", type=float, default=None, metavar="S",
                   help="the loss's settling window [s] for every tuner (default tune's 0.05; 0: the whole run, "
                        "as the held-out tracking RMS)")
    p.add_argument("--chatter-weight", type=float, default=None, metavar="W",
                   help="the loss's chatter weight [per V] for every tuner (default tune's 0.1)")
    p.add_argument("--boundary", type=int, default=None, metavar="N",
                   help="the gradient tuner's --boundary (tune's boundary search; default tune's, 0: none)")
    p.add_argument("--stress", type=float, default=None, metavar="Q",
                   help="stress corners of every tuner's selection, as tune --stress (default: tune's, 0.01; 0: none)")
    p.add_argument("--cma-sigma", type=float, default=None, metavar="S",
                   help="the cma tuner's initial step [z units] (default: that of tune's own CMA-ES phase, "
                        "tuning.explore.CMA_SIGMA0, 1.0; the CMA-ES rows of docs/tuning.md before 2026-12-24 night: 0.3)")
    p.add_argument("--tuner-seed", type=int, default=None, metavar="K",
                   help="seed of the searches: the gradient-free optimisers, the hybrid's CMA-ES phase and restarts "
                        "(default --seed; the problem stays --seed's)")
    p.add_argument("--scan-corners", action="store_true",
                   help="after a gradient-free run (outside its budget): every validated point on the stress corners; "
                        "the best-ranked stable one is held out too ('NAME-stable')")
    p.add_argument("--json", metavar="FILE", help="write settings, machine, every tuner's run and the held-out study")
    p.add_argument("--quick", action="store_true", help="smoke run: 0.05 s runs, 0.02 s horizon, 2 realizations, "
                                                         "5 s budget, 8 held out")
    p.add_argument("--in-process", action="store_true",
                   help="run the tuners in this process (debugging: later tuners reuse earlier compilations)")
    p.add_argument("--worker", metavar="JOB.json", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        return a
    base = QUICK if a.quick else FULL
    tuners = [t.strip() for t in a.tuners.split(",") if t.strip()]
    bad = [t for t in tuners if t not in TUNERS]
    if bad or not tuners or len(set(tuners)) != len(tuners):
        p.error(f"--tuners: '{a.tuners}' must be a comma-separated subset of {','.join(TUNERS)}")
    budget = base["budget"] if a.budget is None else a.budget
    if budget != "auto":
        try:
            budget = float(budget)
        except ValueError:
            budget = math.nan
        if not (math.isfinite(budget) and budget > 0):
            p.error(f"--budget: '{a.budget}' must be 'auto' or seconds > 0")
    elif "gradient" not in tuners and "hybrid" not in tuners:
        p.error("--budget auto takes the gradient tuner's time: include gradient or hybrid in --tuners or give seconds")
    lead = "gradient" if "gradient" in tuners else "hybrid" if "hybrid" in tuners else None
    if lead and tuners[0] != lead:  # the budget's tuner first
        tuners.remove(lead)
        tuners.insert(0, lead)
    held = base["held_out"] if a.held_out is None else a.held_out
    if a.settle is not None and not (math.isfinite(a.settle) and a.settle >= 0):
        p.error("--settle must be seconds >= 0")
    if a.startup_weight not in (None, "auto") and not 0 <= a.startup_weight <= 1:
        p.error("--startup-weight must be 'auto' or in [0, 1]")
    if held < 1:
        p.error("--held-out must be >= 1")
    if a.devices != "auto" and not (a.devices.isdigit() and int(a.devices) >= 1):
        p.error("--devices must be 'auto' or an integer >= 1")
    for t in tuners:
        need = {"cma": "cma", "hybrid": "cma", "optuna": "optuna"}.get(t)
        if need:
            try:
                __import__(need)
            except ImportError:
                p.error(f"tuner {t} needs the '{need}' package: pip install -e '.[bench]'")
    a.tuner_list, a.budget_value, a.lead = tuners, budget, lead
    d = tune_defaults()
    pick = lambda k: d[k] if base[k] is None else base[k]
    a.settings = dict(duration=base["duration"], horizon=pick("horizon"), realizations=pick("realizations"),
                      settle=pick("settle") if a.settle is None else a.settle, chatter_weight=pick("chatter_weight") if a.chatter_weight is None else a.chatter_weight,
                      boundary=d["boundary"] if a.boundary is None else a.boundary,
                      startup_weight=d.get("startup_weight", 0.0) if a.startup_weight is None else a.startup_weight, seed=a.seed,
                      test_seed=a.test_seed, held_out=held, devices=a.devices, quick=a.quick,
                      explore=pick("explore") if a.explore is None else a.explore,
                      stress=d.get("stress", 0) if a.stress is None else a.stress,
                      tuner_seed=a.seed if a.tuner_seed is None else a.tuner_seed, scan_corners=a.scan_corners,
                      cma_sigma=__import__("tuning.explore").explore.CMA_SIGMA0 if a.cma_sigma is None else a.cma_sigma)
    return a


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse_args(argv)
    if a.worker:
        return worker_main(a.worker)
    s = a.settings
    from tuning import parallel
    parallel.request_cpu_devices(s["devices"])  # before JAX starts in this process (held-out study)
    mach = machine()
    cmd = " ".join(shlex.quote(x) for x in [sys.executable, os.path.relpath(os.path.abspath(__file__), os.getcwd())] + argv)
    print(f"command: {cmd}")
    print(f"machine: nproc {mach['nproc']} (os.cpu_count {mach['cpu_count']}), {len(mach['devices'])} JAX device(s), "
          f"jax {mach['jax']}, cma {mach['cma']}, optuna {mach['optuna']}, python {mach['python']}, "
          f"{mach['platform']}, git {mach['git']}")
    print(f"problem: preset {PRESET}, its default spec; {s['realizations']} training + {s['realizations']} validation "
          f"realizations (seed {s['seed']}), horizon {s['horizon']:g} s, validation on the full run, settle "
          f"{s['settle']:g} s, startup weight {s.get('startup_weight', 0.0)}, chatter weight {s['chatter_weight']:g}, risk mean" + (" [--quick]" if s["quick"] else ""))
    d = tune_defaults()
    print("gradient tuner: tuning.tune defaults (" + ", ".join(f"{k} {d[k]}" for k in (
        "iterations", "lr", "patience", "restarts", "final_iterations", "risk", "grad_quantizer") if k in d) + ")")
    if str(d.get("risk", "mean")) != "mean" or d.get("require") or d.get("final_iterations"):
        print("WARNING: tune's defaults are no longer one stage, risk mean, no requirements: the gradient-free "
              "tuners still solve that problem")
    sys.stdout.flush()

    results, budget = {}, a.budget_value
    cost = {}
    with tempfile.TemporaryDirectory(prefix="tune_vs_gf_") as tmp:
        for name in a.tuner_list:
            b = results[a.lead]["seconds"] if budget == "auto" and name != a.lead else (
                None if budget == "auto" else budget)
            log(f"== {name}: budget {'its own (auto)' if b is None else f'{b:.1f} s'}")
            try:
                r = run_tuner(name, s, b) if a.in_process else spawn(name, s, b, tmp)
            except RuntimeError as e:
                log(f"error: {e}")
                return 1
            r["budget"] = b
            results[name] = r
            if name == "gradient":
                cost = r["cost"]
            log(f"   {name}: {r['seconds']:.1f} s, training {r['train_start']:.4g} -> {r['train_best']:.4g}, "
                f"validation {r['val_best']:.4g}")
    T = results[a.lead]["seconds"] if budget == "auto" else budget
    log(f"== held out: {s['held_out']} realizations, seed {s['test_seed']}")
    held = held_out(s, results)
    rat = ratios(held, results)

    print(f"\nbudget: {T:.1f} s per tuner ({f'the {a.lead} tuner’s own tuning time' if a.budget_value == 'auto' else '--budget'}; "
          f"wall clock from after the realizations are drawn, compilation and validation included, each tuner in a "
          f"fresh process{'' if not a.in_process else ' -- NOT here: --in-process'})")
    if cost:
        print(f"cost in forward-equivalents (1 = training loss of one candidate, {cost.get('forward_s', math.nan):.3g} s): "
              f"a gradient {cost.get('gradient', math.nan):.2f}, a validation {cost.get('validation', math.nan):.2f} "
              f"(measured after the gradient run, best of 5)")
    print(f"held out: {held['count']} realizations of the {PRESET} default spec, seed {held['seed']}, "
          f"{held['duration_s']:g} s (= jaxslider robustness --seed {held['seed']} --realizations {held['count']})\n")
    for line in table(results, held, cost):
        print(line)
    for k, r in rat.items():
        fmt = lambda v: "-" if v is None else f"{v:.2f}"
        print(f"\n{k}: after settling mean {fmt(r['settled_mean'])}, p95 {fmt(r['settled_p95'])}; whole run: "
              f"mean {fmt(r['mean'])}, p95 {fmt(r['p95'])} (issue 12 goal: both <= 0.67), "
              f"p99 {fmt(r['p99'])}, max {fmt(r['max'])}")
    if a.json:
        from jaxslider.atomic import atomic_write
        doc = dict(format="jaxslider.bench-tuners/1", command=cmd, argv=argv, machine=mach, settings=s,
                   budget_s=T, budget_mode="auto" if a.budget_value == "auto" else "given", cost=cost,
                   tuners=results, held_out=held, ratios=rat,
                   constants=dict(cma_sigma0=s["cma_sigma"], explore_sigma0=__import__("tuning.explore").explore.CMA_SIGMA0,
                                  explore_generations=s["explore"], optuna_box=OPTUNA_BOX, validate_every=VALIDATE_EVERY,
                                  tune_defaults={k: (list(v) if isinstance(v, tuple) else v)
                                                 for k, v in tune_defaults().items()}))
        atomic_write(a.json, lambda f: json.dump(doc, f, indent=1))
        print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    sys.exit(main())
