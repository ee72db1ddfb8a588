"""The stage (jaxslider/plant.py, Eq. 6-9) against scipy's solve_ivp of the same ODE written here
in numpy, RK4's convergence order, the W' calibration and the sensor model."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxslider  # noqa: F401  (enables float64)
from jaxslider import presets
from jaxslider.plant import flux_and_magnetic_force, measure, rk4_period

# Ripple, smooth Coulomb friction and disturbance on. coulomb_v = 1e-2 m/s keeps the tanh's
# transition (crossed in ~1 ms at the accelerations below) resolved by the 25 us RK4 step, as the
# tolerance argument below assumes; a sharper tanh needs more substeps, not a looser tolerance.
EXTRAS = dict(ripple_amp=2e-3, ripple_pitch=5e-3, ripple_phase=0.3, coulomb=5e-3, coulomb_v=1e-2,
              cable_k=3.0, dist_const=1e-3, dist_amp=2e-3, dist_freq=50.0)
PLANTS = {"table1": presets.plant_params(), "extras": presets.plant_params(**EXTRAS)}


def numpy_rhs(pp, u_of_t):
    """Eq. 6-9 plus the documented extra forces, written independently of the package."""
    P = {k: float(v) for k, v in pp._asdict().items()}
    m, c, R, L = P["m"], P["c"], P["R"], P["L"]
    a, b, k, ly, w = P["a_hat"], P["b_hat"], P["k_hat"], P["l_y"], P["w_scale"]

    def f(t, x):
        y, v, i = x
        phi = a - b * (math.cosh(k * y) - 1.0)  # Eq. 8
        Wp = w * (-b * b * math.sinh(k * ly) * math.sinh(2 * k * y)
                  + 4 * (a * b + b * b) * math.sinh(k * ly / 2) * math.sinh(k * y))  # Eq. 9
        ext = (P["ripple_amp"] * math.sin(2 * math.pi * y / P["ripple_pitch"] + P["ripple_phase"])
               - P["coulomb"] * math.tanh(v / P["coulomb_v"]) - P["cable_k"] * y
               + P["dist_const"] + P["dist_amp"] * math.sin(2 * math.pi * P["dist_freq"] * t))
        return [v, (-c * v + phi * i - Wp + ext) / m, (-R * i - phi * v + u_of_t(t)) / L]  # Eq. 6, 7
    return f


DT, NSUB = 1e-4, 4


@jax.jit
def _periods(p, x0, us):
    """Repeated rk4_period calls, one per control period, with us[k] held over period k."""
    ts = jnp.arange(us.shape[0]) * DT

    def body(x, tu):
        x1 = rk4_period(p, tu[0], x, tu[1], DT, NSUB)
        return x1, x1
    return jax.lax.scan(body, x0, jnp.stack([ts, us], axis=1))[1]


X0 = np.array([2e-4, 0.0, 0.0])
# RK4 with h = 2.5e-5 s against the fastest time constants (L/R = 1.6 ms, m R / Phi^2 = 1.3 ms):
# h/tau ~ 0.02, global error ~ (h/tau)^4 ~ 1e-7 times a small constant; observed ~1e-9 of each
# signal's range, so 1e-8 of the range is the tolerance.
RTOL_RANGE = 1e-8


@pytest.mark.parametrize("name", list(PLANTS))
def test_held_voltage_matches_solve_ivp(name):
    p = PLANTS[name]
    n, u = 500, 0.5
    xs = np.asarray(_periods(p, jnp.asarray(X0), jnp.full(n, u)))
    sol = solve_ivp(numpy_rhs(p, lambda t: u), (0.0, n * DT), X0, method="DOP853", rtol=1e-12, atol=1e-16,
                    t_eval=np.arange(1, n + 1) * DT)
    assert sol.success
    ref = sol.y.T
    scale = np.abs(ref).max(axis=0)
    np.testing.assert_array_less(np.abs(xs - ref).max(axis=0), RTOL_RANGE * scale)
    assert ref[-1, 0] - X0[0] > 5e-4  # it really moved (terminal speed ~ u / Phi ~ 16 mm/s)


@pytest.mark.parametrize("name", list(PLANTS))
def test_sine_voltage_held_per_period_matches_solve_ivp(name):
    p = PLANTS[name]
    n = 200
    us = 2.0 * np.sin(2 * np.pi * 100.0 * np.arange(n) * DT)  # 100 Hz, sampled at period starts
    xs = np.asarray(_periods(p, jnp.asarray(X0), jnp.asarray(us)))
    ref, x = [], X0.copy()
    for k in range(n):  # zero-order hold: a fresh integration per period with u constant
        sol = solve_ivp(numpy_rhs(p, lambda t, uk=us[k]: uk), (k * DT, (k + 1) * DT), x, method="DOP853",
                        rtol=1e-12, atol=1e-16)
        assert sol.success
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    scale = np.abs(ref).max(axis=0)
    np.testing.assert_array_less(np.abs(xs - ref).max(axis=0), RTOL_RANGE * scale)
    assert np.ptp(ref[:, 1]) > 0 and ref[:, 1].min() < 0 < ref[:, 1].max()  # velocity reverses


def test_rk4_fourth_order_convergence():
    p = PLANTS["extras"]
    u, T_end = 5.0, 0.02  # 5 V: y reaches ~3 mm, where cosh/sinh nonlinearity matters
    x0 = np.zeros(3)

    @jax.jit
    def run(x0, h, nsteps):
        return jax.lax.fori_loop(0, nsteps, lambda j, x: rk4_period(p, j * h, x, u, h, 1), x0)

    sol = solve_ivp(numpy_rhs(p, lambda t: u), (0.0, T_end), x0, method="DOP853", rtol=1e-13, atol=1e-18)
    ref = sol.y[:, -1]
    ns = [100, 200, 400, 800]
    hs = np.array([T_end / n for n in ns])
    errs = np.array([np.max(np.abs(np.asarray(run(jnp.asarray(x0), h, n)) - ref) / np.abs(ref))
                     for h, n in zip(hs, ns)])
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 3.7 <= slope <= 4.3, (slope, errs)
    assert errs[-1] > 1e3 * 1e-13  # still far above the reference's own error


def _fd(f, h=1e-7):
    return (f(h) - f(-h)) / (2 * h)


def test_calibrated_magnetic_stiffness():
    p = presets.plant_params()
    k = _fd(lambda y: float(flux_and_magnetic_force(p, jnp.asarray(y))[1]))
    assert k == pytest.approx(presets.MAGNETIC_STIFFNESS, rel=1e-6)
    assert presets.MAGNETIC_STIFFNESS == 2.5  # Table 1 k, which the nominal f0 uses


def test_realistic_magnetic_stiffness_is_the_documented_plus_20_percent():
    """docs/model.md, realistic: W' stiffness +20 % over the nominal k = 2.5 N/m (issue 14 item 1:
    it was 4.24 N/m, +70 %, the nominal calibration scaled by 1.2 but evaluated with the perturbed
    a_hat, b_hat, k_hat)."""
    p = presets.realistic().plant
    k = _fd(lambda y: float(flux_and_magnetic_force(p, jnp.asarray(y))[1]))
    assert k == pytest.approx(1.2 * 2.5, rel=1e-6)
    assert float(p.a_hat) == pytest.approx(31.7 * 0.98) and float(p.b_hat) == pytest.approx(12.0 * 1.05)


def test_literal_magnetic_stiffness():
    # Eq. 9 as printed with Table 1 (PAPER-NOTES 2, 8), computed here from the raw numbers.
    Lx, Lz, ly, mu0, muf = 0.01, 0.05, 0.05, 4 * math.pi * 1e-5, 6.3e-3
    a, b, kk = 31.7, 12.0, 100.0
    pref = Lx * Lz * (mu0 - muf) / (2 * mu0 * muf)
    slope = -2 * kk * b * b * math.sinh(kk * ly) + 4 * kk * (a * b + b * b) * math.sinh(kk * ly / 2)
    expected = pref * slope
    p = presets.plant_params("literal")
    k = _fd(lambda y: float(flux_and_magnetic_force(p, jnp.asarray(y))[1]))
    assert k == pytest.approx(expected, rel=1e-6)
    assert k == pytest.approx(1.7e6, rel=0.02)  # ~1.7e6 N/m against k = 2.5 N/m


def test_measure_quantisation():
    q = 1e-9
    p = presets.plant_params(quantum=q)
    ys = np.random.default_rng(0).uniform(-3e-3, 3e-3, 2000)
    ym = np.asarray(jax.vmap(lambda y: measure(p, y, 0.0))(jnp.asarray(ys)))
    steps = ym / q
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)  # multiples of q
    assert np.all(np.abs(ym - ys) <= 0.5 * q * (1 + 1e-6))  # nearest multiple
    assert np.all(np.asarray(jax.vmap(lambda y: measure(presets.plant_params(), y, 0.7))(jnp.asarray(ys))) == ys)


def test_measure_noise_std():
    std, n = 3e-9, 100_000
    p = presets.plant_params(noise_std=std)
    z = np.random.default_rng(1).standard_normal(n)
    ym = np.asarray(jax.vmap(lambda zz: measure(p, jnp.asarray(1e-3), zz))(jnp.asarray(z)))
    s = np.std(ym - 1e-3)
    assert abs(s - std) <= 4 * std / math.sqrt(2 * n)  # se of a normal sample std
    assert abs(np.mean(ym - 1e-3)) <= 4 * std / math.sqrt(n)


@pytest.mark.parametrize("quantum,noise_std", [(0.0, 0.0), (1e-9, 0.0), (1e-9, 2e-9), (1e-6, 0.0)])
def test_measure_gradient_straight_through(quantum, noise_std):
    p = presets.plant_params(quantum=quantum, noise_std=noise_std)
    for y in (0.0, 1.234567e-3, -7.7e-7):
        assert float(jax.grad(lambda yy: measure(p, yy, 0.3))(jnp.asarray(y))) == 1.0


def _plain_rk4(p, t0, x, u, force_actuator):
    """rk4_period's arithmetic on `derivatives` itself, so JAX differentiates it by its own rules."""
    from jaxslider.plant import derivatives
    h = DT / NSUB
    for j in range(NSUB):
        t = t0 + j * h
        k1 = derivatives(p, t, x, u, force_actuator)
        k2 = derivatives(p, t + 0.5 * h, x + 0.5 * h * k1, u, force_actuator)
        k3 = derivatives(p, t + 0.5 * h, x + 0.5 * h * k2, u, force_actuator)
        k4 = derivatives(p, t + h, x + h * k3, u, force_actuator)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("force_actuator", [False, True])
