"""Stress corners: the two-level design (checked by brute force), the corners' values (scipy's
quantiles) and `jaxslider tune`'s check of the gains on them (a driver limit that fails by design)."""
import itertools

import numpy as np
import pytest
import scipy.stats

from jaxslider import get_preset, uncertainty
from jaxslider.cli import main
from tuning.realizations import stress_set


@pytest.mark.parametrize("dim", [1, 2, 3, 4, 5, 8, 9, 16, 17])
def test_the_design_is_balanced_pairwise_complete_and_no_column_is_a_product_of_two(dim):
    X = uncertainty.stress_design(dim).astype(int)
    n = X.shape[0]
    assert X.shape == (n, dim) and set(np.unique(X)) <= {-1, 1}
    assert n // 2 >= dim and (n == 2 or n // 4 < dim)  # the smallest such power of two
    assert np.all(X.sum(axis=0) == 0)  # balanced
    for i, j in itertools.combinations(range(dim), 2):  # every pair in all four combinations, n / 4 times each
        combos = {(a, b): 0 for a in (-1, 1) for b in (-1, 1)}
        for a, b in zip(X[:, i], X[:, j]):
            combos[(a, b)] += 1
        assert set(combos.values()) == {n // 4}, (i, j, combos)
    for i, j, k in itertools.permutations(range(dim), 3):  # resolution IV: no main effect is an interaction
        assert not np.array_equal(X[:, i] * X[:, j], X[:, k])
    assert len({tuple(r) for r in X}) == n  # no corner twice


def test_the_corners_sit_at_each_fields_quantiles():
    q = 0.02
    spec = uncertainty.parse_spec({"params": {
        "m": {"dist": "normal", "std": 0.03, "low": 0.95, "high": 1.1, "relative": True},
        "c": {"dist": "lognormal", "log_std": 0.3, "relative": True},
        "dist_freq": {"dist": "uniform", "low": 5.0, "high": 50.0},
        "quantum": {"dist": "choice", "values": [5e-10, 1e-9, 2e-9], "probs": [0.25, 0.5, 0.25]}}})
    base = get_preset("realistic").plant
    v = uncertainty.stress_values(spec, base, q)
    X = uncertainty.stress_design(4)
    m0, c0 = float(base.m), float(base.c)
    a, b = (0.95 - 1) / 0.03, (1.1 - 1) / 0.03
    m_ref = m0 * (1 + 0.03 * scipy.stats.truncnorm.ppf(np.where(X[:, 0] > 0, 1 - q, q), a, b))
    np.testing.assert_allclose(v["m"], m_ref, rtol=1e-12)
    c_ref = scipy.stats.lognorm.ppf(np.where(X[:, 1] > 0, 1 - q, q), 0.3, scale=c0)
    np.testing.assert_allclose(v["c"], c_ref, rtol=1e-12)
    np.testing.assert_allclose(v["dist_freq"], np.where(X[:, 2] > 0, 50 - 45 * q, 5 + 45 * q), rtol=1e-12)
    np.testing.assert_array_equal(v["quantum"], np.where(X[:, 3] > 0, 2e-9, 5e-10))
    corners = stress_set(spec, base, 0, q)
    np.testing.assert_array_equal(np.asarray(corners.plants.m), v["m"])
    assert np.asarray(corners.keys).shape == (8, 2) and len({tuple(k) for k in np.asarray(corners.keys)}) == 8
    assert stress_set(uncertainty.UncertaintySpec(), base, 0, q) is None
    for bad in (0.0, 0.5, -0.1, float("nan")):
        with pytest.raises(uncertainty.SpecError, match="stress quantile"):
            uncertainty.stress_values(spec, base, bad)


def test_tune_reports_the_corners_where_the_driver_limit_is_exceeded_and_their_common_level(tmp_path, capsys):
    """u_max is 1 nV on the corners where its column of the design is low (any control action exceeds
    it) and 1 kV elsewhere (never reached): exactly those 8 of 16 corners fail, and u_max low is the
    one level they share (any other column is balanced within them). Every iterate is validated, so the
    second best fails the same corners and the repair and the search run toward it too (`targets`):
    neither way helps, and the first stands."""
    import json
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"params": {
        "u_max": {"dist": "choice", "values": [1e-9, 1e3]},
        **{f: {"dist": "normal", "std": 0.01, "relative": True} for f in ("m", "c", "R", "L")}}}))
    out, report = tmp_path / "g.json", tmp_path / "r.json"
    rc = main(["tune", "--horizon", "0.02", "--settle", "0.005", "--duration", "0.03", "--realizations", "1",
               "--test-realizations", "0", "--explore", "0", "--restarts", "1", "--no-progress",
               "--spec", str(spec), "--checkpoint-dir", "", "--out", str(out), "--report", str(report), "--repair", "2",
               "--boundary", "2", "--iterations", "2", "--validate-every", "1"])
    text = capsys.readouterr().out
    assert rc == 0, text
    t = json.loads(report.read_text())["targets"]
    assert [(x["failed"], x["result_failed"], x["selected"]) for x in t] == [(8, 8, True), (8, 8, False)], t
    assert t[0]["validation_risk"] <= t[1]["validation_risk"]
    assert "target 2: repair: the selection fails 8 stress corner(s)" in text and "targets: the repair and the " \
        "boundary search ran toward the best validated iterate" in text and "the first's result selected" in text, text
    rp = json.loads(report.read_text())["repair"]  # no gains keep |u| <= 1 nV: the repair pass cannot help
    assert rp["scenarios"] == rp["failed_after"] and len(rp["scenarios"]) == 8 and not rp["kept"]
    assert rp["iterations"] == 2 and rp["scenario_c"] > 0
    assert "repair pass: the best validated iterate failed 8 corner(s)" in text and "not selected" in text, text
    b = json.loads(report.read_text())["boundary"]  # then the line from the starting gains, which fail the same 8
    assert b["from_start"] and b["start_failed"] == 8 and not b["start_usable"] and not b["kept"]
    assert len(b["points"]) == 2 and all(p["corners_failed"] == 8 for p in b["points"] if p["corners_failed"] is not None)
    assert "boundary search: 2 points on the line from the starting gains (which fail 8 corner(s)" in text, text
    s = json.loads(report.read_text())["stress"]
    j = uncertainty.load_spec(spec).names.index("u_max")  # the spec's own field order
    low = np.flatnonzero(uncertainty.stress_design(5)[:, j] < 0).tolist()
    assert s["count"] == 16 and s["quantile"] == 0.01
    for g in ("before", "after"):
        assert s[g]["failed"] == low
        assert s[g]["common"] == [dict(field="u_max", level="low", value=1e-9, nominal=None)]
        assert s[g]["worst_rms"] > 0
    assert ("warning: the tuned gains saturate or diverge on 8 of the 16 stress corners, all with u_max at 1 % "
            "(1e-09)") in text, text
    rc = main(["tune", "--stress", "0.5", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--stress = 0.5 must be 0 (no check) or a quantile in (0, 0.5)" in err


def test_the_selection_takes_the_best_ranked_iterate_it_finds_that_fails_no_corner():
    from tuning.autotune import STRESS_BATCH, _stress_pick
    assert STRESS_BATCH == 8
    # 70 distinct gains (k = 0..69, the risk rising with k) and one duplicate of k = 3
    entries = [[0, 0.1 + 0.001 * k, k, 0, 0.1 + 0.001 * k] for k in range(70)] + [[0, 0.1035, 3, 1, 0.1035]]
    entries.reverse()  # given in any order: sorted by key
    runs = []

    def failures(failing):
        def f(es):
            runs.append([e[2] for e in es])
            return np.array([int(failing(e[2])) for e in es])
        return f

    gains_of = lambda e: (e[2],)
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: False))
    assert pick[2] == 0 and rank == 0 and runs == [[0]]  # the best passes: run alone, kept
    runs.clear()
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: k != 3))  # not monotone: only rank 3 passes
    assert pick[2] == 3 and rank == 3 and runs == [[0], list(range(1, 9))]
    runs.clear()
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: k < 11))  # the first 11 fail
    assert pick[2] == 11 and rank == 11
    assert runs == [[0], list(range(1, 9)), [16, 32, 64, 69], [9, 10, 11, 12, 13, 14, 15]]
    runs.clear()
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: k < 69))  # only the last passes
    assert pick[2] == 69 and rank == 69 and len(runs) == 4
    runs.clear()
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: True))  # none passes: the best is kept
    assert pick[2] == 0 and rank == 0 and len(runs) == 3
    runs.clear()
    pick, rank = _stress_pick(entries[-3:], gains_of, failures(lambda k: k == 0))  # k = 0, 1, 2
    assert pick[2] == 1 and runs == [[0], [1, 2]]
    runs.clear()
    # the anchor, the entry the best's path started from (here k = 40), takes rank 8's place in the first batch
    anchor = lambda best: entries[-41]
    assert entries[-41][2] == 40
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: k not in (8, 40)), anchor)
    assert pick[2] == 40 and rank == 40 and runs == [[0], [*range(1, 8), 40]]
    runs.clear()  # a passing rank before the anchor is still preferred; an anchor within 1 .. 8 changes nothing
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: k not in (5, 40)), anchor)
    assert pick[2] == 5 and runs == [[0], [*range(1, 8), 40]]
    runs.clear()
    pick, rank = _stress_pick(entries, gains_of, failures(lambda k: k != 3), lambda best: entries[-6])
    assert pick[2] == 3 and runs == [[0], list(range(1, 9))]


