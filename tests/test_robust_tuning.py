"""Robust tuning (issue 12): risk measures and quantiles against their definitions, requirements
as constraints, the quantiser's noise model in the gradient, and 1 vs 2 devices bit for bit."""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslider import get_preset, uncertainty
from tuning.autotune import autotune
from tuning.objective import Objective, batch_terms, smooth_quantiser
from tuning.realizations import Realizations, realization_set
from tuning.risk import (Requirement, constraint_value, miss_bound, parse_requirement, parse_risk, quantile_weights,
                         realizations_to_check, requirement_quantile, risk_value, risk_weights, satisfied_fraction)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ------------------------------------------------------------------------------------------------
# Risk measures and quantiles


def _cvar_rockafellar_uryasev(losses, alpha):
    """CVaR_alpha = min_t t + sum max(L - t, 0) / ((1 - alpha) n); the minimum lies at one of the L."""
    n = len(losses)
    return min(t + np.sum(np.maximum(losses - t, 0.0)) / ((1 - alpha) * n) for t in losses)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 0.7, 0.75, 0.9])
def test_cvar_equals_the_rockafellar_uryasev_minimum_and_its_gradient_is_the_tail_weights(alpha):
    losses = np.array([1.0, 5.0, 3.0, 2.0, 4.0, 0.0, 7.0, 6.0, 2.5, 9.0])
    risk = parse_risk(f"cvar:{alpha}")
    assert float(risk_value(jnp.asarray(losses), risk)) == pytest.approx(_cvar_rockafellar_uryasev(losses, alpha),
                                                                         rel=1e-12)
    grad = np.asarray(jax.grad(lambda x: risk_value(x, risk))(jnp.asarray(losses)))
    m = (1 - alpha) * len(losses)
    order = np.argsort(-losses)
    want = np.zeros_like(losses)
    want[order[:int(m)]] = 1 / m
    if m % 1:
        want[order[int(m)]] = (m % 1) / m
    np.testing.assert_allclose(grad, want, rtol=1e-12, atol=1e-15)


def test_mean_and_worst_are_their_definitions():
    losses = jnp.asarray([0.3, 2.0, 1.1, 2.0, -0.5])
    assert float(risk_value(losses, parse_risk("mean"))) == pytest.approx(float(np.mean(losses)), rel=1e-15)
    assert float(risk_value(losses, parse_risk("worst"))) == 2.0
    w = np.asarray(risk_weights(losses, parse_risk("worst")))  # a tie: one of them carries the weight
    assert w.sum() == 1.0 and set(np.nonzero(w)[0]) <= {1, 3}
    assert float(risk_value(losses, parse_risk("cvar:0"))) == pytest.approx(float(np.mean(losses)), rel=1e-15)


@pytest.mark.parametrize("text", ["cvar", "cvar:1", "cvar:-0.1", "cvar:x", "median", "cvar:nan"])
def test_bad_risk_names_what_is_allowed(text):
    with pytest.raises(ValueError, match="risk"):
        parse_risk(text)


@pytest.mark.parametrize("q", [0.0, 0.1, 0.5, 0.9, 0.95, 0.99, 1.0])
@pytest.mark.parametrize("n", [10, 13, 256])
def test_quantile_weights_reproduce_numpy_inverted_cdf_quantile(q, n):
    x = np.random.default_rng(4).normal(size=n)
    w = np.asarray(quantile_weights(jnp.asarray(x), q))
    want = float(np.quantile(x, q, method="inverted_cdf"))
    assert float(w @ x) == want and requirement_quantile(x, q) == want
    req = Requirement("rms", 2.0)
    y = np.abs(x)
    assert float(constraint_value(jnp.asarray(y), req, q)) == pytest.approx(
        np.log(np.quantile(y, q, method="inverted_cdf") / 2.0), rel=1e-12)


