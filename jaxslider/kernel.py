"""Generalized Gaussian kernel (Eq. 15-16) and the online shape identification (Section 5.3).

All functions are pure and differentiable in ``sigma`` and ``gamma`` everywhere, including
when the state sits exactly on a centre: ``||x - c||^gamma`` is computed from the squared
distance with the "double where" pattern, so neither the value nor any derivative is NaN.
"""
from __future__ import annotations

import functools
import numbers
import operator
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import digamma, gammaln

from .ranges import Range


def shape_factor(gamma):
    """g(gamma) = sqrt(Gamma(3/gamma) / Gamma(1/gamma)) (Eq. 16). gamma: () > 0."""
    return jnp.exp(0.5 * (gammaln(3.0 / gamma) - gammaln(1.0 / gamma)))


def _safe_pow(q, p):
    """q**p for q >= 0 with finite derivatives in q > 0 and in p; value 0 at q = 0."""
    pos = q > 0
    q_safe = jnp.where(pos, q, 1.0)
    return jnp.where(pos, jnp.exp(p * jnp.log(q_safe)), 0.0)


def _scaled_sq_distance(x, centres, scale):
    """scale ||x - x~_i||^2 for each centre: (N,). The squares are summed one coordinate at a time
    (the additions of a sum over the last axis, without an (N, d) intermediate and its reduction)."""
    d2 = functools.reduce(operator.add, [(x[j] - centres[:, j]) ** 2 for j in range(centres.shape[1])])
    return d2 * scale


@jax.custom_jvp
def _kernel_vector(x, centres, scale, p):
    """exp(-q^p) with q = scale ||x - x~_i||^2: Eq. 15 with scale = (g / sigma)^2 and p = gamma / 2.

    p == 1 (the Gaussian kernel, gamma = 2) is exp(-q): q^p = exp(p log q) costs a log and an exp
    per centre, most of the kernel's time. The branch is a `lax.cond` on the scalar p, taken at run
    time (both sides run only where p is batched under vmap); q is computed inside each branch so
    that the branch writes k(x) directly (a cond on a precomputed q costs two more (N,) copies).
    The derivative is that of exp(-_safe_pow(q, p)) on either side (d/dp needs log q even at p = 1).
    """
    gaussian = lambda x, c, s, p: jnp.exp(-_scaled_sq_distance(x, c, s))
    general = lambda x, c, s, p: jnp.exp(-_safe_pow(_scaled_sq_distance(x, c, s), p))
    return jax.lax.cond(p == 1.0, gaussian, general, x, centres, scale, p)


def _kernel_slopes(q, p, gaussian: bool):
    """(k, dk/dq, dk/dp) of k = exp(-q^p), each slope 0 at q = 0; gaussian: p == 1, q^p = q."""
    pos = q > 0
    q_safe = jnp.where(pos, q, 1.0)
    log_q = jnp.log(q_safe)  # dk/dp = -k q^p log q: needed on both sides
    qp = q_safe if gaussian else jnp.exp(p * log_q)
    k = jnp.exp(-jnp.where(pos, qp, 0.0))
    return k, jnp.where(pos, -k * qp * p / q_safe, 0.0), jnp.where(pos, -k * qp * log_q, 0.0)


@_kernel_vector.defjvp
def _kernel_vector_jvp(primals, tangents):
    x, centres, scale, p = primals
    dx, dc, ds, dp = tangents
    q, dq = jax.jvp(_scaled_sq_distance, (x, centres, scale), (dx, dc, ds))
    # the cond sees primal values only (the tangent is linear in dq, dp outside it), so reverse mode
    # transposes nothing inside the cond, also where vmap turns it into a select (p batched)
    k, dk_dq, dk_dp = jax.lax.cond(p == 1.0, functools.partial(_kernel_slopes, gaussian=True),
                                   functools.partial(_kernel_slopes, gaussian=False), q, p)
    return k, dk_dq * dq + dk_dp * dp


