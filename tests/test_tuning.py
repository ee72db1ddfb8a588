"""Tuning (issue 3): gradients against finite differences, cold-start and checkpointed gradients,
the unconstrained coordinates, the tuner's resume / frozen / bounds guarantees, and the CLI.

Short horizons (0.02-0.03 s) and 1-2 realizations keep this under a couple of minutes on 2 cores.
"""
import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxslider import get_preset
from jaxslider.cli import main
from jaxslider.controller import ShapeConfig
from jaxslider.gains import GAIN_SPECS, Gains
from jaxslider.presets import with_controller
from jaxslider.ranges import Range
from jaxslider.loop import rollout
from tuning.autotune import (BOUND_MARGIN, CHECKPOINT_FILE, autotune, effective_range, from_unconstrained,
                             held_at_bounds, make_transform, make_transforms, project, to_unconstrained)
from tuning.objective import Objective, batch_loss, loss_and_grad
from jaxslider import uncertainty
from tuning.realizations import TRAIN, VALIDATION, realization_set

FIXED = uncertainty.UncertaintySpec()  # no draw: every realization is the preset's plant


def _g(gains, **values):
    return gains._replace(**{k: jnp.asarray(float(v), jnp.float64) for k, v in values.items()})


# ------------------------------------------------------------------------------------------------
# Gradients


def _fd_plateau(f, x, steps=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6)):
    """Central difference of f at x with the step chosen on its own convergence plateau: of the
    steps h_j = s_j |x|, the consecutive pair whose estimates agree best; their mean is returned."""
    est = [(f(x + s * abs(x)) - f(x - s * abs(x))) / (2 * s * abs(x)) for s in steps]
    j = min(range(len(est) - 1), key=lambda i: abs(est[i] - est[i + 1]))
    return 0.5 * (est[j] + est[j + 1])


def test_gradient_matches_central_differences_for_every_gain():
    """A smooth loop (gamma1 = gamma2 = 1; the filtered differentiator and the shape adaptation on, so
    omega_f and eta_gamma matter too), the paper plant with a larger smooth uncertainty (ripple and
    tanh Coulomb friction, a faster observer: p_eps 0.5, G1 = G2 = 200, without which G1 moves the
    loss by 2e-9 relative per unit, at the floating-point noise of central differences; eta_gamma = 30:
    with the per-component kurtosis phi stays nearer K(gamma) here, and at 3 a 1 % change of eta_gamma
    moves the loss by 6e-10 relative, where the differences' steps of 1e-3 and below are in rounding
    noise (their estimates off by 1e-4 to 6e-3; at 30: 8e-8 relative, 1.4e-7 at a 1e-3 step) so that
    every gain moves the loss well above its floating-point noise. AD (reverse mode) against central
    differences, relative error <= 1e-4."""
    gains, plant, _ = get_preset("paper")
    plant = plant._replace(ripple_amp=jnp.asarray(0.02), coulomb=jnp.asarray(0.005), coulomb_v=jnp.asarray(1e-3))
    gains = _g(gains, gamma1=1.0, gamma2=1.0, p_eps=0.5, G1=200.0, G2=200.0, eta_gamma=30.0)
    # the ideal model starts at the sample, 2 um off r(0): with ideal_init = reference the exact
    # ideal model is y* = r, and p1-p3 (its poles) do not act (docs/model.md section 7)
    cfg = with_controller(get_preset("paper"), differentiator="filtered", ideal_init="plant",
                          shape=ShapeConfig(adapt_gamma=True)).config
    cfg = dataclasses.replace(cfg, duration=0.03, y0=2e-6)
    obj = Objective(settle=0.01)
    real = realization_set(FIXED, plant, 0, 2)
    # one program per loop for both (its value for the differences): half the compilations
    value_and_grad = lambda c: jax.jit(jax.value_and_grad(lambda g: batch_loss(g, real, c, obj)))
    vg = value_and_grad(cfg)
    loss, grad = (lambda g: vg(g)[0]), vg(gains)[1]
    assert isinstance(grad, Gains)
    errors = {}
    unused = {"omega_dob", "omega_eso"}  # the DOB's and the ESO's bandwidths: checked with their observer (test_observers.py)
    for name in Gains._fields:
        if name in unused:
            assert float(getattr(grad, name)) == 0.0, name
            continue
        x0 = float(getattr(gains, name))
        fd = _fd_plateau(lambda x: float(loss(_g(gains, **{name: x}))), x0)
        ad = float(getattr(grad, name))
        assert ad != 0.0, name
        errors[name] = abs(ad - fd) / abs(ad)
    worst = max(errors, key=errors.get)
    print({k: f"{v:.2g}" for k, v in errors.items()})
    assert errors[worst] <= 1e-4, (worst, errors)


