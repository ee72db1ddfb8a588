"""The tuning objective: tracking RMS over a batch of uncertainty realizations, plus penalties.

For one realization (a plant and a sensor-noise key, see `realizations.py`), with e = y - r the true
tracking error and the evaluation window t >= `settle`:

    loss = RMS_window(e) / length_scale                                  tracking
           (with startup_weight w > 0: sqrt(w MS_start(e) + (1 - w) MS_window(e)) / length_scale,
            MS_start over t < settle: w = settle / duration weighs the start-up as the evaluation
            run's whole-run RMS does, whatever the training horizon)
         + w_voltage  * RMS_run(max(|u| - u_max, 0)) / 1 V               voltage beyond the driver limit
         + w_chatter  * RMS_window(u_k - u_{k-1})   / 1 V                chattering
         + w_observer * RMS_run(max(|delta_hat| - delta_hat_bound, 0)) / 1 N   observer divergence

Default weights (`Objective`): with Table 1 on the realistic preset the tracking term is ~0.33
(0.33 um RMS) and chattering ~0.31 V, so w_chatter = 0.1 makes chattering a tenth of the loss at
the start: it cannot be traded for much tracking error, but it stops the tuner from buying
tracking with noise amplification (after tuning it is the larger part of the loss, see the
`jaxslider tune` report). The voltage and observer terms are zero in normal operation and only
push back near the driver limit or when the estimate runs away (|Delta| < 0.1 N on that preset).

u is the commanded voltage (before the driver's clip; a force [N] with an ideal force actuator),
u_max the plant's driver limit (`PlantParams.u_max`; inf: no penalty). The batch loss is the mean
over realizations. A realization is flagged `diverged` when any of y, u, delta_hat is not finite,
or max |e| > `diverge_error`, or max |delta_hat| > `diverge_delta_hat`; its loss is then replaced by
`diverged_loss` and (in `loss_and_grad`) its gradient by zero, so one bad draw cannot turn the
batch gradient into NaN.

    obj = Objective()                                    # static, hashable
    value = batch_loss(gains, train, config, obj)        # scalar; jax.grad gives a Gains
    value, grads, terms = loss_and_grad(gains, train, config, obj, checkpoint_every=250)
    terms, jac = realization_jacobian(gains, plant, key, config, obj, ("max_error",))  # rows: loss, max_error

Quantiser in gradient passes (`smooth_quantiser`): the realistic sensor rounds y to a 1 nm grid,
which makes the loss piecewise constant in y, so its gradient depends on which side of a level a
last-bit rounding falls (d loss / d K1 changed by 13 % at 1 s between two orders of the same
sum). The tuner's gradient passes therefore use the standard additive-noise model of a
quantiser (Widrow): rounding error as white noise of variance q^2/12, independent of y, folded
into the sensor's Gaussian noise (noise_std^2 + q^2/12, quantum 0). Every evaluation (validation,
held-out report, robustness) keeps the true quantiser.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxslider.loop import SimConfig, Trajectory, rollout

from .realizations import Realizations


@dataclass(frozen=True)
class Objective:
    """Weights and windows of the tuning loss (static: part of what is compiled)."""

    settle: float = 0.05  # [s] start of the evaluation window (tracking and chattering terms)
    length_scale: float = 1e-6  # [m] tracking RMS is measured in these units (1 um)
    w_voltage: float = 10.0  # [per V of RMS excess over u_max]
    w_chatter: float = 0.1  # [per V of RMS period-to-period change of u]
    w_observer: float = 1.0  # [per N of RMS excess of |delta_hat| over delta_hat_bound]
    delta_hat_bound: float = 1.0  # [N] (the realistic preset's |Delta| stays below 0.1 N)
    diverge_error: float = 1e-4  # [m] max |y - r| beyond which a realization has diverged
    diverge_delta_hat: float = 10.0  # [N] max |delta_hat| beyond which the observer has diverged
    diverged_loss: float = 1e3  # loss given to a diverged realization
    startup_weight: float = 0.0  # [-] weight of the mean square error before `settle` in the tracking term

    def __post_init__(self):
        for name in ("settle", "w_voltage", "w_chatter", "w_observer", "delta_hat_bound"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"objective {name} = {v!r} must be finite and >= 0")
        for name in ("length_scale", "diverge_error", "diverge_delta_hat", "diverged_loss"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"objective {name} = {v!r} must be finite and > 0")
        if not 0 <= self.startup_weight <= 1:
            raise ValueError(f"objective startup_weight = {self.startup_weight!r} must be in [0, 1]")

    def window_start(self, config: SimConfig) -> int:
        """Index of the first period of the evaluation window; ValueError if the run is too short."""
        i0 = int(math.ceil(self.settle / config.controller.dt - 1e-9))
        if i0 > config.n_periods - 2:
            raise ValueError(f"objective settle = {self.settle:g} s leaves fewer than 2 periods of a "
                             f"{config.duration:g} s run to evaluate")
        return i0


class Terms(NamedTuple):
    """Per-realization parts of the loss: () each, (B,) for a batch."""

    loss: jax.Array  # the realization's loss (diverged_loss if diverged)
    rms_error: jax.Array  # RMS of y - r over the window [m]
    max_error: jax.Array  # max |y - r| over the window [m]
    chatter: jax.Array  # RMS of u_k - u_{k-1} over the window [V]
    voltage_excess: jax.Array  # RMS of max(|u| - u_max, 0) over the run [V]
    max_abs_u: jax.Array  # max |u| over the run [V]
    observer_excess: jax.Array  # RMS of max(|delta_hat| - bound, 0) over the run [N]
    max_abs_delta_hat: jax.Array  # [N]
    diverged: jax.Array  # () bool


def safe_sqrt(ms):
    """sqrt(ms) for ms >= 0 with a finite (zero) gradient at 0 (double where)."""
    pos = ms > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, ms, 1.0)), 0.0)


def safe_rms(x, axis=-1):
    """sqrt(mean(x^2)) with a finite (zero) gradient where every x is 0."""
    return safe_sqrt(jnp.mean(x**2, axis=axis))


def trajectory_terms(traj: Trajectory, u_max, obj: Objective, config: SimConfig) -> Terms:
    """`Terms` of one realization's trajectory ((n_periods,) signals); u_max: () [V]."""
    i0 = obj.window_start(config)
    e = traj.y - traj.r
    e_w = e[i0:]
    u = traj.u
    du = jnp.diff(u[i0:])
    over_u = jnp.maximum(jnp.abs(u) - u_max, 0.0)
    over_dh = jnp.maximum(jnp.abs(traj.delta_hat) - obj.delta_hat_bound, 0.0)
    rms_error = safe_rms(e_w)
    chatter = safe_rms(du)
    v_excess = safe_rms(over_u)
    o_excess = safe_rms(over_dh)
    max_abs_dh = jnp.max(jnp.abs(traj.delta_hat))
    finite = jnp.all(jnp.isfinite(traj.y)) & jnp.all(jnp.isfinite(u)) & jnp.all(jnp.isfinite(traj.delta_hat))
    diverged = ~finite | (jnp.max(jnp.abs(e)) > obj.diverge_error) | (max_abs_dh > obj.diverge_delta_hat)
    track = rms_error
    if obj.startup_weight > 0 and i0 > 0:  # static: the start-up's share of the tracking term
        w = obj.startup_weight
        track = safe_sqrt(w * jnp.mean(e[:i0] ** 2) + (1 - w) * jnp.mean(e_w**2))
    loss = (track / obj.length_scale + obj.w_voltage * v_excess + obj.w_chatter * chatter
            + obj.w_observer * o_excess)
    loss = jnp.where(diverged, obj.diverged_loss, loss)
    return Terms(loss, rms_error, jnp.max(jnp.abs(e_w)), chatter, v_excess, jnp.max(jnp.abs(u)), o_excess,
                 max_abs_dh, diverged)


