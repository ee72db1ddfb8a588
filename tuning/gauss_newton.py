"""Gauss-Newton steps on the loss's residuals: `--optimizer gn`.

    opt = GaussNewton()                                     # autotune(optimizer=opt)
    terms, g, H, mg = realization_gn(z, plant, key, config, obj, free, transforms, fields)
    zf_new = gn_step(zf, g, H, lo, hi, scale, opt.damping)

The loss of one realization is a sum of Euclidean norms of residual vectors,
L_i(z) = sum_k ||r_ik(z)|| (`objective.residual_vectors`: tracking with its start-up weight,
chattering, voltage and observer excess). For one norm f = ||r||, grad f = J^T r / f, and its Hessian
without the residuals' own curvature (the sum of r_j Hess r_j) is (J^T J - grad f grad f^T) / f:
positive semi-definite, the projection of J^T J orthogonal to r, over f. J = dr/dz comes from forward
mode, one pass with d tangents (d free gains, 13 for tune's defaults; the plant's RK4 stages traced
by `SimConfig.forward_mode`, since their reverse-mode rule is a custom_vjp). At tune's 0.5 s horizon
that pass costs ~2.4 forward passes, less than the reverse-mode gradient's ~3.3, and it gives the
curvature with the gradient (`benchmarks/gauss_newton.py`, docs/tuning.md).

Over the batch (autotune's `_update_gn`): the risk's weights w_i (risk.py, fixed by the order of the
losses) give g = sum w_i grad L_i and H = sum w_i H_i; a requirement's augmented-Lagrangian term
psi(c) adds psi'(c) grad c to g and, where it acts (lambda + rho c > 0), rho grad c grad c^T to H (its
own Gauss-Newton curvature), grad c from the metric's forward-mode gradient. A diverged realization
(or a non-finite derivative) contributes no gradient and no curvature, as in the gradient pass.

The step (`gn_step`): (H + mu diag(H) + eps I) dz = -g over the coordinates not held at a bound of
their box (held: on the bound with -g pointing out, as `autotune.held_at_bounds`), mu = `damping`
(a Levenberg-Marquardt term; eps = 1e-12 max diag(H) keeps the solve defined where H is singular),
dz times the restart's step scale (autotune halves it on a rejected step and moves the trial halfway
back: its backtracking), capped at 1 in |dz|_inf as the other optimizers' steps, projected onto the box.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxslider.loop import SimConfig, rollout

from .objective import Objective, residual_vectors, trajectory_terms

STEP_CAP = 1.0  # |dz|_inf of one step [z units], as lbfgs.py's cap


class GaussNewton(NamedTuple):
    """The Gauss-Newton optimizer of autotune (`optimizer=GaussNewton()`); stateless."""

    damping: float = 1e-6  # mu, relative to diag(H) (Levenberg-Marquardt)

    def init(self, z):
        return optax.EmptyState()


class _Signals(NamedTuple):
    y: jax.Array
    r: jax.Array
    u: jax.Array
    delta_hat: jax.Array


def realization_gn(z, plant, key, config: SimConfig, obj: Objective, free: tuple, transforms: tuple,
                   fields: tuple = ()):
    """(Terms, g (d,), H (d, d), metric gradients (len(fields), d)) of one realization at z (the gains'
    z coordinates, scalar leaves; d = len(free), in that order): the loss's gradient and Gauss-Newton
    Hessian (module docstring) and the gradients of the Terms fields named in `fields`. Zero where
    the realization diverged or a derivative is not finite."""
    from .autotune import from_unconstrained
    cfg = dataclasses.replace(config, forward_mode=True)
    tr_map = dict(transforms)
    zf = jnp.stack([getattr(z, n) for n in free])

    def roll(zf):
        g = from_unconstrained(z._replace(**{n: zf[i] for i, n in enumerate(free)}), tr_map)
        t = rollout(g, plant, cfg, key)
        return _Signals(t.y, t.r, t.u, t.delta_hat)

    tangents = lambda f, x, dx: jax.vmap(lambda t: jax.jvp(f, (x,), (t,)), out_axes=(None, 0))(dx)
    sig, sig_dot = tangents(roll, zf, jnp.eye(zf.size))
    terms = trajectory_terms(sig, plant.u_max, obj, cfg)
    rs, Js = tangents(lambda s: residual_vectors(s, plant.u_max, obj, cfg), sig, sig_dot)  # Js[k]: (d, n_k)
    metric = lambda s: jnp.stack([getattr(trajectory_terms(s, plant.u_max, obj, cfg), f) for f in fields])
    mg = tangents(metric, sig, sig_dot)[1].T if fields else jnp.zeros((0, zf.size))  # (m, d)
    g, H = jnp.zeros(zf.size), jnp.zeros((zf.size, zf.size))
    for r, J in zip(rs, Js):
        f = jnp.sqrt(jnp.sum(r**2))
        pos = f > 0
        fs = jnp.where(pos, f, 1.0)
        gk = J @ r / fs
        g = g + jnp.where(pos, gk, 0.0)
        H = H + jnp.where(pos, (J @ J.T - jnp.outer(gk, gk)) / fs, 0.0)
    ok = ~terms.diverged & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(mg))
    return terms, jnp.where(ok, g, 0.0), jnp.where(ok, H, 0.0), jnp.where(ok, mg, 0.0)


def held(zf, g, lo, hi):
    """(d,) bool: the coordinates on a bound of their box with the descent direction -g pointing out."""
    return ((zf <= lo) & (g > 0)) | ((zf >= hi) & (g < 0))


def gn_step(zf, g, H, lo, hi, scale, damping: float):
    """The next z (d,) from zf (d,), the gradient g (d,) and Gauss-Newton Hessian H (d, d) of the
    batch's loss, the box [lo, hi] (d,) (+-inf: unbounded) and the step scale (); module docstring."""
    free = ~held(zf, g, lo, hi)
    both = free[:, None] & free[None, :]
    Hf = jnp.where(both, H, 0.0)
    d = jnp.diag(Hf)
    eps = 1e-12 * jnp.maximum(jnp.max(d), jnp.finfo(zf.dtype).tiny)
    A = Hf + jnp.diag(damping * d + eps + jnp.where(free, 0.0, 1.0))
    dz = -jnp.linalg.solve(A, jnp.where(free, g, 0.0)) * scale
    big = jnp.max(jnp.abs(dz))
    dz = dz * jnp.minimum(1.0, STEP_CAP / jnp.where(big > 0, big, 1.0))
    return jnp.clip(zf + dz, lo, hi)
