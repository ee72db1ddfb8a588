"""The closed loop: plant, sensor, delay and controller, scanned over control periods.

    traj = simulate(gains, plant, config, key)        # checked: raises RolloutError on NaN/inf
    traj = rollout(gains, plant, config, key)         # pure: for jit, grad and vmap

One control period (`make_step`): the sensor samples the plant, the controller computes the
command, the command enters the delay line, the driver saturates it, and the plant is integrated
over the period with that input held (zero-order hold, RK4).
"""
from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .controller import FORCE_TO_VOLTAGE, ControllerConfig, ControllerState
from .gains import Gains
from .plant import PlantParams, measure, rk4_period
from .reference import Reference


@dataclass(frozen=True)
class SimConfig:
    """Static settings of a rollout (hashable)."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    reference: Reference = field(default_factory=Reference)
    duration: float = 2.0  # [s]
    n_substeps: int = 4  # RK4 steps per control period
    force_actuator: bool = False  # plant takes the command force directly (nominal preset)
    max_delay: int = 0  # length of the delay line [periods]; plant.delay must not exceed it
    y0: float = 0.0  # initial position offset from r(0) [m]
    unroll: int = 1  # lax.scan unroll factor (speed only)
    law: str = "smc"  # control law: 'smc' (the paper's, controller.py) or 'pid' (baseline.py)
    forward_mode: bool = False  # the plant's RK4 stages traced for jax.jvp / jacfwd (plant.rk4_period; same values)

    def __post_init__(self):
        validate_sim_config(self)

    @property
    def n_periods(self) -> int:
        return int(round(self.duration / self.controller.dt))


MAX_PERIODS = 2**31 - 1  # lax.scan lengths and period indices are int32
MAX_SUBSTEPS = 100  # RK4 steps per period (a loop in the compiled step: plant.rk4_period)
MAX_UNROLL = 100  # lax.scan unroll: the compiled loop body grows with it
MAX_DELAY = 1000  # as plant.PLANT_SPECS['delay']
SIGNALS = 20  # float64 values kept per period and run: the Trajectory's 15 and the StepInputs' 5


def _int_setting(name: str, v, low: int, high: int) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
        raise ValueError(f"sim.{name} = {v!r} must be an integer in [{low}, {high}]")
    if not low <= v <= high:
        raise ValueError(f"sim.{name} = {v} is outside its allowed range integer in [{low}, {high}]")
    return int(v)


def validate_sim_config(cfg: "SimConfig") -> None:
    """Raise ValueError naming the first run setting of the wrong type or range (the controller
    checks its own settings), or a run of more periods than a rollout can hold."""
    if not isinstance(cfg.controller, ControllerConfig):
        raise ValueError(f"sim.controller = {cfg.controller!r} must be a ControllerConfig")
    if not isinstance(cfg.reference, Reference):
        raise ValueError(f"sim.reference = {cfg.reference!r} must be a Reference")
    for name in ("duration", "y0"):
        v = getattr(cfg, name)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            raise ValueError(f"sim.{name} = {v!r} must be a number")
    if not (math.isfinite(cfg.duration) and cfg.duration > 0):
        raise ValueError(f"duration = {cfg.duration!r} must be finite and > 0 [s]")
    if not math.isfinite(cfg.y0):
        raise ValueError(f"y0 = {cfg.y0!r} must be finite [m]")
    _int_setting("n_substeps", cfg.n_substeps, 1, MAX_SUBSTEPS)
    _int_setting("max_delay", cfg.max_delay, 0, MAX_DELAY)
    _int_setting("unroll", cfg.unroll, 1, MAX_UNROLL)
    for name in ("force_actuator", "forward_mode"):
        if not isinstance(getattr(cfg, name), (bool, np.bool_)):
            raise ValueError(f"sim.{name} = {getattr(cfg, name)!r} must be true or false")
    if not isinstance(cfg.law, str) or cfg.law not in LAWS:
        raise ValueError(f"law = {cfg.law!r} is unknown (allowed: {', '.join(LAWS)})")
    _check_actuator(cfg.force_actuator, cfg.controller.force_to_voltage)
    periods = cfg.duration / cfg.controller.dt
    if not periods <= MAX_PERIODS:  # also inf
        raise ValueError(f"duration {cfg.duration:g} s at controller.dt {cfg.controller.dt:g} s is {periods:.3g} control "
                         f"periods, more than a run can hold ({MAX_PERIODS}); lengthen dt or shorten the duration")


def _check_actuator(force_actuator: bool, force_to_voltage: str) -> None:
    """The controller's output must be what the plant takes (issue 14 item 5): a voltage-driven
    plant needs a force-to-voltage conversion, an ideal force actuator needs none."""
    if not force_actuator and force_to_voltage == "none":
        raise ValueError("controller.force_to_voltage = 'none' would apply the command force [N] as the coil "
                         "voltage [V] of this voltage-driven plant (sim.force_actuator = false); allowed here: "
                         f"{', '.join(m for m in FORCE_TO_VOLTAGE if m != 'none')}")
    if force_actuator and force_to_voltage != "none":
        raise ValueError(f"controller.force_to_voltage = '{force_to_voltage}' converts to a voltage that drives "
                         "nothing: the plant is an ideal force actuator (sim.force_actuator = true, as in the "
                         "nominal preset); allowed here: none")


def memory_limit() -> int:
    """Bytes a run may use: half of this machine's physical memory (8 GiB where it cannot be read)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def run_size(config: "SimConfig", runs: int = 1) -> int:
    """Bytes of the signals of `runs` rollouts of config kept at once (periods x runs x signals x 8)."""
    return config.n_periods * int(runs) * SIGNALS * 8