def residual_vectors(traj, u_max, obj: Objective, config: SimConfig) -> tuple:
    """The loss of `trajectory_terms` as a sum of Euclidean norms, loss = sum_k ||r_k|| (where not
    diverged): (tracking, chattering, voltage excess, observer excess) residual vectors, each the
    term's RMS argument scaled by its weight and 1 / sqrt(its length) (the Gauss-Newton tuner's
    residuals, gauss_newton.py). traj: any object with the (n_periods,) y, r, u, delta_hat."""
    i0 = obj.window_start(config)
    e = traj.y - traj.r
    e_w = e[i0:]
    if obj.startup_weight > 0 and i0 > 0:  # as trajectory_terms: sqrt(w MS_start + (1 - w) MS_window)
        w = obj.startup_weight
        track = jnp.concatenate([math.sqrt(w / i0) * e[:i0], math.sqrt((1 - w) / e_w.size) * e_w])
    else:
        track = e_w / math.sqrt(e_w.size)
    du = jnp.diff(traj.u[i0:])
    n = traj.u.size
    over_u = jnp.maximum(jnp.abs(traj.u) - u_max, 0.0)
    over_dh = jnp.maximum(jnp.abs(traj.delta_hat) - obj.delta_hat_bound, 0.0)
    return (track / obj.length_scale, obj.w_chatter * du / math.sqrt(du.size),
            obj.w_voltage * over_u / math.sqrt(n), obj.w_observer * over_dh / math.sqrt(n))


