"""Observers of the uncertainty Delta for the SMC law: KLMS (the paper), DOB and ESO.

Each observer is a small piece of one shape (`Observer`):

    consts = obs.constants(gains, cfg)             # once per rollout
    state = obs.init(gains, cfg)                   # before the first period
    delta_hat, aux = obs.estimate(consts, state, sig)          # Step 4, before f_u is known
    state = obs.update(gains, cfg, consts, state, aux, sig, f_u)   # after f_u, over the period

`sig` (`Signals`) carries this period's measurements: the first-period flag, y_meas [m], the
differentiated v_meas [m/s], the normalised kernel input x (2,) and the kernel shape (sigma, gamma).
The SMC law (Eq. 33) subtracts K* delta_hat whichever observer gave it. `OBSERVERS[name]` is the piece.

KLMS: Eq. 13-25 of the paper (forward Euler over the period), as it was in controller.py.

DOB and ESO are linear time-invariant filters driven by y_meas and f_u, with the nominal model
m y'' = f0(y, y') + f_u + Delta, f0 = -c y' - k y (Eq. 44); docs/model.md, "Observers of Delta":

- DOB (Ohnishi): Delta_hat = Q(s) ((m s^2 + c s + k) y - f_u), Q(s) = w^2 / (s + w)^2, w = omega_dob.
  With the nominal plant, Delta_hat = Q(s) Delta. Realised in the observable form of the common
  denominator (s + w)^2 (2 states [N]; the second divided by w), with the direct term w^2 m y.
- ESO (Han/Gao, linear, bandwidth-parameterised): the extended state (y, y', d), d = Delta / m, of
  y'' = (f0(y, y') + f_u) / m + d, d' = 0, observed from y with gains l chosen so that the error
  polynomial is exactly (s + w)^3, w = omega_eso: l1 = 3 w - c/m, l2 = 3 w^2 - k/m - l1 c/m,
  l3 = w^3 (with c = k = 0 these are Gao's 3 w, 3 w^2, w^3). Delta_hat = m d_hat; with the
  nominal plant Delta_hat = w^3 / (s + w)^3 Delta. States (y_hat, v_hat / w, d_hat / w^2).

Both are discretised exactly for y linear between samples (first-order hold, triangle) and f_u
held over the period (zero-order hold), from one matrix exponential (`discretise`), in the causal
form xi_{k+1} = Phi xi_k + Gy y_k + Gf f_u_k, Delta_hat_k = H xi_k + J y_k. They start in their
steady state for the plant at rest at the first sample y_0 under the nominal model
(f_u = k y_0), where Delta_hat_0 = 0.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .kernel import generalized_gaussian

OBSERVERS_NAMES = ("klms", "dob", "eso")


class Signals(NamedTuple):
    first: jnp.ndarray  # () bool: the first period
    y: jnp.ndarray  # () measured position [m]
    v: jnp.ndarray  # () differentiated velocity [m/s]
    x: jnp.ndarray  # (2,) normalised kernel input (Eq. 14)
    sigma: jnp.ndarray  # () kernel width in use
    gamma: jnp.ndarray  # () kernel shape in use


class Observer(NamedTuple):
    constants: Callable  # (gains, cfg) -> consts pytree
    init: Callable  # (gains, cfg) -> state
    estimate: Callable  # (consts, state, sig) -> (delta_hat [N], aux)
    update: Callable  # (gains, cfg, consts, state, aux, sig, f_u) -> state


# --------------------------------------------------------------------------------------------
# KLMS (Eq. 13-25)

class ObserverState(NamedTuple):
    """KLMS observer (Eq. 20)."""

    y_hat: jnp.ndarray  # () position estimate [m]
    v_hat: jnp.ndarray  # () velocity estimate [m/s]
    w: jnp.ndarray  # (N,) kernel weights [N]


def _f0(cfg, y, v):
    return -cfg.c * v - cfg.k * y


def _klms_constants(gains, cfg):
    from .controller import dictionary  # the dictionary stays with the controller's settings
    return jnp.asarray(dictionary(cfg))


def _klms_init(gains, cfg):
    z = jnp.zeros((), jnp.float64)
    return ObserverState(z, z, jnp.zeros((cfg.n_centres,), jnp.float64))


def _klms_estimate(centres, obs, sig):
    kx = generalized_gaussian(sig.x, centres, sig.sigma, sig.gamma)  # Eq. 14
    delta_hat = obs.w @ kx  # Eq. 13
    return delta_hat, (kx, delta_hat)


def _klms_update(gains, cfg, centres, obs, aux, sig, f_u):
    """Over the period with f_u held (Eq. 20, 23-25), forward Euler."""
    T = cfg.dt
    kx, delta_hat = aux
    ey, ev = sig.y - obs.y_hat, sig.v - obs.v_hat
    v1 = gains.G1 * ey  # Eq. 23
    v2 = gains.p_y * ey + _f0(cfg, ey, ev) / cfg.m + gains.G2 * ev  # Eq. 24
    v3 = kx * ev / (cfg.m * gains.p_eps * (cfg.eps_norm + kx @ kx))  # Eq. 25, regularised
    return ObserverState(
        y_hat=obs.y_hat + T * (obs.v_hat + v1),
        v_hat=obs.v_hat + T * ((_f0(cfg, obs.y_hat, obs.v_hat) + delta_hat + f_u) / cfg.m + v2),
        w=obs.w + T * v3)


KLMS = Observer(_klms_constants, _klms_init, _klms_estimate, _klms_update)


# --------------------------------------------------------------------------------------------
# Linear observers: continuous design, exact discretisation, one (init, update) for both

class LinearDesign(NamedTuple):
    """x' = A x + By y + Bf f_u, Delta_hat = C x + Dy y (continuous time)."""

    A: jnp.ndarray  # (n, n) [1/s]
    By: jnp.ndarray  # (n,) [state/(m s)]
    Bf: jnp.ndarray  # (n,) [state/(N s)]
    C: jnp.ndarray  # (n,) [N/state]
    Dy: jnp.ndarray  # () [N/m]