@pytest.fixture(scope="module")
def cold_start():
    """Table 1 gains (gamma1 = 0.8, gamma2 = 0.7: |s|^gamma is not differentiable at 0) on the paper
    plant, which starts exactly at rest on r(0) = 0 with no sensor noise. Returns the gains, the
    realizations, `loss_and_grad` compiled without (0) and with (7) checkpointing, and a trajectory."""
    gains, plant, cfg = get_preset("paper")
    cfg = dataclasses.replace(cfg, duration=0.02)  # 200 periods; block 7 leaves a remainder of 4
    obj = Objective(settle=0.005)
    real = realization_set(FIXED, plant, 0, 2)
    fns = {block: jax.jit(lambda g, r, block=block: loss_and_grad(g, r, cfg, obj, block)) for block in (0, 7)}
    traj = jax.jit(lambda g: rollout(g, plant, cfg, real.keys[0]))(gains)
    return gains, real, fns, traj, obj


def test_gradient_is_finite_from_the_zero_initial_state(cold_start):
    gains, real, fns, traj, _ = cold_start
    # the loop starts exactly at rest at zero; at the first period ds/dt = 0 exactly (controller)
    # and s is zero up to rounding, so both |.|^gamma terms of Eq. 37 are taken at (or next to) 0
    assert float(traj.y[0]) == 0.0 and float(traj.v[0]) == 0.0 and float(traj.i[0]) == 0.0
    assert float(traj.r[0]) == 0.0 and abs(float(traj.s[0])) < 1e-15
    value, g, terms = fns[0](gains, real)
    assert isinstance(g, Gains) and math.isfinite(float(value)) and not np.any(np.asarray(terms.diverged))
    for name in Gains._fields:
        assert math.isfinite(float(getattr(g, name))), name
    assert float(g.p4) != 0.0 and float(g.gamma1) != 0.0 and float(g.gamma2) != 0.0
    # not used by this configuration (backward differences, no shape adaptation): exactly zero
    assert float(g.omega_f) == 0.0 and float(g.eta_gamma) == 0.0


def test_checkpointed_gradient_equals_plain_gradient(cold_start):
    gains, real, fns, _, _ = cold_start
    (v0, g0, _), (v7, g7, _) = fns[0](gains, real), fns[7](gains, real)
    assert float(v7) == pytest.approx(float(v0), rel=1e-13)
    for name in Gains._fields:
        a, b = float(getattr(g0, name)), float(getattr(g7, name))
        assert b == pytest.approx(a, rel=1e-10, abs=1e-300), name


def test_a_diverged_realization_costs_its_penalty_and_no_gradient(cold_start):
    gains, real, fns, _, obj = cold_start
    twin = jax.tree.map(lambda a: jnp.stack([a[0], a[0]]), real)  # realization 0, twice
    v, g, _ = fns[0](gains, twin)
    bad = twin._replace(plants=twin.plants._replace(m=twin.plants.m.at[1].set(0.0)))  # NaN rollout
    v_bad, g_bad, terms = fns[0](gains, bad)
    assert [bool(x) for x in terms.diverged] == [False, True]
    assert float(v_bad) == pytest.approx(0.5 * (float(v) + obj.diverged_loss), rel=1e-12)
    for name in Gains._fields:
        assert float(getattr(g_bad, name)) == pytest.approx(0.5 * float(getattr(g, name)), rel=1e-12, abs=0), name


# ------------------------------------------------------------------------------------------------
# Realizations