@pytest.mark.parametrize("n,q", [(256, 0.99), (16, 0.99), (16, 0.75), (10, 0.9), (48, 0.95)])
def test_a_requirement_holds_by_its_quantile_exactly_when_the_fraction_meeting_it_does(n, q):
    """c <= 0 (what tuning and validation use) if and only if satisfied_fraction >= q (what the report
    counts), for a bound at every value of the batch, just beside it and halfway to the next; non-finite
    values fail both. With linear interpolation a bound halfway between the 253rd and 254th of 256
    could give c < 0 at q = 0.99 with 253 meeting it (0.988)."""
    g = np.abs(np.random.default_rng(n).normal(size=n)) + 0.1
    g[0] = np.inf
    v = np.sort(g[1:])
    for bound in np.concatenate([v, v * (1 + 1e-12), v * (1 - 1e-12), (v[1:] + v[:-1]) / 2]):
        req = Requirement("rms", float(bound))
        assert (float(constraint_value(jnp.asarray(g), req, q)) <= 0) == (satisfied_fraction(g, req) >= q), bound


def test_requirements_parse_and_count_the_realizations_that_meet_them():
    r = parse_requirement("max_error<=80e-9")
    assert r == Requirement("max_error", 80e-9) and r.field == "max_error" and r.unit == "m"
    assert satisfied_fraction(np.array([1e-8, 9e-8, np.nan, 8e-8]), r) == 0.5
    for bad in ("max_error<80e-9", "speed<=1", "rms<=-1", "rms<=inf", "rms<="):
        with pytest.raises(ValueError, match="requirement"):
            parse_requirement(bad)


@pytest.mark.parametrize("n", [1, 2, 16, 64, 299])
def test_miss_bound_is_the_clopper_pearson_bound_for_no_failure(n):
    """Oracle: scipy's binomial distribution. At p = miss_bound(n), all n realizations meet a requirement
    with probability 5 %; scipy's beta quantile (the Clopper-Pearson upper limit for 0 of n) is the same p."""
    from scipy import stats
    p = miss_bound(n)
    assert stats.binom.pmf(0, n, p) == pytest.approx(0.05, rel=1e-10)
    assert p == pytest.approx(stats.beta.ppf(0.95, 1, n), rel=1e-10)


@pytest.mark.parametrize("q,n", [(0.9, 29), (0.95, 59), (0.99, 299)])  # the "rule of three", n ~ 3 / (1 - q)
def test_realizations_to_check_is_the_least_n_that_shows_the_quantile(q, n):
    assert realizations_to_check(q) == n and miss_bound(n) <= 1 - q < miss_bound(n - 1)
    assert realizations_to_check(1.0) == float("inf")


def test_a_requirement_held_on_validation_and_missed_held_out_says_the_validation_set_is_too_small():
    from tuning.job import validation_gap
    q = dict(requirement="max_error<=1e-08", quantile=0.99, met=False, validation_c=-0.422, held_out_fraction=0.984)
    text = validation_gap(q, 16)
    assert "holds on the 16 validation realizations (their 99th percentile 6.56e-09 m)" in text, text
    assert "too few to show 0.99 of plants (299 would)" in text, text
    # met, missed on validation too, or no held-out set: nothing to add
    for other in (dict(met=True), dict(validation_c=0.1), dict(held_out_fraction=None)):
        assert validation_gap({**q, **other}, 16) == ""


# ------------------------------------------------------------------------------------------------
# The quantiser's noise model in the gradient


@pytest.fixture(scope="module")
def realistic_short():
    gains, plant, cfg = get_preset("realistic")
    real = realization_set(uncertainty.default_spec("realistic"), plant, 0, 4)
    return gains, plant, cfg, real


@functools.partial(jax.jit, static_argnames=("cfg", "obj", "per_realization"))
def _mean_grad(gains, plants, keys, *, cfg, obj, per_realization):
    from tuning.objective import realization_terms
    loss = lambda g, p, k: realization_terms(g, p, k, cfg, obj).loss
    f = lambda g: jnp.mean(jax.vmap(loss, (0 if per_realization else None, 0, 0))(g, plants, keys))
    return jax.grad(f)(gains)