def generalized_gaussian(x, centres, sigma, gamma):
    """Kernel vector k(x) (Eq. 14-16).

    Args:
      x: (d,) state in normalised coordinates (see `controller.normalise_state`).
      centres: (N, d) dictionary x~_i in the same coordinates.
      sigma: () kernel width (the standard deviation of the matching distribution).
      gamma: () shape, > 0 (2: Gaussian, 1: Laplace).
    Returns:
      (N,) values kappa(x, x~_i) = exp(-(g(gamma) ||x - x~_i|| / sigma)^gamma), in (0, 1].
    """
    scale = (shape_factor(gamma) / sigma) ** 2  # q = (g ||x - x~|| / sigma)^2 = scale ||x - x~||^2
    # jax.checkpoint: reverse mode recomputes k(x) from (x, scale, p) rather than storing its (N,) slopes
    # and distances for every period (less memory traffic; forward values unchanged)
    kx = jax.checkpoint(_kernel_vector, prevent_cse=False)(x, centres, scale, 0.5 * gamma)  # Eq. 15
    # The barrier keeps k(x) one computed array: without it XLA rewrites the observer's k(x) . k(x)
    # = exp(-a) exp(-a) as exp(-2 a), one more exp per centre and period.
    return jax.lax.optimization_barrier(kx)


def kurtosis(gamma):
    """Kurtosis of the generalized Gaussian distribution of shape gamma (Eq. 40).

    K(gamma) = Gamma(5/gamma) Gamma(1/gamma) / Gamma(3/gamma)^2; K(2) = 3, K(1) = 6,
    K -> 1.8 as gamma -> inf. gamma: any shape > 0 (array).
    """
    u = 1.0 / gamma
    return jnp.exp(gammaln(5 * u) + gammaln(u) - 2 * gammaln(3 * u))


def dkurtosis_dinvgamma(gamma):
    """dK/d(1/gamma) = K (5 psi(5/gamma) + psi(1/gamma) - 6 psi(3/gamma)), > 0 (the denominator of Eq. 42)."""
    u = 1.0 / gamma
    return kurtosis(gamma) * (5 * digamma(5 * u) + digamma(u) - 6 * digamma(3 * u))


class ShapeState(NamedTuple):
    """Running moment estimates and the kernel shape they give (Section 5.3)."""

    count: jnp.ndarray  # () samples seen, including the prior's pseudo-samples
    mean: jnp.ndarray  # (d,) running mean of the normalised state
    m2: jnp.ndarray  # (d,) running 2nd central moment of each component
    m4: jnp.ndarray  # (d,) running 4th central moment of each component
    sigma: jnp.ndarray  # () kernel width in use
    gamma: jnp.ndarray  # () kernel shape in use


# the kurtosis phi of Eq. 40 from the per-component moments (docs/model.md, choice 6):
# 'component': mean over components of M4_j / M2_j^2 (each component's standardised kurtosis);
# 'pooled': mean_j M4_j / (mean_j M2_j)^2 (all components as draws of one scalar; before issue 14)
STATISTICS = ("component", "pooled")


class ShapeConfig(NamedTuple):
    """Static settings of the shape adaptation (PAPER-NOTES 6, 11; docs/model.md)."""

    adapt_sigma: bool = False  # Step 5: sigma <- sqrt(M2)
    adapt_gamma: bool = False  # Step 6: Eq. 42
    prior_count: float = 100.0  # weight of the initial (sigma0, gamma0) as pseudo-samples
    min_rate: float = 1e-4  # floor of the averaging rate 1/count: forgetting after 1/min_rate samples
    # gamma is kept in [gamma_min, gamma_max]: K(gamma) only spans (1.8, inf); gamma >= 1 keeps the
    # kernel's x-gradient bounded, |d kappa/dx| <= gamma g / sigma (docs/model.md, choice 6)
    gamma_min: float = 1.0
    gamma_max: float = 8.0
    statistic: str = "component"  # one of STATISTICS


# allowed ranges of the shape settings (the one check for --set, gains files and Python)
SHAPE_SPECS = {
    "prior_count": Range("samples", 0.0, low_open=False),
    "min_rate": Range("-", 0.0, 1.0, low_open=False, high_open=False),
    "gamma_min": Range("-", 0.0),
    "gamma_max": Range("-", 0.0),
}


