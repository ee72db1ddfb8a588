"""Gradient-descent tuning of a gains pytree, in unconstrained coordinates, with optax.

    result = autotune(gains0, plant, config)                 # Adam, GAIN_SPECS, 8 + 8 realizations
    result.gains                                             # best on the validation set
    result.history.train_loss, result.history.gains["p4"]    # per iteration

Coordinates (`make_transforms`, from each gain's `Range` intersected with the user's bounds):
    (lo, inf),  lo = 0   x = exp(z)                       positive gains (log)
    (lo, inf),  lo != 0  x = lo + exp(z)
    (-inf, hi)           x = hi - exp(z)
    (lo, hi),   lo > 0   x = exp(log lo + (log hi - log lo) sigmoid(z))   (log-logistic)
    (lo, hi),   lo <= 0  x = lo + (hi - lo) sigmoid(z)                   (logistic: gamma1, gamma2, K*)
    (-inf, inf)          x = x0 + s z, s = max(|x0|, 1)
so every iterate lies inside its range (strictly, until float64 saturates at |z| ~ 36). A start on a closed bound of a bounded range
(gamma1 = 1) is moved inside by `BOUND_MARGIN` of the width; a start on a closed bound of a
half-line (K1 = 0) cannot be tuned in these coordinates: freeze it or start inside.

One iteration: loss and gradient on the fixed training realizations (diverged realizations
count with their penalty loss and zero gradient, see `objective.loss_and_grad`), chain rule to z,
frozen gains' gradients set to zero, clip_by_global_norm, the optimizer's update, frozen gains put
back. Every `validate_every` iterations the validation loss of the gains the gradient was taken at
is computed; the best are kept and the run stops after `patience` validations without improvement.
Everything is deterministic for a seed (full batch, no sampling during the run).

Checkpoints (`checkpoint_dir`/checkpoint.npz, atomic, no pickle) hold z, the optimizer state's
leaves (jax.tree flatten; restored into the treedef of a fresh opt.init), the best gains, the
early-stopping counters and the history: a resumed run ends with exactly the gains of an
uninterrupted one.
"""
from __future__ import annotations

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

from .checkpoint import (CHECKPOINT_FILE, HIST_INTS, HIST_SCALARS, empty_history, fingerprint, gains_dict,
                         load_checkpoint, save_checkpoint)
from .objective import Objective, batch_terms, loss_and_grad
from .sampling import TRAIN, VALIDATION, Realizations, realization_set

BOUND_MARGIN = 1e-3  # fraction of a bounded range's width by which a start on a closed bound is moved inside


# ---------------------------------------------------------------------------------------------
# Unconstrained coordinates


class Transform(NamedTuple):
    """x = forward(z) for one scalar gain; `kind` names the map (see the module docstring)."""

    kind: str  # 'log' | 'shift_log' | 'reflect_log' | 'loglogistic' | 'logistic' | 'affine'
    low: float
    high: float
    scale: float = 1.0  # 'affine' only

    def forward(self, z):
        lo, hi = self.low, self.high
        if self.kind == "log":
            return jnp.exp(z)
        if self.kind == "shift_log":
            return lo + jnp.exp(z)
        if self.kind == "reflect_log":
            return hi - jnp.exp(z)
        if self.kind == "loglogistic":
            return jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * jax.nn.sigmoid(z))
        if self.kind == "logistic":
            return lo + (hi - lo) * jax.nn.sigmoid(z)
        return lo + self.scale * z  # affine: low holds x0

    def inverse(self, x: float) -> float:
        lo, hi = self.low, self.high
        if self.kind == "log":
            return math.log(x)
        if self.kind == "shift_log":
            return math.log(x - lo)
        if self.kind == "reflect_log":
            return math.log(hi - x)
        if self.kind == "loglogistic":
            return _logit((math.log(x) - math.log(lo)) / (math.log(hi) - math.log(lo)))
        if self.kind == "logistic":
            return _logit((x - lo) / (hi - lo))
        return (x - lo) / self.scale


def _logit(p: float) -> float:
    return math.log(p) - math.log1p(-p)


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
        margin = BOUND_MARGIN * (hi - lo)
        x0 = min(max(x0, lo + margin), hi - margin)
        kind = "loglogistic" if lo > 0 else "logistic"
        return Transform(kind, lo, hi), x0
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


def from_unconstrained(z, transforms: dict[str, Transform]):
    """gains from z (traceable): free fields through their transform, frozen ones as they are."""
    return type(z)(**{k: transforms[k].forward(v) if k in transforms else v for k, v in z._asdict().items()})


# ---------------------------------------------------------------------------------------------
# History and result


