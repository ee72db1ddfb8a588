"""A conventional baseline: PID with acceleration (nominal-model) feedforward.

Same interface as `controller.py` (``SimConfig(law='pid')`` selects it; see `loop.control_law`):

    state, out = pid_step(gains, consts, cfg, state, y_meas, ref)

Command force, with e = r - y_meas and the nominal model of `ControllerConfig` (m, c, k):

    f_u = m (r'' + kd e' + kp e + ki int e) + c r' + k r

e' comes from the same differentiator the SMC uses (`controller._differentiate`: backward
differences or the filtered differentiator), int e is the running sum e dt (the current sample
included), and f_u becomes a voltage through the SMC's own conversion
(`controller.force_to_voltage`, deadbeat/static/none). On the nominal plant
(m y'' = -c y' - k y + f_u) with a still reference, the error obeys
e''' + (kd + c/m) e'' + (kp + k/m) e' + ki e = 0: the characteristic polynomial
s^3 + kd s^2 + kp s + ki, shifted by the small c/m = 1.4 /s and k/m = 33 /s^2 the feedforward
does not cancel (it feeds r forward, not y).
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .controller import (Constants, ControlOutput, ControllerConfig, _differentiate, controller_constants,
                         force_to_voltage)
from .ranges import Range
from .reference import RefSample


class PIDGains(NamedTuple):
    """PID gains, scalars ``()``; units are those of acceleration per error (the force is m times it)."""

    kp: jnp.ndarray  # proportional [1/s^2]
    ki: jnp.ndarray  # integral [1/s^3]
    kd: jnp.ndarray  # derivative [1/s]
    omega_f: jnp.ndarray  # bandwidth of the filtered differentiator [rad/s] (unused with finite differences)


_INF = math.inf
PID_SPECS: dict[str, Range] = {
    "kp": Range("1/s^2", 0.0, _INF, doc="proportional gain (acceleration per metre of error)"),
    "ki": Range("1/s^3", 0.0, _INF, low_open=False, doc="integral gain"),
    "kd": Range("1/s", 0.0, _INF, doc="derivative gain"),
    "omega_f": Range("rad/s", 0.0, _INF, doc="filtered-differentiator bandwidth"),
}
assert tuple(PID_SPECS) == PIDGains._fields


def make_pid_gains(kp: float, ki: float, kd: float, omega_f: float = 2 * math.pi * 2000.0) -> PIDGains:
    """PIDGains of float64 scalars (numpy: building them does not start a JAX backend)."""
    return PIDGains(*(np.float64(float(v)) for v in (kp, ki, kd, omega_f)))


def validate_pid_gains(gains: PIDGains) -> PIDGains:
    """Return gains unchanged, or raise ValueError naming the first gain outside `PID_SPECS`."""
    for name in PIDGains._fields:
        PID_SPECS[name].check(f"pid gain {name}", float(getattr(gains, name)))
    return gains


def read_pid_gains(path) -> PIDGains:
    """PID gains from a JSON object {"kp": ..., "ki": ..., "kd": ..., "omega_f": ...} (omega_f optional)."""
    import json
    with open(path) as f:
        try:
            data = json.load(f)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if isinstance(data, dict) and "gains" in data and isinstance(data["gains"], dict):
        data = data["gains"]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object of PID gains")
    unknown = [k for k in data if k not in PIDGains._fields]
    if unknown:
        raise ValueError(f"{path}: unknown pid gain '{unknown[0]}' (known: {', '.join(PIDGains._fields)})")
    missing = [k for k in ("kp", "ki", "kd") if k not in data]
    if missing:
        raise ValueError(f"{path}: missing pid gain '{missing[0]}'")
    for k, v in data.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{path}: pid gain {k} = {v!r} must be a number")
    return validate_pid_gains(make_pid_gains(**data))


def pid_gains_from_poles(poles) -> PIDGains:
    """Gains whose polynomial s^3 + kd s^2 + kp s + ki has the three given real poles [rad/s] (< 0)."""
    p1, p2, p3 = (float(p) for p in poles)
    return make_pid_gains(kp=p1 * p2 + p1 * p3 + p2 * p3, ki=-p1 * p2 * p3, kd=-(p1 + p2 + p3))


# Design rule (no tuner run): the poles of the SMC's plant-error dynamics with Table 1,
# s^2 + p5 s + p4 = (s + 1500)(s + 3500), plus the integrator at the ideal model's -250 rad/s
# (s^2 + 500 s + 62 500 = (s + 250)^2): kd = 5250 /s, kp = 6.5e6 /s^2, ki = 1.3125e9 /s^3.
PID_DESIGN_POLES = (-1500.0, -3500.0, -250.0)
PID_DEFAULT_GAINS = pid_gains_from_poles(PID_DESIGN_POLES)

# Tuned on the SMC's objective with the SMC's tuner: tuning.autotune(PID_DEFAULT_GAINS, plant, cfg,
# specs=PID_SPECS, freeze=("omega_f",), iterations=300) with the realistic preset, cfg = its SimConfig
# with law='pid', duration=0.5 s, and every other argument at its default then (Objective(), 8 + 8
# realizations of the old tuning.sampling, +-5 % on 10 parameters, seed 0, Adam 0.03). Validation loss
# 2.61 -> 0.0127 (PID_DEFAULT_GAINS saturate the driver on some draws; loss unit: 1 um of RMS error);
# best at the last iteration, so not fully converged. tuning.sampling has since been replaced by
# tuning/realizations.py (realizations of the uncertainty spec), so this call no longer reproduces them.
PID_TUNED_GAINS = make_pid_gains(kp=3981895.0428704293, ki=1976453910.5066428, kd=1569.2840827281075)


class PIDState(NamedTuple):
    k: jnp.ndarray  # () periods done (int); the first sample initialises the differentiators
    diff_y: jnp.ndarray  # (3,) differentiator of y_meas: (y, y', y'') [m, m/s, m/s^2] (back-EMF term)
    diff_e: jnp.ndarray  # (3,) differentiator of e = r - y_meas [m, m/s, m/s^2]
    integral: jnp.ndarray  # () running integral of e [m s]
    i_model: jnp.ndarray  # () nominal coil current at the period start (deadbeat conversion) [A]


def pid_init(gains: PIDGains, cfg: ControllerConfig) -> PIDState:
    z = jnp.zeros((), jnp.float64)
    return PIDState(k=jnp.zeros((), jnp.int32), diff_y=jnp.zeros(3), diff_e=jnp.zeros(3), integral=z, i_model=z)


class _DiffGains(NamedTuple):  # what controller_constants reads from the gains
    omega_f: jnp.ndarray


def pid_constants(gains: PIDGains, cfg: ControllerConfig) -> Constants:
    """The SMC's constants (differentiator matrices, electrical decay); the rest is unused (the
    ideal model's, taken in its 'zoh' form, which needs no SMC gains)."""
    return controller_constants(_DiffGains(gains.omega_f), dataclasses.replace(cfg, ideal_model="zoh"))