def realization_terms(gains, plant, key, config: SimConfig, obj: Objective, checkpoint_every: int = 0) -> Terms:
    """Roll out one realization (scalar plant leaves, one key) and return its `Terms`."""
    traj = rollout(gains, plant, config, key, checkpoint_every=checkpoint_every)
    return trajectory_terms(traj, plant.u_max, obj, config)


def batch_terms(gains, real: Realizations, config: SimConfig, obj: Objective, checkpoint_every: int = 0) -> Terms:
    """`Terms` with (B,) leaves for a batch of realizations, by jax.vmap over plants and keys."""
    f = lambda p, k: realization_terms(gains, p, k, config, obj, checkpoint_every)
    return jax.vmap(f)(real.plants, real.keys)


def batch_loss(gains, real: Realizations, config: SimConfig, obj: Objective, checkpoint_every: int = 0):
    """Mean loss over the realizations: a scalar, differentiable in `gains` (any gains pytree)."""
    return jnp.mean(batch_terms(gains, real, config, obj, checkpoint_every).loss)


def smooth_quantiser(plants):
    """Plants with the quantiser replaced by its additive-noise model: noise_std^2 + quantum^2 / 12,
    quantum 0 (module docstring). Any leaf shapes."""
    std = jnp.sqrt(plants.noise_std**2 + plants.quantum**2 / 12.0)
    return plants._replace(noise_std=std, quantum=jnp.zeros_like(plants.quantum))


def realization_jacobian(gains, plant, key, config: SimConfig, obj: Objective, metrics: tuple = (),
                         checkpoint_every: int = 0):
    """(Terms, J) of one realization: J has the type of gains with (1 + len(metrics),) leaves, the
    gradient of [loss, *(Terms field for each name in metrics)] (one reverse pass per row).

    Where the realization diverged, or any gradient is not finite, J is zero: its loss still counts.
    """
    def rows(g):
        t = realization_terms(g, plant, key, config, obj, checkpoint_every)
        return jnp.stack([t.loss] + [getattr(t, k) for k in metrics]), t

    jac, t = jax.jacrev(rows, has_aux=True)(gains)
    ok = ~t.diverged
    for leaf in jax.tree.leaves(jac):
        ok = ok & jnp.all(jnp.isfinite(leaf))
    return t, jax.tree.map(lambda a: jnp.where(ok, a, 0.0), jac)


def loss_and_grad(gains, real: Realizations, config: SimConfig, obj: Objective, checkpoint_every: int = 0):
    """(mean loss, its gradient (same type as gains), per-realization `Terms`).

    Gradients are taken per realization (vmap of value_and_grad) and the diverged ones, or any
    with a non-finite gradient, are replaced by zero before the mean: their loss still counts.
    """
    def one(g, p, k):
        t = realization_terms(g, p, k, config, obj, checkpoint_every)
        return t.loss, t

    (_, terms), grads = jax.vmap(jax.value_and_grad(one, has_aux=True), in_axes=(None, 0, 0))(
        gains, real.plants, real.keys)
    n = terms.loss.shape[0]
    ok = ~terms.diverged
    for g in jax.tree.leaves(grads):
        ok = ok & jnp.all(jnp.isfinite(g).reshape(n, -1), axis=1)
    mask = lambda g: jnp.where(ok.reshape((n,) + (1,) * (g.ndim - 1)), g, 0.0)
    grads = jax.tree.map(lambda g: jnp.sum(mask(g), axis=0) / n, grads)
    return jnp.mean(terms.loss), grads, terms
