"""The ideal model (Eq. 3 driven by Eq. 32) and the start of the differentiator of e (issue 14
items 2, 3), against independent oracles: the continuous closed loop integrated by scipy, the
designed poles exp(lambda dt) from the roots of p3 s^2 + p2 s + p1, and the closed form of
s = p4 e + p5 e' + e'' on a known e(t)."""
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxslider as js
from jaxslider import controller as C
from jaxslider.presets import with_controller

Y0 = 2e-5  # plant (and, with ideal_init = plant, ideal model) start offset from r(0) [m]
REFS = {"sine": js.Reference(kind="sine", offset=5e-4, amplitude=1e-3, freq=2.0),  # r'(0) != 0
        "scurve": js.Reference(kind="scurve", start=0.005, move_time=0.03, distance=1e-3)}
DISTINCT = dict(p1=80_000.0, p2=600.0, p3=1.0)  # poles -200, -400 [rad/s]


@functools.lru_cache(maxsize=None)
def run(ref_name, ideal_init, poles="table1", duration=0.04):
    p = js.get_preset("nominal")
    gains = p.gains if poles == "table1" else p.gains._replace(**{k: jnp.asarray(v) for k, v in DISTINCT.items()})
    cfg = dataclasses.replace(p.config, reference=REFS[ref_name], duration=duration, y0=Y0)
    q = with_controller(p._replace(gains=gains, config=cfg), ideal_init=ideal_init)
    return q, js.simulate(*q)


def continuous_ideal_model(gains, cfg, ref, t, y0, v0):
    """m y*'' = -c y*' - k y* + f_u*(t), f_u* of Eq. 32 at every instant (no hold), from (y0, v0)."""
    m, c, k = cfg.m, cfg.c, cfg.k
    p1, p2, p3 = float(gains.p1), float(gains.p2), float(gains.p3)

    ref_at = jax.jit(ref)  # one compiled call per right-hand side evaluation

    def rhs(tt, x):
        rs = ref_at(jnp.asarray(tt))
        r, dr, ddr = float(rs.r), float(rs.dr), float(rs.ddr)
        f_u = m / p3 * (-p1 * (x[0] - r) - p2 * (x[1] - dr)) + c * x[1] + k * x[0] + m * ddr  # Eq. 32
        return [x[1], (-c * x[1] - k * x[0] + f_u) / m]  # Eq. 3

    sol = solve_ivp(rhs, (0.0, t[-1]), [y0, v0], t_eval=t, method="DOP853", rtol=1e-13, atol=1e-20,
                    max_step=2e-4)
    return sol.y[0]


@pytest.mark.parametrize("ref_name", sorted(REFS))
def test_ideal_model_is_the_continuous_closed_loop(ref_name):
    """Eq. 3 + 32 integrated by scipy from the first sample at rest (ideal_init = plant): the
    ideal model equals it at every sample to the integrator's accuracy. The ZOH of Eq. 3 with
    f_u* held (main) is off by ~1e-7 m on a 2e-5 m transient."""
    q, tr = run(ref_name, "plant")
    t = np.asarray(tr.t)
    oracle = continuous_ideal_model(q.gains, q.config.controller, q.config.reference, t, float(tr.y_meas[0]), 0.0)
    err = np.max(np.abs(np.asarray(tr.y_ideal) - oracle))
    print(f"{ref_name}: max |y* - y*_ode| = {err:.3g} m (transient {Y0:g} m)")
    assert err <= 1e-15  # 5e-11 of the transient (measured ~2e-17: DOP853 at rtol 1e-13)


@pytest.mark.parametrize("ref_name", sorted(REFS))
def test_ideal_model_starting_on_the_reference_stays_on_it(ref_name):
    """With y*(0) = r(0), y*'(0) = r'(0) the solution of Eq. 3 + 32 is y* = r for every reference
    (e* = 0 solves p3 e*'' + p2 e*' + p1 e* = 0); main left ~1e-9 m (the nominal preset's floor)."""
    _, tr = run(ref_name, "reference")
    assert np.max(np.abs(np.asarray(tr.y_ideal - tr.r))) <= 1e-18