def test_tune_realizations_are_the_uncertainty_specs_draws_and_held_out_is_the_studys_sample():
    from jaxslider import robustness
    from tuning.realizations import study_set
    _, plant, _ = get_preset("realistic")
    spec = uncertainty.default_spec("realistic")
    key = jax.random.fold_in(jax.random.PRNGKey(3), TRAIN)
    tr = realization_set(spec, plant, 3, 16, TRAIN)
    k_plants, k_noise = jax.random.split(key)
    want = uncertainty.sample_plants(plant, k_plants, 16, spec)
    for name in plant._fields:
        np.testing.assert_array_equal(np.asarray(getattr(tr.plants, name)), np.asarray(getattr(want, name)), name)
    np.testing.assert_array_equal(np.asarray(tr.keys), np.asarray(robustness.noise_keys(k_noise, 16)))
    assert np.std(np.asarray(tr.plants.m)) > 0 and np.all(np.asarray(tr.plants.delay) == float(plant.delay))
    again = realization_set(spec, plant, 3, 16, TRAIN)
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(tr), jax.tree.leaves(again)))
    va = realization_set(spec, plant, 3, 16, VALIDATION)
    te = study_set(spec, plant, 3, 16)
    for a, b in ((tr, va), (tr, te), (va, te)):
        assert not np.any(np.asarray(a.plants.m)[:, None] == np.asarray(b.plants.m)[None, :])
    # the held-out set is the robustness study's own sample for that seed
    _, raw = robustness.run_study([], plant, spec, 16, 3)
    for name, values in raw["plants"].items():
        np.testing.assert_array_equal(np.asarray(getattr(te.plants, name)), values, name)
    with pytest.raises(ValueError, match="realizations"):
        realization_set(spec, plant, 0, 0)


def test_held_out_rms_after_settling_is_the_rms_of_each_rollout_after_the_window():
    """The report's settled statistic against numpy on the plain rollouts of the study's sample."""
    from tuning.job import held_out_terms, settled_rms_stats
    from tuning.realizations import study_set
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.03)
    obj, spec, n = Objective(settle=0.005), uncertainty.default_spec("realistic"), 3
    (terms,) = held_out_terms([gains], plant, cfg, spec, None, 4, n, 1, obj)
    test = study_set(spec, plant, 4, n)
    c2 = dataclasses.replace(cfg, max_delay=max(cfg.max_delay, int(np.max(np.asarray(test.plants.delay)))))
    i0 = math.ceil(obj.settle / cfg.controller.dt - 1e-9)
    want, chatter = [], []
    for i in range(n):
        p = jax.tree.map(lambda a: a[i], test.plants)
        tr = rollout(gains, p, c2, test.keys[i])
        e = np.asarray(tr.y) - np.asarray(tr.r)
        want.append(np.sqrt(np.mean(e[i0:] ** 2)))
        chatter.append(np.sqrt(np.mean(np.diff(np.asarray(tr.u)[i0:]) ** 2)))  # the report's chatter line
    np.testing.assert_allclose(terms.rms_error, want, rtol=1e-9)
    np.testing.assert_allclose(terms.chatter, chatter, rtol=1e-9)
    st = settled_rms_stats(terms)
    assert st["mean"] == pytest.approx(np.mean(want), rel=1e-9) and st["max"] == pytest.approx(max(want), rel=1e-9)


def test_the_startup_weight_settle_over_duration_makes_the_tracking_term_the_whole_run_rms():
    """Objective.startup_weight on a synthetic trajectory: the closed form sqrt(w MS_start + (1 - w)
    MS_window); at w = i0 / n it is the RMS over the whole run (numpy), at 0 the window's RMS."""
    from jaxslider.loop import Trajectory
    from tuning.objective import trajectory_terms
    _, _, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.02)
    n = cfg.n_periods
    t = np.arange(n) * cfg.controller.dt
    e = 1e-7 * np.exp(-t / 2e-3) + 1e-9 * np.sin(2e3 * t)  # a start-up transient, then a small ripple
    z = np.zeros(n)
    traj = Trajectory(*[jnp.asarray(z) for _ in Trajectory._fields])._replace(t=jnp.asarray(t), y=jnp.asarray(e))
    term = lambda w: float(trajectory_terms(traj, jnp.inf, Objective(settle=0.005, w_chatter=0.0, startup_weight=w),
                                            cfg).loss) * 1e-6  # length_scale 1 um
    i0 = Objective(settle=0.005).window_start(cfg)
    assert term(0.0) == pytest.approx(np.sqrt(np.mean(e[i0:] ** 2)), rel=1e-12)
    assert term(0.3) == pytest.approx(np.sqrt(0.3 * np.mean(e[:i0] ** 2) + 0.7 * np.mean(e[i0:] ** 2)), rel=1e-12)
    assert term(i0 / n) == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
    assert term(i0 / n) > 3 * term(0.0)  # the transient is what the default window leaves out
    with pytest.raises(ValueError, match="startup_weight"):
        Objective(startup_weight=1.5)