def pid_step(gains: PIDGains, consts: Constants, cfg: ControllerConfig, state: PIDState, y_meas, ref: RefSample):
    """One control period. y_meas: () [m]; ref: r [m], dr [m/s], ddr [m/s^2] at this period.

    Returns (new `PIDState`, `controller.ControlOutput`) with delta_hat, s, ds, sigma, gamma = 0,
    y_star = r, e = y_meas - r, f_u_star = the feedforward force m r'' + c r' + k r.
    """
    first = state.k == 0
    diff_y = _differentiate(cfg, consts, state.diff_y, y_meas, first)
    e = ref.r - y_meas
    diff_e = _differentiate(cfg, consts, state.diff_e, e, first, ref.dr)  # e'(0) = r'(0): y starts at rest
    integral = state.integral + cfg.dt * e
    f_ff = cfg.m * ref.ddr + cfg.c * ref.dr + cfg.k * ref.r
    f_u = f_ff + cfg.m * (gains.kd * diff_e[1] + gains.kp * e + gains.ki * integral)
    u, i_des = force_to_voltage(cfg, consts, f_u, y_meas, diff_y[1], state.i_model)
    z = jnp.zeros_like(f_u)
    new = PIDState(k=state.k + 1, diff_y=diff_y, diff_e=diff_e, integral=integral, i_model=i_des)
    out = ControlOutput(u=u, f_u=f_u, f_u_star=f_ff, delta_hat=z, s=z, ds=z, y_star=ref.r, e=-e, sigma=z, gamma=z)
    return new, out


LAW = (pid_init, pid_constants, pid_step)  # see loop.control_law
