"""Controller gains: every tunable number of the loop, as one pytree.

`Gains` is a NamedTuple of float64 scalars, so ``jax.grad(loss)(gains)`` returns a
`Gains` with the same fields. Each field's unit and allowed range is in `GAIN_SPECS`;
`validate_gains` checks a `Gains` against them.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from .ranges import Range


class Gains(NamedTuple):
    """Tunable controller gains (paper Table 1 names). All are scalars ``()``."""

    p1: jnp.ndarray  # ideal-model surface weight on e*  [1/s^2]  (Eq. 29, 32)
    p2: jnp.ndarray  # ideal-model surface weight on de*/dt [1/s] (Eq. 29, 32)
    p3: jnp.ndarray  # ideal-model surface weight on d2e*/dt2 [-] (Eq. 29, 32)
    p4: jnp.ndarray  # plant-error stiffness  [1/s^2]                             (Eq. 29, 33)
    p5: jnp.ndarray  # plant-error damping    [1/s]                               (Eq. 29, 33)
    K1: jnp.ndarray  # switching gain on |s|^gamma1 [(m/s^4)/(m/s^2)^gamma1] (Eq. 37)
    K2: jnp.ndarray  # switching gain on |ds/dt|^gamma2 [(m/s^4)/(m/s^3)^gamma2] (Eq. 37)
    gamma1: jnp.ndarray  # exponent on |s|, in (0, 1]                             (Eq. 30, 37)
    gamma2: jnp.ndarray  # exponent on |ds/dt|, in (0, 1]                         (Eq. 37)
    K_star: jnp.ndarray  # compensation fraction of the estimate, in (0, 1)       (Eq. 33)
    Delta_bar: jnp.ndarray  # bound on d2(Delta)/dt2, added to K2 [as K2; paper: N/s^2] (Assumption 3, Eq. 37)
    G1: jnp.ndarray  # observer position-correction gain  [1/s]                   (Eq. 23)
    G2: jnp.ndarray  # observer velocity-correction gain  [1/s]                   (Eq. 24)
    p_y: jnp.ndarray  # observer position weight  [1/s^2]                         (Eq. 18, 24)
    p_eps: jnp.ndarray  # estimation-error weight [s^2/kg^2]; estimate rate 1/(m p_eps) (Eq. 18, 25)
    sigma: jnp.ndarray  # kernel width (initial value when adapted), normalised units  (Eq. 15)
    gamma0: jnp.ndarray  # kernel shape (initial value when adapted), gamma > 0   (Eq. 15, 42)
    eta_gamma: jnp.ndarray  # shape-adaptation rate  [1/s]                        (Eq. 42)
    omega_f: jnp.ndarray  # bandwidth of the filtered differentiator [rad/s] (unused with finite differences)
    omega_dob: jnp.ndarray  # DOB Q-filter bandwidth, Q = w^2/(s + w)^2 [rad/s] (observer 'dob' only; observers.py)
    omega_eso: jnp.ndarray  # ESO bandwidth, error polynomial (s + w)^3 [rad/s] (observer 'eso' only; observers.py)


_INF = math.inf
GAIN_SPECS: dict[str, Range] = {
    "p1": Range("1/s^2", 0.0, _INF, doc="ideal model: p3 e*'' + p2 e*' + p1 e* = 0"),
    "p2": Range("1/s", 0.0, _INF, doc="ideal model damping"),
    "p3": Range("-", 0.0, _INF, doc="ideal model leading coefficient"),
    "p4": Range("1/s^2", 0.0, _INF, doc="error dynamics: e'' + p5 e' + p4 e = 0"),
    "p5": Range("1/s", 0.0, _INF, doc="error dynamics damping"),
    "K1": Range("(m/s^4)/(m/s^2)^gamma1", 0.0, _INF, low_open=False, doc="switching gain on s"),
    "K2": Range("(m/s^4)/(m/s^3)^gamma2", 0.0, _INF, low_open=False, doc="switching gain on ds/dt"),
    "gamma1": Range("-", 0.0, 1.0, high_open=False, doc="exponent on |s|"),
    "gamma2": Range("-", 0.0, 1.0, high_open=False, doc="exponent on |ds/dt|"),
    "K_star": Range("-", 0.0, 1.0, doc="fraction of the estimate compensated"),
    "Delta_bar": Range("as K2 (paper: N/s^2)", 0.0, _INF, low_open=False, doc="bound on d2(Delta)/dt2"),
    "G1": Range("1/s", 0.0, _INF, doc="observer gain"),
    "G2": Range("1/s", 0.0, _INF, doc="observer gain"),
    "p_y": Range("1/s^2", 0.0, _INF, doc="observer position weight"),
    "p_eps": Range("s^2/kg^2", 0.0, _INF, doc="estimation-error weight"),
    "sigma": Range("normalised state units", 0.0, _INF, doc="kernel width"),
    "gamma0": Range("-", 0.0, _INF, doc="kernel shape (2 = Gaussian, 1 = Laplace)"),
    "eta_gamma": Range("1/s", 0.0, _INF, low_open=False, doc="shape adaptation rate"),
    "omega_f": Range("rad/s", 0.0, _INF, doc="filtered-differentiator bandwidth"),
    "omega_dob": Range("rad/s", 0.0, _INF, doc="DOB Q-filter bandwidth (observer 'dob')"),
    "omega_eso": Range("rad/s", 0.0, _INF, doc="ESO bandwidth (observer 'eso')"),
}
assert tuple(GAIN_SPECS) == Gains._fields


def make_gains(**values: float) -> Gains:
    """Build a `Gains` from keyword floats; every field must be given."""
    missing = [f for f in Gains._fields if f not in values]
    unknown = [k for k in values if k not in Gains._fields]
    if unknown:
        raise ValueError(f"unknown gain '{unknown[0]}' (known: {', '.join(Gains._fields)})")
    if missing:
        raise ValueError(f"missing gain '{missing[0]}'")
    return Gains(**{k: jnp.asarray(float(values[k]), dtype=jnp.float64) for k in Gains._fields})


def replace_gain(gains: Gains, name: str, value: float) -> Gains:
    """A copy of gains with one field set (range-checked)."""
    if name not in Gains._fields:
        raise ValueError(f"unknown gain '{name}' (known: {', '.join(Gains._fields)})")
    v = GAIN_SPECS[name].check(f"gain {name}", value)
    return gains._replace(**{name: jnp.asarray(v, jnp.float64)})


def validate_gains(gains: Gains) -> Gains:
    """Return gains unchanged, or raise ValueError naming the first gain outside its allowed range."""
    for name in Gains._fields:
        GAIN_SPECS[name].check(f"gain {name}", float(getattr(gains, name)))
    return gains


def gains_to_dict(gains: Gains) -> dict[str, float]:
    return {k: float(v) for k, v in gains._asdict().items()}


# Paper Table 1. gamma0 (not given; PAPER-NOTES 7) starts at the Gaussian, 2.
# omega_f is not in the paper (it differentiates y); 2*pi*2 kHz (stable with Table 1 p4, p5 without
# delay; 1 kHz is not) is used when the filtered
# differentiator is selected.
OMEGA_DOB_DEFAULT = 2 * math.pi * 200.0
OMEGA_ESO_DEFAULT = 2 * math.pi * 200.0
PAPER_GAINS = dict(
    p1=625_000.0, p2=5000.0, p3=10.0, p4=5_250_000.0, p5=5000.0,
    K1=500.0, K2=200.0, gamma1=0.8, gamma2=0.7, K_star=0.9, Delta_bar=100.0,
    G1=10.0, G2=10.0, p_y=100.0, p_eps=7.0, sigma=0.1, gamma0=2.0, eta_gamma=0.1,
    omega_f=2 * math.pi * 2000.0,
    omega_dob=OMEGA_DOB_DEFAULT, omega_eso=OMEGA_ESO_DEFAULT,
)
