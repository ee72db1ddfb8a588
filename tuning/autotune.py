"""Gradient-descent tuning of a gains pytree, in unconstrained coordinates, with optax.

    result = autotune(gains0, plant, config)                 # Adam, GAIN_SPECS, 8 + 8 realizations
    result.gains                                             # best on the validation set
    result.history.train_loss, result.history.gains["p4"]    # per iteration

Coordinates (`make_transforms`, from each gain's `Range` intersected with the user's bounds):
    (lo, inf),  lo = 0   x = exp(z)                       positive gains (log)
    (lo, inf),  lo != 0  x = lo + exp(z)
    (-inf, hi)           x = hi - exp(z)
    (lo, hi),   lo > 0   x = exp(z),  z in [log lo, log hi]       (box_log: gamma0 within its clip)
    (lo, hi),   lo <= 0  x = z,       z in [lo, hi]               (box: gamma1, gamma2, K*)
    (-inf, inf)          x = x0 + s z, s = max(|x0|, 1)
so every iterate lies inside its range. A bounded range is a box in z and every update is projected
onto it (projected gradient): a closed bound (gamma1 = gamma2 = 1, the linear sliding law) is reached
in a few steps and held while the gradient points outward, where a logistic coordinate would put it
at z = +inf, approached at a rate that vanishes with sigmoid' (the optimum of the realistic preset is
there: docs/tuning.md); an open bound is kept `BOUND_MARGIN` of the width inside. A start on a
closed bound of a half-line (K1 = 0) cannot be tuned in log coordinates: freeze it or start inside.

Before the first iteration, `explore` generations of CMA-ES on the training risk (tuning/explore.py,
forward only) may move the start to the best point they find (a global phase: docs/tuning.md).
One iteration, for each of R restarts side by side (one batch of R x B rollouts, sharded over
devices by `parallel.element_map`): per realization the loss and the requirement metrics with
their gradients (`objective.realization_jacobian`; diverged realizations count with their penalty
loss and zero gradient), in the gradient pass with the quantiser's additive-noise model
(`objective.smooth_quantiser`); the risk over realizations (`risk.py`: mean, CVaR, worst) plus
each requirement's augmented-Lagrangian term; chain rule to z, frozen gains' gradients set to
zero, clip_by_global_norm, the optimizer's update (per restart), frozen gains put back. (With
`GaussNewton`, tune's default: a forward-mode pass in the free z instead, `gauss_newton.realization_gn`,
and `_update_gn` forms the batch's gradient and Gauss-Newton Hessian and solves for the step.) Every
`validate_every` iterations the validation risk and requirement values of the gains the gradient
was taken at are computed on `val_config` (by default the tuning horizon; `jaxslider tune` uses the
full evaluation run, so slow instabilities are seen during tuning) with the true quantiser; the
multipliers are updated from them; the best gains over restarts and iterations are kept (feasible
before infeasible, then the lower risk) and the run stops after `patience` validations without a
new best, at the end of the iterations, or when `time_budget` seconds have passed. `stages` runs
a horizon schedule: ((config_1, iterations_1), (config_2, iterations_2), ...), e.g. 0.5 s then 2 s.
With `stress` corners (`realizations.stress_set`) the selection is then checked on them: gains that
exceed u_max or diverge on one give way to the best-ranked validated iterate found that does not
(`_stress_pick`; docs/tuning.md, "Stress corners"). `scenarios` are realizations in the batch but not in
the risk, each with a requirement of its own (|u| within its u_max, no divergence): `tune`'s repair
pass holds the corners a selection fails that way (docs/tuning.md, "The repair pass").
Everything is deterministic for a seed (full batch, no sampling during the run) and does not
depend on the number of devices (bit for bit).

Checkpoints (`checkpoint_dir`/checkpoint.npz, atomic, no pickle) hold z, the optimizer state's
leaves (jax.tree flatten; restored into the treedef of a fresh opt.init), the best gains, the
early-stopping counters and the history: a resumed run ends with exactly the gains of an
uninterrupted one.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxslider.gains import GAIN_SPECS
from jaxslider.ranges import Range

from .checkpoint import (CHECKPOINT_FILE, HIST_SCALARS, empty_history, fingerprint, gains_dict,
                         load_checkpoint, save_checkpoint)
from .explore import CMA_SIGMA0
from . import parallel
from .gauss_newton import GaussNewton, gn_step, held, realization_gn
from .lbfgs import LBFGSState, forget_gradient
from .objective import Objective, realization_jacobian, realization_terms, smooth_quantiser
from .realizations import TRAIN, VALIDATION, Realizations, concat, max_delay, realization_set
from .risk import (Requirement, constraint_quantile, constraint_value, parse_requirement, parse_risk, quantile_weights,
                   risk_value, risk_weights, update_multiplier)

ACCEPT = 1.5  # an iterate whose training risk exceeds ACCEPT x its restart's best so far is rejected
GROW = 1.2  # step-scale growth after an accepted iterate (halved after a rejected one), up to 1
STRESS_BATCH = 8  # candidates run on the stress corners at once after the best (`_stress_pick`)
BOUND_MARGIN = 1e-3  # fraction of a bounded range's width by which a start on a closed bound is moved inside


# ---------------------------------------------------------------------------------------------
# Unconstrained coordinates


class Transform(NamedTuple):
    """x = forward(z) for one scalar gain; `kind` names the map (see the module docstring); a box
    kind holds z in [z_low, z_high] (`project`)."""

    kind: str  # 'log' | 'shift_log' | 'reflect_log' | 'box_log' | 'box' | 'affine'
    low: float
    high: float
    scale: float = 1.0  # 'affine' only
    z_low: float = -math.inf
    z_high: float = math.inf

    def project(self, z):
        """z on the box [z_low, z_high] (the identity for unbounded kinds); traceable."""
        return jnp.clip(z, self.z_low, self.z_high) if self.kind in ("box", "box_log") else z

    def forward(self, z):
        lo, hi = self.low, self.high
        if self.kind == "log":
            return jnp.exp(z)
        if self.kind == "shift_log":
            return lo + jnp.exp(z)
        if self.kind == "reflect_log":
            return hi - jnp.exp(z)
        if self.kind in ("box", "box_log"):  # the projected value, with the derivative of the identity (at a
            zp = jax.lax.stop_gradient(self.project(z)) + (z - jax.lax.stop_gradient(z))  # bound the outward gradient
            # is seen, and held by held_at_bounds)
            if self.kind == "box":
                return zp
            x = jnp.exp(zp)  # exp(log lo) may round below lo: the value clipped, the derivative exp's
            return jax.lax.stop_gradient(jnp.clip(x, lo, hi)) + (x - jax.lax.stop_gradient(x))
        return lo + self.scale * z  # affine: low holds x0

    def inverse(self, x: float) -> float:
        lo, hi = self.low, self.high
        if self.kind == "log":
            return math.log(x)
        if self.kind == "shift_log":
            return math.log(x - lo)
        if self.kind == "reflect_log":
            return math.log(hi - x)
        if self.kind == "box_log":
            return math.log(x)
        if self.kind == "box":
            return float(x)
        return (x - lo) / self.scale


def effective_range(name: str, spec: Range, bounds: dict | None) -> Range:
    """The gain's spec range intersected with the user's (low, high) bounds for it, if any."""
    if not bounds or name not in bounds:
        return spec
    lo, hi = (float(b) for b in bounds[name])
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise ValueError(f"bounds for gain {name}: ({lo:g}, {hi:g}) must satisfy low < high")
    low, low_open = (lo, False) if lo > spec.low else (spec.low, spec.low_open)
    high, high_open = (hi, False) if hi < spec.high else (spec.high, spec.high_open)
    if not low < high:
        raise ValueError(f"bounds for gain {name}: ({lo:g}, {hi:g}) do not meet its allowed range {spec.describe()}")
    return spec._replace(low=low, high=high, low_open=low_open, high_open=high_open)


def make_transform(name: str, rng: Range, x0: float) -> tuple[Transform, float]:
    """(Transform, start value moved inside if on a closed bound) for a gain of range `rng` starting at x0."""
    lo, hi = rng.low, rng.high
    if rng.integer:
        raise ValueError(f"gain {name} is integer-valued and cannot be tuned by gradient: freeze it")
    if not (math.isfinite(x0) and rng.contains(x0)):
        raise ValueError(f"gain {name} = {x0:g} is outside its tuning range {rng.describe()}")
    if math.isfinite(lo) and math.isfinite(hi):
        kind = "box_log" if lo > 0 else "box"
        a, b = (math.log(lo), math.log(hi)) if kind == "box_log" else (lo, hi)
        margin = BOUND_MARGIN * (b - a)
        tr = Transform(kind, lo, hi, z_low=a + margin if rng.low_open else a, z_high=b - margin if rng.high_open else b)
        z0 = tr.inverse(x0)
        return tr, x0 if float(tr.project(z0)) == z0 else float(tr.forward(tr.project(z0)))
    if math.isfinite(lo):
        if x0 <= lo:
            raise ValueError(f"gain {name} = {x0:g} is on the bound of its range {rng.describe()}: "
                             f"freeze it or start inside")
        return Transform("log" if lo == 0 else "shift_log", lo, hi), x0
    if math.isfinite(hi):
        if x0 >= hi:
            raise ValueError(f"gain {name} = {x0:g} is on the bound of its range {rng.describe()}: "
                             f"freeze it or start inside")
        return Transform("reflect_log", lo, hi), x0
    return Transform("affine", x0, hi, max(abs(x0), 1.0)), x0


def make_transforms(gains, specs: dict[str, Range] = GAIN_SPECS, bounds: dict | None = None,
                    frozen: tuple = ()) -> tuple[dict[str, Transform], object]:
    """Transforms of the free gains of `gains` (a NamedTuple of scalars), and the start it maps from.

    Returns ({name: Transform} for the free gains, gains with starts on closed bounds moved inside).
    """
    fields = type(gains)._fields
    if set(specs) != set(fields):
        extra = sorted(set(specs) ^ set(fields))
        raise ValueError(f"specs do not match the gains' fields (differ in '{extra[0]}')")
    for name in list(bounds or {}):
        if name not in fields:
            raise ValueError(f"unknown gain '{name}' in bounds (known: {', '.join(fields)})")
    transforms, start = {}, {}
    for name in fields:
        x0 = float(getattr(gains, name))
        if name in frozen:
            start[name] = x0
            continue
        tr, x0 = make_transform(name, effective_range(name, specs[name], bounds), x0)
        transforms[name], start[name] = tr, x0
    return transforms, type(gains)(**{k: jnp.asarray(v, jnp.float64) for k, v in start.items()})


def to_unconstrained(gains, transforms: dict[str, Transform]):
    """z with the type of gains: free gains mapped by their transform's inverse, frozen ones kept."""
    return type(gains)(**{k: jnp.asarray(transforms[k].inverse(float(v)) if k in transforms else float(v), jnp.float64)
                          for k, v in gains._asdict().items()})