@pytest.mark.parametrize("name", list(PLANTS))
def test_stage_vjp_matches_autodiff_and_central_differences(name, force_actuator):
    """rk4_period's reverse mode (the hand-written stage VJP, plant._stage_bwd) against JAX's own
    rules applied to `derivatives`, in x, u, the plant parameters and t0; and one direction against
    central differences of the forward map, which involves no derivative code at all."""
    p = PLANTS[name]
    x = jnp.array([1.3e-3, 4e-3, 0.02])  # off-centre, moving, current flowing: every partial nonzero
    u, t0 = jnp.asarray(1.7), jnp.asarray(0.0123)
    ct = jnp.array([0.7, -1.1e-3, 2.3e-2])  # cotangents of the same order as the state's derivatives
    fa = force_actuator
    hand = jax.vjp(lambda p, t0, x, u: rk4_period(p, t0, x, u, DT, NSUB, fa), p, t0, x, u)[1](ct)
    auto = jax.vjp(lambda p, t0, x, u: _plain_rk4(p, t0, x, u, fa), p, t0, x, u)[1](ct)
    for a, b in zip(jax.tree.leaves(hand), jax.tree.leaves(auto)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15 * float(jnp.max(jnp.abs(b))))
    # <ct, d rk4 / dx . dx>, by central differences (the map is smooth: error ~ h^2 ~ 1e-12 relative)
    dx = jnp.array([1e-4, 2e-3, 1e-2])
    f = lambda s: jnp.dot(ct, rk4_period(p, t0, x + s * dx, u, DT, NSUB, fa))
    s = 1e-3
    fd = (f(s) - f(-s)) / (2 * s)
    np.testing.assert_allclose(jnp.dot(hand[2], dx), fd, rtol=1e-7)


