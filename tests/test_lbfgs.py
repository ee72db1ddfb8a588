"""tuning/lbfgs.py against closed forms: the minimiser of a quadratic, the first step's size, the
curvature check, and a run of the real tuner on a tiny problem."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tuning.lbfgs import lbfgs


def _run(opt, f, x0, steps):
    x, st = x0, opt.init(x0)
    g = jax.grad(f)
    for _ in range(steps):
        u, st = opt.update(g(x), st, x)
        x = optax.apply_updates(x, u)
    return x, st


def test_minimises_an_ill_conditioned_quadratic_to_its_closed_form():
    """f = 1/2 x'Ax - b'x, condition number 1e3, d = 6: x* = A^-1 b (numpy.linalg.solve). Unit steps
    of L-BFGS with memory >= d reach it to 1e-9 (gradient descent at its best fixed rate needs
    ~ cond x ln(1/tol) ~ 2e4 steps)."""
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    A = Q @ np.diag(np.logspace(0, 3, 6)) @ Q.T
    b = rng.standard_normal(6)
    x_star = np.linalg.solve(A, b)
    f = lambda x: 0.5 * x @ (jnp.asarray(A) @ x) - jnp.asarray(b) @ x
    x, st = _run(lbfgs(memory=10, max_step=100.0), f, jnp.zeros(6), 60)
    assert np.max(np.abs(np.asarray(x) - x_star)) <= 1e-9 * np.max(np.abs(x_star))
    assert bool(jnp.any(st.valid))


def test_first_step_and_step_cap_in_the_largest_component():
    f = lambda x: jnp.sum(jnp.asarray([1.0, -4.0]) * x)  # gradient (1, -4)
    opt = lbfgs(first_step=0.1, max_step=1.0)
    x0 = jnp.zeros(2)
    u, _ = opt.update(jax.grad(f)(x0), opt.init(x0), x0)
    np.testing.assert_allclose(np.asarray(u), [-0.025, 0.1], rtol=1e-15)  # -g scaled so max |step| = 0.1
    big = lbfgs(first_step=5.0, max_step=1.0)
    u, _ = big.update(jax.grad(f)(x0), big.init(x0), x0)
    assert float(jnp.max(jnp.abs(u))) == pytest.approx(1.0, rel=1e-15)


def test_a_pair_of_negative_curvature_is_not_stored():
    """f = -x^2 (concave): s'y = -2 s^2 < 0, no pair is kept, every step is the scaled gradient."""
    f = lambda x: -jnp.sum(x**2)
    x, st = _run(lbfgs(first_step=0.1), f, jnp.asarray([1.0]), 3)
    assert not bool(jnp.any(st.valid))
    assert float(x[0]) == pytest.approx(1.3, rel=1e-12)  # three steps of 0.1 away from the maximum


def test_the_tuner_runs_with_lbfgs_and_lowers_the_training_risk():
    from jaxslider import get_preset
    import dataclasses
    from tuning.autotune import autotune
    from tuning.objective import Objective
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.02)
    res = autotune(gains, plant, cfg, n_train=2, n_val=2, iterations=6, objective=Objective(settle=0.005), patience=0,
                   progress=False, optimizer=lbfgs(first_step=0.1), clip_norm=0.0,
                   freeze=("p1", "p2", "p3", "Delta_bar", "omega_f", "eta_gamma", "omega_dob", "omega_eso"))
    h = res.history
    assert np.all(np.isfinite(h.train_loss)) and h.train_loss[h.accepted].min() < h.train_loss[0]
    assert res.best_val_loss <= h.val_loss[0]


def test_an_unknown_optimizer_is_refused_in_one_line(capsys, tmp_path):
    from test_bad_input import refused
    from tuning import tune
    with pytest.raises(ValueError, match=r"^--optimizer = 'sgd' is unknown \(allowed: adam, lbfgs, gn\)$"):
        tune("realistic", optimizer="sgd")
    refused(capsys, ["tune", "--optimizer", "sgd", "--out", tmp_path / "never.json"], "--optimizer", "'sgd'",
            folder=tmp_path)


def test_forget_gradient_keeps_the_curvature_and_stores_no_pair_across_a_change_of_loss():
    """f1 = a/2 |x|^2 for 2 steps (a plain one, then Newton's onto 0 from the pair y = a s: the model's
    inverse Hessian is exactly I / a), then the loss becomes f2 = a/2 |x - c|^2 (the same Hessian):
    after `forget_gradient` the next step is Newton's, x -> c exactly, and the pair buffers are
    unchanged (no pair from g2 - g1); a fresh state instead takes the plain first step (max component
    first_step)."""
    from tuning.lbfgs import forget_gradient
    a, c = 40.0, jnp.asarray([0.3, -0.2, 0.05])
    f2 = lambda x: 0.5 * a * jnp.sum((x - c) ** 2)
    opt = lbfgs(memory=5, first_step=0.1, max_step=100.0)
    x, st = _run(opt, lambda x: 0.5 * a * jnp.sum(x**2), jnp.asarray([1.0, 2.0, -0.5]), 2)
    assert int(jnp.sum(st.valid)) >= 1
    u, st2 = opt.update(jax.grad(f2)(x), forget_gradient(st), x)
    np.testing.assert_allclose(np.asarray(x + u), np.asarray(c), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(st2.s), np.asarray(st.s))
    np.testing.assert_array_equal(np.asarray(st2.valid), np.asarray(st.valid))
    u0, _ = opt.update(jax.grad(f2)(x), opt.init(x), x)
    assert float(jnp.max(jnp.abs(u0))) == pytest.approx(0.1, rel=1e-12)
