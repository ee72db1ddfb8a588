"""Uncertainty realizations for tuning: perturbed plants and sensor-noise keys.

A stop-gap until `jaxslider/uncertainty.py` (the robustness issue) exists: each realization
draws the parameters below independently and uniformly around the base plant; every other
field of `PlantParams` (sensor, delay, driver limit, friction, ...) is kept as it is.

    plants = sample_plants(base, key, n)        # PlantParams with (n,) leaves
    keys = sample_keys(key, n)                  # (n, 2) PRNG keys for the sensor noise
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxslider.plant import PlantParams

# name -> (kind, amount). 'rel': value * (1 + U(-a, a)); 'abs': value + U(-a, a).
# A few percent on the physical constants that the controller's nominal model also knows
# (it does not see the draw), and on the two ripple parameters that a real stage does not
# know well. Units of 'abs' amounts: those of the field (ripple_phase: rad; 0.3 rad ~ 5 % of 2 pi).
PERTURBATION: dict[str, tuple[str, float]] = {
    "m": ("rel", 0.05),
    "c": ("rel", 0.05),
    "R": ("rel", 0.05),
    "L": ("rel", 0.05),
    "a_hat": ("rel", 0.05),
    "b_hat": ("rel", 0.05),
    "k_hat": ("rel", 0.05),
    "w_scale": ("rel", 0.05),
    "ripple_amp": ("rel", 0.05),
    "ripple_phase": ("abs", 0.3),
}


class Realizations(NamedTuple):
    """A batch of uncertainty realizations: a plant and a sensor-noise key each."""

    plants: PlantParams  # (n,) leaves
    keys: jax.Array  # (n, 2) uint32 PRNG keys


def sample_plants(base: PlantParams, key, n: int, perturbation: dict | None = None) -> PlantParams:
    """n plants around `base` (scalar leaves), perturbed as `perturbation` (default `PERTURBATION`).

    Returns a `PlantParams` whose leaves are all (n,) float64 arrays (unperturbed fields repeated).
    Deterministic for a key; the draw of one field does not depend on which others are perturbed.
    """
    n = _check_n(n)
    spec = PERTURBATION if perturbation is None else perturbation
    unknown = [k for k in spec if k not in PlantParams._fields]
    if unknown:
        raise ValueError(f"unknown plant parameter '{unknown[0]}' in perturbation")
    out = {}
    for i, name in enumerate(PlantParams._fields):
        v = jnp.broadcast_to(jnp.asarray(getattr(base, name), jnp.float64), (n,))
        if name in spec:
            kind, amount = spec[name]
            u = jax.random.uniform(jax.random.fold_in(key, i), (n,), jnp.float64, -1.0, 1.0) * amount
            if kind == "rel":
                v = v * (1.0 + u)
            elif kind == "abs":
                v = v + u
            else:
                raise ValueError(f"perturbation kind '{kind}' for {name} is unknown (allowed: rel, abs)")
        out[name] = v
    return PlantParams(**out)


def sample_keys(key, n: int) -> jax.Array:
    """(n, 2) independent PRNG keys for the sensor noise of n realizations."""
    return jax.random.split(key, _check_n(n))


def realizations(base: PlantParams, key, n: int, perturbation: dict | None = None) -> Realizations:
    """n realizations (plants and noise keys) from one key."""
    k_plant, k_noise = jax.random.split(key)
    return Realizations(sample_plants(base, k_plant, n, perturbation), sample_keys(k_noise, n))


# Disjoint streams for the three uses of realizations: one seed gives all three.
TRAIN, VALIDATION, TEST = 0, 1, 2


def realization_set(base: PlantParams, seed: int, n: int, which: int = TRAIN,
                    perturbation: dict | None = None) -> Realizations:
    """The training (which=TRAIN), validation or held-out test realizations of a seed."""
    return realizations(base, jax.random.fold_in(jax.random.PRNGKey(seed), which), n, perturbation)


def _check_n(n) -> int:
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"number of realizations = {n!r} must be an integer >= 1")
    return int(n)