@pytest.mark.parametrize("poles", ["table1", "distinct"])
def test_discrete_poles_are_the_designed_poles(poles):
    """e*_k = y*_k - r_k obeys e*_{k+2} = (z1 + z2) e*_{k+1} - z1 z2 e*_k with z_i = exp(lambda_i dt),
    lambda_i the roots of p3 s^2 + p2 s + p1 (Table 1: the double pole -250; and -200, -400).
    Main's ZOH model has -226 and -284 for Table 1: a residual of ~5e-4 of e*."""
    q, tr = run("sine", "plant", poles)
    g, dt = q.gains, q.config.controller.dt
    lam = np.roots([float(g.p3), float(g.p2), float(g.p1)])
    z = np.exp(lam * dt)
    a1, a0 = float(np.real(z.sum())), float(np.real(z.prod()))
    es = np.asarray(tr.y_ideal - tr.r)[:300]
    resid = es[2:] - a1 * es[1:-1] + a0 * es[:-2]
    print(f"{poles}: poles {lam}, max residual / max |e*| = {np.max(np.abs(resid)) / np.max(np.abs(es)):.3g}")
    assert np.max(np.abs(resid)) <= 1e-12 * np.max(np.abs(es))


def test_zoh_option_keeps_the_held_force_model():
    """ideal_model = zoh is the former model: Eq. 3 open loop, f_u* held, which leaves y* off r
    by ~1 nm on the sine (so the option really is the old discretisation)."""
    q, _ = run("sine", "reference")
    tr = js.simulate(*with_controller(q, ideal_model="zoh"))
    err = np.max(np.abs(np.asarray(tr.y_ideal - tr.r)))
    assert 1e-10 < err < 1e-8, err


def test_ideal_model_choice_is_checked():
    with pytest.raises(ValueError, match=r"^controller.ideal_model = 'held' is unknown \(allowed: exact, zoh\)$"):
        C.ControllerConfig(ideal_model="held")


# ---- item 2: the differentiator of e starts with e'(0) = y'(0) - y*'(0) --------------------

def open_loop(differentiator, n=40):
    """The controller fed y_meas = r(0) (the stage at rest) on the 1 mm, 2 Hz sine, y* = r.
    Returns (t, s, ds, p4, p5)."""
    gains = js.get_preset("paper").gains
    cfg = C.ControllerConfig(differentiator=differentiator)
    ref = js.Reference(kind="sine")
    rs = ref(jnp.arange(n) * cfg.dt)
    consts = C.controller_constants(gains, cfg)
    y = rs.r[0]

    def body(st, k):
        st, out = C.controller_step(gains, consts, cfg, st, y, jax.tree.map(lambda a: a[k], rs))
        return st, (out.s, out.ds)

    _, (s, ds) = jax.lax.scan(body, C.controller_init(gains, cfg), jnp.arange(n))
    return np.arange(n) * cfg.dt, np.asarray(s), np.asarray(ds), float(gains.p4), float(gains.p5)


def sine_surface(t, p4, p5, A=1e-3, w=4 * math.pi):
    """e = r(0) - r(t) = -A sin(w t): s = p4 e + p5 e' + e'' and its derivative (Eq. 29, e* = 0)."""
    e, de, dde, d3e = -A * np.sin(w * t), -A * w * np.cos(w * t), A * w**2 * np.sin(w * t), A * w**3 * np.cos(w * t)
    return p4 * e + p5 * de + dde, p4 * de + p5 * dde + d3e


def test_difference_differentiator_starts_with_the_known_slope():
    """Backward differences of e = -A sin(w t): s_k within 0.01 m/s^2 of the closed form from the
    first period on (the O(dt) error of the differences is ~2e-3); main had s_0 = 0 and
    s_1 = -195 (a -126 spike: e' started at 0 instead of -A w)."""
    t, s, ds, p4, p5 = open_loop("difference")
    so, dso = sine_surface(t, p4, p5)
    assert np.max(np.abs(s - so)) <= 0.01
    assert np.max(np.abs(ds[1:] - dso[1:])) <= 1e-4 * np.max(np.abs(dso))  # ~6.6e4; main was off by 1.9e6


def test_filtered_differentiator_starts_without_a_transient():
    """The filter starts in its steady state on the ramp of slope e'(0): ds follows the closed
    form from the second period on (main: off by 4.4e5 m/s^3 at start-up). Its value s keeps the
    filter's own bias on a ramp (ZOH input, omega_f dt = 1.26), which is not a start-up effect."""
    t, s, ds, p4, p5 = open_loop("filtered")
    so, dso = sine_surface(t, p4, p5)
    assert np.max(np.abs(ds[1:] - dso[1:])) <= 1e-3 * np.max(np.abs(dso))
    bias = s - so
    assert np.ptp(bias) <= 1e-3 * np.max(np.abs(so))