def test_the_boundary_search_takes_the_best_validating_chord_point_that_keeps_every_corner():
    """`job.boundary_search` against plain rollouts: the chord's gains by hand (geometric in each gain),
    each point's corner max |u| and validation loss from `loop.rollout` and `objective.trajectory_terms`,
    and a driver limit on the corners set between the points' values, so that some points fail; then a
    tracking-RMS requirement that S meets, misses, or that every point meets, against numpy's quantile."""
    import dataclasses
    import math
    from types import SimpleNamespace

    import jax

    from jaxslider.loop import rollout
    from tuning.job import boundary_search
    from tuning.objective import Objective, trajectory_terms
    from tuning.realizations import VALIDATION, max_delay, realization_set
    from tuning.risk import parse_requirement, parse_risk
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.03)
    obj, spec = Objective(settle=0.005), uncertainty.default_spec("realistic")
    target = gains._replace(K1=gains.K1 * 3.0, G1=gains.G1 * 0.5, sigma=gains.sigma * 2.0)
    val = realization_set(spec, plant, 0, 2, VALIDATION)
    corners = jax.tree.map(lambda a: a[:2], stress_set(spec, plant, 0, 0.01))
    c2 = dataclasses.replace(cfg, max_delay=max(cfg.max_delay, max_delay(val), max_delay(corners)))
    ts = [0.25, 0.5, 0.75, 1.0]
    point = lambda t: gains._replace(**{k: float(getattr(gains, k)) ** (1 - t) * float(getattr(target, k)) ** t
                                        for k in gains._fields})

    def terms(g, real):
        out = []
        for i in range(2):
            p = jax.tree.map(lambda a: a[i], real.plants)
            out.append(trajectory_terms(rollout(g, p, c2, real.keys[i]), p.u_max, obj, c2))
        return out
    on_val = {t: terms(point(t), val) for t in [0.0] + ts}
    loss = {t: float(np.mean([x.loss for x in on_val[t]])) for t in on_val}
    max_u = {t: max(float(x.max_abs_u) for x in terms(point(t), corners)) for t in ts}
    best_t = min(ts, key=loss.get)
    # the median: some points fail; just below the least-loss point's max |u|: that one fails too
    for limit in (float(np.median(list(max_u.values()))), max_u[best_t] * (1 - 1e-9)):
        lim = corners._replace(plants=corners.plants._replace(u_max=np.full(2, limit)))
        res = SimpleNamespace(gains=gains, best_val_loss=loss[0.0], val_constraints=())
        b = boundary_search(res, target, 2, 4, cfg, val, lim, 1, obj, parse_risk("mean"), (), 0.99)
        assert [p["t"] for p in b["points"]] == ts
        kept = [t for t in ts if max_u[t] <= limit and loss[t] < loss[0.0]]
        # the corners run on the points below S in order of their loss, up to the first that keeps them
        ran = {t for t in ts if loss[t] < loss[0.0] and (not kept or loss[t] <= min(loss[k] for k in kept))}
        for p in b["points"]:
            assert p["validation_risk"] == pytest.approx(loss[p["t"]], rel=1e-9)
            assert (p["corners_failed"] is not None) == (p["t"] in ran)
            assert p["t"] not in ran or (p["corners_failed"] > 0) == (max_u[p["t"]] > limit)
        assert b["kept"] == bool(kept) and b["validation_risk_before"] == loss[0.0]
        assert best_t not in kept or limit > max_u[best_t]
        if kept:
            best = min(kept, key=loss.get)
            assert b["t"] == best and b["validation_risk"] == pytest.approx(loss[best], rel=1e-9)
            assert math.isclose(float(b["gains"].K1), float(gains.K1) * 3.0 ** best, rel_tol=1e-12)
        else:
            assert b["t"] is None and "gains" not in b
    # a tracking-RMS requirement (numpy's inverted-CDF quantile of the points' validation RMS, which grows along
    # this chord), every corner within an infinite limit: one that S meets must hold, one it misses not worsen
    rms = {t: float(np.quantile([float(x.rms_error) for x in on_val[t]], 0.99, method="inverted_cdf")) for t in on_val}
    lim = corners._replace(plants=corners.plants._replace(u_max=np.full(2, np.inf)))
    picks = []
    for bound in (rms[0.0] * (1 + 1e-9), rms[0.0] / 2, max(rms.values())):
        c0 = math.log(rms[0.0] / bound)
        res = SimpleNamespace(gains=gains, best_val_loss=loss[0.0], val_constraints=(c0,))
        b = boundary_search(res, target, 2, 4, cfg, val, lim, 1, obj, parse_risk("mean"),
                            (parse_requirement(f"rms<={bound!r}"),), 0.99)
        kept = [t for t in ts if loss[t] < loss[0.0] and rms[t] <= max(rms[0.0], bound) * (1 + 1e-12)]
        assert b["t"] == (min(kept, key=loss.get) if kept else None)
        picks.append(b["t"])
        if kept:
            assert b["validation_c"][0] == pytest.approx(math.log(rms[b["t"]] / bound), abs=1e-9)
    assert len(set(picks)) > 1  # the requirement decided