# ------------------------------------------------------------------------------------------------
# Unconstrained coordinates


def test_transforms_follow_the_ranges_round_trip_and_stay_inside():
    gains, _, _ = get_preset("paper")
    transforms, start = make_transforms(gains)
    for name, tr in transforms.items():
        expected = "box" if name in ("gamma1", "gamma2", "K_star") else "log"
        assert tr.kind == expected, name
        x0 = float(getattr(start, name))
        assert float(tr.forward(tr.inverse(x0))) == pytest.approx(x0, rel=1e-12), name
        for z in np.linspace(-30.0, 30.0, 13):
            x = float(tr.forward(tr.project(jnp.asarray(z))))
            assert GAIN_SPECS[name].contains(x), (name, z, x)
            assert float(tr.forward(jnp.asarray(z))) == x, name  # forward sees the projected value
    z = to_unconstrained(start, transforms)
    back = from_unconstrained(z, transforms)
    assert all(float(a) == pytest.approx(float(b), rel=1e-12) for a, b in zip(back, start))
    # a box: closed bounds reached exactly, open ones kept BOUND_MARGIN of the width inside
    g1, k = transforms["gamma1"], transforms["K_star"]
    assert (g1.z_low, g1.z_high) == (BOUND_MARGIN, 1.0) and (k.z_low, k.z_high) == (BOUND_MARGIN, 1 - BOUND_MARGIN)
    # user bounds: a positive range bounded on both sides is a box in log coordinates
    rng = effective_range("p4", GAIN_SPECS["p4"], {"p4": (1e6, 1e7)})
    tr, x0 = make_transform("p4", rng, 5.25e6)
    assert tr.kind == "box_log" and x0 == 5.25e6 and (tr.z_low, tr.z_high) == (math.log(1e6), math.log(1e7))
    for z in (-30.0, -1.0, 0.0, 2.0, 30.0):
        assert 1e6 <= float(tr.forward(jnp.asarray(z))) <= 1e7
    # a start on a closed bound of a box stays there; of a half-line it is refused
    tr, x0 = make_transform("gamma1", GAIN_SPECS["gamma1"], 1.0)
    assert tr.kind == "box" and x0 == 1.0
    with pytest.raises(ValueError, match="K1"):
        make_transform("K1", GAIN_SPECS["K1"], 0.0)
    with pytest.raises(ValueError, match="p4"):
        make_transform("p4", rng, 2e7)
    with pytest.raises(ValueError, match="integer"):
        make_transform("n", Range("-", 0.0, 10.0, integer=True), 3.0)


def test_a_box_gain_is_projected_and_its_outward_gradient_held():
    """The derivative of forward is the identity inside the box and on its bound (so an outward
    gradient is seen there and then held at 0 by held_at_bounds, the projected-gradient active set)."""
    gains, _, _ = get_preset("paper")
    transforms, start = make_transforms(gains)
    tr = transforms["gamma1"]
    for z in (0.5, 1.0):
        assert float(jax.grad(tr.forward)(jnp.asarray(z))) == 1.0
    z = to_unconstrained(start, transforms)._replace(gamma1=jnp.asarray(1.0), gamma2=jnp.asarray(0.5))
    g = jax.tree.map(lambda a: jnp.asarray(-1.0), z)  # descent direction +1 everywhere
    held = held_at_bounds(z, g, transforms)
    assert float(held.gamma1) == 0.0 and float(held.gamma2) == -1.0 and float(held.p4) == -1.0
    assert float(held_at_bounds(z, jax.tree.map(lambda a: -a, g), transforms).gamma1) == 1.0  # inward: kept
    moved = project(jax.tree.map(lambda a: a + 3.0, z), transforms)
    assert float(moved.gamma1) == 1.0 and float(moved.K_star) == 1 - BOUND_MARGIN and float(moved.p4) == float(z.p4) + 3


# ------------------------------------------------------------------------------------------------
# The tuner


@pytest.fixture(scope="module")
def small_problem():
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.02)
    kw = dict(n_train=2, n_val=2, seed=5, iterations=7, checkpoint_every=2, objective=Objective(settle=0.005),
              freeze=("p4", "K1"), bounds={"p5": (4990.0, 5010.0)}, patience=0, progress=False)
    return gains, plant, cfg, kw


