"""The controller, one control period at a time: differentiator, ideal model, kernel shape
adaptation, the observer of Delta (KLMS, DOB or ESO: `observers.py`), sliding mode law and
force-to-voltage conversion.

This is exactly what runs on the real machine (see `realtime.py` for the same law in numpy):
it receives the measured position once per period and returns the coil voltage.

    state, out = controller_step(gains, consts, cfg, state, y_meas, ref)

`cfg` (a hashable `ControllerConfig`) holds the static settings and the nominal model; `gains`
(a `Gains` pytree) holds everything that is tuned; `consts = controller_constants(gains, cfg)`
holds what is derived from them once per rollout (filter matrices, kernel dictionary).
Equation numbers refer to the paper; PAPER-NOTES n to ``shared/PAPER-NOTES.md``.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from .gains import Gains
from .ranges import Range
from .kernel import ShapeConfig, ShapeState, shape_init, shape_update, validate_shape
from .observers import OBSERVERS, OBSERVERS_NAMES, ObserverState, Signals  # noqa: F401  (ObserverState: KLMS)
from .reference import RefSample


SURFACES = ("consistent", "literal")
DIFFERENTIATORS = ("difference", "filtered")
FORCE_TO_VOLTAGE = ("deadbeat", "static", "none")
CENTRES = ("grid", "normal")
IDEAL_INIT = ("reference", "plant")
IDEAL_MODELS = ("exact", "zoh")
OBSERVER_CHOICES = OBSERVERS_NAMES  # 'klms' (the paper), 'dob', 'eso' (observers.py)


@dataclass(frozen=True)
class ControllerConfig:
    """Static controller settings (hashable; captured once per compiled rollout)."""

    dt: float = 1e-4  # control period [s] (PAPER-NOTES 7: 10 kHz)
    # nominal force model f0(y, v) = -c v - k y (Eq. 44) and mass
    m: float = 0.0755  # [kg]
    c: float = 0.105  # [N s/m]
    k: float = 2.5  # [N/m]
    # nominal electrical model, for the force-to-voltage conversion (PAPER-NOTES 4)
    R: float = 17.5  # [ohm]
    L: float = 27.5e-3  # [H]
    a_hat: float = 31.7  # [N/A]
    b_hat: float = 12.0  # [N/A]
    k_hat: float = 100.0  # [1/m]
    force_to_voltage: str = "deadbeat"  # 'deadbeat' | 'static' | 'none' (u = f_u: ideal force actuator)
    surface: str = "consistent"  # 'consistent' (PAPER-NOTES 1) | 'literal' (Eq. 29 as printed)
    differentiator: str = "difference"  # 'difference' (backward differences) | 'filtered'
    compensation: bool = True  # use K* Delta_hat in f_u (Eq. 33)
    # observer of Delta (observers.py): 'klms' (Eq. 13-25), 'dob' (Q-filter disturbance observer,
    # bandwidth gains.omega_dob) or 'eso' (extended state observer, bandwidth gains.omega_eso)
    observer: str = "klms"
    ideal_init: str = "reference"  # ideal model starts at r(0) ('reference') or at the first sample ('plant')
    # ideal model (Eq. 3 driven by Eq. 32) over a period: 'exact' (its closed loop, no hold) or
    # 'zoh' (Eq. 3 open loop with f_u* held: discrete poles off the designed ones; PAPER-NOTES 7)
    ideal_model: str = "exact"
    # KLMS dictionary and state normalisation (PAPER-NOTES 3)
    centres: str = "grid"  # 'grid': sqrt(N) x sqrt(N) over [-extent, extent]^2; 'normal': N(0, 1) draws
    n_centres: int = 100
    grid_extent: float = 1.5  # normalised units
    centre_seed: int = 0  # for 'normal'
    state_offset: tuple = (1e-3, 0.0)  # (y [m], v [m/s]) subtracted before scaling
    state_scale: tuple = (1e-3, 4 * math.pi * 1e-3)  # (y [m], v [m/s]) divisors: Eq. 45 maps to the unit circle
    eps_norm: float = 1e-3  # regularisation of 1/||k||^2 in Eq. 25 (0: literal)
    shape: ShapeConfig = field(default_factory=ShapeConfig)

    def __post_init__(self):
        validate_controller(self)


MAX_CENTRES = 65536  # a 256 x 256 grid: the dictionary, the weights and a gains file's list stay small

# allowed ranges of the numeric settings: the one check for --set, gains files and Python
CONTROLLER_SPECS: dict[str, Range] = {
    "dt": Range("s", 0.0), "m": Range("kg", 0.0), "c": Range("N s/m", 0.0, low_open=False),
    "k": Range("N/m", 0.0, low_open=False), "R": Range("ohm", 0.0), "L": Range("H", 0.0),
    "a_hat": Range("N/A", 0.0), "b_hat": Range("N/A", 0.0, low_open=False), "k_hat": Range("1/m", 0.0, low_open=False),
    "n_centres": Range("-", 1.0, MAX_CENTRES, low_open=False, high_open=False, integer=True),
    "grid_extent": Range("normalised", 0.0), "centre_seed": Range("-", 0.0, low_open=False, integer=True),
    "eps_norm": Range("-", 0.0, low_open=False),
}
_PAIR_SPECS = {"state_offset": Range("m, m/s"), "state_scale": Range("m, m/s", 0.0)}
_CHOICES = {"surface": SURFACES, "differentiator": DIFFERENTIATORS, "force_to_voltage": FORCE_TO_VOLTAGE,
            "centres": CENTRES, "ideal_init": IDEAL_INIT, "ideal_model": IDEAL_MODELS, "observer": OBSERVER_CHOICES}


def validate_controller(cfg: "ControllerConfig") -> None:
    """Raise ValueError naming the first setting of cfg (or of cfg.shape) of the wrong type or range."""
    for name, allowed in _CHOICES.items():
        v = getattr(cfg, name)
        if not isinstance(v, str) or v not in allowed:
            raise ValueError(f"controller.{name} = {v!r} is unknown (allowed: {', '.join(allowed)})")
    if not isinstance(cfg.compensation, (bool, np.bool_)):
        raise ValueError(f"controller.compensation = {cfg.compensation!r} must be true or false")
    for name, rng in CONTROLLER_SPECS.items():
        v = getattr(cfg, name)
        if rng.integer:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
                raise ValueError(f"controller.{name} = {v!r} must be an integer in {rng.describe()[len('integer in '):]}")
            if not rng.low <= v <= rng.high:  # both closed; exact for integers of any size
                raise ValueError(f"controller.{name} = {v} is outside its allowed range {rng.describe()}")
        else:
            _real(f"controller.{name}", v, rng)
    for name, rng in _PAIR_SPECS.items():
        v = getattr(cfg, name)
        if not isinstance(v, (tuple, list)) or len(v) != 2:
            raise ValueError(f"controller.{name} = {v!r} must be 2 numbers (y [m], v [m/s])")
        for i, x in enumerate(v):
            _real(f"controller.{name}[{i}]", x, rng)
    if cfg.centres == "grid" and math.isqrt(cfg.n_centres) ** 2 != cfg.n_centres:
        raise ValueError(f"controller.n_centres = {cfg.n_centres} must be a perfect square for a grid")
    if not isinstance(cfg.shape, ShapeConfig):
        raise ValueError(f"controller.shape = {cfg.shape!r} must be a ShapeConfig")
    validate_shape(cfg.shape)


def _real(field_name: str, v, rng: Range) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise ValueError(f"{field_name} = {v!r} must be a number in {rng.describe()}")
    try:
        return rng.check(field_name, v)
    except OverflowError:
        raise ValueError(f"{field_name} = {v} is too large (allowed: {rng.describe()})") from None


def dictionary(cfg: ControllerConfig) -> np.ndarray:
    """Kernel centres x~_i, (N, 2), in normalised coordinates (Eq. 14)."""
    if cfg.centres == "grid":
        n = math.isqrt(cfg.n_centres)
        g = np.linspace(-cfg.grid_extent, cfg.grid_extent, n)
        yy, vv = np.meshgrid(g, g, indexing="ij")
        return np.stack([yy.ravel(), vv.ravel()], axis=1)
    return np.random.default_rng(cfg.centre_seed).standard_normal((cfg.n_centres, 2))  # Section 6.1


def normalise_state(cfg: ControllerConfig, y, v):
    """x = ((y - y_c) / y_s, (v - v_c) / v_s): (2,) dimensionless kernel input (Eq. 14)."""
    return jnp.stack([(y - cfg.state_offset[0]) / cfg.state_scale[0],
                      (v - cfg.state_offset[1]) / cfg.state_scale[1]])


def ideal_model_matrices(gains: Gains, cfg: ControllerConfig):
    """The ideal model over one period: q_{k+1} = Ad q_k + Bd f_u*_k. Returns (Ad (2, 2), Bd (2,)).

    'exact': Eq. 3 driven by Eq. 32 is m y*'' = m r'' - m (p1 e* + p2 e*') / p3, i.e. the
    autonomous p3 e*'' + p2 e*' + p1 e* = 0 (Eq. 27, 28, 32): q = (e*, e*') [m, m/s],
    Ad = expm(A_cl dt) and Bd = 0, exact for any reference (no hold of r, r' or r'').
    'zoh': Eq. 3 open loop with f_u* held over the period: q = (y*, y*') [m, m/s],
    Bd [s^2/kg, s/kg]; its discrete poles are not exp(designed poles x dt).
    """
    if cfg.ideal_model == "exact":
        A_cl = jnp.stack([jnp.array([0.0, 1.0]), jnp.stack([-gains.p1 / gains.p3, -gains.p2 / gains.p3])])
        return jax.scipy.linalg.expm(A_cl * cfg.dt), jnp.zeros(2)
    A = np.array([[0.0, 1.0, 0.0], [-cfg.k / cfg.m, -cfg.c / cfg.m, 1.0 / cfg.m], [0.0, 0.0, 0.0]])
    E = scipy.linalg.expm(A * cfg.dt)
    return jnp.asarray(E[:2, :2]), jnp.asarray(E[:2, 2])


def filter_matrices(omega_f, dt):
    """Exact ZOH discretisation of the 3rd-order state-variable differentiator.

    z = (x, x', x'') estimates of a signal u: z0' = z1, z1' = z2,
    z2' = w^3 (u - z0) - 3 w^2 z1 - 3 w z2 (triple pole at -w). omega_f: () [rad/s].
    Computed in the balanced coordinates (z0, z1/w, z2/w^2), where the matrix exponential is
    well scaled. Returns (Ad (3, 3), Bd (3,)).
    """
    w = omega_f
    A = w * jnp.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-1.0, -3.0, -3.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    E = jax.scipy.linalg.expm(A * dt)
    D = jnp.stack([jnp.ones_like(w), w, w**2])
    return D[:, None] * E[:3, :3] / D[None, :], D * E[:3, 3]


class Constants(NamedTuple):
    """What the controller derives once per rollout from (gains, cfg)."""

    observer: object  # the observer's constants (observers.py): KLMS (N, 2) dictionary; DOB/ESO LinearMatrices
    ideal_Ad: jnp.ndarray  # (2, 2) ideal model over a period (`ideal_model_matrices`)
    ideal_Bd: jnp.ndarray  # (2,) [s^2/kg, s/kg] ('zoh'; 0 for 'exact')
    filt_Ad: jnp.ndarray  # (3, 3)
    filt_Bd: jnp.ndarray  # (3,)
    diff_ramp: jnp.ndarray  # (3,) [s, 1, 1/s] differentiator state before a sample on x = t (`ramp_state`)
    elec_a: jnp.ndarray  # () exp(-R dt / L), the nominal current's decay over one period


def ramp_state(cfg: ControllerConfig, fA, omega_f):
    """The differentiator's state just before the sample at t = 0 on the ramp x(t) = t, such that
    the samples x_k = k dt find it in steady state (z_k = z_0 + (k dt, 0, 0)). (3,) [s, 1, 1/s].

    'difference': (-dt, 1, 0), the previous sample and slope (the first output is (0, 1, 0)).
    'filtered': the fixed point of (fA - I) z_k + fB (k dt) = (dt, 0, 0), i.e. dt (fA - I)^-1 e1,
    solved in the balanced coordinates of `filter_matrices` (D = (1, w, w^2)); it holds the ZOH
    filter's own steady-state lag on a ramp. fA: (3, 3); omega_f: () [rad/s].
    """
    if cfg.differentiator == "difference":
        return jnp.array([-cfg.dt, 1.0, 0.0])
    D = jnp.stack([jnp.ones_like(omega_f), omega_f, omega_f**2])
    Ab = fA * D[None, :] / D[:, None]
    return cfg.dt * D * jnp.linalg.solve(Ab - jnp.eye(3), jnp.array([1.0, 0.0, 0.0]))


def controller_constants(gains: Gains, cfg: ControllerConfig) -> Constants:
    Ad, Bd = ideal_model_matrices(gains, cfg)
    if cfg.differentiator == "filtered":
        fA, fB = filter_matrices(gains.omega_f, cfg.dt)
    else:
        fA, fB = jnp.eye(3), jnp.zeros(3)
    return Constants(OBSERVERS[cfg.observer].constants(gains, cfg), Ad, Bd, fA, fB, ramp_state(cfg, fA, gains.omega_f),
                     jnp.asarray(math.exp(-cfg.R * cfg.dt / cfg.L)))


class ControllerState(NamedTuple):
    k: jnp.ndarray  # () periods done (int); the first sample initialises the differentiators
    ideal: jnp.ndarray  # (2,) ideal model (Eq. 3) at this period: (e*, e*') [m, m/s] for 'exact', (y*, y*') for 'zoh'
    observer: NamedTuple  # the observer's state: KLMS ObserverState, DOB/ESO observers.LinearState
    shape: ShapeState
    diff_y: jnp.ndarray  # (3,) differentiator of y: (y, y', y'') [m, m/s, m/s^2]
    diff_e: jnp.ndarray  # (3,) differentiator of e = y - y*
    s_prev: jnp.ndarray  # () previous sliding variable [m/s^2]
    f_q: jnp.ndarray  # () switching term and its derivative (Eq. 33, 37) [m/s^2]
    df_q: jnp.ndarray  # () [m/s^3]
    i_model: jnp.ndarray  # () nominal coil current at the period start (deadbeat conversion) [A]


class ControlOutput(NamedTuple):
    u: jnp.ndarray  # () commanded coil voltage [V] (force [N] when force_to_voltage == 'none')
    f_u: jnp.ndarray  # () command force (Eq. 33) [N]
    f_u_star: jnp.ndarray  # () ideal-model input (Eq. 32) [N]
    delta_hat: jnp.ndarray  # () uncertainty estimate (Eq. 13) [N]
    s: jnp.ndarray  # () sliding variable (Eq. 29) [m/s^2]
    ds: jnp.ndarray  # () its derivative [m/s^3]
    y_star: jnp.ndarray  # () ideal-model position [m]
    e: jnp.ndarray  # () e = y_meas - y* [m]
    sigma: jnp.ndarray  # () kernel width in use
    gamma: jnp.ndarray  # () kernel shape in use


def controller_init(gains: Gains, cfg: ControllerConfig) -> ControllerState:
    z = jnp.zeros((), jnp.float64)
    return ControllerState(
        k=jnp.zeros((), jnp.int32), ideal=jnp.zeros(2),
        observer=OBSERVERS[cfg.observer].init(gains, cfg),
        shape=shape_init(gains.sigma, gains.gamma0, 2, cfg.shape),
        diff_y=jnp.zeros(3), diff_e=jnp.zeros(3), s_prev=z, f_q=z, df_q=z, i_model=z)


def f0(cfg: ControllerConfig, y, v):
    """Nominal force model f0(y, v) = -c v - k y [N] (Eq. 44)."""
    return -cfg.c * v - cfg.k * y


def signed_power(x, p):
    """sign(x) |x|^p with finite derivatives in x and p everywhere (0 at x = 0)."""
    nz = x != 0
    ax = jnp.where(nz, jnp.abs(x), 1.0)
    return jnp.where(nz, jnp.sign(x) * jnp.exp(p * jnp.log(ax)), 0.0)


def _differentiate(cfg, consts, z, x, first, dx0=0.0):
    """One period of the differentiator of signal x; returns new (x, x', x'') estimates (3,).

    'difference': backward differences x' = (x_k - x_{k-1}) / dt, x'' likewise from x'.
    'filtered': the 3rd-order state-variable filter of `filter_matrices`.
    Both start in their steady state on the ramp through the first sample with the slope dx0
    (() [unit/s], known at t = 0): they return (x, dx0, 0) there, with no spike from an initial
    offset or an initial slope.
    """
    z = jnp.where(first, jnp.stack([x, 0.0 * x, 0.0 * x]) + dx0 * consts.diff_ramp, z)
    if cfg.differentiator == "difference":
        d1 = (x - z[0]) / cfg.dt
        return jnp.stack([x, d1, (d1 - z[1]) / cfg.dt])
    return consts.filt_Ad @ z + consts.filt_Bd * x


def force_to_voltage(cfg: ControllerConfig, consts: Constants, f_u, y_meas, v_meas, i_model):
    """Force to voltage (PAPER-NOTES 4): nominal inversion of Eq. 7 with back-EMF.

    f_u: () command force [N]; y_meas: () [m]; v_meas: () [m/s]; i_model: () nominal coil current
    at the period start [A]. Returns (u [V] (f_u [N] when 'none'), i_des [A], the nominal current
    at the period end).
    """
    phi = cfg.a_hat - cfg.b_hat * (jnp.cosh(cfg.k_hat * y_meas) - 1.0)  # Eq. 8, nominal
    i_des = f_u / phi
    if cfg.force_to_voltage == "deadbeat":
        # u held over the period brings the nominal current from i_model to i_des (exact ZOH of Eq. 7).
        a = consts.elec_a
        u = phi * v_meas + cfg.R * (i_des - a * i_model) / (1.0 - a)
    elif cfg.force_to_voltage == "static":
        u = cfg.R * i_des + phi * v_meas
    else:
        u = f_u
    return u, i_des


def controller_step(gains: Gains, consts: Constants, cfg: ControllerConfig,
                    state: ControllerState, y_meas, ref: RefSample):
    """One control period (Section 5.4, Steps 1-6).

    Args:
      y_meas: () measured position this period [m].
      ref: `RefSample` of () values at this period: r [m], dr [m/s], ddr [m/s^2].
    Returns (new `ControllerState`, `ControlOutput`).
    """
    T = cfg.dt
    first = state.k == 0
    # Ideal model (PAPER-NOTES 7): it starts at r(0), r'(0) or at the first sample at rest.
    if cfg.ideal_init == "reference":
        y0_star, v0_star = ref.r, ref.dr
    else:
        y0_star, v0_star = y_meas, 0.0 * y_meas
    if cfg.ideal_model == "exact":  # the state is (e*, e*')
        e_star = jnp.where(first, y0_star - ref.r, state.ideal[0])  # Eq. 27
        de_star = jnp.where(first, v0_star - ref.dr, state.ideal[1])
        y_star, v_star = ref.r + e_star, ref.dr + de_star
    else:  # the state is (y*, y*')
        y_star = jnp.where(first, y0_star, state.ideal[0])
        v_star = jnp.where(first, v0_star, state.ideal[1])
        e_star, de_star = y_star - ref.r, v_star - ref.dr  # Eq. 27

    # Steps 1-2: position and its derivatives (PAPER-NOTES 5). y starts at rest, so e = y - y*
    # starts with e' = -y*' (e'' = 0: this period's force sets it; PAPER-NOTES 7).
    diff_y = _differentiate(cfg, consts, state.diff_y, y_meas, first)
    v_meas = diff_y[1]
    e = y_meas - y_star  # Eq. 4
    diff_e = _differentiate(cfg, consts, state.diff_e, e, first, -v_star)
    de, dde_meas = diff_e[1], diff_e[2]

    # Step 3: kernel shape (Section 5.3).
    x = normalise_state(cfg, y_meas, v_meas)
    shape = shape_update(state.shape, x, gains.eta_gamma, T, cfg.shape)

    # Step 4: uncertainty estimate (KLMS: Eq. 13-16; or DOB, ESO: observers.py).
    observer = OBSERVERS[cfg.observer]
    sig = Signals(first, y_meas, v_meas, x, shape.sigma, shape.gamma)
    delta_hat, obs_aux = observer.estimate(consts.observer, state.observer, sig)

    # Step 5: ideal model input (Eq. 32).
    f_u_star = cfg.m / gains.p3 * (-gains.p1 * e_star - gains.p2 * de_star) - f0(cfg, y_star, v_star) + cfg.m * ref.ddr
    # Eq. 3 with Eq. 32 is the ideal loop p3 e*'' + p2 e*' + p1 e* = 0 (Eq. 28): e*'' in that closed form,
    # not as a* - r'' (equal in exact arithmetic), so that e* = e*' = 0 gives e*'' = 0 and s = 0 exactly at
    # the start. Eq. 37 with a small gamma1 is nearly the sign law: K1 |s|^gamma1 turns a rounding residue of
    # s (1e-17) into a kick of ~K1 that depends on how the compiler orders the arithmetic (docs/model.md).
    dde_star = (-gains.p1 * e_star - gains.p2 * de_star) / gains.p3  # Eq. 28

    # Step 6: sliding surface (Eq. 29; PAPER-NOTES 1) and control input (Eq. 33, 37).
    if cfg.surface == "consistent":
        s = gains.p1 * e_star + gains.p2 * de_star + gains.p3 * dde_star + gains.p4 * e + gains.p5 * de + dde_meas
    else:  # Eq. 29 as printed
        s = gains.p1 * e + gains.p2 * de + gains.p3 * dde_meas + gains.p4 * e_star + gains.p5 * de_star + dde_star
    ds = jnp.where(first, 0.0, (s - state.s_prev) / T)
    ddf_q = gains.K1 * signed_power(s, gains.gamma1) + (gains.K2 + gains.Delta_bar) * signed_power(ds, gains.gamma2)  # Eq. 37
    comp = gains.K_star * delta_hat if cfg.compensation else 0.0
    f_u = f_u_star + cfg.m * (-gains.p4 * e - gains.p5 * de) - f0(cfg, e, de) - comp - cfg.m * state.f_q  # Eq. 33

    u, i_des = force_to_voltage(cfg, consts, f_u, y_meas, v_meas, state.i_model)

    # Observer update over the period with f_u held (KLMS: Eq. 20, 23-25, forward Euler).
    obs_state = observer.update(gains, cfg, consts.observer, state.observer, obs_aux, sig, f_u)

    q = jnp.stack([e_star, de_star] if cfg.ideal_model == "exact" else [y_star, v_star])
    new = ControllerState(
        k=state.k + 1, ideal=consts.ideal_Ad @ q + consts.ideal_Bd * f_u_star, observer=obs_state, shape=shape,
        diff_y=diff_y, diff_e=diff_e, s_prev=s,
        f_q=state.f_q + T * state.df_q + 0.5 * T**2 * ddf_q, df_q=state.df_q + T * ddf_q,
        i_model=i_des)
    out = ControlOutput(u=u, f_u=f_u, f_u_star=f_u_star, delta_hat=delta_hat, s=s, ds=ds,
                        y_star=y_star, e=e, sigma=shape.sigma, gamma=shape.gamma)
    return new, out


LAW = (controller_init, controller_constants, controller_step)  # see loop.control_law