def test_the_starting_gains_anchor_the_boundary_search_when_nothing_validated_keeps_every_corner():
    """`job.start_anchor` against plain rollouts: the starting gains' validation loss (`loop.rollout`, the
    mean of `objective.trajectory_terms`), a requirement's c against numpy's quantile, and the corners
    they fail under a driver limit set between the two corners' max |u|; not usable where they fail one
    or a validation plant diverges. Then `boundary_search` from a start that fails a corner (capped=False): every chord point
    is a candidate, whatever its risk against the start's."""
    import dataclasses
    import math
    from typing import NamedTuple

    import jax

    from jaxslider.loop import rollout
    from tuning.job import boundary_search, start_anchor
    from tuning.objective import Objective, trajectory_terms
    from tuning.realizations import VALIDATION, max_delay, realization_set
    from tuning.risk import parse_requirement, parse_risk
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.03)
    obj, spec, mean = Objective(settle=0.005), uncertainty.default_spec("realistic"), parse_risk("mean")
    val = realization_set(spec, plant, 0, 2, VALIDATION)
    corners = jax.tree.map(lambda a: a[:2], stress_set(spec, plant, 0, 0.01))
    c2 = dataclasses.replace(cfg, max_delay=max(cfg.max_delay, max_delay(val), max_delay(corners)))

    def terms(g, real):
        return [trajectory_terms(rollout(g, jax.tree.map(lambda a: a[i], real.plants), c2, real.keys[i]),
                                 real.plants.u_max[i], obj, c2) for i in range(2)]
    on_val = terms(gains, val)
    loss = float(np.mean([x.loss for x in on_val]))
    rms = float(np.quantile([float(x.rms_error) for x in on_val], 0.99, method="inverted_cdf"))
    u = [float(x.max_abs_u) for x in terms(gains, corners)]
    assert u[0] != u[1]

    class Res(NamedTuple):
        gains: object
        best_val_loss: float
        val_constraints: tuple
        stress_failed: tuple
        feasible: bool
    failing = Res(gains._replace(K1=gains.K1 * 3.0), 1e-9, (0.5,), (0, 1), False)
    req = parse_requirement(f"rms<={2 * rms!r}")
    limit = lambda v: corners._replace(plants=corners.plants._replace(u_max=np.full(2, v)))
    a, usable = start_anchor(failing, gains, cfg, val, limit(max(u) * 1.01), 1, obj, mean, (req,), 0.99)
    assert usable and float(a.gains.K1) == float(gains.K1) and a.stress_failed == () and a.feasible
    assert a.best_val_loss == pytest.approx(loss, rel=1e-9)
    assert a.val_constraints[0] == pytest.approx(math.log(0.5), abs=1e-9)
    a, usable = start_anchor(failing, gains, cfg, val, limit(sum(u) / 2), 1, obj, mean, (req,), 0.99)
    assert not usable and a.stress_failed == (int(np.argmax(u)),) and a.best_val_loss == pytest.approx(loss, rel=1e-9)
    diverging = val._replace(plants=val.plants._replace(m=np.asarray(val.plants.m) * np.array([1.0, -1.0])))
    a, usable = start_anchor(failing, gains, cfg, diverging, limit(max(u) * 1.01), 1, obj, mean, (), 0.99)
    assert not usable and a.stress_failed == ()
    # from a start that fails: capped, a point must validate below it; not capped, the least-risk point that keeps
    # every corner, here under a limit every point meets
    target = gains._replace(K1=gains.K1 * 3.0)
    high = loss * 1e-6  # a start 'validating' far below every point: capped, none is a candidate
    for capped, n_cand in ((True, 0), (False, 4)):
        b = boundary_search(Res(gains, high, (), (0,), False), target, 2, 4, cfg, val, limit(np.inf), 1, obj, mean, (),
                            0.99, capped=capped)
        assert b["kept"] == (n_cand > 0)
        if n_cand:
            f = {p["t"]: p["validation_risk"] for p in b["points"]}
            assert b["t"] == min(f, key=f.get)