class _Killed(Exception):
    """Stands for a hard kill: the tuner does not catch it, so nothing is saved on the way out."""


def test_resumed_run_ends_exactly_like_an_uninterrupted_one(small_problem, tmp_path):
    gains, plant, cfg, kw = small_problem
    ref = autotune(gains, plant, cfg, **kw)
    ckpt = tmp_path / "ckpt"

    def kill_after_4(k, record):
        if k == 4:
            raise _Killed

    with pytest.raises(_Killed):
        autotune(gains, plant, cfg, checkpoint_dir=str(ckpt), callback=kill_after_4, **kw)
    with np.load(ckpt / CHECKPOINT_FILE, allow_pickle=False) as f:
        assert json.loads(str(f["state"]))["k"] == 4  # checkpoint after iteration 3; iteration 4 is lost
    res = autotune(gains, plant, cfg, checkpoint_dir=str(ckpt), **kw)
    for a, b in ((ref.gains, res.gains), (ref.final_gains, res.final_gains)):
        assert [float(x) for x in a] == [float(x) for x in b]
    assert res.best_iteration == ref.best_iteration and res.best_val_loss == ref.best_val_loss
    for name in ("iteration", "train_loss", "val_loss", "grad_norm"):
        np.testing.assert_array_equal(getattr(res.history, name), getattr(ref.history, name), err_msg=name)
    for name in Gains._fields:
        np.testing.assert_array_equal(res.history.gains[name], ref.history.gains[name], err_msg=name)
    # a checkpoint of other settings is refused, naming what differs
    with pytest.raises(ValueError, match="different 'train'"):
        autotune(gains, plant, cfg, checkpoint_dir=str(ckpt), **{**kw, "seed": 6})


def test_tuner_keeps_frozen_gains_respects_bounds_and_moves_the_rest(small_problem):
    gains, plant, cfg, kw = small_problem
    res = autotune(gains, plant, cfg, optimizer=optax.sgd(0.05, momentum=0.9), **kw)  # any optax transformation
    h = res.history
    assert len(h.iteration) == kw["iterations"] and res.stopped == "iterations"
    for name in ("p4", "K1"):
        assert np.all(h.gains[name] == float(getattr(gains, name))), name
        assert float(getattr(res.gains, name)) == float(getattr(gains, name))
        assert float(getattr(res.final_gains, name)) == float(getattr(gains, name))
    assert np.all((h.gains["p5"] >= 4990.0) & (h.gains["p5"] <= 5010.0))
    assert np.ptp(h.gains["p5"]) > 0 and np.ptp(h.gains["gamma1"]) > 0
    for name in Gains._fields:
        assert all(GAIN_SPECS[name].contains(x) for x in h.gains[name]), name
    assert res.best_val_loss == np.nanmin(h.val_loss) and res.best_val_loss <= h.val_loss[0]
    assert np.all(np.isfinite(h.train_loss)) and np.all(h.train_diverged == 0)


def test_tuner_refuses_bad_settings(small_problem):
    gains, plant, cfg, kw = small_problem
    with pytest.raises(ValueError, match="unknown gain 'nope'"):
        autotune(gains, plant, cfg, **{**kw, "freeze": ("nope",)})
    with pytest.raises(ValueError, match="iterations"):
        autotune(gains, plant, cfg, **{**kw, "iterations": 0})
    with pytest.raises(ValueError, match="every gain is frozen"):
        autotune(gains, plant, cfg, **{**kw, "freeze": Gains._fields})
    with pytest.raises(ValueError, match="realizations"):
        autotune(gains, plant, cfg, **{**kw, "n_train": 0})
    with pytest.raises(ValueError, match="explore = -1"):
        autotune(gains, plant, cfg, **{**kw, "explore": -1})
    with pytest.raises(ValueError, match="explore_sigma = 0"):
        autotune(gains, plant, cfg, **{**kw, "explore": 2, "explore_sigma": 0.0})
    with pytest.raises(ValueError, match="explore_islands = 0"):
        autotune(gains, plant, cfg, **{**kw, "explore": 2, "explore_islands": 0})


# ------------------------------------------------------------------------------------------------
# The command