def test_disturbed_preset_is_what_its_table_says():
    """docs/model.md, disturbed: cogging 2 % of the driver-limited peak force at a 2 mm period, W'
    stiffness 4 x k, a 5 N/m cable spring: checked on the force the plant applies (central differences
    of plant.extra_force and W'), not on the preset's own numbers."""
    from jaxslider.plant import extra_force
    p = presets.disturbed().plant
    peak = 31.7 * 10.0 / 17.5  # Phi u_max / R [N]
    w_stiff = _fd(lambda y: float(flux_and_magnetic_force(p, jnp.asarray(y))[1]))
    assert w_stiff == pytest.approx(4 * 2.5, rel=1e-6)
    f = lambda y: float(extra_force(p, 0.0, jnp.asarray(y), 0.0))  # at rest: ripple + cable + constant force
    ys = np.linspace(0.0, 4e-3, 4001)
    fy = np.array([f(y) for y in ys]) + 5.0 * ys  # the cable spring removed
    assert (fy.max() - fy.min()) / 2 == pytest.approx(0.02 * peak, rel=1e-4)
    assert _fd(lambda y: f(y) - float(p.ripple_amp) * math.sin(2 * math.pi * y / 2e-3 + 0.3)) == pytest.approx(-5.0)
    assert float(p.m) == pytest.approx(0.0755 * 1.3) and float(p.c) == pytest.approx(0.21)