def check_run_size(config: "SimConfig", runs: int = 1, what: str = "", limit: int | None = None,
                   fewer: str = "") -> None:
    """Raise ValueError saying how large the run would be, if its signals cannot fit in `limit`
    bytes (default `memory_limit()`), before anything is allocated. fewer: a third remedy to name
    ("run fewer realizations")."""
    limit = memory_limit() if limit is None else limit
    size = run_size(config, runs)
    if size > limit:
        label = f"{what}: " if what else ""
        raise ValueError(f"{label}the run would hold {config.n_periods} periods x {runs} run(s) x {SIGNALS} signals "
                         f"x 8 bytes = {_bytes(size)}, more than the {_bytes(limit)} allowed (half the memory); "
                         f"lengthen dt ({config.controller.dt:g} s), shorten the duration ({config.duration:g} s)"
                         f"{' or ' + fewer if fewer else ''}")


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024


LAWS = {"smc": "jaxslider.controller", "pid": "jaxslider.baseline"}


def check_law_gains(law: str, gains) -> None:
    """Raise ValueError if gains are not the kind the control law runs (SMC `Gains` or PID gains)."""
    from .baseline import PIDGains
    want = {"smc": Gains, "pid": PIDGains}[law]
    if not isinstance(gains, want):
        raise ValueError(f"sim.law = '{law}' runs {want.__name__} ({', '.join(want._fields[:3])}, ...), but the "
                         f"gains given are {type(gains).__name__}")


def control_law(name: str):
    """(init, constants, step) of a control law; all have the signatures of `controller.py`:
    init(gains, cfg) -> state; constants(gains, cfg) -> consts;
    step(gains, consts, cfg, state, y_meas, ref) -> (state, ControlOutput)."""
    import importlib
    mod = importlib.import_module(LAWS[name])
    return mod.LAW


class LoopState(NamedTuple):
    x: jnp.ndarray  # (3,) plant state (y [m], v [m/s], i [A])
    ctrl: ControllerState
    pending: jnp.ndarray  # (max_delay + 1,) commands not yet applied, newest first [V or N]


class StepInputs(NamedTuple):
    t: jnp.ndarray  # () period start [s]
    r: jnp.ndarray  # () reference [m]
    dr: jnp.ndarray  # () [m/s]
    ddr: jnp.ndarray  # () [m/s^2]
    noise: jnp.ndarray  # () standard normal draw for the sensor
    u_add: jnp.ndarray | None = None  # () excitation added to the command [V or N]; None: none (excite.py)


class Trajectory(NamedTuple):
    """Per-period signals, each (n_periods,) (a leading batch axis under vmap). SI units."""

    t: jnp.ndarray  # period start [s]
    r: jnp.ndarray  # reference [m]
    y: jnp.ndarray  # true position at t [m]
    v: jnp.ndarray  # true velocity [m/s]
    i: jnp.ndarray  # coil current [A]
    y_ideal: jnp.ndarray  # ideal-model position y* [m]
    y_meas: jnp.ndarray  # what the controller received [m]
    u: jnp.ndarray  # command sent to the driver this period [V] (force [N] with an ideal force actuator): the
    #                 controller's output plus the excitation u_add when one is given (`rollout`)
    u_applied: jnp.ndarray  # what reached the coil: delayed and saturated [V]
    f_u: jnp.ndarray  # command force [N] (Eq. 33)
    delta: jnp.ndarray  # true uncertainty over the period: m dv/dt - f0 - f_u [N] (Eq. 2)
    delta_hat: jnp.ndarray  # its estimate (Eq. 13) [N]
    s: jnp.ndarray  # sliding variable [m/s^2]
    sigma: jnp.ndarray  # kernel width
    gamma: jnp.ndarray  # kernel shape