def _grads(gains, real, cfg, obj, broadcast):
    """Batch-mean gradient with the gains broadcast over the batch (in_axes None) or given per
    realization (in_axes 0): the same mathematics, other rounding. The plants are arguments of the
    two compiled programs, so the smoothed and the quantised realizations run the same two programs."""
    if broadcast:
        return _mean_grad(gains, real.plants, real.keys, cfg=cfg, obj=obj, per_realization=False)
    stacked = jax.tree.map(lambda a: jnp.broadcast_to(a, (real.keys.shape[0],)), gains)
    return jax.tree.map(lambda a: jnp.sum(a),
                        _mean_grad(stacked, real.plants, real.keys, cfg=cfg, obj=obj, per_realization=True))


def test_smoothed_quantiser_makes_the_gradient_independent_of_rounding(realistic_short):
    gains, plant, cfg, real = realistic_short
    # The two gradients below differ by rounding only; the quantiser turns a last-bit difference in
    # the stage's position into a whole quantum. With the exact ideal model (y* = r, no gains-
    # dependent ideal-model state) this run gives the quantised pair too few such differences to
    # show it (measured: 1.5e-11 relative on K1, against 3.3e-10 smoothed); the held-force ('zoh')
    # ideal model, whose y* is computed from the gains, still does.
    cfg = dataclasses.replace(cfg, duration=0.5,
                              controller=dataclasses.replace(cfg.controller, ideal_model="zoh"))
    obj = Objective()
    smooth = Realizations(smooth_quantiser(real.plants), real.keys)
    np.testing.assert_allclose(np.asarray(smooth.plants.noise_std) ** 2,
                               np.asarray(real.plants.noise_std) ** 2 + np.asarray(real.plants.quantum) ** 2 / 12)
    assert np.all(np.asarray(smooth.plants.quantum) == 0)
    names = ("p4", "p5", "K1", "K2", "gamma2", "sigma", "G1")
    gap = lambda a, b: {k: abs(float(getattr(a, k)) - float(getattr(b, k))) / abs(float(getattr(a, k))) for k in names}
    rel = gap(_grads(gains, smooth, cfg, obj, True), _grads(gains, smooth, cfg, obj, False))
    # with the true quantiser the same two computations disagree by whole quanta (the reason for the model)
    rel_q = gap(_grads(gains, real, cfg, obj, True), _grads(gains, real, cfg, obj, False))
    # measured at 0d19ab4: smoothed 3.8e-8 (K1) to 4.0e-6 (p4), quantised 0.05 to 0.37 (at 242f21e, realistic
    # W' +20 %, with the plants compiled in as constants: smoothed 1.4e-7 to 2.5e-5, quantised the same); on the
    # former +70 % preset the smoothed gaps were below 1e-6
    assert max(rel.values()) < 1e-4, rel
    assert all(rel_q[k] > 1000 * rel[k] for k in names), (rel_q, rel)


def test_smoothed_loss_gradient_matches_central_differences(realistic_short):
    """The realistic plant (noise, delay, the smoothed quantiser) under a smooth law: gamma1 = gamma2 = 1,
    since |s|^gamma with gamma < 1 has a cusp at every zero crossing of s, which central differences
    see whatever the sensor model (the same choice as test_tuning's finite-difference test)."""
    from tests.test_tuning import _fd_plateau, _g
    gains, plant, cfg, real = realistic_short
    gains = _g(gains, gamma1=1.0, gamma2=1.0)
    cfg = dataclasses.replace(cfg, duration=0.05)
    obj = Objective(settle=0.01)
    smooth = Realizations(smooth_quantiser(real.plants), real.keys)
    # one program for both (its value for the differences)
    vg = jax.jit(jax.value_and_grad(lambda g: jnp.mean(batch_terms(g, smooth, cfg, obj).loss)))
    grad = vg(gains)[1]
    for name in ("p4", "p5", "K1", "G2", "sigma"):
        fd = _fd_plateau(lambda x: float(vg(_g(gains, **{name: x}))[0]), float(getattr(gains, name)))
        ad = float(getattr(grad, name))
        assert abs(ad - fd) <= 1e-4 * abs(ad), (name, ad, fd)