def project(z, transforms: dict[str, Transform]):
    """z with every box coordinate projected onto its box (traceable; any leaf shapes)."""
    return type(z)(**{k: transforms[k].project(v) if k in transforms else v for k, v in z._asdict().items()})


def held_at_bounds(z, g, transforms: dict[str, Transform]):
    """The z-gradient g with its components set to 0 where a box coordinate is on its bound and the
    descent direction -g points out of the box (the active set of projected gradient): no optimizer
    state (Adam's moments, L-BFGS's pairs) builds up against a bound the iterate cannot cross."""
    def one(k, zk, gk):
        tr = transforms.get(k)
        if tr is None or tr.kind not in ("box", "box_log"):
            return gk
        return jnp.where(((zk <= tr.z_low) & (gk > 0)) | ((zk >= tr.z_high) & (gk < 0)), 0.0, gk)
    return type(g)(**{k: one(k, getattr(z, k), v) for k, v in g._asdict().items()})


def from_unconstrained(z, transforms: dict[str, Transform]):
    """gains from z (traceable): free fields through their transform, frozen ones as they are."""
    return type(z)(**{k: transforms[k].forward(v) if k in transforms else v for k, v in z._asdict().items()})


# ---------------------------------------------------------------------------------------------
# History and result


class History(NamedTuple):
    """Per-iteration record of the selected restart (numpy arrays of length K, iterations done);
    `*_all` hold every restart, (K, R)."""

    iteration: np.ndarray  # (K,) int
    train_loss: np.ndarray  # (K,) training risk (the mean before risk_from) at the gains the step started from
    val_loss: np.ndarray  # (K,) validation risk at those gains (NaN where not validated)
    grad_norm: np.ndarray  # (K,) global norm of the z-gradient before clipping
    train_diverged: np.ndarray  # (K,) int, training realizations flagged diverged
    val_diverged: np.ndarray  # (K,) int (-1 where not validated)
    elapsed: np.ndarray  # (K,) [s] wall time since the (first) start, at the iteration's end
    gains: dict  # name -> (K,) gain values at which train_loss was computed
    train_loss_all: np.ndarray  # (K, R)
    val_loss_all: np.ndarray  # (K, R)
    val_constraints: np.ndarray  # (K, m) requirement values c = ln(Q_q(g)/bound) on validation (NaN: not validated)
    accepted: np.ndarray  # (K,) bool: the iterate was kept (False: rejected, see step rejection)


class TuneResult(NamedTuple):
    gains: object  # best on validation (same type as gains0)
    best_val_loss: float  # its validation risk
    best_iteration: int
    final_gains: object  # where the optimizer ended (restart `best_restart`)
    history: History
    stopped: str  # 'iterations' | 'patience' | 'budget'
    free: tuple  # names of the tuned gains
    best_restart: int = 0
    feasible: bool = True  # every requirement met on validation by `gains` (True without requirements)
    val_constraints: tuple = ()  # c of each requirement on validation at `gains`
    multipliers: tuple = ()  # final multipliers of the selected restart, one per requirement
    explored: dict | None = None  # the CMA-ES phase's record (explore.explore), None without one
    stress_skipped: int = 0  # better validated iterates passed over because they fail a stress corner
    val_loss_unchecked: float = math.nan  # the best validation risk before the stress check
    stress_failed: tuple = ()  # indices of the stress corners the selected gains fail
    unchecked_gains: object = None  # the best validated gains before the stress check (== gains if it passed)
    unchecked_failed: tuple = ()  # indices of the stress corners those fail
    runner_up: object = None  # the second best validated gains (rank 1 of the selection order) where both it and
    #                           the best fail a stress corner; None otherwise
    runner_up_failed: tuple = ()  # indices of the stress corners those fail
    runner_up_val: float = math.nan  # their validation risk