@pytest.mark.parametrize("args,pattern", [
    (["--freeze", "p4,bogus"], r"--freeze: unknown gain 'bogus'"),
    (["--realizations", "0"], r"--realizations = 0"),
    (["--iterations", "0"], r"--iterations = 0"),
    (["--test-realizations", "-1"], r"--test-realizations = -1"),
    (["--horizon", "0.01", "--settle", "0.05"], r"--settle"),
    (["--resume", "/nonexistent/dir"], r"--resume .*no checkpoint"),
    (["--risk-start", "1"], r"--risk-start = 1.0 must be in \[0, 1\)"),
    (["--prune-at", "-1"], r"--prune-at = -1 must be an integer >= 0"),
    (["--explore", "-1"], r"--explore = -1 must be an integer >= 0"),
    (["--islands", "0"], r"--islands = 0 must be an integer >= 1"),
    (["--boundary", "-1"], r"--boundary = -1 must be an integer >= 0"),
    (["--boundary-refine", "-1"], r"--boundary-refine = -1 must be an integer >= 0"),
    (["--targets", "0"], r"--targets = 0 must be an integer >= 1"),
    (["--targets", "3"], r"--targets = 3 must be 1 or 2"),
    (["--repair", "-1"], r"--repair = -1 must be an integer >= 0"),
    (["--search-seed", "-1"], r"--search-seed: -1 is outside its allowed range"),
    (["--startup-weight", "1.5"], r"--startup-weight = 1.5 must be 'auto' or a number in \[0, 1\]"),
    (["--startup-weight", "nan"], r"--startup-weight = nan must be 'auto' or a number in \[0, 1\]"),
])
def test_tune_bad_input_is_one_line_exit_2(tmp_path, capsys, args, pattern):
    try:
        rc = main(["tune", "--out", str(tmp_path / "g.json"), *args])
    except SystemExit as exc:  # argparse's own checks (an option's type)
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert __import__("re").search(pattern, err), err
    assert not (tmp_path / "g.json").exists()


# The settings of the CLI runs below, which are also the quick budget of notebooks/autotune.ipynb: the
# notebook's kernel (one device, as the suite's workers) then finds their programs in the run's shared
# compilation cache (tests/conftest.py). A requirement's bound is not compiled in: any max_error bound
# runs the programs of the unmet-requirement test.
CLI_TUNE = ["tune", "--horizon", "0.02", "--settle", "0.005", "--duration", "0.03", "--realizations", "2",
            "--test-realizations", "2", "--no-progress", "--repair", "0", "--boundary", "0",
            "--explore", "6"]  # repair, boundary: test_stress.py