class History(NamedTuple):
    """Per-iteration record, numpy arrays of length K (iterations done)."""

    iteration: np.ndarray  # (K,) int
    train_loss: np.ndarray  # (K,) training loss at the gains the step started from
    val_loss: np.ndarray  # (K,) validation loss at those gains (NaN where not validated)
    grad_norm: np.ndarray  # (K,) global norm of the z-gradient before clipping
    train_diverged: np.ndarray  # (K,) int, training realizations flagged diverged
    val_diverged: np.ndarray  # (K,) int (-1 where not validated)
    elapsed: np.ndarray  # (K,) [s] wall time since the (first) start, at the iteration's end
    gains: dict  # name -> (K,) gain values at which train_loss was computed


class TuneResult(NamedTuple):
    gains: object  # best on validation (same type as gains0)
    best_val_loss: float
    best_iteration: int
    final_gains: object  # where the optimizer ended
    history: History
    stopped: str  # 'iterations' | 'patience'
    free: tuple  # names of the tuned gains


def _history_arrays(h: dict) -> History:
    return History(**{k: np.asarray(h[k], dtype=np.int64 if k in HIST_INTS else np.float64) for k in HIST_SCALARS},
                   gains={k: np.asarray(v, np.float64) for k, v in h["gains"].items()})


# ---------------------------------------------------------------------------------------------
# The tuner


@functools.lru_cache(maxsize=None)
def default_optimizer(learning_rate: float = 0.03) -> optax.GradientTransformation:
    """optax.adam(learning_rate); one object per rate, so repeated runs reuse their compiled steps."""
    return optax.adam(learning_rate)


def _free_mask(z, transforms):
    names = dict(transforms)
    return type(z)(**{k: k in names for k in z._fields})


@functools.partial(jax.jit, static_argnames=("transforms", "config", "objective", "opt", "clip_norm", "block"))
def _train_step(z, opt_state, train, *, transforms, config, objective, opt, clip_norm, block):
    """One iteration in z: (z', opt_state', loss, |grad_z|, diverged count). transforms: ((name, T), ...)."""
    tr = dict(transforms)
    mask = _free_mask(z, transforms)
    gains = from_unconstrained(z, tr)
    loss, g_gains, terms = loss_and_grad(gains, train, config, objective, block)
    _, vjp = jax.vjp(lambda zz: from_unconstrained(zz, tr), z)
    (g_z,) = vjp(g_gains)
    g_z = jax.tree.map(lambda g, f: jnp.where(f, g, 0.0), g_z, mask)
    norm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(g_z)))
    if clip_norm > 0:  # optax.clip_by_global_norm, stateless: applied here so `opt` stays the user's object
        g_z, _ = optax.clip_by_global_norm(clip_norm).update(g_z, optax.EmptyState())
    updates, opt_state = opt.update(g_z, opt_state, z)
    z_new = optax.apply_updates(z, updates)
    z_new = jax.tree.map(lambda new, old, f: jnp.where(f, new, old), z_new, z, mask)
    return z_new, opt_state, loss, norm, jnp.sum(terms.diverged)


@functools.partial(jax.jit, static_argnames=("transforms", "config", "objective", "block"))
def _val_eval(z, val, *, transforms, config, objective, block):
    """(mean loss, diverged count) on the validation realizations at z."""
    t = batch_terms(from_unconstrained(z, dict(transforms)), val, config, objective, block)
    return jnp.mean(t.loss), jnp.sum(t.diverged)