def _history_arrays(h: dict, r: int, m: int) -> History:
    col = lambda k, dt: np.asarray([row[r] for row in h[k]], dt) if h[k] else np.zeros(0, dt)
    all_ = lambda k: np.asarray(h[k], np.float64).reshape(len(h[k]), -1)
    cons = np.asarray(h["val_constraints"], np.float64).reshape(len(h["iteration"]), m)
    return History(iteration=np.asarray(h["iteration"], np.int64), train_loss=col("train_loss", np.float64),
                   val_loss=col("val_loss", np.float64), grad_norm=col("grad_norm", np.float64),
                   train_diverged=col("train_diverged", np.int64), val_diverged=col("val_diverged", np.int64),
                   elapsed=np.asarray(h["elapsed"], np.float64),
                   gains={k: np.asarray([row[r] for row in v], np.float64) for k, v in h["gains"].items()},
                   train_loss_all=all_("train_loss"), val_loss_all=all_("val_loss"), val_constraints=cons,
                   accepted=col("accepted", bool))


# ---------------------------------------------------------------------------------------------
# The tuner


@functools.lru_cache(maxsize=None)
def default_optimizer(learning_rate: float = 0.03, iterations: int = 0) -> optax.GradientTransformation:
    """Adam in z; with iterations > 0 its rate follows a cosine decay to 3 % over that many steps.
    One object per setting, so repeated runs reuse their compiled steps."""
    if iterations > 0:
        return optax.adam(optax.cosine_decay_schedule(learning_rate, iterations, alpha=0.03))
    return optax.adam(learning_rate)


def _free_mask(z, transforms):
    names = dict(transforms)
    return type(z)(**{k: k in names for k in z._fields})


def _metric_fields(reqs) -> tuple:
    return tuple(dict.fromkeys(r.field for r in reqs))


def _constraint_metric(terms, req: Requirement, obj: Objective):
    """The requirement's per-realization metric; a diverged realization counts as a violation by
    a factor 1 + diverged_loss (finite, no gradient)."""
    g = getattr(terms, req.field)
    bad = terms.diverged | ~jnp.isfinite(g)
    return jnp.where(bad, req.bound * (1.0 + obj.diverged_loss), g)


def _scopes(reqs, q: float, scenarios: int):
    """(requirement, columns, quantile) of each requirement over the (R, B) terms: the user's on the
    first B - scenarios realizations at quantile q; with scenarios > 0 the last `scenarios`
    requirements are the scenarios' own (`autotune(scenarios=)`), each on its one realization of the
    last `scenarios` (one multiplier each: a maximum over them would sit on a diverged one, which has
    no gradient, and so stop the others' too)."""
    main = slice(0, -scenarios) if scenarios else slice(None)
    first = len(reqs) - scenarios
    return [(r, main, q) if j < first else (r, slice(j - first - scenarios, (j - first - scenarios + 1) or None), 1.0)
            for j, r in enumerate(reqs)]


def _cols(terms, cols: slice):
    return jax.tree.map(lambda a: a[:, cols], terms)


def _constraints(terms, reqs, obj, q, scenarios: int = 0):
    """(R, m) c of each requirement over the (R, B) terms (`_scopes`)."""
    if not reqs:
        return jnp.zeros(terms.loss.shape[:1] + (0,))
    return jnp.stack([constraint_value(_constraint_metric(_cols(terms, cols), r, obj), r, qq)
                      for r, cols, qq in _scopes(reqs, q, scenarios)], axis=-1)


def _risk_part(terms, scenarios: int):
    """The terms of the realizations the risk is over (all but the trailing scenarios)."""
    return _cols(terms, slice(0, -scenarios)) if scenarios else terms


def _split(tree, R, B):
    return jax.tree.map(lambda a: jnp.asarray(a)[:R * B].reshape((R, B) + a.shape[1:]), tree)


# A horizon of at most this many checkpoint blocks is differentiated without checkpointing: its residuals
# fit in memory (the default 0.5 s horizon, 50 blocks of 100 periods: the whole default run's peak resident
# memory 1.28 GB against 1.22 GB checkpointed; 1e4 periods x 16 realizations take 971 MiB,
# docs/performance.md), its gradient compiles 3-4 s faster and runs 5-11 % faster (no forward recomputed;
# benchmarks/compile_time.py --block): the default run 288 s against 324 s on a 2-core AMD EPYC.
SHORT_HORIZON_BLOCKS = 50


def _checkpoint_block(block: int, config) -> int:
    """The rollout checkpoint block [periods] for a stage: `block`, or 0 (none) for a short horizon."""
    return block if config.n_periods > SHORT_HORIZON_BLOCKS * block else 0


@functools.lru_cache(maxsize=64)
def _jacobian_map(config, objective, fields, block, mesh, chunk):
    """ElementMap of (Terms, jacobian rows) per (gains, plant, key) element; cached per setting."""
    return parallel.element_map(lambda g, p, k: realization_jacobian(g, p, k, config, objective, fields, block),
                                mesh, chunk)


@functools.lru_cache(maxsize=64)
def _gn_map(config, objective, free, transforms, fields, mesh, chunk):
    """ElementMap of (Terms, g, H, metric gradients) per (z, plant, key) element (gauss_newton.py)."""
    return parallel.element_map(lambda z, p, k: realization_gn(z, p, k, config, objective, free, transforms, fields),
                                mesh, chunk)


@functools.lru_cache(maxsize=64)
def _terms_map(config, objective, mesh, chunk):
    return parallel.element_map(lambda g, p, k: realization_terms(g, p, k, config, objective), mesh, chunk)


@functools.partial(jax.jit, static_argnames=("transforms",))
def _gains_of(z, *, transforms):
    return jax.vmap(lambda zz: from_unconstrained(zz, dict(transforms)))(z)  # (R,) leaves


@functools.partial(jax.jit, static_argnames=("transforms", "objective", "opt", "clip_norm", "risk", "reqs", "q", "rho",
                                              "fields", "shape", "scenarios"))
def _update(z, opt_state, lam, scale, on, terms, jac, *, transforms, objective, opt, clip_norm, risk, reqs, q, rho, fields,
            shape, scenarios=0):
    """From the elements' terms and jacobian rows, the first R x B of them restart-major (shape = (R, B)):
    (z', opt_state', risk (R,), constraints (R, m), |grad_z| (R,), diverged (R,)). The risk is over
    all but the last `scenarios` realizations (`_scopes`). One program whatever the number of devices
    (parallel.py)."""
    terms, jac = _split(terms, *shape), _split(jac, *shape)
    tr = dict(transforms)
    main = _risk_part(terms, scenarios)
    f = risk_value(main.loss, risk)
    c = _constraints(terms, reqs, objective, q, scenarios)
    on_cols = lambda w, cols: jnp.zeros(terms.loss.shape, w.dtype).at[:, cols].set(w)  # (R, B) weights
    # d/d gains of  risk + sum_j psi(c_j): fixed weights on the per-realization rows (risk.py)
    coef = [(on_cols(risk_weights(main.loss, risk), slice(0, -scenarios) if scenarios else slice(None)), 0)]
    for j, (r, cols, qq) in enumerate(_scopes(reqs, q, scenarios)):
        g = _constraint_metric(_cols(terms, cols), r, objective)
        a = on * jnp.maximum(0.0, lam[:, j] + rho * c[:, j])  # d psi / d c (on: 0 before requirements_from)
        coef.append((on_cols(a[:, None] * quantile_weights(g, qq) / constraint_quantile(g, qq)[:, None], cols),
                     1 + fields.index(r.field)))  # d c / d g_i
    g_gains = jax.tree.map(lambda J: sum(jnp.sum(wt * J[..., row], axis=1) for wt, row in coef), jac)
    mask = _free_mask(jax.tree.map(lambda a: a[0], z), transforms)

    def update(z_r, g_r, st_r, scale_r):
        _, vjp = jax.vjp(lambda zz: from_unconstrained(zz, tr), z_r)
        (g_z,) = vjp(g_r)
        g_z = jax.tree.map(lambda g, fr: jnp.where(fr, g, 0.0), g_z, mask)
        g_z = held_at_bounds(z_r, g_z, tr)
        norm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(g_z)))
        if clip_norm > 0:
            g_z, _ = optax.clip_by_global_norm(clip_norm).update(g_z, optax.EmptyState())
        upd, st_r = opt.update(g_z, st_r, z_r)
        z_new = optax.apply_updates(z_r, jax.tree.map(lambda u: scale_r * u, upd))
        z_new = project(jax.tree.map(lambda new, old, fr: jnp.where(fr, new, old), z_new, z_r, mask), tr)
        return z_new, st_r, norm

    z_new, opt_state, norm = jax.vmap(update)(z, g_gains, opt_state, scale)
    return z_new, opt_state, f, c, norm, jnp.sum(main.diverged, axis=1)