def test_the_boundary_search_halves_the_step_past_its_pick_toward_a_point_that_validates_lower():
    """`boundary_search(refine=4)` against plain rollouts, on a chord (sigma halved) where the grid's pick
    t = 0.25 keeps the corners under a driver limit set between its max |u| and that of t = 0.5, which
    validates lower: each halving's midpoint of the bracket left, its loss and corners by `loop.rollout`,
    taken (the bracket's lower end) iff it validates below the pick so far and keeps every corner. Then
    the same bracket as the line from S = t 0.25 to T = t 0.5 with one grid point (T, which fails): the
    halvings start from S, which keeps every corner."""
    import dataclasses
    from types import SimpleNamespace

    import jax

    from jaxslider.loop import rollout
    from tuning.job import boundary_search
    from tuning.objective import Objective, trajectory_terms
    from tuning.realizations import VALIDATION, max_delay, realization_set
    from tuning.risk import parse_risk
    gains, plant, cfg = get_preset("realistic")
    cfg = dataclasses.replace(cfg, duration=0.03)
    obj, spec = Objective(settle=0.005), uncertainty.default_spec("realistic")
    target = gains._replace(sigma=gains.sigma * 0.5)
    val = realization_set(spec, plant, 0, 2, VALIDATION)
    corners = jax.tree.map(lambda a: a[:2], stress_set(spec, plant, 0, 0.01))
    c2 = dataclasses.replace(cfg, max_delay=max(cfg.max_delay, max_delay(val), max_delay(corners)))
    point = lambda t: gains._replace(sigma=float(gains.sigma) * 0.5 ** t)

    def on(t):  # (mean validation loss, max |u| over the corners)
        terms = [trajectory_terms(rollout(point(t), jax.tree.map(lambda a: a[i], r.plants), c2, r.keys[i]),
                                  r.plants.u_max[i], obj, c2) for r in (val, corners) for i in range(2)]
        return float(np.mean([x.loss for x in terms[:2]])), max(float(x.max_abs_u) for x in terms[2:])
    (l1, u1), (l2, u2) = on(0.25), on(0.5)
    assert l2 < l1 and u1 < u2  # the premise: the next grid point validates lower and needs more voltage
    limit = (u1 + u2) / 2
    lim = corners._replace(plants=corners.plants._replace(u_max=np.full(2, limit)))
    res = SimpleNamespace(gains=gains, best_val_loss=1.0, val_constraints=())  # any point validates below S
    b = boundary_search(res, target, 2, 4, cfg, val, lim, 1, obj, parse_risk("mean"), (), 0.99, refine=4)
    assert b["points"][0]["corners_failed"] == 0 and b["points"][1]["corners_failed"] > 0
    assert len(b["edge"]) == 4
    lo, hi, best, seen = 0.25, 0.5, l1, {}
    for p in b["edge"]:
        assert p["t"] == (lo + hi) / 2
        loss, u = seen[p["t"]] = on(p["t"])
        assert p["validation_risk"] == pytest.approx(loss, rel=1e-9)
        if loss < best and u <= limit:
            lo, best = p["t"], loss
            assert p["corners_failed"] == 0
        else:
            hi = p["t"]
            assert p["corners_failed"] is None or p["corners_failed"] > 0
    assert b["kept"] and b["t"] == lo and b["validation_risk"] == pytest.approx(best, rel=1e-9)
    assert float(b["gains"].sigma) == pytest.approx(float(gains.sigma) * 0.5 ** lo, rel=1e-12)
    # no grid point kept, S keeping every corner: the same halvings between S and t = 1/n. Here S = the point
    # at 0.25, T = at 0.5 and n = 1, so the midpoints are those above (t' = 4 (t - 0.25)), the same decisions
    S2, T2 = point(0.25), point(0.5)
    b2 = boundary_search(SimpleNamespace(gains=S2, best_val_loss=l1, val_constraints=()), T2, 2, 1, cfg, val, lim, 1,
                         obj, parse_risk("mean"), (), 0.99, refine=4)
    assert b2["points"][0]["corners_failed"] > 0 and [4 * (t - 0.25) for t in seen] == [p["t"] for p in b2["edge"]]
    for p, (loss, u) in zip(b2["edge"], seen.values()):
        assert p["validation_risk"] == pytest.approx(loss, rel=1e-6)
    assert b2["kept"] and b2["t"] == 4 * (lo - 0.25) and b2["validation_risk"] == pytest.approx(best, rel=1e-6)
