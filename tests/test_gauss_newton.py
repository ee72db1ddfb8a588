"""The Gauss-Newton optimizer (tuning/gauss_newton.py): its residuals add up to the tuner's loss, its
forward-mode gradient agrees with the reverse-mode one, its Hessian with the Gauss-Newton matrix of
finite-difference Jacobians, its step with the exact solution of a quadratic, and `tune` runs with it.
Short horizons (0.02-0.05 s) keep this file to ~1 minute on 2 cores."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxslider import get_preset
from jaxslider.gains import GAIN_SPECS
from jaxslider.loop import rollout
from tuning.autotune import from_unconstrained, make_transforms, to_unconstrained
from tuning.gauss_newton import gn_step, realization_gn
from tuning.job import default_bounds, default_frozen
from tuning.objective import Objective, realization_terms, residual_vectors, smooth_quantiser, trajectory_terms

# a voltage limit the run exceeds, so every residual (tracking with its start-up, chatter, voltage) acts
OBJ = Objective(settle=0.005, startup_weight=0.25, w_chatter=0.1, w_voltage=10.0)


def _setup(duration=0.02):
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=duration)
    # the quantiser's additive-noise model, as in the tuner's gradient passes (a rounded y has no useful
    # derivative, and finite differences across its levels jump)
    plant = smooth_quantiser(plant._replace(u_max=jnp.asarray(0.05)))
    transforms, start = make_transforms(gains, GAIN_SPECS, default_bounds(cfg), default_frozen(cfg))
    return start, plant, cfg, transforms, to_unconstrained(start, transforms)


def test_the_residuals_norms_add_up_to_the_tuners_loss():
    gains, plant, cfg, _, _ = _setup()
    traj = rollout(gains, plant, cfg, jax.random.PRNGKey(3))
    terms = trajectory_terms(traj, plant.u_max, OBJ, cfg)
    norms = [float(jnp.linalg.norm(r)) for r in residual_vectors(traj, plant.u_max, OBJ, cfg)]
    assert not bool(terms.diverged) and all(n > 0 for n in norms[:3])  # tracking, chatter, voltage all act
    np.testing.assert_allclose(sum(norms), float(terms.loss), rtol=1e-12)
    np.testing.assert_allclose(norms[1], OBJ.w_chatter * float(terms.chatter), rtol=1e-12)


def test_forward_mode_gradient_equals_the_reverse_mode_one():
    """g of realization_gn (forward mode through `derivatives`) against jax.grad of the tuner's loss
    (reverse mode through the plant's hand-written custom_vjp): two independent derivative codes.
    The metric gradient (max_error) likewise."""
    _, plant, cfg, transforms, z = _setup()
    free, static = tuple(transforms), tuple(transforms.items())
    key = jax.random.PRNGKey(1)
    terms, g, H, mg = jax.jit(lambda z: realization_gn(z, plant, key, cfg, OBJ, free, static, ("max_error",)))(z)

    def rev(field):
        def f(zf):
            zz = z._replace(**{n: zf[i] for i, n in enumerate(free)})
            return getattr(realization_terms(from_unconstrained(zz, transforms), plant, key, cfg, OBJ), field)
        return np.asarray(jax.jit(jax.grad(f))(jnp.stack([getattr(z, n) for n in free])))

    ref = rev("loss")
    assert np.all(np.isfinite(ref)) and np.count_nonzero(ref) >= 10
    np.testing.assert_allclose(np.asarray(g), ref, rtol=1e-8, atol=1e-10 * np.max(np.abs(ref)))
    ref_m = rev("max_error")
    np.testing.assert_allclose(np.asarray(mg[0]), ref_m, rtol=1e-8, atol=1e-10 * np.max(np.abs(ref_m)))
    np.testing.assert_allclose(float(terms.loss), float(realization_terms(
        from_unconstrained(z, transforms), plant, key, cfg, OBJ).loss), rtol=1e-13)


def test_the_hessian_is_the_gauss_newton_matrix_of_finite_difference_jacobians():
    """H = sum_k J_k^T (I - r_k r_k^T / |r_k|^2) J_k / |r_k| with J_k from central differences of the
    residuals (step 1e-6 in z), against realization_gn's forward-mode H."""
    _, plant, cfg, transforms, z = _setup()
    free, static = tuple(transforms), tuple(transforms.items())
    key = jax.random.PRNGKey(2)
    _, g, H, _ = jax.jit(lambda z: realization_gn(z, plant, key, cfg, OBJ, free, static))(z)

    @jax.jit
    def res(zf):
        zz = z._replace(**{n: zf[i] for i, n in enumerate(free)})
        return residual_vectors(rollout(from_unconstrained(zz, transforms), plant, cfg, key), plant.u_max, OBJ, cfg)

    zf = np.array([float(getattr(z, n)) for n in free])
    h = 1e-6
    cols = []
    for i in range(zf.size):
        e = np.zeros_like(zf)
        e[i] = h
        rp, rm = res(jnp.asarray(zf + e)), res(jnp.asarray(zf - e))
        cols.append([(np.asarray(a) - np.asarray(b)) / (2 * h) for a, b in zip(rp, rm)])
    r0 = res(jnp.asarray(zf))
    H_fd = np.zeros((zf.size, zf.size))
    for k, r in enumerate(r0):
        r = np.asarray(r)
        f = np.linalg.norm(r)
        if f == 0:
            continue
        J = np.stack([c[k] for c in cols], axis=1)  # (n_k, d)
        P = np.eye(r.size) - np.outer(r, r) / f**2
        H_fd += J.T @ P @ J / f
    scale = np.max(np.abs(H_fd))
    assert scale > 0 and np.allclose(H, H.T, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(np.asarray(H), H_fd, rtol=0, atol=1e-5 * scale)
    assert np.min(np.linalg.eigvalsh(np.asarray(H))) >= -1e-10 * scale  # positive semi-definite


def test_the_step_solves_a_quadratic_and_holds_a_bound_the_gradient_pushes_against():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(4, 4))
    A = M @ M.T + 0.5 * np.eye(4)
    z_star = np.array([0.3, -0.2, 0.1, 0.4])
    z = np.zeros(4)
    g = A @ (z - z_star)
    inf = np.full(4, np.inf)
    step = lambda z, g, lo, hi: np.asarray(gn_step(jnp.asarray(z), jnp.asarray(g), jnp.asarray(A), jnp.asarray(lo),
                                                   jnp.asarray(hi), 1.0, 0.0))
    np.testing.assert_allclose(step(z, g, -inf, inf), z_star, rtol=1e-9)  # Newton's step (eps = 1e-12 max diag(H) aside)
    # coordinate 0 on its lower bound 0 with -g pointing below it (g_0 > 0): held; the rest solve A_ff d = -g_f
    assert g[0] > 0
    lo = np.array([0.0, -np.inf, -np.inf, -np.inf])
    out = step(z, g, lo, inf)
    assert out[0] == 0.0
    np.testing.assert_allclose(out[1:], -np.linalg.solve(A[1:, 1:], g[1:]), rtol=1e-9)
    # a step longer than the cap (1 in |dz|_inf) is shortened along its direction
    far = step(z, A @ (z - 10 * z_star), -inf, inf)
    np.testing.assert_allclose(far, 10 * z_star / np.max(np.abs(10 * z_star)), rtol=1e-9)


def test_tune_with_gauss_newton_lowers_the_loss_and_reports_its_optimizer(capsys):
    from tuning import tune
    # test_tuning.py's CLI_TUNE problem: its programs are in the run's cache when that file ran first
    rep = tune("realistic", optimizer="gn", iterations=4, restarts=2, explore=0, duration=0.03, horizon=0.02,
               settle=0.005, realizations=2, val_realizations=2, test_realizations=2, stress=0, repair=0,
               progress=False, checkpoint_dir=None)
    h = rep.result.history
    assert "Gauss-Newton" in capsys.readouterr().out
    assert float(np.min(h.train_loss[1:])) < float(h.train_loss[0])
    assert rep.result.best_val_loss <= float(h.val_loss[0])