@functools.partial(jax.jit, static_argnames=("transforms", "free", "objective", "opt", "risk", "reqs", "q", "rho",
                                              "fields", "shape", "scenarios"))
def _update_gn(z, opt_state, lam, scale, on, terms, g_el, H_el, mg_el, *, transforms, free, objective, opt, risk, reqs,
               q, rho, fields, shape, scenarios=0):
    """`_update` for the Gauss-Newton optimizer (gauss_newton.py): from the elements' terms, z-gradients
    g_el (E, d), Hessians H_el (E, d, d) and metric gradients mg_el (E, m, d), the batch's g and H per
    restart (risk weights, and each requirement's augmented-Lagrangian gradient and curvature), then
    `gn_step`. Returns what `_update` returns."""
    terms, g_el, H_el, mg_el = (_split(t, *shape) for t in (terms, g_el, H_el, mg_el))
    tr = dict(transforms)
    main = _risk_part(terms, scenarios)
    f = risk_value(main.loss, risk)
    c = _constraints(terms, reqs, objective, q, scenarios)
    on_cols = lambda w, cols: jnp.zeros(terms.loss.shape, w.dtype).at[:, cols].set(w)  # (R, B) weights
    w = on_cols(risk_weights(main.loss, risk), slice(0, -scenarios) if scenarios else slice(None))
    G = jnp.einsum("rb,rbd->rd", w, g_el)
    H = jnp.einsum("rb,rbde->rde", w, H_el)
    for j, (r, cols, qq) in enumerate(_scopes(reqs, q, scenarios)):
        gm = _constraint_metric(_cols(terms, cols), r, objective)
        dc = jnp.einsum("rb,rbd->rd", on_cols(quantile_weights(gm, qq) / constraint_quantile(gm, qq)[:, None], cols),
                        mg_el[:, :, fields.index(r.field), :])  # d c / d z
        act = lam[:, j] + rho * c[:, j]
        G = G + (on * jnp.maximum(0.0, act))[:, None] * dc  # d psi / d z
        H = H + (on * rho * (act > 0))[:, None, None] * dc[:, :, None] * dc[:, None, :]
    lo = jnp.asarray([tr[n].z_low if tr[n].kind in ("box", "box_log") else -jnp.inf for n in free])
    hi = jnp.asarray([tr[n].z_high if tr[n].kind in ("box", "box_log") else jnp.inf for n in free])
    zf = jnp.stack([getattr(z, n) for n in free], axis=-1)  # (R, d)
    zf_new = jax.vmap(lambda a, g, h, sc: gn_step(a, g, h, lo, hi, sc, opt.damping))(zf, G, H, scale)
    z_new = z._replace(**{n: zf_new[:, i] for i, n in enumerate(free)})
    norm = jnp.sqrt(jnp.sum(jnp.where(jax.vmap(held, in_axes=(0, 0, None, None))(zf, G, lo, hi), 0.0, G) ** 2, axis=1))
    return z_new, opt_state, f, c, norm, jnp.sum(main.diverged, axis=1)


@functools.partial(jax.jit, static_argnames=("objective", "risk", "reqs", "q", "shape", "scenarios"))
def _val_reduce(terms, *, objective, risk, reqs, q, shape, scenarios=0):
    """(risk (R,), constraints (R, m), diverged (R,)) of the validation elements' terms (shape = (R, B));
    risk and diverged over all but the last `scenarios` realizations."""
    terms = _split(terms, *shape)
    main = _risk_part(terms, scenarios)
    return (risk_value(main.loss, risk), _constraints(terms, reqs, objective, q, scenarios),
            jnp.sum(main.diverged, axis=1))


class _Layout(NamedTuple):
    """B elements for each of R running restarts (restart-major), padded to a multiple of devices x
    chunk, as host arrays."""

    plants: object  # PlantParams, (E,) numpy leaves
    keys: np.ndarray  # (E, 2)
    owner: np.ndarray  # (E,) restart of each element
    R: int  # restarts laid out (the running ones)
    B: int

    def gains(self, gains_r):
        return jax.tree.map(lambda a: np.asarray(a)[self.owner], gains_r)


def _layout(real: Realizations, rows: tuple, mesh, chunk: int) -> _Layout:
    """The layout of the restarts `rows` (indices into the R restarts)."""
    B, R = int(np.shape(real.keys)[0]), len(rows)
    idx = parallel.pad_index(R * B, parallel.padded(R * B, mesh, chunk))
    per = np.tile(np.arange(B), R)[idx]
    return _Layout(jax.tree.map(lambda a: np.asarray(a)[per], real.plants), np.asarray(real.keys)[per],
                   np.repeat(np.asarray(rows), B)[idx], R, B)


def _explore(z0, transforms, static_tr, real: Realizations, config, objective, risk, mesh, chunk, generations: int,
             sigma0: float, seed: int, log, n_islands: int = 1):
    """(z0 moved to the best point of `generations` of CMA-ES on the risk over `real` at `config`,
    record) (tuning/explore.py). Candidates are evaluated as one batch of (candidate x realization)
    elements, as the validation is."""
    from .explore import explore, islands
    free = [k for k in z0._fields if k in transforms]
    B = int(np.shape(real.keys)[0])
    fmap = _terms_map(config, objective, mesh, chunk)
    reduce = functools.partial(_val_reduce, objective=objective, risk=risk, reqs=(), q=1.0)
    lay = functools.lru_cache(maxsize=None)(lambda n: _layout(real, tuple(range(n)), mesh, chunk))

    def rows_z(rows):
        cols = dict(zip(free, np.asarray(rows, np.float64).T))
        return type(z0)(**{k: cols[k] if k in cols else np.full(len(rows), float(v)) for k, v in z0._asdict().items()})

    def risk_rows(rows):
        L = lay(len(rows))
        terms = fmap(L.gains(_gains_of(rows_z(rows), transforms=static_tr)), L.plants, L.keys)
        return reduce(terms, shape=(len(rows), B))[0]

    best, record = explore(risk_rows, islands([float(getattr(z0, k)) for k in free], seed, n_islands, sigma0),
                           generations, log)
    z_best = project(jax.tree.map(lambda a: jnp.asarray(a[0]), rows_z([best])), transforms)
    return z_best, record


