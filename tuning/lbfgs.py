"""L-BFGS as an optax GradientTransformation, for the tuner's loop (`autotune(optimizer=lbfgs())`).

The direction is the two-loop recursion (Nocedal & Wright, Algorithm 7.4) over the last `memory`
pairs s = z_k - z_{k-1}, y = g_k - g_{k-1}, with the initial scaling gamma = s'y / y'y of the
newest pair. A pair is stored only if s'y > CURVATURE * |s| |y| (the loss is not convex: a pair of
negative curvature would make the inverse-Hessian model indefinite; optax.scale_by_lbfgs stores it
with a negative weight). Without a stored pair (the first step, or after a reset) the step is the
gradient scaled so that its largest component is `first_step` [z units]; a direction that is not a
descent direction resets the memory and takes that step. Every step is capped to `max_step` in its
largest component (a trust region in z: one step changes a log-coordinate gain by at most
e^max_step). The step length is decided by the tuner's loop: an iterate whose training risk rose
above `autotune.ACCEPT` x its best is rejected and the step scale halved (a backtracking line
search), each accepted iterate grows it back.

Frozen gains get a zero gradient from the tuner and take no step: their s and y components are 0.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

CURVATURE = 1e-8  # a pair is kept when s'y > CURVATURE |s| |y|


class LBFGSState(NamedTuple):
    count: jax.Array  # () int, steps taken
    prev_z: jax.Array  # (d,) the parameters of the previous call
    prev_g: jax.Array  # (d,) their gradient
    s: jax.Array  # (memory, d) newest first
    y: jax.Array  # (memory, d)
    valid: jax.Array  # (memory,) bool


@functools.lru_cache(maxsize=None)
def lbfgs(memory: int = 10, first_step: float = 0.1, max_step: float = 1.0) -> optax.GradientTransformation:
    """L-BFGS direction with curvature-checked memory; first_step, max_step in z units (module docstring).
    One object per setting (the tuner's compiled steps take it as a static argument: a new object each
    call would compile them again in every run of a process)."""

    def init(params):
        z, _ = ravel_pytree(params)
        d = z.shape[0]
        return LBFGSState(jnp.zeros((), jnp.int32), z, jnp.zeros_like(z), jnp.zeros((memory, d), z.dtype),
                          jnp.zeros((memory, d), z.dtype), jnp.zeros((memory,), bool))

    def update(grads, state, params):
        g, unravel = ravel_pytree(grads)
        z, _ = ravel_pytree(params)
        s_new, y_new = z - state.prev_z, g - state.prev_g
        sy = s_new @ y_new
        keep = (state.count > 0) & (sy > CURVATURE * jnp.linalg.norm(s_new) * jnp.linalg.norm(y_new))
        push = lambda buf, v: jnp.where(keep, jnp.concatenate([v[None], buf[:-1]]), buf)
        S, Y = push(state.s, s_new), push(state.y, y_new)
        valid = jnp.where(keep, jnp.concatenate([jnp.ones((1,), bool), state.valid[:-1]]), state.valid)
        rho = jnp.where(valid, 1.0 / jnp.where(valid, jnp.sum(S * Y, axis=1), 1.0), 0.0)
        q, alphas = g, []
        for i in range(memory):  # newest first
            a = rho[i] * (S[i] @ q)
            q = q - a * Y[i]
            alphas.append(a)
        gamma = jnp.where(valid[0], (S[0] @ Y[0]) / jnp.maximum(Y[0] @ Y[0], 1e-300), 1.0)
        r = gamma * q
        for i in reversed(range(memory)):
            b = rho[i] * (Y[i] @ r)
            r = r + (alphas[i] - b) * S[i]
        gmax = jnp.maximum(jnp.max(jnp.abs(g)), 1e-300)
        plain = -g * (first_step / gmax)
        quasi = jnp.any(valid) & (r @ g > 0)  # -r is a descent direction
        d = jnp.where(quasi, -r, plain)
        valid = valid & quasi  # not a descent direction: forget the memory
        d = d * jnp.minimum(1.0, max_step / jnp.maximum(jnp.max(jnp.abs(d)), 1e-300))
        return unravel(d), LBFGSState(state.count + 1, z, g, S, Y, valid)

    return optax.GradientTransformation(init, update)


def forget_gradient(state: LBFGSState) -> LBFGSState:
    """The state with its curvature pairs kept but no previous point: the next update stores no pair.
    For a change of loss on the same parameters (autotune's switch to a tail risk): the pairs of the
    old loss model the curvature of the new one where the two share a valley, and a pair across the
    switch (y = g_new - g_old) would not be a curvature pair of either. Any leading (restart) axes."""
    return state._replace(count=jnp.zeros_like(state.count))