def test_tune_command_writes_gains_plot_and_resumes(tmp_path, capsys):
    from jaxslider.gainsfile import read_gains_file
    out, plot = tmp_path / "g.json", tmp_path / "h.png"
    common = [*CLI_TUNE, "--out", str(out)]
    rc = main([*common, "--iterations", "2", "--plot", str(plot)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "held out: 2 realizations" in text and "\nbefore " in text and "\nafter " in text, text
    assert "after   chatter (RMS of u_k - u_k-1 after 0.005 s)" in text and "weight 0.1 per V" in text, text
    gf = read_gains_file(out)
    assert gf.provenance["preset"] == "realistic" and len(gf.provenance["tuning_losses"]) == 2
    for name in ("Delta_bar", "omega_f", "eta_gamma"):  # frozen by default
        assert float(getattr(gf.gains, name)) == float(getattr(get_preset("realistic").gains, name))
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc = main([*common, "--iterations", "3", "--resume", str(out) + ".ckpt"])
    assert rc == 0 and "stopped after 3 iterations" in capsys.readouterr().out
    assert len(read_gains_file(out).provenance["tuning_losses"]) == 3


def test_tune_from_gains_that_diverge_everywhere_says_so_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "g.json"
    rc = main(["tune", "--horizon", "0.02", "--settle", "0.005", "--duration", "0.03", "--realizations", "2",
               "--test-realizations", "0", "--iterations", "2", "--explore", "0", "--no-progress", "--set", "p3=1e-12",
               "--checkpoint-dir", "", "--out", str(out), "--repair", "0"])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "diverged" in err and "Traceback" not in err, err
    assert not out.exists()


def test_an_unmet_requirement_exits_3_and_still_writes_the_best_gains(tmp_path, capsys):
    import json as _json
    out, report = tmp_path / "g.json", tmp_path / "r.json"
    rc = main([*CLI_TUNE, "--iterations", "2", "--require", "max_error<=1e-12", "--checkpoint-dir", "", "--out", str(out),
               "--report", str(report)])
    text = capsys.readouterr().out
    assert rc == 3 and "requirement max_error<=1e-12 not met" in text, text
    # 2 validation realizations cannot show 0.99 of plants: said before tuning (tuning/risk.py, miss_bound)
    assert "note: the requirements act through 2 validation realizations: all 2 meeting one leaves up to 78% of " in text
    assert out.exists() and report.exists()
    rep = _json.loads(report.read_text())
    req = rep["requirements"][0]
    assert req["requirement"] == "max_error<=1e-12" and req["held_out_fraction"] == 0.0 and not req["met"]
    assert rep["held_out"]["after"]["tracking_rms"]["mean"] > 0


# ------------------------------------------------------------------------------------------------
# gamma >= 1 while tuning (issue 14 item 6; docs/model.md, choice 6)

TINY = dict(realizations=1, val_realizations=1, test_realizations=1, iterations=1, horizon=0.01, settle=0.005,
            duration=0.02, progress=False, log=None, repair=0)


@pytest.mark.parametrize("overrides,fragment", [
    (["shape.adapt_gamma=true", "shape.gamma_min=0.5"], "shape.gamma_min = 0.5 with shape.adapt_gamma"),
    (["shape.gamma_min=0.3", "gamma0=0.5"], "gamma0 = 0.5 is outside [1, 8]"),
])
def test_tuning_refuses_gamma_below_1(overrides, fragment):
    """Below gamma = 1 the kernel's x-gradient is unbounded at a centre (tests/test_kernel.py), so the
    loss gradient can spike: tuning refuses any setting that lets the loop take gamma < 1."""
    from tuning.job import tune
    with pytest.raises(ValueError, match="tuning needs gamma >= 1") as exc:
        tune("paper", overrides=overrides, **TINY)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="tuning needs gamma >= 1"):  # nor may an explicit bound reach below 1
        tune("paper", bounds={"gamma0": (0.5, 8.0)}, **TINY)


def test_tuned_gamma0_is_bounded_below_by_1():
    from tuning.job import default_bounds
    cfg = with_controller(get_preset("paper"), shape=ShapeConfig(gamma_min=0.3)).config
    assert default_bounds(cfg)["gamma0"] == (1.0, 8.0)
    cfg = with_controller(get_preset("paper"), shape=ShapeConfig(gamma_min=1.5)).config
    assert default_bounds(cfg)["gamma0"] == (1.5, 8.0)


def test_observer_gains_are_frozen_where_they_cannot_act():
    """omega_dob and omega_eso act only with their observer; the KLMS gains only with the KLMS."""
    from tuning.job import default_frozen
    cfg = get_preset("realistic").config
    klms = ("G1", "G2", "p_y", "p_eps", "sigma", "gamma0")
    assert {"omega_dob", "omega_eso"} <= set(default_frozen(cfg)) and not set(klms) & set(default_frozen(cfg))
    for obs, other in (("dob", "omega_eso"), ("eso", "omega_dob")):
        frozen = set(default_frozen(dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, observer=obs))))
        assert f"omega_{obs}" not in frozen and other in frozen and set(klms) <= frozen, obs


def test_ideal_model_poles_are_frozen_where_they_cannot_act():
    """With the exact ideal model started on r (the default), y* = r (tests/test_ideal_model.py): p1-p3
    have no effect, so tune does not spend iterations on them; they are tuned where they act."""
    from tuning.job import default_frozen
    cfg = get_preset("realistic").config
    assert {"p1", "p2", "p3"} <= set(default_frozen(cfg))
    for change in ({"ideal_init": "plant"}, {"ideal_model": "zoh"}):
        c = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, **change))
        assert not {"p1", "p2", "p3"} & set(default_frozen(c)), change