# ------------------------------------------------------------------------------------------------
# Requirements as constraints, risk in the tuner


@pytest.fixture(scope="module")
def tiny():
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.03)
    kw = dict(n_train=2, n_val=2, seed=1, iterations=20, objective=Objective(settle=0.005), patience=0,
              progress=False, spec=uncertainty.default_spec("realistic"), learning_rate=0.1)
    free = autotune(gains, plant, cfg, **kw)
    return gains, plant, cfg, kw, free


def test_a_requirement_that_holds_leaves_the_optimum_unchanged(tiny):
    gains, plant, cfg, kw, free = tiny
    # chatter, as the tests below: one compiled gradient with its row for all of them
    loose = autotune(gains, plant, cfg, requirements=["chatter<=1e3"], **kw)
    assert loose.feasible and loose.multipliers == (0.0,) and loose.best_iteration == free.best_iteration
    for name in gains._fields:
        assert float(getattr(loose.gains, name)) == pytest.approx(float(getattr(free.gains, name)), rel=1e-9), name


def test_a_violated_requirement_is_met_after_tuning(tiny):
    gains, plant, cfg, kw, free = tiny
    obj = kw["objective"]
    val = realization_set(kw["spec"], plant, kw["seed"], kw["n_val"], 1)
    chatter = lambda g: np.asarray(batch_terms(g, val, cfg, obj).chatter)
    bound = 0.7 * float(np.max(chatter(free.gains)))  # the unconstrained optimum violates it by 43 %
    # since the box coordinates (e8c159c) the unconstrained optimum chatters less and the bound lies 3.4x below
    # the start: 20 iterations end at c = +0.077, 40 meet it (c = -0.18)
    res = autotune(gains, plant, cfg, requirements=[f"chatter<={bound}"], quantile=1.0, **{**kw, "iterations": 40})
    assert res.history.val_constraints[0, 0] > np.log(2)  # the start violates it by more than 2x
    assert res.feasible and res.val_constraints[0] <= 0, res.val_constraints
    assert np.max(chatter(res.gains)) <= bound
    assert res.best_val_loss > free.best_val_loss  # the requirement costs tracking


def test_the_scenarios_requirement_is_the_worst_voltage_over_them_alone():
    """autotune(scenarios=): the user's requirements over the plants only, each scenario's (the last
    ones) its own |u|; a diverged scenario violates its requirement by 1 + diverged_loss."""
    from tuning.autotune import _constraints
    from tuning.objective import Terms
    rng = np.random.default_rng(0)
    vals = {f: rng.uniform(0.5, 2.0, (2, 5)) for f in Terms._fields if f != "diverged"}  # 3 plants, 2 scenarios
    diverged = np.zeros((2, 5), bool)
    diverged[1, 4] = True
    t = Terms(**{k: jnp.asarray(v) for k, v in vals.items()}, diverged=jnp.asarray(diverged))
    obj = Objective()
    reqs = (Requirement("chatter", 1.2), Requirement("max_voltage", 1.5), Requirement("max_voltage", 0.7))
    c = np.asarray(_constraints(t, reqs, obj, 0.5, 2))
    np.testing.assert_allclose(c[:, 0], np.log(np.quantile(vals["chatter"][:, :3], 0.5, axis=1) / 1.2), rtol=1e-12)
    np.testing.assert_allclose(c[:, 1], np.log(vals["max_abs_u"][:, 3] / 1.5), rtol=1e-12)
    assert c[0, 2] == pytest.approx(np.log(vals["max_abs_u"][0, 4] / 0.7), rel=1e-12)
    assert c[1, 2] == pytest.approx(np.log(1 + obj.diverged_loss), rel=1e-12)


