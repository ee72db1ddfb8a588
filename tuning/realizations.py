"""Uncertainty realizations for tuning, drawn from the robustness study's uncertainty spec.

One uncertainty model for tuning and evaluation: every realization is a plant drawn from an
`UncertaintySpec` (`jaxslider/uncertainty.py`: the per-preset default, or a user's file) and a
sensor-noise key, made exactly as `jaxslider robustness` makes its own:

    k_plants, k_noise = jax.random.split(key)
    plants = uncertainty.sample_values(spec, base, k_plants, n, method)     # stacked PlantParams
    keys   = robustness.noise_keys(k_noise, n)                               # fold_in(k_noise, i)

with key = fold_in(PRNGKey(seed), TRAIN | VALIDATION) for the training and validation sets, and
key = PRNGKey(test_seed) for the held-out set, which is therefore the very sample that
``jaxslider robustness --seed TEST_SEED --realizations N`` evaluates (`robustness.study_keys`).

    train = realization_set(spec, base, seed, 8, TRAIN)
    test  = study_set(spec, base, test_seed, 64)
    corners = stress_set(spec, base, seed, 0.01)   # every field at its 1 % or 99 % quantile

The stress corners' noise keys come from the seed's STRESS stream.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from jaxslider import uncertainty
from jaxslider.plant import PlantParams
from jaxslider.robustness import noise_keys

# Disjoint streams of one seed: fold_in(PRNGKey(seed), which). The held-out set uses the study's
# split(PRNGKey(test_seed)) recipe instead, a different derivation, so it never equals either.
TRAIN, VALIDATION, STRESS = 0, 1, 2


class Realizations(NamedTuple):
    """A batch of uncertainty realizations: a plant and a sensor-noise key each."""

    plants: PlantParams  # (n,) float64 leaves
    keys: jax.Array  # (n, 2) uint32 PRNG keys


def realizations(spec: uncertainty.UncertaintySpec, base: PlantParams, key, n: int,
                 method: str | None = None) -> Realizations:
    """n realizations from one key, by the study's recipe (module docstring).

    spec: uncertainty spec; base: nominal plant (scalar leaves); method: 'random' | 'lhs' |
    'sobol' (None: the spec's). Raises `uncertainty.SpecError` naming a field whose draws fall
    outside its physical range.
    """
    _check_n(n)
    k_plants, k_noise = jax.random.split(key)
    values = uncertainty.sample_values(spec, base, k_plants, n, method)
    return Realizations(uncertainty.stack_plants(base, values, n), noise_keys(k_noise, n))


def realization_set(spec, base: PlantParams, seed: int, n: int, which: int = TRAIN,
                    method: str | None = None) -> Realizations:
    """The training (which=TRAIN) or validation realizations of a seed."""
    return realizations(spec, base, jax.random.fold_in(jax.random.PRNGKey(seed), which), n, method)


def study_set(spec, base: PlantParams, seed: int, n: int, method: str | None = None) -> Realizations:
    """The n realizations of ``jaxslider robustness --seed SEED --realizations N`` (held-out set)."""
    return realizations(spec, base, jax.random.PRNGKey(seed), n, method)  # robustness.study_keys(seed)


def stress_set(spec, base: PlantParams, seed: int, q: float) -> Realizations | None:
    """The stress corners of the spec (`uncertainty.stress_values`: each field at its q or 1 - q
    quantile, q in (0, 0.5)) with noise keys of the seed's STRESS stream; None for a spec without fields."""
    values = uncertainty.stress_values(spec, base, q)
    if not values:
        return None
    n = len(next(iter(values.values())))
    key = jax.random.fold_in(jax.random.PRNGKey(seed), STRESS)
    return Realizations(uncertainty.stack_plants(base, values, n), noise_keys(key, n))


def max_delay(real: Realizations) -> int:
    """Largest sampled computation delay [periods] (the rollout's delay line must hold it)."""
    return int(np.max(np.asarray(real.plants.delay)))


def concat(*sets: Realizations) -> Realizations:
    """One batch of several sets, in order."""
    return Realizations(*jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *sets))


def _check_n(n) -> int:
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"number of realizations = {n!r} must be an integer >= 1")
    return int(n)