def autotune(gains0, plant, config, *, specs: dict[str, Range] = GAIN_SPECS, objective: Objective = Objective(),
             n_train: int = 8, n_val: int = 8, seed: int = 0, train: Realizations | None = None,
             val: Realizations | None = None, iterations: int = 200,
             optimizer: optax.GradientTransformation | None = None, learning_rate: float = 0.03,
             freeze=(), bounds: dict | None = None, clip_norm: float = 1.0, patience: int = 30,
             validate_every: int = 1, checkpoint_dir: str | None = None, checkpoint_every: int = 5,
             resume: bool = True, rollout_checkpoint: int = 0, progress: bool = True,
             callback: Callable | None = None) -> TuneResult:
    """Tune `gains0` (a NamedTuple of scalar gains) by gradient descent on `objective`.

    Args:
      gains0: starting gains (e.g. the preset's, Table 1); specs: {field: Range} of its type.
      plant: base `PlantParams` (scalar leaves) the realizations perturb; config: `SimConfig` of the
        tuning rollouts (its duration is the tuning horizon; config.law must match the gains type).
      n_train, n_val, seed: realization sets `sampling.realization_set(plant, seed, n, TRAIN/VALIDATION)`,
        unless `train` / `val` are given.
      optimizer: any optax GradientTransformation (default Adam(learning_rate)); the z-gradient is
        clipped by optax.clip_by_global_norm(clip_norm) before it (clip_norm <= 0: no clipping).
      freeze: names of gains kept at their start; bounds: {name: (low, high)} narrowing its range.
      patience: stop after this many validations without a new best (0: never).
      checkpoint_dir: write checkpoint.npz there every `checkpoint_every` iterations, at the end and on
        KeyboardInterrupt; with resume=True an existing checkpoint of the same settings is continued.
      rollout_checkpoint: block size for `rollout(..., checkpoint_every=)` (memory of long horizons).
      callback(k, record): called after iteration k with that iteration's record (dict).
    Returns a `TuneResult`; `history` holds every iteration, including those before a resume.
    """
    fields = type(gains0)._fields
    freeze = _check_names(freeze, fields, "freeze")
    _check_int("iterations", iterations, 1)
    _check_int("validate_every", validate_every, 1)
    _check_int("checkpoint_every", checkpoint_every, 1)
    _check_int("patience", patience, 0)
    _check_int("rollout_checkpoint", rollout_checkpoint, 0)
    if not math.isfinite(clip_norm):
        raise ValueError(f"clip_norm = {clip_norm!r} must be finite")
    if optimizer is None and not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate = {learning_rate!r} must be finite and > 0")
    objective.window_start(config)
    transforms, start = make_transforms(gains0, specs, bounds, freeze)
    if not transforms:
        raise ValueError("every gain is frozen: nothing to tune")
    free = tuple(transforms)
    static_tr = tuple(transforms.items())
    train = realization_set(plant, seed, n_train, TRAIN) if train is None else train
    val = realization_set(plant, seed, n_val, VALIDATION) if val is None else val
    opt = optimizer if optimizer is not None else default_optimizer(float(learning_rate))
    step = functools.partial(_train_step, transforms=static_tr, config=config, objective=objective, opt=opt,
                             clip_norm=float(clip_norm), block=rollout_checkpoint)
    val_eval = functools.partial(_val_eval, transforms=static_tr, config=config, objective=objective,
                                 block=rollout_checkpoint)

    z = to_unconstrained(start, transforms)
    opt_state = opt.init(z)
    state = dict(k=0, best_val=math.inf, best_iter=-1, best=gains_dict(start), since=0, stopped="", elapsed=0.0)
    hist = empty_history(fields)
    meta = fingerprint(gains0, plant, config, specs, objective, train, val, freeze, bounds, clip_norm, patience,
                        validate_every, rollout_checkpoint, opt_state, learning_rate if optimizer is None else None)
    path = os.path.join(checkpoint_dir, CHECKPOINT_FILE) if checkpoint_dir else None
    if path and resume and os.path.exists(path):
        z, opt_state, state, hist = load_checkpoint(path, meta, z, opt_state, fields)
        if state["stopped"] == "iterations":  # a finished run may be given more iterations
            state["stopped"] = ""

    def save():
        if path:
            os.makedirs(checkpoint_dir, exist_ok=True)
            save_checkpoint(path, meta, z, opt_state, state, hist)

    t_start = time.perf_counter() - state["elapsed"]
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=iterations, initial=min(state["k"], iterations), desc="tune", unit="it", dynamic_ncols=True)
    try:
        while state["k"] < iterations and not state["stopped"]:
            k = state["k"]
            gains_k = gains_dict(from_unconstrained(z, transforms))
            z_new, opt_new, loss, gnorm, ndiv = step(z, opt_state, train)
            v_loss, v_div = math.nan, -1
            if k % validate_every == 0:
                v_loss, v_div = val_eval(z, val)
                v_loss, v_div = float(v_loss), int(v_div)
            loss, gnorm = float(loss), float(gnorm)
            # commit the iteration (all or nothing: an interrupt above leaves the previous state)
            z, opt_state = z_new, opt_new
            if not math.isnan(v_loss):
                if v_loss < state["best_val"]:
                    state.update(best_val=v_loss, best_iter=k, best=gains_k, since=0)
                else:
                    state["since"] += 1
                    if patience and state["since"] >= patience:
                        state["stopped"] = "patience"
            state["k"] = k + 1
            state["elapsed"] = time.perf_counter() - t_start
            record = dict(iteration=k, train_loss=loss, val_loss=v_loss, grad_norm=gnorm,
                          train_diverged=int(ndiv), val_diverged=v_div, elapsed=state["elapsed"])
            for name in HIST_SCALARS:
                hist[name].append(record[name])
            for name in fields:
                hist["gains"][name].append(gains_k[name])
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=f"{loss:.4g}", val=f"{v_loss:.4g}", best=f"{state['best_val']:.4g}",
                                refresh=False)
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
    to_gains = lambda d: gains_type(**{k: jnp.asarray(d[k], jnp.float64) for k in fields})
    return TuneResult(gains=to_gains(state["best"]), best_val_loss=state["best_val"], best_iteration=state["best_iter"],
                      final_gains=from_unconstrained(z, transforms), history=_history_arrays(hist),
                      stopped=state["stopped"], free=free)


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