def _scenario(tiny, u_max_of):
    """The tiny problem's first validation plant as a scenario, its u_max set by u_max_of(max |u| of the
    unconstrained optimum on it) [V]."""
    gains, plant, cfg, kw, free = tiny
    val = realization_set(kw["spec"], plant, kw["seed"], kw["n_val"], 1)
    one = Realizations(*jax.tree.map(lambda a: np.asarray(a)[:1], val))
    u = float(batch_terms(free.gains, one, cfg, kw["objective"]).max_abs_u[0])
    return one._replace(plants=one.plants._replace(u_max=np.asarray([u_max_of(u)]))), u


def test_scenarios_that_hold_leave_the_optimum_unchanged(tiny):
    gains, plant, cfg, kw, free = tiny
    scen, _ = _scenario(tiny, lambda u: 1e3 * u)
    res = autotune(gains, plant, cfg, scenarios=scen, **kw)
    assert res.feasible and res.multipliers == (0.0,) and res.best_iteration == free.best_iteration
    np.testing.assert_allclose(res.history.train_loss, free.history.train_loss, rtol=1e-9)  # the risk: plants only
    for name in gains._fields:
        assert float(getattr(res.gains, name)) == pytest.approx(float(getattr(free.gains, name)), rel=1e-9), name


def test_a_violated_scenario_is_met_from_the_unconstrained_optimum(tiny):
    """The repair pass's mechanism: from the optimum, which exceeds the scenario's driver limit by > 25 %,
    the scenario's requirement brings |u| on it within the limit (the risk need not rise: the 20
    iterations of the optimum did not converge, and 40 more go on lowering it)."""
    gains, plant, cfg, kw, free = tiny
    scen, u = _scenario(tiny, lambda u: 0.8 * u)
    res = autotune(free.gains, plant, cfg, scenarios=scen, **{**kw, "iterations": 40})
    # at the start |u| > 1.25 x the limit: with the lower limit the driver saturates and the loop asks more
    assert res.history.val_constraints[0, -1] > np.log(1 / 0.8)
    assert res.feasible and res.val_constraints[-1] <= 0, res.val_constraints
    assert float(batch_terms(res.gains, scen, cfg, kw["objective"]).max_abs_u[0]) <= 0.8 * u


def test_cvar_tuning_lowers_the_tail_it_is_asked_to(tiny):
    gains, plant, cfg, kw, free = tiny
    res = autotune(gains, plant, cfg, risk="worst", **kw)
    h = res.history
    # the recorded training risk is the worst realization's loss at each iterate
    assert np.all(np.isfinite(h.train_loss)) and h.train_loss[res.best_iteration] < h.train_loss[0]
    assert res.best_val_loss >= free.history.val_loss[free.best_iteration] * 0.5


# ------------------------------------------------------------------------------------------------
# Devices


# the tiny fixture's problem (so this process reuses its compiled gradient with the chatter row), with
# 3 realizations (padded to 4 on one device, to 8 on two), 2 restarts, a tail risk and a requirement
DEVICE_RUN = textwrap.dedent("""
    import dataclasses
    from jaxslider import get_preset, uncertainty
    from tuning.autotune import autotune
    from tuning.objective import Objective
    from tuning.realizations import stress_set

    def device_run(devices):
        gains, plant, cfg = get_preset("realistic")
        cfg = dataclasses.replace(cfg, duration=0.03)
        spec = uncertainty.default_spec("realistic")
        r = autotune(gains, plant, cfg, n_train=3, n_val=3, seed=1, iterations=3, objective=Objective(settle=0.005),
                     patience=0, progress=False, spec=spec, learning_rate=0.1, restarts=2, risk="cvar:0.5",
                     requirements=["chatter<=1e-6"], devices=devices, stress=stress_set(spec, plant, 1, 0.01))
        return dict(gains=[float(x).hex() for x in r.gains], val=float(r.best_val_loss).hex(),
                    train=[float(x).hex() for x in r.history.train_loss_all.ravel()], skipped=r.stress_skipped)
""")


def test_one_and_two_devices_give_the_same_gains_bit_for_bit(tiny):
    """One device in this process, two forced CPU devices in a child process: the same gains, best
    validation and training risks bit for bit, and the same stress-corner selection."""
    space = {}
    exec(DEVICE_RUN, space)
    one = space["device_run"](1)
    script = DEVICE_RUN + textwrap.dedent("""
        import json, jax
        print(json.dumps(dict(devices=len(jax.devices()), run=device_run(2))))
    """)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["devices"] == 2
    assert res["run"] == one


