"""Generalized Gaussian kernel and shape identification (jaxslider/kernel.py) against scipy and
closed forms (PAPER-NOTES: Eq. 15-16, 40, 42)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special as sps
import scipy.stats as st

import jaxslider  # noqa: F401  (enables float64)
from jaxslider.kernel import (ShapeConfig, dkurtosis_dinvgamma, generalized_gaussian, kurtosis,
                              shape_factor, shape_init, shape_update)

GAMMAS = [0.5, 1.0, 1.5, 2.0, 3.0, 6.0]


@pytest.mark.parametrize("g", GAMMAS)
def test_kurtosis_matches_scipy_gennorm(g):
    # scipy reports the excess kurtosis; K(gamma) of Eq. 40 is the plain one.
    expected = float(st.gennorm(g).stats(moments="k")) + 3.0
    assert float(kurtosis(g)) == pytest.approx(expected, rel=1e-10)


def test_kurtosis_special_values():
    assert float(kurtosis(2.0)) == pytest.approx(3.0, rel=1e-12)  # Gaussian
    assert float(kurtosis(1.0)) == pytest.approx(6.0, rel=1e-12)  # Laplace
    assert float(kurtosis(1e4)) == pytest.approx(1.8, rel=1e-3)  # uniform limit


@pytest.mark.parametrize("g", GAMMAS)
def test_dkurtosis_dinvgamma_matches_finite_difference(g):
    u, h = 1.0 / g, 1e-6 / g
    K = lambda uu: float(st.gennorm(1.0 / uu).stats(moments="k")) + 3.0  # scipy, not the package
    fd = (K(u + h) - K(u - h)) / (2 * h)
    assert float(dkurtosis_dinvgamma(g)) == pytest.approx(fd, rel=1e-6)
    assert float(dkurtosis_dinvgamma(g)) > 0


@pytest.mark.parametrize("g", GAMMAS)
def test_shape_factor_matches_scipy_gamma(g):
    assert float(shape_factor(g)) == pytest.approx(math.sqrt(sps.gamma(3 / g) / sps.gamma(1 / g)), rel=1e-12)


def _points():
    rng = np.random.default_rng(1)
    return rng.normal(size=2), rng.normal(size=(17, 2))


def test_kernel_gaussian_at_gamma_2():
    x, c = _points()
    sigma = 0.7
    d2 = np.sum((x - c) ** 2, axis=1)
    expected = np.exp(-d2 / (2 * sigma**2))  # g(2) = sqrt(1/2)
    got = np.asarray(generalized_gaussian(jnp.asarray(x), jnp.asarray(c), sigma, 2.0))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)


def test_kernel_laplace_at_gamma_1():
    x, c = _points()
    sigma = 0.7
    d = np.linalg.norm(x - c, axis=1)
    expected = np.exp(-math.sqrt(2.0) * d / sigma)  # g(1) = sqrt(Gamma(3)/Gamma(1)) = sqrt(2)
    got = np.asarray(generalized_gaussian(jnp.asarray(x), jnp.asarray(c), sigma, 1.0))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("g", [0.5, 1.3, 3.0])
def test_kernel_general_gamma_closed_form(g):
    x, c = _points()
    sigma = 0.9
    d = np.linalg.norm(x - c, axis=1)
    gg = math.sqrt(sps.gamma(3 / g) / sps.gamma(1 / g))
    expected = np.exp(-((gg * d / sigma) ** g))  # Eq. 15-16
    got = np.asarray(generalized_gaussian(jnp.asarray(x), jnp.asarray(c), sigma, g))
    np.testing.assert_allclose(got, expected, rtol=1e-11, atol=0)


def _kernel_sum(x, c):
    return lambda sigma, gamma: jnp.sum(generalized_gaussian(x, c, sigma, gamma))


@pytest.mark.parametrize("g", [0.5, 0.8, 1.0, 2.0])
def test_kernel_finite_on_a_centre(g):
    # x sits exactly on centre 0: kappa there is exp(0) = 1 for every (sigma, gamma), so its
    # derivatives in sigma and gamma are exactly 0; the other centres contribute finite terms.
    _, c = _points()
    c = jnp.asarray(c)
    x = c[0]
    k = generalized_gaussian(x, c, 0.7, g)
    assert np.all(np.isfinite(np.asarray(k)))
    assert float(k[0]) == 1.0
    on_centre = lambda sigma, gamma: generalized_gaussian(x, c, sigma, gamma)[0]
    ds, dg = jax.grad(on_centre, argnums=(0, 1))(0.7, g)
    assert float(ds) == 0.0 and float(dg) == 0.0
    gs, gg = jax.grad(_kernel_sum(x, c), argnums=(0, 1))(0.7, g)
    assert np.isfinite(float(gs)) and np.isfinite(float(gg))
    # and the sum's gradient equals the finite difference (the on-centre term is constant)
    f = _kernel_sum(x, c)
    h = 1e-6
    assert float(gs) == pytest.approx((float(f(0.7 + h, g)) - float(f(0.7 - h, g))) / (2 * h), rel=1e-6, abs=1e-10)
    assert float(gg) == pytest.approx((float(f(0.7, g + h)) - float(f(0.7, g - h))) / (2 * h), rel=1e-6, abs=1e-10)


@pytest.mark.parametrize("g", [0.5, 0.8, 1.0, 1.7, 2.0, 3.0])
def test_kernel_grads_match_finite_differences(g):
    x, c = _points()
    x, c = jnp.asarray(x), jnp.asarray(c)
    weights = jnp.linspace(-1.0, 2.0, c.shape[0])  # a generic linear functional of k(x)
    f = lambda sigma, gamma: weights @ generalized_gaussian(x, c, sigma, gamma)
    sigma, h = 0.8, 1e-6
    ds, dg = jax.grad(f, argnums=(0, 1))(sigma, g)
    fd_s = (float(f(sigma + h, g)) - float(f(sigma - h, g))) / (2 * h)
    fd_g = (float(f(sigma, g + h)) - float(f(sigma, g - h))) / (2 * h)
    assert float(ds) == pytest.approx(fd_s, rel=1e-6, abs=1e-9)
    assert float(dg) == pytest.approx(fd_g, rel=1e-6, abs=1e-9)


# ---- shape adaptation (Section 5.3) -------------------------------------------------------

N_SAMPLES = 200_000
STD = 0.3  # true standard deviation of the stream
SIGMA0, GAMMA0 = 1.0, 2.0  # deliberately wrong start for sigma, Gaussian start for gamma
# eta_gamma * dt = 0.01 per sample: Eq. 42 is a Newton flow on 1/gamma, so its linearisation is
# e_{n+1} = (1 - eta dt) e_n: stable for 0 < eta dt < 2, with a time constant of 1/(eta dt) = 100
# samples. That is far shorter than the 2e5-sample stream (the lag behind the running kurtosis is
# negligible) and long enough to smooth the early, noisy kurtosis estimates.
ETA, DT = 1.0, 0.01
SHAPE_CFG = ShapeConfig(adapt_sigma=True, adapt_gamma=True, min_rate=1e-7, prior_count=1.0)


@jax.jit
def _adapt(xs):
    s0 = shape_init(SIGMA0, GAMMA0, 2, SHAPE_CFG)
    s, _ = jax.lax.scan(lambda s, x: (shape_update(s, x, ETA, DT, SHAPE_CFG), None), s0, xs)
    return s


def _abs_moment(beta, alpha, p):
    """E|X|^p of gennorm(beta, scale=alpha)."""
    return alpha**p * sps.gamma((p + 1) / beta) / sps.gamma(1 / beta)


@pytest.mark.parametrize("beta", [1.0, 1.5, 2.0, 3.0])
def test_shape_adaptation_converges_to_gennorm(beta):
    alpha = STD / math.sqrt(sps.gamma(3 / beta) / sps.gamma(1 / beta))  # std = alpha sqrt(G(3/b)/G(1/b))
    xs = st.gennorm(beta, scale=alpha).rvs(size=(N_SAMPLES, 2), random_state=np.random.default_rng(int(10 * beta)))
    s = _adapt(jnp.asarray(xs))
    n = xs.size  # phi is the mean of the two components' kurtosis, each from N_SAMPLES values
    # Standard error of the sample kurtosis phi = m4/m2^2 (delta method, symmetric law):
    m2, m4, m6, m8 = (_abs_moment(beta, alpha, p) for p in (2, 4, 6, 8))
    var_phi = ((m8 - m4**2) / m2**4 - 4 * m4 * (m6 - m4 * m2) / m2**5
               + 4 * m4**2 * (m4 - m2**2) / m2**6) / n
    # gamma = 1/u with K(u) = phi: d gamma = -gamma^2 d phi / (dK/du); dK/du from scipy FD
    K = lambda uu: float(st.gennorm(1.0 / uu).stats(moments="k")) + 3.0
    u, h = 1.0 / beta, 1e-6
    dK = (K(u + h) - K(u - h)) / (2 * h)
    se_gamma = beta**2 * math.sqrt(var_phi) / dK
    assert abs(float(s.gamma) - beta) <= 4 * se_gamma, (float(s.gamma), beta, se_gamma)
    # sigma = sqrt(mean_j M2_j) tracks the pooled sample std (equal means); the only differences are the one prior
    # pseudo-sample at SIGMA0 (relative bias (SIGMA0^2 - STD^2)/(2 STD^2 n) ~ 2e-5) and the
    # running mean (O(1/n)): 1e-4 relative covers both.
    sample_std = float(np.std(xs))
    assert float(s.sigma) == pytest.approx(sample_std, rel=1e-4)
    # and the sample std is within sampling error of the true one: se = std sqrt((K - 1) / (4 n))
    assert abs(sample_std - STD) <= 4 * STD * math.sqrt((K(u) - 1) / (4 * n))


# ---- which kurtosis (issue 14 item 4; docs/model.md, choice 6) ----------------------------------

# unequal component variances (ratio 100); means small beside the spreads, as the normalisation makes
# them (the running mean starts at 0, so a large offset would leak into the early moments)
STDS, MEANS = np.array([0.3, 0.03]), np.array([0.1, -0.005])


def _gennorm_kurtosis(beta):
    return float(st.gennorm(beta).stats(moments="k")) + 3.0  # scipy, not the package


def _unequal_draws(beta):
    alpha = STDS / math.sqrt(sps.gamma(3 / beta) / sps.gamma(1 / beta))  # per-component gennorm scale
    z = st.gennorm(beta).rvs(size=(N_SAMPLES, 2), random_state=np.random.default_rng(int(100 * beta)))
    return MEANS + z * alpha


def _adapt_unequal(xs, statistic):
    kw = {} if statistic is None else dict(statistic=statistic)  # None: the default statistic
    cfg = ShapeConfig(adapt_sigma=True, adapt_gamma=True, min_rate=1e-7, prior_count=1.0, gamma_min=0.2, **kw)
    s0 = shape_init(STDS[1], GAMMA0, 2, cfg)  # the prior's one pseudo-sample at the smaller spread
    step = jax.jit(lambda s, xs: jax.lax.scan(lambda s, x: (shape_update(s, x, ETA, DT, cfg), None), s, xs)[0])
    return step(s0, jnp.asarray(xs))


@pytest.mark.parametrize("beta", [1.0, 2.0, 3.0])
def test_default_statistic_recovers_gamma_with_unequal_variances(beta):
    """2-D draws, each component gennorm(beta) with stds 0.3 and 0.03: the fixed point of Eq. 42
    (K(gamma) = phi) is the true beta within sampling error, as it is for equal variances."""
    xs = _unequal_draws(beta)
    s = _adapt_unequal(xs, None)
    m2, m4, m6, m8 = (_abs_moment(beta, 1.0, p) for p in (2, 4, 6, 8))  # standardised: scale-free
    var_phi = ((m8 - m4**2) / m2**4 - 4 * m4 * (m6 - m4 * m2) / m2**5
               + 4 * m4**2 * (m4 - m2**2) / m2**6) / xs.size  # mean of 2 independent estimates of N each
    u, h = 1.0 / beta, 1e-6
    dK = (_gennorm_kurtosis(1.0 / (u + h)) - _gennorm_kurtosis(1.0 / (u - h))) / (2 * h)
    se_gamma = beta**2 * math.sqrt(var_phi) / dK
    assert abs(float(s.gamma) - beta) <= 4 * se_gamma, (float(s.gamma), beta, se_gamma)
    # Step 5: sigma^2 is the mean of the component variances, about the components' own means
    assert float(s.sigma) == pytest.approx(math.sqrt(np.mean(np.var(xs, axis=0))), rel=1e-3)


@pytest.mark.parametrize("beta", [1.0, 2.0, 3.0])
def test_pooled_statistic_gives_the_mixture_kurtosis(beta):
    """The 'pooled' option treats both components as draws of one scalar: its phi is the kurtosis of the
    equal mixture, 2 K(beta) (s1^4 + s2^4) / (s1^2 + s2^2)^2 (Gaussian: 5.88 for this spread ratio), so
    Eq. 42 settles at the gamma of that kurtosis, far from the true beta."""
    from scipy.optimize import brentq
    xs = _unequal_draws(beta)
    s = _adapt_unequal(xs, "pooled")
    v = STDS**2
    phi = 2 * _gennorm_kurtosis(beta) * np.sum(v**2) / np.sum(v) ** 2
    gamma_pooled = brentq(lambda g: _gennorm_kurtosis(g) - phi, 0.2, 10.0)
    assert float(s.gamma) == pytest.approx(gamma_pooled, rel=0.05)
    assert abs(gamma_pooled - beta) > 0.3 * beta


# ---- kernel gradient in x near a centre (issue 14 item 6; docs/model.md, choice 6) --------------

RADII = np.logspace(-10, 0, 11)  # ||x - c|| [normalised units]


def _grad_near_centre(g, sigma=0.1):
    """(r, numerical dk/dx, closed-form dk/dx) of the kernel of one centre, x = c + r u, r in RADII."""
    c = jnp.asarray([[0.3, -0.2]])
    u = np.array([0.6, 0.8])
    k0 = lambda x: generalized_gaussian(x, c, sigma, g)[0]
    gfac = math.sqrt(sps.gamma(3 / g) / sps.gamma(1 / g))  # Eq. 16, scipy
    out = []
    for r in RADII:
        x = np.asarray(c[0]) + r * u
        grad = np.asarray(jax.grad(k0)(jnp.asarray(x)))
        d = x - np.asarray(c[0])  # the displacement as rounded (relative error ~1e-16 / r)
        rho = gfac * np.linalg.norm(d) / sigma
        closed = -np.exp(-rho**g) * g * rho ** (g - 1) * (gfac / sigma) * d / np.linalg.norm(d)  # d/dx exp(-rho^gamma)
        h = 1e-4 * min(r, 1e-3)  # far inside the radius (one side of the cusp), and short beside sigma
        fd = np.array([(float(k0(jnp.asarray(x + e))) - float(k0(jnp.asarray(x - e)))) / ((x + e) - (x - e))[j]
                       for j, e in enumerate(h * np.eye(2))])  # divided by the step as rounded
        out.append((r, grad, closed, fd, gfac / sigma, 1e-15 / h))  # the last: the quotient's rounding (k <= 1)
    return out


@pytest.mark.parametrize("g", [1.0, 1.5, 2.0, 3.0])
def test_kernel_x_gradient_is_bounded_for_gamma_at_least_1(g):
    """gamma >= 1 (what tuning allows): |dk/dx| <= gamma g / sigma (the maximum of gamma rho^(gamma-1)
    exp(-rho^gamma) is <= gamma), the gradient is the closed form, and central differences agree."""
    for r, grad, closed, fd, gs, rounding in _grad_near_centre(g):
        assert np.all(np.isfinite(grad)) and np.linalg.norm(grad) <= g * gs
        np.testing.assert_allclose(grad, closed, rtol=1e-9, atol=1e-14 * gs)
        np.testing.assert_allclose(fd, grad, rtol=1e-6, atol=rounding)


def test_kernel_x_gradient_grows_without_bound_below_gamma_1():
    """gamma = 0.5: the gradient is still finite and exact at every r > 0 but grows like r^(-1/2) at a
    centre, which is why tuning requires gamma >= 1 (tuning.job.check_kernel_shape)."""
    rows = _grad_near_centre(0.5)
    for r, grad, closed, fd, gs, rounding in rows:
        assert np.all(np.isfinite(grad))
        np.testing.assert_allclose(grad, closed, rtol=1e-9)
        np.testing.assert_allclose(fd, grad, rtol=1e-6, atol=rounding)
    norms = [np.linalg.norm(grad) for _, grad, *_ in rows]
    assert norms[0] / norms[2] == pytest.approx(10.0, rel=1e-3)  # r 100 times smaller: 10 times steeper
    assert norms[0] > 1e3 * rows[0][4]  # at r = 1e-10: 0.5 (g / sigma) rho^(-1/2), far above any gamma >= 1 bound