def restart_starts(z0, transforms, restarts: int, spread: float, seed: int):
    """(R,)-leaf z: z0 first, then R - 1 draws z0 + spread * N(0, 1) on the free gains (seed's stream 7)."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 7)
    out = {}
    for i, (name, v) in enumerate(z0._asdict().items()):
        v = jnp.full((restarts,), v, jnp.float64)
        if name in transforms and restarts > 1:
            d = spread * jax.random.normal(jax.random.fold_in(key, i), (restarts - 1,), jnp.float64)
            v = v.at[1:].add(d)
        out[name] = v
    return project(type(z0)(**out), transforms)


def autotune(gains0, plant, config, *, specs: dict[str, Range] = GAIN_SPECS, objective: Objective = Objective(),
             spec=None, sampling: str | None = None, n_train: int = 16, n_val: int = 16, seed: int = 0,
             train: Realizations | None = None, val: Realizations | None = None, iterations: int = 150,
             optimizer: optax.GradientTransformation | None = None, learning_rate: float = 0.1,
             freeze=(), bounds: dict | None = None, clip_norm: float = 1.0, patience: int = 40,
             validate_every: int = 1, checkpoint_dir: str | None = None, checkpoint_every: int = 5,
             resume: bool = True, rollout_checkpoint: int = 0, progress: bool = True,
             callback: Callable | None = None, risk="mean", requirements=(), quantile: float = 0.99,
             rho: float = 1.0, restarts: int = 1, spread: float = 0.5, stages=None, val_config=None,
             devices="auto", chunk: int = parallel.DEFAULT_CHUNK, smooth_quantizer: bool = True,
             time_budget: float | None = None, requirements_from: int = 0, risk_from: int = 0,
             prune_at: int = 0, explore: int = 0, explore_sigma: float = CMA_SIGMA0, explore_islands: int = 1,
             search_seed: int | None = None, stress: Realizations | None = None,
             scenarios: Realizations | None = None, log=None) -> TuneResult:
    """Tune `gains0` (a NamedTuple of scalar gains) by gradient descent on `objective`.

    Args:
      gains0: starting gains (e.g. the preset's, Table 1); specs: {field: Range} of its type.
      plant: nominal `PlantParams` (scalar leaves); config: `SimConfig` of the tuning rollouts (its
        duration is the tuning horizon; config.law must match the gains type).
      spec, sampling, n_train, n_val, seed: the realization sets `realizations.realization_set(spec,
        plant, seed, n, TRAIN / VALIDATION, sampling)` (spec None: `uncertainty.DEFAULT_SPEC`), unless
        `train` / `val` are given.
      iterations: optimizer steps (the total of `stages` when given); optimizer: any optax
        GradientTransformation, applied per restart (default Adam, learning_rate with a cosine decay
        over the iterations); the z-gradient is clipped by optax.clip_by_global_norm(clip_norm) first
        (clip_norm <= 0: no clipping). Or `gauss_newton.GaussNewton()`: a forward-mode pass per
        realization gives the z-gradient and the Gauss-Newton Hessian of its loss, and the step solves
        their damped system (gauss_newton.py; clip_norm and learning_rate unused).
      freeze: names of gains kept at their start; bounds: {name: (low, high)} narrowing its range.
      patience: stop after this many validations without a new best (0: never).
      risk: 'mean' | 'cvar:ALPHA' | 'worst' (risk.py), over the realizations' losses; the training
        minimises the mean before iteration `risk_from` (a tail risk then starts from the mean's
        optimum: the step scale is reset there, L-BFGS forgets its last gradient but keeps its curvature
        pairs, another optimizer restarts from its init), the selection on validation
        and patience (counted from `risk_from`) use `risk` throughout.
      requirements: 'NAME<=BOUND' strings or `Requirement`s, each to hold on a fraction `quantile` of
        the realizations, by an augmented Lagrangian of penalty `rho` (risk.py), from iteration
        `requirements_from` on (before it the risk alone is minimised and patience does not count).
      restarts, spread: R starting points, gains0 and R - 1 drawn around it (`restart_starts`).
      explore: generations of CMA-ES (tuning/explore.py, initial step explore_sigma [z units]) on the
        first stage's training risk (the mean before risk_from; requirements not included), forward
        only, before the gradient: its best point replaces gains0 as the restarts' centre (0: none).
        Its seconds count in time_budget and the history's elapsed; a resumed run does not repeat it.
        explore_islands: N searches share the first half of those generations, the best runs the rest
        (explore.explore; 1: a single search).
      search_seed: seed of the CMA-ES phase and of the restarts' draws (default `seed`): varies the
        search on the same realizations.
      prune_at: after this many iterations (0: never) the worse half of the restarts (ordered by
        their own best validation, as the selection orders them) stop; their rollouts are no longer
        computed, so each later iteration costs half as much. Once only: a second halving picked
        the wrong start on the measured default problem (docs/tuning.md).
      stages: ((SimConfig, iterations), ...) horizon schedule (default ((config, iterations),)).
      val_config: `SimConfig` of the validation rollouts (default: config).
      devices: 'auto' (every visible device) or N; chunk: realizations per vmap on a device.
      smooth_quantizer: gradient passes use the quantiser's additive-noise model (objective.py).
      time_budget: stop after this many seconds [s] of wall time (None: no limit).
      checkpoint_dir: write checkpoint.npz there every `checkpoint_every` iterations, at the end and on
        KeyboardInterrupt; with resume=True an existing checkpoint of the same settings is continued.
      rollout_checkpoint: block size B for `rollout(..., checkpoint_every=)` (memory of long horizons);
        a stage of at most SHORT_HORIZON_BLOCKS x B periods is not checkpointed (`_checkpoint_block`).
      stress: stress corners (`realizations.stress_set`) or None: after the loop the selected gains are
        run on them; if |u| exceeds a corner's u_max or the run diverges, validated iterates further
        down the selection order are run too (`_stress_pick`: the next STRESS_BATCH, then a gallop
        over the rest) and the best-ranked one found that fails no corner is selected instead (none:
        the best is kept). `TuneResult.stress_skipped` counts the distinct iterates of lower risk passed over;
        `TuneResult.stress_failed` lists the corners the selected gains fail.
      scenarios: constraint realizations (e.g. the stress corners the gains failed) or None. They join
        the training and the validation batch but not the risk: one more requirement for each, after
        `requirements`, says that on it |u| stays within its u_max and the run does not diverge
        (max_voltage on that realization alone, by the same augmented Lagrangian), so the selection
        prefers gains that keep them all (feasible first). A scenario that diverges inside the
        tuning horizon gives no gradient (as any diverged realization), only the selection's order:
        docs/tuning.md, "The repair pass".
      callback(k, record): called after iteration k with that iteration's record (dict).
    Returns a `TuneResult`; `history` holds every iteration, including those before a resume.
    """
    fields = type(gains0)._fields
    freeze = _check_names(freeze, fields, "freeze")
    _check_int("validate_every", validate_every, 1)
    _check_int("checkpoint_every", checkpoint_every, 1)
    _check_int("patience", patience, 0)
    _check_int("rollout_checkpoint", rollout_checkpoint, 0)
    _check_int("restarts", restarts, 1)
    _check_int("chunk", chunk, 1)
    _check_int("requirements_from", requirements_from, 0)
    _check_int("risk_from", risk_from, 0)
    _check_int("prune_at", prune_at, 0)
    _check_int("explore", explore, 0)
    _check_int("explore_islands", explore_islands, 1)
    if stages is None:
        _check_int("iterations", iterations, 1)
        stages = ((config, iterations),)
    stages = tuple((c, int(k)) for c, k in stages)
    for _, k in stages:
        _check_int("stage iterations", k, 1)
    iterations = sum(k for _, k in stages)
    for name, v in (("clip_norm", clip_norm), ("spread", spread)):
        if not math.isfinite(v):
            raise ValueError(f"{name} = {v!r} must be finite")
    if not (math.isfinite(explore_sigma) and explore_sigma > 0):
        raise ValueError(f"explore_sigma = {explore_sigma!r} must be finite and > 0 [z units]")
    if not (math.isfinite(rho) and rho > 0):
        raise ValueError(f"rho = {rho!r} must be finite and > 0")
    if not (0.0 < quantile <= 1.0):
        raise ValueError(f"quantile = {quantile!r} must be in (0, 1]")
    if optimizer is None and not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate = {learning_rate!r} must be finite and > 0")
    if time_budget is not None and not (math.isfinite(time_budget) and time_budget > 0):
        raise ValueError(f"time_budget = {time_budget!r} must be finite and > 0 [s]")
    risk = parse_risk(risk)
    risk_from = risk_from if risk.kind != "mean" else 0
    reqs = tuple(parse_requirement(r) for r in requirements)
    val_config = stages[-1][0] if val_config is None else val_config
    for c, _ in stages:
        objective.window_start(c)
    objective.window_start(val_config)
    transforms, start = make_transforms(gains0, specs, bounds, freeze)
    if not transforms:
        raise ValueError("every gain is frozen: nothing to tune")
    free = tuple(transforms)
    static_tr = tuple(transforms.items())
    if train is None or val is None:
        from jaxslider.uncertainty import DEFAULT_SPEC
        spec = DEFAULT_SPEC if spec is None else spec
    train = realization_set(spec, plant, seed, n_train, TRAIN, sampling) if train is None else train
    val = realization_set(spec, plant, seed, n_val, VALIDATION, sampling) if val is None else val
    explore_set = Realizations(smooth_quantiser(train.plants), train.keys) if smooth_quantizer else train
    n_scen = 0 if scenarios is None else int(np.shape(scenarios.keys)[0])
    if n_scen:  # the scenarios' requirements come last, one each (`_scopes`)
        reqs = reqs + tuple(Requirement("max_voltage", float(u)) for u in np.asarray(scenarios.plants.u_max))
        train, val = concat(train, scenarios), concat(val, scenarios)
    delay = max(max_delay(train), max_delay(val), max_delay(stress) if stress is not None else 0)
    widen = lambda c: c if c.max_delay >= delay else dataclasses.replace(c, max_delay=delay)
    stages = tuple((widen(c), k) for c, k in stages)
    val_config = widen(val_config)
    grad_train = Realizations(smooth_quantiser(train.plants), train.keys) if smooth_quantizer else train

    mesh = parallel.make_mesh(parallel.n_devices(devices))
    R = restarts
    layouts = functools.lru_cache(maxsize=None)(lambda rows: (_layout(grad_train, rows, mesh, chunk),
                                                              _layout(val, rows, mesh, chunk)))
    opt = optimizer if optimizer is not None else default_optimizer(float(learning_rate), iterations)
    metric_fields = _metric_fields(reqs)
    gauss_newton = isinstance(opt, GaussNewton)
    if gauss_newton:  # forward mode: per element the z-gradient and the Gauss-Newton Hessian (gauss_newton.py)
        jac_maps = [_gn_map(c, objective, free, static_tr, metric_fields, mesh, chunk) for c, _ in stages]
        updates = {r: functools.partial(_update_gn, transforms=static_tr, free=free, objective=objective, opt=opt, risk=r,
                                        reqs=reqs, q=float(quantile), rho=float(rho), fields=metric_fields,
                                        scenarios=n_scen)
                   for r in {parse_risk("mean"), risk}}
    else:
        jac_maps = [_jacobian_map(c, objective, metric_fields, _checkpoint_block(rollout_checkpoint, c), mesh, chunk)
                    for c, _ in stages]
        updates = {r: functools.partial(_update, transforms=static_tr, objective=objective, opt=opt,
                                        clip_norm=float(clip_norm), risk=r, reqs=reqs, q=float(quantile), rho=float(rho),
                                        fields=metric_fields, scenarios=n_scen)
                   for r in {parse_risk("mean"), risk}}
    val_map = _terms_map(val_config, objective, mesh, chunk)
    val_reduce = functools.partial(_val_reduce, objective=objective, risk=risk, reqs=reqs, q=float(quantile),
                                   scenarios=n_scen)

    def train_step(k, rows, z, opt_state, lam, scale, on):
        """One step of the running restarts `rows`: (z', opt_state') of all R (the others unchanged)
        and the (R,) risk, (R, m) constraints, |grad|, diverged count (NaN, inf, -1 for the others)."""
        lay, ix = layouts(rows)[0], np.asarray(rows)
        sub = lambda t: jax.tree.map(lambda a: np.asarray(a)[ix], t)
        per_element = lay.gains(z if gauss_newton else _gains_of(z, transforms=static_tr))
        out = jac_maps[stage_of[k]](per_element, lay.plants, lay.keys)  # (terms, jac) or (terms, g, H, mg)
        z_n, opt_n, f, c, norm, ndiv = updates[risk if k >= risk_from else parse_risk("mean")](
            sub(z), sub(opt_state), lam[ix], scale[ix], on, *out, shape=(lay.R, lay.B))
        put = lambda full, part: jax.tree.map(lambda a, b: _put(a, ix, b), full, part)
        return (put(z, z_n), put(opt_state, opt_n), _spread(f, ix, R, math.nan), _spread(c, ix, R, math.inf),
                _spread(norm, ix, R, math.nan), _spread(ndiv, ix, R, -1))

    def val_eval(rows, z):
        lay, ix = layouts(rows)[1], np.asarray(rows)
        terms = val_map(lay.gains(_gains_of(z, transforms=static_tr)), lay.plants, lay.keys)
        f, c, ndiv = val_reduce(terms, shape=(lay.R, lay.B))
        return _spread(f, ix, R, math.nan), _spread(c, ix, R, math.nan), _spread(ndiv, ix, R, -1)

    stage_of = np.repeat(np.arange(len(stages)), [k for _, k in stages])

    path = os.path.join(checkpoint_dir, CHECKPOINT_FILE) if checkpoint_dir else None
    resuming = bool(path and resume and os.path.exists(path))
    t_explore = time.perf_counter()
    search = seed if search_seed is None else int(search_seed)  # the searches' randomness, apart from the plants'
    z0 = to_unconstrained(start, transforms)
    explored = None
    if explore and not resuming:
        z0, explored = _explore(z0, transforms, static_tr, explore_set, stages[0][0], objective,
                                risk if risk_from == 0 else parse_risk("mean"), mesh, chunk, explore, explore_sigma,
                                search, log, explore_islands)
    # the loop's bookkeeping (restart selection, step rejection) is on the host in numpy: no small
    # eager XLA programs to compile in every process
    z = jax.tree.map(np.asarray, restart_starts(z0, transforms, R, float(spread), search))
    opt_init = lambda zz: jax.tree.map(np.asarray, _opt_init(zz, opt=opt))
    opt_state = opt_init(z)
    m = len(reqs)
    state = dict(k=0, best_key=[1, math.inf], best_val=math.inf, best_iter=-1, best_restart=0,
                 best=gains_dict(start), best_c=[math.nan] * m, since=0, stopped="", elapsed=0.0,
                 lam=[[0.0] * m for _ in range(R)], scale=[1.0] * R, best_train=[math.inf] * R,
                 best_c_train=[math.inf] * R, rejected=0, running=list(range(R)), best_key_r=[[1, math.inf]] * R,
                 validated=[])  # [key..., k, r, risk, c...] of every validated iterate (the stress check's order)
    if explored is not None:  # its seconds count in the budget
        state["elapsed"] = time.perf_counter() - t_explore
    z_good = z  # each restart's last accepted iterate (step rejection)
    hist = empty_history(fields)
    meta = fingerprint(gains0, plant, [repr(c) for c, _ in stages], specs, objective, train, val, freeze, bounds,
                       clip_norm, patience, validate_every, rollout_checkpoint, opt_state,
                       learning_rate if optimizer is None else None)
    meta.update(explore=int(explore), explore_sigma=float(explore_sigma), explore_islands=int(explore_islands),
                search_seed=search_seed if search_seed is None else search)  # None: seed's, which train covers
    meta.update(risk=str(risk), requirements=[str(r) for r in reqs], quantile=float(quantile), rho=float(rho),
                restarts=R, spread=float(spread), val_config=repr(val_config), chunk=chunk,
                smooth_quantizer=bool(smooth_quantizer),
                requirements_from=requirements_from, risk_from=risk_from, prune_at=prune_at)
    if resuming:
        pair, opt_state, state, hist = load_checkpoint(path, meta, _stack(z, z), opt_state, fields, state_fresh=state)
        z, z_good = _unstack(pair)
        if state["stopped"] in ("iterations", "budget"):  # a finished run may be given more iterations or time
            state["stopped"] = ""  # (the default learning-rate schedule then follows the new total)

    main_process = jax.process_index() == 0  # multi-host: one process writes and reports

    def save():
        if path and main_process:
            os.makedirs(checkpoint_dir, exist_ok=True)
            save_checkpoint(path, meta, _stack(z, z_good), opt_state, state, hist)

    t_start = time.perf_counter() - state["elapsed"]
    bar = None
    if progress and main_process:
        from tqdm.auto import tqdm
        bar = tqdm(total=iterations, initial=min(state["k"], iterations), desc="tune", unit="it", dynamic_ncols=True)
    try:
        while state["k"] < iterations and not state["stopped"]:
            k = state["k"]
            gains_k = _gains_lists(_gains_of(z, transforms=static_tr))
            lam = np.asarray(state["lam"], np.float64).reshape(R, m)
            scale = np.asarray(state["scale"], np.float64)
            on = k >= requirements_from
            if k == risk_from > 0:  # the tail risk starts from here: a new loss, so a fresh step (L-BFGS keeps
                # its curvature pairs: restarted from a plain gradient step the tail risk's first step left the
                # valley, docs/tuning.md; any other optimizer restarts from its init)
                opt_state = (jax.tree.map(np.asarray, forget_gradient(opt_state)) if isinstance(opt_state, LBFGSState)
                             else opt_init(z))
                z_good = z
                state.update(best_train=[math.inf] * R, scale=[1.0] * R)
            rows = tuple(state["running"])
            z_new, opt_new, loss, c_tr, gnorm, ndiv = train_step(k, rows, z, opt_state, lam, scale,
                                                                 np.float64(on))
            v_loss, v_c, v_div = [math.nan] * R, np.full((R, m), np.nan), [-1] * R
            validated = k % validate_every == 0
            if validated:
                v_loss, v_c, v_div = val_eval(rows, z)
                v_loss, v_div = v_loss.tolist(), v_div.tolist()
            loss, gnorm, ndiv = loss.tolist(), gnorm.tolist(), ndiv.tolist()
            c_max = np.max(c_tr, axis=1).tolist() if m else [math.inf] * R  # inf: no requirement to approach
            # step rejection: an iterate whose training risk rose above ACCEPT x the best so far, and
            # that did not bring the requirements closer either (its worst training constraint is no
            # lower than the best so far), is dropped: the restart halves its step scale and tries
            # again halfway back to its last accepted iterate (below); each accepted iterate grows the
            # scale again by GROW, up to 1 (a trust region on the step)
            accept = np.array([r in rows and (loss[r] <= ACCEPT * state["best_train"][r]
                                              or c_max[r] < state["best_c_train"][r]) for r in range(R)])
            # commit the iteration (all or nothing: an interrupt above leaves the previous state)
            # a rejected restart's next trial lies halfway back to its last accepted iterate (Armijo-type
            # backtracking along the projected step; the box is convex, so the midpoint is feasible), and
            # keeps the optimizer state of that iterate's update: no gradient pass re-evaluates it
            z_good = _select(accept, z, z_good)
            z = _select(accept, z_new, jax.tree.map(lambda a, b: 0.5 * (a + b), z_good, z))
            opt_state = _select(accept, opt_new, opt_state)
            for r in rows:
                if accept[r]:
                    state["best_train"][r] = min(state["best_train"][r], loss[r])
                    state["best_c_train"][r] = min(state["best_c_train"][r], c_max[r])
                    state["scale"][r] = min(1.0, state["scale"][r] * GROW)
                else:
                    state["scale"][r] *= 0.5
                    state["rejected"] += 1
            if validated:
                lam_h = np.asarray(state["lam"]).reshape(R, m)  # multipliers move only where the iterate was kept
                state["lam"] = np.where(accept[:, None] & on, update_multiplier(lam_h, v_c, rho), lam_h).tolist()
                improved = False
                for r in rows:
                    worst_c = float(np.max(v_c[r])) if m else -math.inf
                    key = [0, v_loss[r]] if worst_c <= 0 else [1, worst_c]
                    if math.isfinite(key[1]):
                        state["validated"].append(key + [k, r, v_loss[r]] + v_c[r].tolist())
                    if math.isfinite(key[1]) and key < state["best_key_r"][r]:
                        state["best_key_r"][r] = key
                    if math.isfinite(key[1]) and key < state["best_key"]:
                        state.update(best_key=key, best_val=v_loss[r], best_iter=k, best_restart=r,
                                     best={n: gains_k[n][r] for n in fields}, best_c=v_c[r].tolist())
                        improved = True
                if improved or k < max(requirements_from, risk_from):  # patience counts once risk and requirements act
                    state["since"] = 0
                else:
                    state["since"] += 1
                    if patience and state["since"] >= patience:
                        state["stopped"] = "patience"
            if k + 1 == prune_at and len(rows) > 1:  # the worse half of the restarts stop
                order = sorted(rows, key=lambda r: state["best_key_r"][r])
                state["running"] = sorted(order[:-(-len(rows) // 2)])
            state["k"] = k + 1
            state["elapsed"] = time.perf_counter() - t_start
            if time_budget is not None and state["elapsed"] >= time_budget and not state["stopped"]:
                state["stopped"] = "budget"
            record = dict(iteration=k, train_loss=loss, val_loss=v_loss, grad_norm=gnorm, train_diverged=ndiv,
                          val_diverged=v_div, elapsed=state["elapsed"], val_constraints=v_c[state["best_restart"]].tolist(),
                          accepted=[int(a) for a in accept])
            for name in HIST_SCALARS:
                hist[name].append(record[name])
            for name in fields:
                hist["gains"][name].append(gains_k[name])
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=f"{np.nanmin(loss):.4g}", val=f"{np.nanmin(v_loss + [math.inf]):.4g}",
                                best=f"{state['best_val']:.4g}", refresh=False)
            if state["k"] % checkpoint_every == 0:
                save()
            if callback is not None:
                callback(k, {**record, "gains": gains_k})
    except KeyboardInterrupt:
        save()
        raise
    finally:
        if bar is not None:
            bar.close()
    if not state["stopped"]:
        state["stopped"] = "iterations"
    save()
    gains_type = type(gains0)
    skipped, unchecked, failed, unchecked_failed = 0, state["best_val"], (), ()
    unchecked_best, runner_up = dict(state["best"]), None
    if stress is not None and state["validated"]:
        bad_of = {}  # (k, r) -> (G,) corners failed

        def stress_failures(cands):  # (n,) corners failed by each candidate's gains
            G, n_c = int(np.shape(stress.keys)[0]), len(cands)
            cands = cands + cands[-1:] * (STRESS_BATCH - n_c if n_c > 1 else 0)  # one program per batch size
            lay = _layout(stress, tuple(range(len(cands))), mesh, chunk)
            g = gains_type(**{n: np.asarray([hist["gains"][n][c[2]][c[3]] for c in cands], np.float64) for n in fields})
            t = val_map(lay.gains(g), lay.plants, lay.keys)
            E = len(cands) * G
            bad = np.asarray(t.diverged)[:E] | ~(np.asarray(t.max_abs_u)[:E] <= np.asarray(lay.plants.u_max)[:E])
            bad = bad.reshape(len(cands), G)[:n_c]
            bad_of.update({(c[2], c[3]): b for c, b in zip(cands, bad)})
            return bad.sum(axis=1)
        # the best's path starts at its restart's first validated iterate (the CMA-ES point for restart 0):
        # if the path left the corners' stable region, its start may still keep them (the boundary search
        # then walks the line between the two)
        path_start = lambda best: min((e for e in state["validated"] if e[3] == best[3]), key=lambda e: e[2])
        gains_of = lambda c: tuple(hist["gains"][n][c[2]][c[3]] for n in fields)
        pick, skipped = _stress_pick(state["validated"], gains_of, stress_failures, path_start)
        failed = tuple(np.flatnonzero(bad_of[(pick[2], pick[3])]).tolist())
        first = min(state["validated"])  # the best before the check (rank 0 of the pick's order)
        unchecked_failed = tuple(np.flatnonzero(bad_of[(first[2], first[3])]).tolist())
        # rank 1, run on the corners whenever rank 0 fails one: a second target for the repair and the
        # boundary search where it fails one too (tune's `targets`)
        second = next((e for e in sorted(state["validated"]) if gains_of(e) != gains_of(first)), None)
        if unchecked_failed and second is not None and bad_of.get((second[2], second[3]), np.zeros(1)).any():
            runner_up = (tuple(np.flatnonzero(bad_of[(second[2], second[3])]).tolist()), second[4],
                         {n: hist["gains"][n][second[2]][second[3]] for n in fields})
        if skipped:
            k_p, r_p = pick[2], pick[3]
            state.update(best_key=pick[:2], best_val=pick[4], best_iter=k_p, best_restart=r_p, best_c=pick[5:],
                         best={n: hist["gains"][n][k_p][r_p] for n in fields})
    to_gains = lambda d: gains_type(**{k: jnp.asarray(d[k], jnp.float64) for k in fields})
    r = state["best_restart"]
    final = jax.tree.map(lambda a: jnp.asarray(a[r]), _gains_of(z, transforms=static_tr))
    best_c = tuple(float(c) for c in state["best_c"])
    return TuneResult(gains=to_gains(state["best"]), best_val_loss=state["best_val"], best_iteration=state["best_iter"],
                      final_gains=final, history=_history_arrays(hist, r, m), stopped=state["stopped"], free=free,
                      best_restart=r, feasible=all(c <= 0 for c in best_c), val_constraints=best_c,
                      multipliers=tuple(np.asarray(state["lam"]).reshape(R, m)[r].tolist()), explored=explored,
                      stress_skipped=skipped, val_loss_unchecked=unchecked, stress_failed=failed,
                      unchecked_gains=to_gains(unchecked_best), unchecked_failed=unchecked_failed,
                      **({} if runner_up is None else dict(runner_up_failed=runner_up[0], runner_up_val=float(runner_up[1]),
                                                           runner_up=to_gains(runner_up[2]))))


def _stress_pick(validated: list, gains_of: Callable, failures: Callable, anchor: Callable | None = None):
    """(entry, rank): the validated entry ([key..., k, r, ...]) to select and its rank among the distinct
    validated gains in selection order (rank 0: the best, selected if it fails no stress corner).
    Otherwise the best-ranked passing one found in at most three batches of STRESS_BATCH = b: ranks
    1 .. b (rank b replaced by the anchor's rank if it is further down: anchor(best entry) -> the
    entry the best's path started from, or None); then, if none passes, a gallop over the rest of the
    order (ranks 2b, 4b, 8b, ... and the last) and b ranks evenly spaced between the last failing one
    checked and the first passing one. Passing is not monotone in rank (measured: ranks 1, 2 failing,
    3 passing), hence the near ranks one by one. (best, 0) when none run passes. failures(entries) ->
    (n,) corners failed by each."""
    order, seen = [], set()
    for e in sorted(validated):
        g = gains_of(e)
        if g not in seen:
            seen.add(g)
            order.append(e)
    n, b = len(order), STRESS_BATCH

    def first_passing(ranks):
        ranks = [r for r in ranks if 0 < r < n]
        return next((r for r, f in zip(ranks, failures([order[r] for r in ranks]) if ranks else ()) if f == 0), None)

    if failures(order[:1])[0] == 0:
        return order[0], 0
    start = None if anchor is None else anchor(order[0])
    a = next((i for i, e in enumerate(order) if start is not None and gains_of(e) == gains_of(start)), 0)
    p = first_passing(range(1, b + 1) if a <= b else [*range(1, b), a])
    if p is None and n > b + 1:
        far = sorted({min(b * 2**j, n - 1) for j in range(1, b)} | {n - 1})[:b]
        p = first_passing(far)
        if p is not None:
            lo = max([b] + [r for r in far if r < p])
            p = first_passing(sorted({int(round(x)) for x in np.linspace(lo, p, b + 2)[1:-1]} - {lo, p})) or p
    return (order[0], 0) if p is None else (order[p], p)


def _spread(x, ix, R: int, fill) -> np.ndarray:
    """(R, ...) numpy: x's rows at ix, fill elsewhere."""
    x = np.asarray(x)
    out = np.full((R,) + x.shape[1:], fill, np.result_type(x.dtype, type(fill)))
    out[ix] = x
    return out


def _select(mask, a, b):
    """Per restart (leading axis R): a where mask, else b (numpy)."""
    m = np.asarray(mask)
    return jax.tree.map(lambda x, y: np.where(m.reshape((-1,) + (1,) * (np.ndim(x) - 1)), x, y), a, b)


def _put(full, ix, part) -> np.ndarray:
    """A numpy copy of `full` with the rows ix set to `part`."""
    out = np.array(full)
    out[ix] = np.asarray(part)
    return out


@functools.partial(jax.jit, static_argnames=("opt",))
def _opt_init(z, *, opt):
    """The optimizer's state of each restart ((R,) z leaves), one program."""
    return jax.vmap(opt.init)(z)


def _stack(a, b):
    return jax.tree.map(lambda x, y: np.stack([x, y]), a, b)


def _unstack(t):
    return jax.tree.map(lambda x: x[0], t), jax.tree.map(lambda x: x[1], t)


def _gains_lists(gains) -> dict:
    return {k: np.asarray(v, np.float64).tolist() for k, v in gains._asdict().items()}


def _check_names(names, fields, what: str) -> tuple:
    if isinstance(names, str):
        names = tuple(n.strip() for n in names.split(",") if n.strip())
    names = tuple(names)
    for n in names:
        if n not in fields:
            raise ValueError(f"{what}: unknown gain '{n}' (known: {', '.join(fields)})")
    return names


def _check_int(name, v, low):
    if isinstance(v, bool) or int(v) != v or v < low:
        raise ValueError(f"{name} = {v!r} must be an integer >= {low}")