class LinearMatrices(NamedTuple):
    """One period: xi_{k+1} = Phi xi_k + Gy y_k + Gf f_u_k; Delta_hat_k = H xi_k + J y_k."""

    Phi: jnp.ndarray  # (n, n)
    Gy: jnp.ndarray  # (n,)
    Gf: jnp.ndarray  # (n,)
    H: jnp.ndarray  # (n,)
    J: jnp.ndarray  # ()
    x_init: jnp.ndarray  # (n,) xi_0 = x_init y_0: the steady state at rest at y_0, f_u = k y_0


class LinearState(NamedTuple):
    x: jnp.ndarray  # (n,) filter state xi (DOB [N, N]; ESO [m, m/s / w, m/s^2 / w^2])


def dob_design(omega, m, c, k) -> LinearDesign:
    """Delta_hat = Q(s) ((m s^2 + c s + k) y - f_u), Q = w^2/(s + w)^2: observable form of the
    denominator, state (x1, x2 / w) [N], direct term w^2 m y."""
    w = jnp.asarray(omega, jnp.float64)
    A = w * jnp.array([[-2.0, 1.0], [-1.0, 0.0]])
    By = jnp.stack([w**2 * (c - 2.0 * m * w), w * (k - m * w**2)])
    Bf = jnp.stack([0.0 * w, -w])
    return LinearDesign(A, By, Bf, jnp.array([1.0, 0.0]), m * w**2)


def eso_gains(omega, m, c, k):
    """(l1, l2, l3) placing the ESO's error polynomial at (s + w)^3 with the nominal f0 in the model."""
    l1 = 3.0 * omega - c / m
    l2 = 3.0 * omega**2 - k / m - l1 * c / m
    return l1, l2, omega**3


