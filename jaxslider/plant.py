"""The stage: linear motor on an air slider (Eq. 6-9), with optional real-world effects.

State ``x = (y, v, i)``: position [m], velocity [m/s], coil current [A]. The input is the
coil voltage ``u`` [V], held constant over each control period (zero-order hold), and the
period is integrated with fixed-step RK4 in ``n_substeps`` steps.

Every physical number is a field of `PlantParams` (a pytree of float64 scalars), so a batch of
uncertain plants is a `PlantParams` of ``(B,)`` arrays under ``jax.vmap``.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .ranges import Range

MU0_LITERAL = 4 * math.pi * 1e-5  # Table 1 as printed [H/m] (the physical constant is 4 pi 1e-7)


class PlantParams(NamedTuple):
    """True plant and sensor. Scalars ``()`` each (``(B,)`` in a batch)."""

    m: jnp.ndarray  # moving mass [kg]
    c: jnp.ndarray  # viscous friction [N s/m]
    R: jnp.ndarray  # coil resistance [ohm]
    L: jnp.ndarray  # coil inductance [H]
    a_hat: jnp.ndarray  # flux linkage at centre [N/A = V s/m]          (Eq. 8)
    b_hat: jnp.ndarray  # flux linkage fall-off [N/A]                   (Eq. 8)
    k_hat: jnp.ndarray  # flux linkage spatial rate [1/m]               (Eq. 8)
    l_y: jnp.ndarray  # coil length along y [m]                         (Eq. 9)
    w_scale: jnp.ndarray  # prefactor of W' [m/H = N/(N/A)^2]              (Eq. 9; PAPER-NOTES 2)
    k_spring: jnp.ndarray  # spring of the ideal-force plant only [N/m] (nominal preset)
    ripple_amp: jnp.ndarray  # force ripple / cogging amplitude [N]
    ripple_pitch: jnp.ndarray  # its spatial period [m]
    ripple_phase: jnp.ndarray  # its phase [rad]
    coulomb: jnp.ndarray  # smooth Coulomb friction level [N]
    coulomb_v: jnp.ndarray  # velocity scale of its tanh smoothing [m/s]
    cable_k: jnp.ndarray  # position-dependent cable-carrier force -cable_k y [N/m] (disturbed preset)
    dist_const: jnp.ndarray  # constant external force [N]
    dist_amp: jnp.ndarray  # sinusoidal external force amplitude [N]
    dist_freq: jnp.ndarray  # its frequency [Hz]
    u_max: jnp.ndarray  # driver voltage limit [V] (inf: none)
    noise_std: jnp.ndarray  # position sensor noise standard deviation [m]
    quantum: jnp.ndarray  # position sensor resolution [m] (0: none)
    delay: jnp.ndarray  # computation delay [whole control periods] (integer-valued)


_INF = math.inf
PLANT_SPECS: dict[str, Range] = {
    "m": Range("kg", 0.0), "c": Range("N s/m", 0.0, low_open=False), "R": Range("ohm", 0.0),
    "L": Range("H", 0.0), "a_hat": Range("N/A", 0.0), "b_hat": Range("N/A", 0.0, low_open=False),
    "k_hat": Range("1/m", 0.0, low_open=False), "l_y": Range("m", 0.0), "w_scale": Range("m/H"),
    "k_spring": Range("N/m", 0.0, low_open=False), "ripple_amp": Range("N", 0.0, low_open=False),
    "ripple_pitch": Range("m", 0.0), "ripple_phase": Range("rad"), "coulomb": Range("N", 0.0, low_open=False),
    "coulomb_v": Range("m/s", 0.0), "cable_k": Range("N/m"), "dist_const": Range("N"), "dist_amp": Range("N", 0.0, low_open=False),
    "dist_freq": Range("Hz", 0.0, low_open=False), "u_max": Range("V", 0.0, allow_inf=True),
    "noise_std": Range("m", 0.0, low_open=False), "quantum": Range("m", 0.0, low_open=False),
    "delay": Range("control periods", 0.0, 1000.0, low_open=False, high_open=False, integer=True),
}
assert tuple(PLANT_SPECS) == PlantParams._fields


def validate_plant(p: PlantParams) -> PlantParams:
    """Return p unchanged, or raise ValueError naming the first parameter outside its range."""
    for name in PlantParams._fields:
        PLANT_SPECS[name].check(f"plant {name}", float(getattr(p, name)))
    return p


def _cosh_m1_sinh(z):
    """(cosh z - 1, sinh z) from one expm1 (accurate near z = 0; |z| < ~700).

    With E = e^z = 1 + em: cosh z - 1 = em^2 / (2 E), sinh z = (em + em / E) / 2. One transcendental
    instead of the three of cosh, sinh and sinh(2 z) that Eq. 8-9 call for at each RK4 stage.
    """
    em = jnp.expm1(z)
    r = em / (em + 1.0)  # 1 - e^-z
    return 0.5 * em * r, 0.5 * (em + r)


def flux_and_magnetic_force(p: PlantParams, y):
    """(Phi(y) [N/A] (Eq. 8), W'(y) [N] (Eq. 9)) at position y: () [m]; W' enters the force balance
    with a minus sign (Eq. 6).

    Phi = a - b (cosh(k y) - 1); W' = w_scale (-b^2 sinh(k l_y) sinh(2 k y) + 4 (a b + b^2) sinh(k l_y/2)
    sinh(k y)), with sinh(2 k y) = 2 sinh(k y) cosh(k y): both from one `_cosh_m1_sinh` (reverse mode
    stores what it needs of each call, so two calls per RK4 stage would store it twice).
    """
    coshm1, sinh = _cosh_m1_sinh(p.k_hat * y)
    sinh2 = 2.0 * sinh * (1.0 + coshm1)
    shape = (-(p.b_hat**2) * jnp.sinh(p.k_hat * p.l_y) * sinh2
             + 4 * (p.a_hat * p.b_hat + p.b_hat**2) * jnp.sinh(0.5 * p.k_hat * p.l_y) * sinh)
    return p.a_hat - p.b_hat * coshm1, p.w_scale * shape


def magnetic_shape_slope(a_hat, b_hat, k_hat, l_y):
    """d/dy at y = 0 of the bracket of Eq. 9 (W' / w_scale, `flux_and_magnetic_force`) [(N/A)^2 / m]."""
    return (-2 * k_hat * b_hat**2 * math.sinh(k_hat * l_y)
            + 4 * k_hat * (a_hat * b_hat + b_hat**2) * math.sinh(0.5 * k_hat * l_y))


def w_scale_calibrated(stiffness, a_hat, b_hat, k_hat, l_y):
    """Prefactor of Eq. 9 such that dW'/dy(0) = stiffness [N/m] (PAPER-NOTES 2)."""
    return stiffness / magnetic_shape_slope(a_hat, b_hat, k_hat, l_y)


def w_scale_literal(L_x, L_z, mu0, mu_f):
    """Prefactor of Eq. 9 as printed: L_x L_z (mu0 - mu_f) / (2 mu0 mu_f)."""
    return L_x * L_z * (mu0 - mu_f) / (2 * mu0 * mu_f)


def extra_force(p: PlantParams, t, y, v):
    """Forces beyond the paper's model [N]: ripple/cogging, smooth Coulomb friction, the cable
    carrier's spring, disturbance."""
    ripple = p.ripple_amp * jnp.sin(2 * jnp.pi * y / p.ripple_pitch + p.ripple_phase)
    friction = -p.coulomb * jnp.tanh(v / p.coulomb_v)
    dist = p.dist_const + p.dist_amp * jnp.sin(2 * jnp.pi * p.dist_freq * t)
    return ripple + friction - p.cable_k * y + dist


def derivatives(p: PlantParams, t, x, u, force_actuator: bool = False):
    """dx/dt of the plant. x: (3,) (y [m], v [m/s], i [A]); u: () voltage [V], or force [N] when
    ``force_actuator`` (the nominal plant m y'' = -c y' - k y + f_u, current unused)."""
    y, v, i = x[0], x[1], x[2]
    if force_actuator:
        acc = (-p.c * v - p.k_spring * y + u + extra_force(p, t, y, v)) / p.m
        return jnp.stack([v, acc, jnp.zeros_like(i)])
    phi, w = flux_and_magnetic_force(p, y)  # Eq. 8, 9
    acc = (-p.c * v + phi * i - w + extra_force(p, t, y, v)) / p.m  # Eq. 6
    di = (-p.R * i - phi * v + u) / p.L  # Eq. 7
    return jnp.stack([v, acc, di])


@functools.partial(jax.custom_vjp, nondiff_argnums=(4,))
def _stage(p: PlantParams, t, x, u, force_actuator: bool):
    """`derivatives`, differentiated in reverse mode by the hand-written `_stage_bwd`."""
    return derivatives(p, t, x, u, force_actuator)


def _stage_fwd(p, t, x, u, force_actuator):
    return derivatives(p, t, x, u, force_actuator), (p, t, x, u)


def _stage_bwd(force_actuator, res, ct):
    """Cotangents of (p, t, x, u) for the cotangent ct: (3,) of dx/dt.

    In x and u from the analytic Jacobian of Eq. 6-9 and `extra_force` (a few partials recomputed
    from (y, v), where JAX's own rule would store or rebuild the stage's ~25 intermediates); in p and
    t by JAX's vjp of `derivatives`, which is dead code (removed by XLA) unless the plant or time is
    differentiated. Same values as JAX's rules (tests/test_plant.py), cheaper: the tuning gradient
    of 1e4 periods x 16 realizations 650 -> 540 ms (`benchmarks/grad_limits.py`, variant jax_stage).
    """
    p, t, x, u = res
    y, v, i = x[0], x[1], x[2]
    arg = 2 * jnp.pi * y / p.ripple_pitch + p.ripple_phase
    d_extra_dy = p.ripple_amp * jnp.cos(arg) * (2 * jnp.pi / p.ripple_pitch) - p.cable_k
    th = jnp.tanh(v / p.coulomb_v)
    d_extra_dv = -p.coulomb * (1.0 - th * th) / p.coulomb_v
    c0, c1, c2 = ct[0], ct[1], ct[2]
    a1 = c1 / p.m  # d acc / d(.) = (.) / m
    if force_actuator:
        x_bar = jnp.stack([a1 * (d_extra_dy - p.k_spring), c0 + a1 * (d_extra_dv - p.c), jnp.zeros_like(i)])
        u_bar = a1
    else:
        coshm1, sinh = _cosh_m1_sinh(p.k_hat * y)
        phi = p.a_hat - p.b_hat * coshm1  # Eq. 8
        dphi = -p.b_hat * p.k_hat * sinh  # d Phi / dy
        # d W' / dy (Eq. 9): d sinh(2 k y) / dy = 2 k (1 + 2 sinh^2 k y), d sinh(k y) / dy = k cosh(k y)
        dw = p.w_scale * p.k_hat * (-2 * p.b_hat**2 * jnp.sinh(p.k_hat * p.l_y) * (1.0 + 2.0 * sinh * sinh)
                                    + 4 * (p.a_hat * p.b_hat + p.b_hat**2) * jnp.sinh(0.5 * p.k_hat * p.l_y)
                                    * (1.0 + coshm1))
        a2 = c2 / p.L  # d (di/dt) / d(.) = (.) / L
        x_bar = jnp.stack([a1 * (dphi * i - dw + d_extra_dy) - a2 * dphi * v,  # Eq. 6, 7 in y
                           c0 + a1 * (d_extra_dv - p.c) - a2 * phi,  # in v
                           a1 * phi - a2 * p.R])  # in i
        u_bar = a2
    p_bar, t_bar = jax.vjp(lambda p, t: derivatives(p, t, x, u, force_actuator), p, t)[1](ct)
    return p_bar, t_bar, x_bar, u_bar


_stage.defvjp(_stage_fwd, _stage_bwd)


def rk4_period(p: PlantParams, t0, x, u, dt, n_substeps: int, force_actuator: bool = False,
               forward_mode: bool = False):
    """Integrate one control period [t0, t0 + dt] with u held, by n_substeps RK4 steps.

    x: (3,) state at t0; u: () held input; dt: () period [s]. Returns (3,) state at t0 + dt.
    Reverse mode differentiates each stage by `_stage_bwd` (a custom_vjp, which forward mode cannot
    go through); forward_mode=True integrates `derivatives` itself, for jax.jvp / jacfwd (the plant
    identification, `identify.py`, has few parameters and many residuals). Same values either way.
    """
    h = dt / n_substeps
    stage = derivatives if forward_mode else _stage
    f = lambda t, x: stage(p, t, x, u, force_actuator)
    def rk4(j, x):  # one RK4 step from t0 + j h
        t = t0 + j * h
        k1 = f(t, x)
        k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
        k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
        k4 = f(t + h, x + h * k3)
        return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    if n_substeps == 1:
        return rk4(0, x)
    # a loop, not unrolled: the rollout's compiled step holds one RK4 step instead of n_substeps,
    # which halves the tracing and compilation of a tuning gradient and runs no slower (the same
    # values; the reverse pass rounds differently in the last bits: docs/performance.md)
    return jax.lax.fori_loop(0, n_substeps, rk4, x)


def measure(p: PlantParams, y, noise):
    """Position the controller receives [m]: y + noise_std * noise, then quantised to `quantum`.

    y: () true position [m]; noise: () standard normal draw. Rounding passes the gradient
    straight through (its true derivative is zero almost everywhere, which would stop tuning).
    """
    y_n = y + p.noise_std * noise
    q_safe = jnp.where(p.quantum > 0, p.quantum, 1.0)
    y_q = jnp.where(p.quantum > 0, jnp.round(y_n / q_safe) * q_safe, y_n)
    return y_n + jax.lax.stop_gradient(y_q - y_n)  # value y_q, derivative 1
