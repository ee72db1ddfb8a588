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
    n = xs.size  # both components are pooled: 4e5 values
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
    # sigma = sqrt(M2) tracks the pooled sample std; the only differences are the one prior
    # pseudo-sample at SIGMA0 (relative bias (SIGMA0^2 - STD^2)/(2 STD^2 n) ~ 2e-5) and the
    # running mean (O(1/n)): 1e-4 relative covers both.
    sample_std = float(np.std(xs))
    assert float(s.sigma) == pytest.approx(sample_std, rel=1e-4)
    # and the sample std is within sampling error of the true one: se = std sqrt((K - 1) / (4 n))
    assert abs(sample_std - STD) <= 4 * STD * math.sqrt((K(u) - 1) / (4 * n))