def eso_design(omega, m, c, k) -> LinearDesign:
    """Extended state (y, v, d), observed from y; state (y_hat, v_hat / w, d_hat / w^2)."""
    w = jnp.asarray(omega, jnp.float64)
    l1, l2, l3 = eso_gains(w, m, c, k)
    z = 0.0 * w
    A = jnp.stack([jnp.stack([-l1, w, z]),
                   jnp.stack([(-k / m - l2) / w, z - c / m, w]),
                   jnp.stack([-l3 / w**2, z, z])])
    By = jnp.stack([l1, l2 / w, l3 / w**2])
    Bf = jnp.stack([z, 1.0 / (m * w), z])
    return LinearDesign(A, By, Bf, jnp.stack([z, z, m * w**2]), z)


def discretise(d: LinearDesign, dt, k) -> LinearMatrices:
    """Exact over one period for y linear between samples (FOH) and f_u held (ZOH).

    expm of [[A, By, Bf, 0], [0, 0, 0, 1 / dt], 0, 0] dt gives Phi, G0y, G0f and G1y (the response to
    a unit ramp of y over the period); the causal state xi = x - G1y y gives
    Gy = G0y + (Phi - I) G1y, H = C, J = Dy + C G1y. k [N/m]: the nominal stiffness (x_init)."""
    n = d.A.shape[0]
    # each input column scaled to the size of A dt (the DOB's By dt is ~1e4: unscaled, expm would
    # square many more times and lose ~4 digits); the blocks are linear in the columns
    a = jnp.max(jnp.abs(d.A)) * dt
    sy, sf = (jnp.where(b > 0, b, 1.0) for b in (jnp.max(jnp.abs(d.By)) * dt / a, jnp.max(jnp.abs(d.Bf)) * dt / a))
    M = jnp.zeros((n + 3, n + 3))
    M = M.at[:n, :n].set(d.A * dt).at[:n, n].set(d.By * dt / sy).at[:n, n + 1].set(d.Bf * dt / sf).at[n, n + 2].set(1.0)
    E = jax.scipy.linalg.expm(M)
    Phi, G0y, G0f, G1y = E[:n, :n], E[:n, n] * sy, E[:n, n + 1] * sf, E[:n, n + 2] * sy
    Gy = G0y + (Phi - jnp.eye(n)) @ G1y
    x_init = jnp.linalg.solve(jnp.eye(n) - Phi, Gy + k * G0f)
    return LinearMatrices(Phi, Gy, G0f, d.C, d.Dy + d.C @ G1y, x_init)


def linear_matrices(name, gains, cfg) -> LinearMatrices:
    if name == "dob":
        design = dob_design(gains.omega_dob, cfg.m, cfg.c, cfg.k)
    else:
        design = eso_design(gains.omega_eso, cfg.m, cfg.c, cfg.k)
    return discretise(design, cfg.dt, cfg.k)


def _linear_init(n):
    return lambda gains, cfg: LinearState(jnp.zeros((n,), jnp.float64))


def _linear_estimate(mats, state, sig):
    xi = jnp.where(sig.first, mats.x_init * sig.y, state.x)
    return mats.H @ xi + mats.J * sig.y, xi


def _linear_update(gains, cfg, mats, state, xi, sig, f_u):
    return LinearState(mats.Phi @ xi + mats.Gy * sig.y + mats.Gf * f_u)


DOB = Observer(lambda gains, cfg: linear_matrices("dob", gains, cfg), _linear_init(2), _linear_estimate, _linear_update)
ESO = Observer(lambda gains, cfg: linear_matrices("eso", gains, cfg), _linear_init(3), _linear_estimate, _linear_update)

OBSERVERS = {"klms": KLMS, "dob": DOB, "eso": ESO}
assert tuple(OBSERVERS) == OBSERVERS_NAMES