def test_the_report_warns_when_the_tuned_gains_saturate_or_diverge_on_held_out_plants():
    """Measured: the PID tuned with the defaults on `realistic` saturates on 6 of 256 held-out plants
    (docs/observers.md) that its 16 validation plants did not show; the report says so, with counts."""
    from tuning.job import held_out_warnings
    rep = lambda sat, div: {"tuning": {"validation_realizations": 16},
                            "held_out": {"count": 256, "after": {"saturated_fraction": sat, "n_diverged": div}}}
    assert held_out_warnings(rep(0.0, 0)) == []
    assert held_out_warnings({"tuning": {}, "held_out": None}) == []
    (w,) = held_out_warnings(rep(6 / 256, 0))
    assert w.startswith("warning: the tuned gains saturate the driver on 6 of 256 held-out realizations (0.023)")
    assert "16 validation realizations" in w
    w = held_out_warnings(rep(0.0, 2))
    assert w == ["warning: the tuned gains diverge on 2 of 256 held-out realizations"]


def test_the_report_warns_when_the_tuned_gains_do_worse_than_the_starting_gains_held_out():
    """Measured (2026-12-24, `jaxslider tune --repair 0`, seed 0): the corner walk's pick, a spread start
    that keeps every stress corner, held out mean loss 3.138 against Table 1's 0.6002 (which fails 8 of 32
    corners), and the report said nothing. It now warns with both losses and why the pick was taken."""
    from tuning.job import held_out_warnings

    def rep(after, before, failed_before=(1,) * 8, failed_after=()):
        side = lambda loss, rms: {"saturated_fraction": 0.0, "n_diverged": 0, "loss_mean": loss,
                                  "tracking_rms": {"mean": rms}}
        return {"tuning": {"validation_realizations": 16},
                "held_out": {"count": 64, "after": side(after, 3.1e-6), "before": side(before, 4.9e-7)},
                "stress": {"count": 32, "before": {"failed": list(failed_before)}, "after": {"failed": list(failed_after)}}}
    assert held_out_warnings(rep(0.0029, 0.6002)) == []
    assert held_out_warnings(rep(0.6002, 0.6002)) == []  # equal is not worse
    (w,) = held_out_warnings(rep(3.138, 0.6002))
    assert w.startswith("warning: the tuned gains do worse than the starting gains on the held-out plants, mean loss "
                        "3.138 against 0.6002 (tracking RMS mean 3.100e-06 against 4.900e-07 m): the selection keeps "
                        "every stress corner, the starting gains fail 8 of 32")
    r = rep(float("inf"), 0.6002)
    r["held_out"]["after"]["tracking_rms"]["mean"] = None  # every held-out plant diverged: no statistic
    assert "(tracking RMS mean - against 4.900e-07 m)" in held_out_warnings(r)[0]
    (w,) = held_out_warnings(rep(3.138, 0.6002, failed_before=()))  # no corner trade-off to explain it
    assert "stress corner" not in w and w.endswith("(--iterations, --restarts, --repair), or keep the starting gains")


def test_without_a_held_out_set_the_report_compares_the_tuned_gains_with_the_starting_gains_on_validation():
    """`--test-realizations 0` left nothing to compare with the starting gains (the 2026-12-24 note): the
    starting gains' validation risk is computed, by the evaluation path, and the report warns when the
    selection's is higher. Oracle: the tuner's own record of the start, restart 0 at iteration 0 (Table 1,
    no CMA-ES phase), computed by the training loop's validation."""
    from tuning.job import held_out_warnings, tune
    # CLI_TUNE's problem (0.02 s horizon, 2 + 2 realizations, 2 restarts): its programs are in the run's cache
    rep = tune("realistic", **{**TINY, "horizon": 0.02, "duration": 0.03, "realizations": 2, "val_realizations": 2,
                               "test_realizations": 0, "restarts": 2, "explore": 0, "stress": 0})
    t = rep.report["tuning"]
    assert rep.report["held_out"] is None
    assert t["start_validation_risk"] == pytest.approx(float(rep.result.history.val_loss_all[0, 0]), rel=1e-12)
    worse = {"tuning": {**t, "best_validation_risk": 2 * t["start_validation_risk"]}, "held_out": None,
             "stress": {"count": 32, "before": {"failed": [1, 2]}, "after": {"failed": []}}}
    (w,) = held_out_warnings(worse)
    assert w.startswith("warning: the tuned gains do worse than the starting gains on the 2 validation realizations "
                        "(no held-out set), risk ") and "the starting gains fail 2 of 32" in w, w
    assert held_out_warnings({**worse, "tuning": {**t, "best_validation_risk": t["start_validation_risk"]}}) == []