class RolloutError(RuntimeError):
    """A rollout produced NaN or inf."""


def make_step(plant: PlantParams, config: SimConfig):
    """Return the pure ``step(gains, state, inputs) -> (state, Trajectory sample)`` for this plant."""
    cc = config.controller
    _, _, law_step = control_law(config.law)

    def step(gains: Gains, consts, state: LoopState, inp: StepInputs):
        y_meas = measure(plant, state.x[0], inp.noise)
        ref = inp  # has r, dr, ddr
        ctrl, out = law_step(gains, consts, cc, state.ctrl, y_meas, ref)
        command = out.f_u if config.force_actuator else out.u
        u = out.u
        if inp.u_add is not None:  # the excitation enters the delay line with the command
            command = command + inp.u_add
            u = command  # one sum for the log and the delay line (out.u is out.f_u on a force actuator)
        pending = jnp.concatenate([command[None], state.pending[:-1]])
        # pending[delay] as a one-hot sum (exact: one nonzero term): an indexed read becomes a gather
        # under vmap (delay differs between realizations) and its gradient a scatter, which keeps
        # XLA:CPU from compiling the reverse-mode loop as one function (xla_flags.py)
        slot = jnp.arange(config.max_delay + 1) == jnp.clip(plant.delay.astype(jnp.int32), 0, config.max_delay)
        applied = jnp.sum(jnp.where(slot, pending, 0.0))
        applied = jnp.clip(applied, -plant.u_max, plant.u_max)
        x1 = rk4_period(plant, inp.t, state.x, applied, cc.dt, config.n_substeps, config.force_actuator,
                        forward_mode=config.forward_mode)
        (y, v), (y1, v1) = state.x[:2], x1[:2]
        # Eq. 2 over the period, in the controller's nominal model: exact integrals of v and y
        # (trapezoid for y), so delta is what m y'' = f0 + f_u leaves unexplained.
        delta = cc.m * (v1 - v) / cc.dt + cc.c * (y1 - y) / cc.dt + cc.k * 0.5 * (y + y1) - out.f_u
        sample = Trajectory(t=inp.t, r=inp.r, y=y, v=v, i=state.x[2], y_ideal=out.y_star, y_meas=y_meas,
                            u=u, u_applied=applied, f_u=out.f_u, delta=delta, delta_hat=out.delta_hat,
                            s=out.s, sigma=out.sigma, gamma=out.gamma)
        return LoopState(x1, ctrl, pending), sample

    return step


def step_inputs(plant: PlantParams, config: SimConfig, key, u_add=None) -> StepInputs:
    """The per-period inputs of a run; u_add: (n_periods,) excitation [V or N] or None."""
    n = config.n_periods
    t = jnp.arange(n, dtype=jnp.float64) * config.controller.dt
    ref = config.reference(t)
    noise = jax.random.normal(key, (n,), jnp.float64)
    if u_add is not None:
        u_add = jnp.asarray(u_add, jnp.float64)
        if u_add.shape != (n,):
            raise ValueError(f"u_add has shape {u_add.shape}, the run has {n} control periods: expected ({n},)")
    return StepInputs(t, ref.r, ref.dr, ref.ddr, noise, u_add)


def initial_state(gains: Gains, config: SimConfig) -> LoopState:
    r0 = config.reference(jnp.zeros(())).r
    x0 = jnp.stack([r0 + config.y0, jnp.zeros(()), jnp.zeros(())])
    init, _, _ = control_law(config.law)
    return LoopState(x0, init(gains, config.controller), jnp.zeros(config.max_delay + 1))