def validate_shape(cfg: ShapeConfig) -> None:
    """Raise ValueError naming the first shape setting of the wrong type or outside its range."""
    for name in ("adapt_sigma", "adapt_gamma"):
        v = getattr(cfg, name)
        if not isinstance(v, (bool, np.bool_)):
            raise ValueError(f"shape.{name} = {v!r} must be true or false")
    if not isinstance(cfg.statistic, str) or cfg.statistic not in STATISTICS:
        raise ValueError(f"shape.statistic = {cfg.statistic!r} is unknown (allowed: {', '.join(STATISTICS)})")
    for name, rng in SHAPE_SPECS.items():
        v = getattr(cfg, name)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            raise ValueError(f"shape.{name} = {v!r} must be a number in {rng.describe()}")
        try:
            rng.check(f"shape.{name}", v)
        except OverflowError:
            raise ValueError(f"shape.{name} = {v} is too large (allowed: {rng.describe()})") from None
    if not cfg.gamma_max >= cfg.gamma_min:
        raise ValueError(f"shape.gamma_max = {cfg.gamma_max:g} is below shape.gamma_min = {cfg.gamma_min:g}")


def shape_init(sigma0, gamma0, dim: int, cfg: ShapeConfig) -> ShapeState:
    """Start the moment estimates at the distribution the initial (sigma0, gamma0) describe (Step 1)."""
    sigma0 = jnp.asarray(sigma0, jnp.float64)
    gamma0 = jnp.asarray(gamma0, jnp.float64)
    m2 = jnp.full((dim,), sigma0**2)  # each component a GG(sigma0, gamma0) (Eq. 39, m = 1)
    return ShapeState(
        count=jnp.asarray(cfg.prior_count, jnp.float64),
        mean=jnp.zeros((dim,), jnp.float64),
        m2=m2,
        m4=kurtosis(gamma0) * m2**2,  # Eq. 39 with m = 2
        sigma=sigma0,
        gamma=gamma0,
    )


def shape_update(state: ShapeState, x, eta_gamma, dt, cfg: ShapeConfig) -> ShapeState:
    """One control period of Section 5.3, Steps 2-6.

    Args:
      state: current estimates.
      x: (d,) newly observed state sample, normalised coordinates (Step 2).
      eta_gamma: () adaptation rate [1/s] (Eq. 42).
      dt: () time since the previous sample [s].
    Returns the new `ShapeState`. Moments M2_j, M4_j of each component x_j about its running mean
    are running averages with rate max(1/count, min_rate) (Step 3); the kurtosis phi (Eq. 40) is
    the mean of the components' M4_j / M2_j^2 ('component') or mean M4 / (mean M2)^2 ('pooled');
    sigma = sqrt(mean_j M2_j) (Step 5); 1/gamma follows Eq. 42 by one forward-Euler step of length dt.
    """
    count = state.count + 1.0
    rate = jnp.maximum(1.0 / count, cfg.min_rate)
    mean = state.mean + rate * (x - state.mean)
    dev = x - mean
    m2 = state.m2 + rate * (dev**2 - state.m2)  # Eq. 38-39, m = 1, per component
    m4 = state.m4 + rate * (dev**4 - state.m4)  # Eq. 38-39, m = 2, per component
    sigma = jnp.sqrt(jnp.mean(m2)) if cfg.adapt_sigma else state.sigma  # Step 5
    if cfg.adapt_gamma:
        if cfg.statistic == "component":
            phi = jnp.mean(m4 / m2**2)  # Eq. 40 (observed), each component standardised
        else:
            phi = jnp.mean(m4) / jnp.mean(m2) ** 2  # Eq. 40 (observed), components pooled
        g = state.gamma
        inv_g = 1.0 / g + dt * eta_gamma * (phi - kurtosis(g)) / dkurtosis_dinvgamma(g)  # Eq. 42
        inv_g = jnp.clip(inv_g, 1.0 / cfg.gamma_max, 1.0 / cfg.gamma_min)
        gamma = 1.0 / inv_g
    else:
        gamma = state.gamma
    return ShapeState(count, mean, m2, m4, sigma, gamma)
