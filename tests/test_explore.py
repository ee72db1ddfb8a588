"""The CMA-ES phase before the gradient tuner (tuning/explore.py): it minimises what it is given
(a quadratic with a known minimum), it is deterministic for a seed, and in `autotune` its best
point is where the restarts start and it lowers the training risk from the start."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("cma")

from jaxslider import get_preset, uncertainty  # noqa: E402
from tuning.autotune import autotune  # noqa: E402
from tuning.explore import CMASearch, explore, islands  # noqa: E402
from tuning.objective import Objective  # noqa: E402


def test_cma_finds_the_minimum_of_a_quadratic_and_repeats_itself():
    centre = np.array([1.0, -2.0, 0.5, 3.0])
    scale = np.array([1.0, 10.0, 0.1, 3.0])
    f = lambda rows: [float(np.sum((scale * (np.asarray(r) - centre)) ** 2)) for r in rows]
    best, rec = explore(f, CMASearch([0.0] * 4, seed=3, sigma0=1.0), generations=150)
    np.testing.assert_allclose(best, centre, atol=1e-4)  # the closed-form minimiser
    again, rec2 = explore(f, CMASearch([0.0] * 4, seed=3, sigma0=1.0), generations=150)
    assert again == best and rec2["trace"] == rec["trace"]
    # at least the default population (4 + 3 ln 4 = 8) per generation: more after an IPOP restart
    assert rec["evaluations"] >= 1 + 150 * 8 and np.all(np.diff(rec["trace"]) <= 0)
    assert rec["start_risk"] == f([[0.0] * 4])[0]


def test_islands_share_half_the_generations_and_the_best_goes_on_to_the_quadratics_minimum():
    """N searches from one start scout (G // 2) // N generations each, evaluated as one batch; the one
    of least risk then runs the rest and still reaches the closed-form minimiser; one island is the
    single search of before, bit for bit."""
    centre = np.array([1.0, -2.0, 0.5, 3.0])
    scale = np.array([1.0, 10.0, 0.1, 3.0])
    calls = []

    def f(rows):
        calls.append(len(rows))
        return [float(np.sum((scale * (np.asarray(r) - centre)) ** 2)) for r in rows]
    best, rec = explore(f, islands([0.0] * 4, seed=3, n=3, sigma0=1.0), generations=200)
    np.testing.assert_allclose(best, centre, atol=1e-4)
    assert rec["islands"] == 3 and rec["scout"] == 33 and rec["generations"] == 200
    assert calls[0] == 1 and calls[1:34] == [3 * 8] * 33  # the start, then 33 batches of the 3 islands' candidates
    assert len(calls) == 1 + 33 + (200 - 99) and rec["evaluations"] == sum(calls)
    assert rec["island"] == int(np.argmin(rec["island_risks"])) and rec["best_risk"] <= min(rec["island_risks"])
    assert len(set(rec["island_risks"])) == 3  # three different streams
    assert len(rec["trace"]) == 33 + 101 and np.all(np.diff(rec["trace"]) <= 0)
    one, rec1 = explore(f, islands([0.0] * 4, seed=3, n=1, sigma0=1.0), generations=150)
    single, rec0 = explore(f, CMASearch([0.0] * 4, seed=3, sigma0=1.0), generations=150)
    assert one == single and rec1["trace"] == rec0["trace"] and rec1["scout"] == 0
    # island 0 draws the single search's numbers, the others their own (cma seeds numpy's global generator
    # unless given one: islands built side by side would share the last one's stream)
    isl, single = islands([0.0] * 4, seed=3, n=3, sigma0=1.0), CMASearch([0.0] * 4, seed=3, sigma0=1.0)
    first = [s.ask() for s in isl]
    assert first[0] == single.ask() and first[1] != first[0] and first[2] != first[1]
    again, rec3 = explore(f, islands([0.0] * 4, seed=3, n=3, sigma0=1.0), generations=200)
    assert again == best and rec3["trace"] == rec["trace"]  # deterministic for a seed


def test_a_non_finite_loss_is_the_worst_not_an_error_and_a_flat_one_ends():
    f = lambda rows: [np.nan if r[0] > 0 else float(r[0] ** 2 + r[1] ** 2) for r in rows]
    best, rec = explore(f, CMASearch([-1.0, 1.0], seed=0, sigma0=0.5), generations=40)
    assert best[0] <= 0 and np.isfinite(rec["best_risk"])
    # every candidate diverged (the penalty loss everywhere): cma stops each generation, the population
    # doubles only up to 8x the default (6 at d = 2), and the generations end
    search = CMASearch([0.0, 0.0], seed=0)
    best, rec = explore(lambda rows: [1e3] * len(rows), search, generations=20)
    assert rec["population"] <= 8 * 6 and rec["evaluations"] <= 1 + 20 * 8 * 6
    assert best == [0.0, 0.0]  # nothing lower than the start's loss: the start


def test_the_restarts_start_from_the_explored_point_and_it_lowers_the_training_risk():
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.03)
    kw = dict(n_train=2, n_val=2, seed=1, iterations=1, objective=Objective(settle=0.005), patience=0,
              progress=False, spec=uncertainty.default_spec("realistic"), learning_rate=0.1, restarts=2)
    plain = autotune(gains, plant, cfg, **kw)
    res = autotune(gains, plant, cfg, explore=6, **kw)
    rec = res.explored
    assert plain.explored is None and rec["generations"] == 6 and rec["evaluations"] == 1 + 6 * rec["population"]
    assert rec["start_risk"] == pytest.approx(plain.history.train_loss_all[0, 0], rel=1e-9)  # Table 1's
    # iteration 0's training risk of restart 0 is that of the explored point, below the start's
    assert res.history.train_loss_all[0, 0] < plain.history.train_loss_all[0, 0]
    assert res.history.train_loss_all[0, 0] == pytest.approx(rec["best_risk"], rel=1e-12)
    assert res.history.elapsed[0] >= rec["seconds"]  # its time counts in the budget
    # another search on the same plants: the same start risk, another CMA-ES trace
    other = autotune(gains, plant, cfg, explore=6, search_seed=7, **kw)
    assert other.explored["start_risk"] == rec["start_risk"] and other.explored["trace"] != rec["trace"]


def test_the_history_figure_draws_the_cma_es_phase_before_iteration_0():
    import matplotlib
    matplotlib.use("Agg")
    from tuning.autotune import History
    from tuning.plots import plot_history
    k = 3
    h = History(iteration=np.arange(k), train_loss=np.array([0.5, 0.2, 0.1]), val_loss=np.array([0.6, np.nan, 0.2]),
                grad_norm=np.ones(k), train_diverged=np.zeros(k, int), val_diverged=np.zeros(k, int),
                elapsed=np.arange(k, dtype=float), gains={"K1": np.array([1.0, 2.0, 3.0])},
                train_loss_all=np.zeros((k, 1)), val_loss_all=np.zeros((k, 1)), val_constraints=np.zeros((k, 0)),
                accepted=np.ones(k, bool))
    rec = dict(start_risk=0.9, trace=[0.8, 0.8, 0.4, 0.3])
    fig = plot_history(h, explored=rec)
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("CMA-ES phase")]
    np.testing.assert_array_equal(line.get_xdata(), [-4, -3, -2, -1, 0])  # generation g at g - G
    np.testing.assert_array_equal(line.get_ydata(), [0.9, 0.8, 0.8, 0.4, 0.3])
    (isl,) = [ln for ln in plot_history(h, explored={**rec, "islands": 3, "scout": 1}).axes[0].get_lines()
              if ln.get_label().startswith("CMA-ES phase")]
    assert isl.get_label() == "CMA-ES phase: best training risk (3 islands x 1 generations, then 3)"
    without = plot_history(h)
    assert not [ln for ln in without.axes[0].get_lines() if ln.get_label().startswith("CMA-ES")]
    # gains selected off the history (repair, boundary search): a line at their validation risk
    assert not [ln for ln in without.axes[0].get_lines() if ln.get_label().startswith("selected")]
    (sel,) = [ln for ln in plot_history(h, selected=(0.3, "boundary search, t = 0.8")).axes[0].get_lines()
              if ln.get_label() == "selected: boundary search, t = 0.8"]
    np.testing.assert_array_equal(sel.get_ydata(), [0.3, 0.3])
    # two restarts: each one's validation drawn, the best validated marked wherever it lies
    two = h._replace(val_loss_all=np.array([[0.6, 0.7], [np.nan, np.nan], [0.2, 0.1]]))
    (best,) = [ln for ln in plot_history(two).axes[0].get_lines() if ln.get_label().startswith("best validated")]
    assert best.get_label() == "best validated (iteration 2, restart 1)" and list(best.get_ydata()) == [0.1]