def test_requirements_wait_for_requirements_from(tiny):
    """Before `requirements_from` the risk alone is minimised: with it past the last iteration a
    violated requirement leaves every iterate as it was (the multipliers stay 0; the selection
    still prefers the least violation, so only the path is compared)."""
    gains, plant, cfg, kw, free = tiny
    late = autotune(gains, plant, cfg, requirements=["chatter<=1e-6"], requirements_from=kw["iterations"], **kw)
    assert late.multipliers == (0.0,) and not late.feasible
    np.testing.assert_allclose(late.history.train_loss, free.history.train_loss, rtol=1e-9)
    for name in gains._fields:
        np.testing.assert_allclose(late.history.gains[name], free.history.gains[name], rtol=1e-9, err_msg=name)


def test_a_tail_risk_starts_from_the_means_path_at_risk_from(tiny):
    """Before `risk_from` the training minimises the mean: the path is the mean-risk run's; from it
    the recorded training risk is the worst of the 2 realizations, mean <= max <= 2 mean."""
    gains, plant, cfg, kw, free = tiny
    k = 10
    late = autotune(gains, plant, cfg, risk="worst", risk_from=k, **kw)
    np.testing.assert_array_equal(late.history.train_loss[:k], free.history.train_loss[:k])
    for name in gains._fields:
        np.testing.assert_array_equal(late.history.gains[name][:k + 1], free.history.gains[name][:k + 1], err_msg=name)
    mean_k, worst_k = free.history.train_loss[k], late.history.train_loss[k]  # the same iterate, two risks
    assert mean_k < worst_k <= 2 * mean_k


def test_pruning_keeps_the_better_half_on_validation_and_leaves_their_paths_unchanged(tiny):
    """4 restarts, after 2 iterations the worse half (by each restart's best validation so far)
    stops; the other two follow the same path as without pruning."""
    gains, plant, cfg, kw, free = tiny
    kw = {**kw, "iterations": 5, "restarts": 4}
    full = autotune(gains, plant, cfg, **kw)
    pruned = autotune(gains, plant, cfg, prune_at=2, **kw)
    tl, vl = pruned.history.train_loss_all, full.history.val_loss_all
    assert np.isfinite(tl[:2]).all()
    alive = np.flatnonzero(np.isfinite(tl[2]))
    np.testing.assert_array_equal(alive, np.sort(np.argsort(np.nanmin(vl[:2], axis=0))[:2]))
    assert (np.isfinite(tl[2:]) == np.isfinite(tl[2])).all()  # once only
    np.testing.assert_allclose(tl[:, alive], full.history.train_loss_all[:, alive], rtol=1e-9)
    assert pruned.best_restart in alive


def test_lbfgs_keeps_its_curvature_pairs_at_the_switch_to_the_tail_risk(tiny):
    """At `risk_from` L-BFGS forgets only its last gradient (lbfgs.forget_gradient): the first tail-risk
    step is a quasi-Newton step from the mean stage's pairs, not the plain first step, whose largest
    z component would be exactly first_step (measured: from a plain step the tail risk left the valley,
    docs/tuning.md)."""
    from tuning.autotune import make_transforms
    from tuning.lbfgs import lbfgs
    gains, plant, cfg, kw, _ = tiny
    k = 6
    res = autotune(gains, plant, cfg, **{**kw, "iterations": k + 2}, risk="worst", risk_from=k,
                   optimizer=lbfgs(first_step=0.1), clip_norm=0.0)
    h = res.history
    assert h.accepted[k]
    tr, _ = make_transforms(gains)
    dz = [tr[n].inverse(h.gains[n][k + 1]) - tr[n].inverse(h.gains[n][k]) for n in tr]
    assert abs(max(abs(d) for d in dz) - 0.1) > 1e-3