def rollout(gains: Gains, plant: PlantParams, config: SimConfig, key, checkpoint_every: int = 0,
            u_add=None) -> Trajectory:
    """Pure closed-loop rollout. gains: `Gains`; plant: `PlantParams`; key: PRNG key for sensor noise.

    u_add: (n_periods,) excitation [V, or N with an ideal force actuator] added to the controller's
    command before the delay line (a dither for identification, `jaxslider excite`), or None: the
    computation without it, bit for bit. Trajectory.u is then the sum, what was sent to the driver.

    checkpoint_every = B > 0 scans blocks of B periods under ``jax.checkpoint`` (the last block holds
    the n_periods % B left over), so reverse mode stores one loop state per block plus one block's
    residuals: memory grows with n_periods / B + B instead of n_periods (B ~ sqrt(n_periods) is best).
    The gradient is the same as without checkpointing; only memory and time change.
    Returns a `Trajectory` of (n_periods,) signals; NaN/inf are not checked (see `simulate`).
    """
    step = make_step(plant, config)
    consts = control_law(config.law)[1](gains, config.controller)
    inputs = step_inputs(plant, config, key, u_add)
    state0 = initial_state(gains, config)
    body = lambda s, inp: step(gains, consts, s, inp)
    n = config.n_periods
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every = {checkpoint_every} must be >= 0 [periods]")
    if not checkpoint_every or checkpoint_every >= n:
        _, traj = jax.lax.scan(body, state0, inputs, unroll=config.unroll)
        return traj
    B = checkpoint_every
    nb, rem = divmod(n, B)
    # prevent_cse=False: inside a scan, CSE cannot undo the rematerialisation, and the default
    # optimisation barriers only slow XLA down (jax.checkpoint docs).
    block = jax.checkpoint(lambda s, inp: jax.lax.scan(body, s, inp, unroll=config.unroll), prevent_cse=False)
    head = jax.tree.map(lambda a: a[:nb * B].reshape((nb, B) + a.shape[1:]), inputs)
    state, traj = jax.lax.scan(block, state0, head)
    traj = jax.tree.map(lambda a: a.reshape((nb * B,) + a.shape[2:]), traj)
    if rem:
        _, tail = block(state, jax.tree.map(lambda a: a[nb * B:], inputs))
        traj = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), traj, tail)
    return traj


def first_nonfinite(traj: Trajectory):
    """(signal name, period index) of the earliest NaN/inf in a concrete trajectory, or None."""
    best = None
    for name in Trajectory._fields:
        a = np.asarray(getattr(traj, name))
        bad = ~np.isfinite(a)
        if bad.any():
            k = int(np.argmax(bad.reshape(bad.shape[0], -1).any(axis=1) if a.ndim > 1 else bad))
            if best is None or k < best[1]:
                best = (name, k)
    return best


def check_trajectory(traj: Trajectory, dt: float) -> Trajectory:
    """Raise `RolloutError` naming the first non-finite signal and its time; return traj otherwise."""
    bad = first_nonfinite(traj)
    if bad is not None:
        name, k = bad
        raise RolloutError(
            f"rollout diverged: signal '{name}' is not finite at t = {k * dt:.6g} s (period {k}); "
            f"last finite |y - r| = {_last_error(traj, k):.3g} m, |u| = {_last_abs(traj.u, k):.3g} V")
    return traj


def _last_abs(a, k):
    a = np.asarray(a)[:k]
    a = a[np.isfinite(a)]
    return float(np.max(np.abs(a))) if a.size else float("nan")


def _last_error(traj, k):
    return _last_abs(np.asarray(traj.y) - np.asarray(traj.r), k)


_rollout_jit = jax.jit(rollout, static_argnames=("config", "checkpoint_every"))


def simulate(gains: Gains, plant: PlantParams, config: SimConfig, key=None, u_add=None) -> Trajectory:
    """Run one closed-loop rollout (jit-compiled) and check it: raises `RolloutError` on NaN/inf.
    u_add: (n_periods,) excitation added to the command [V or N] (see `rollout`), or None."""
    if key is None:
        key = jax.random.PRNGKey(0)
    check_law_gains(config.law, gains)
    check_run_size(config, 1)
    if float(plant.delay) > config.max_delay:
        raise ValueError(f"plant delay = {float(plant.delay):g} periods exceeds config max_delay = {config.max_delay}")
    # Same dtype for every leaf (a Python float or a weak-typed array would compile again).
    gains, plant = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), (gains, plant))
    if u_add is not None:
        u_add = jnp.asarray(u_add, jnp.float64)
    return check_trajectory(_rollout_jit(gains, plant, config, key, u_add=u_add), config.controller.dt)
