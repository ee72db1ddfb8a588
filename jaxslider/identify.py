"""Identification of the plant from a log: the simulator's gradients, the other way round.

    result = identify(log, start_stage, fit=("c", "L", "a_hat", "w_scale"))
    result.stage, result.spec, result.report, result.text; result.save(out, spec=..., report=...)

Output-error least squares with multiple shooting. The logged command u (what the controller
computed; delayed by plant.delay periods and clipped at plant.u_max, as the loop applies it) is
replayed through the plant (Eq. 6-9, RK4 with `n_substeps` per period, `plant.rk4_period` in its
forward-mode form); the residual is the logged y_meas minus the simulated position at each sample.
In a closed-loop log u depends on earlier measurement noise, not on the noise of later samples,
so replaying u as a known input leaves the residual white where the model is right.

The log is cut into segments of `segment` periods; each has its own initial state (y, v, i) as
a nuisance parameter, so the open-loop drift of an imperfect model never builds up over more than
one segment (multiple shooting without continuity constraints: each segment is an independent
shot). The fitted plant parameters are common to all segments. Levenberg-Marquardt on the residual
Jacobian, computed by forward mode (jacfwd: P + 3 tangents for P parameters, against ~10^5
residuals), with the block-arrow normal equations reduced by the Schur complement of the segment
states (3 x 3 blocks), so memory and time grow linearly with the log's length.

Coordinates: parameters whose range is (0, inf) are fitted in log coordinates (theta = theta0
e^z), others linearly (theta = theta0 + scale z). Standard errors come from the Gauss-Newton
covariance sigma^2 (J^T J)^-1 at the optimum, sigma^2 the residual variance; the covariance of the
plant parameters is the inverse of the Schur complement (the segment states marginalised).
A held-out tail of the log (`holdout`) is used only for the report: there the plant is fixed and
only each segment's initial state is fitted, and the report gives the residual RMS against the
noise level and the fit % (NRMSE, 100 (1 - |y - y_sim| / |y - mean y|), as System Identification
Toolbox reports it).
"""
from __future__ import annotations

import functools
import json
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .logs import Log
from .plant import PLANT_SPECS, PlantParams, magnetic_shape_slope, rk4_period
from .stage import NOMINAL_FIELDS, Stage

# Fields a log can inform. Not fitted: geometry (l_y enters only with w_scale), the shape of the
# friction smoothing and the frequencies of ripple and disturbance (fix them from the design), the
# driver limit, the delay (whole periods: compare fits with --set plant.delay=...), and the
# sensor, whose noise level is estimated from the residual.
FITTABLE = ("m", "c", "R", "L", "a_hat", "b_hat", "k_hat", "w_scale", "k_spring", "ripple_amp", "ripple_phase",
            "coulomb", "cable_k", "dist_const", "dist_amp")
# u -> y of the linearised voltage-driven stage is a / ((L s + R)(m s^2 + c s + k_w) + a^2 s): four
# ratios of (m, c, R, L, a, k_w). With m (a scale) and R (an ohmmeter) measured on the bench, the
# log determines the other four: c, L, a_hat and w_scale (the magnetic stiffness k_w).
DEFAULT_FIT = ("c", "L", "a_hat", "w_scale")
LINEAR_SCALE = {"w_scale": None, "ripple_amp": 1e-4, "ripple_phase": 1.0, "coulomb": 1e-4, "dist_const": 1e-4,
                "dist_amp": 1e-4, "k_spring": 1.0, "cable_k": 1.0, "b_hat": 1.0, "k_hat": 10.0, "c": 0.01}
NULL_EIGENVALUE = 1e-9  # eigenvalue of the unit-diagonal information matrix below which a direction is unseen
NULL_COMPONENT = 1e-3  # a parameter takes part in such a direction above this share (unit-diagonal coordinates)
WHITENESS_WARNING = 0.3  # lag-1 autocorrelation of the residual above which the model is reported as missing something
RESIDUAL_WARNING = 2.0  # a white residual above this multiple of the starting stage's sensor noise is reported
CORRELATION_WARNING = 0.95  # |correlation| above which a pair is reported as not separable
RELATIVE_SE_WARNING = 0.5  # relative standard error above which a parameter is reported as undetermined


class IdentifyConfig(NamedTuple):
    segment: int = 500  # periods per shooting segment
    holdout: float = 0.2  # fraction of the log (its end) kept for the report
    iterations: int = 30  # Levenberg-Marquardt iterations at most
    n_substeps: int = 4  # RK4 steps per period in the replay
    tol: float = 1e-10  # stop when the relative decrease of the cost is below this


class IdentifyResult(NamedTuple):
    stage: Stage  # the fitted stage (nominal model updated to the estimates)
    estimates: dict  # {name: value} in SI
    std_errors: dict  # {name: standard error} in SI
    correlation: np.ndarray  # (P, P) of the fitted parameters, in `fit` order
    report: dict  # JSON-ready: estimates, errors, correlations, warnings, fit %, noise, timings
    text: str  # the report as `jaxslider identify` prints it

    def spec(self) -> dict:
        """An uncertainty spec (jaxslider.uncertainty/1) centred on the estimates: each fitted parameter
        relative normal with its standard error, truncated at 3 SE (and at its allowed range)."""
        return uncertainty_spec(self.estimates, self.std_errors, self.report.get("noise_std_m"))

    def save(self, out: str, spec: str | None = None, report: str | None = None) -> None:
        """Write the fitted stage file, and if asked the spec and the report, all or nothing."""
        from .atomic import atomic_write_many
        from .stage import stage_file_text
        items = [(out, (lambda f, t=stage_file_text(self.stage): f.write(t)), False)]
        if spec:
            from .uncertainty import parse_spec
            s = self.spec()
            parse_spec(s)  # the file written reads back as a spec
            items.append((spec, (lambda f, t=json.dumps(s, indent=1) + "\n": f.write(t)), False))
        if report:
            items.append((report, (lambda f, t=json.dumps(self.report, indent=1, allow_nan=False) + "\n": f.write(t)),
                          False))
        atomic_write_many(items)


# --------------------------------------------------------------------------------------------
# Coordinates

class _Coords(NamedTuple):
    names: tuple
    log: np.ndarray  # (P,) bool: log coordinates
    theta0: np.ndarray  # (P,) starting values
    scale: np.ndarray  # (P,) linear scale (1 where log)

    def theta(self, z):
        return jnp.where(self.log, self.theta0 * jnp.exp(z), self.theta0 + self.scale * z)

    def dtheta_dz(self, z) -> np.ndarray:
        return np.where(self.log, self.theta0 * np.exp(z), self.scale)


def _coords(base: PlantParams, fit) -> _Coords:
    theta0 = np.array([float(getattr(base, n)) for n in fit])
    log = np.array([PLANT_SPECS[n].low == 0.0 and PLANT_SPECS[n].low_open and theta0[i] > 0 for i, n in enumerate(fit)])
    scale = np.array([1.0 if log[i] else (LINEAR_SCALE.get(n) or abs(theta0[i]) or 1.0) for i, n in enumerate(fit)])
    return _Coords(tuple(fit), log, theta0, scale)


def check_fit(fit, actuator: str) -> tuple:
    fit = tuple(fit)
    if not fit:
        raise ValueError("fit: no parameter to fit")
    for n in fit:
        if n not in FITTABLE:
            raise ValueError(f"fit: '{n}' cannot be fitted (fittable: {', '.join(FITTABLE)})")
    dup = [n for n in fit if fit.count(n) > 1]
    if dup:
        raise ValueError(f"fit: '{dup[0]}' appears twice")
    electric = {"R", "L", "a_hat", "b_hat", "k_hat", "w_scale"}
    if actuator == "force" and electric & set(fit):
        raise ValueError(f"fit: '{sorted(electric & set(fit))[0]}' has no effect on a force-actuated stage")
    if actuator == "voltage" and "k_spring" in fit:
        raise ValueError("fit: 'k_spring' acts only on a force-actuated stage (the voltage stage's spring is W')")
    return fit


def check_config(cfg: IdentifyConfig, n: int) -> None:
    if not (isinstance(cfg.segment, int) and 20 <= cfg.segment <= 100000):
        raise ValueError(f"segment = {cfg.segment!r} must be an integer in [20, 100000] periods")
    if not (0.0 <= cfg.holdout < 1.0):
        raise ValueError(f"holdout = {cfg.holdout!r} must be in [0, 1)")
    if not (isinstance(cfg.iterations, int) and 1 <= cfg.iterations <= 1000):
        raise ValueError(f"iterations = {cfg.iterations!r} must be an integer in [1, 1000]")
    if not (isinstance(cfg.n_substeps, int) and 1 <= cfg.n_substeps <= 100):
        raise ValueError(f"n_substeps = {cfg.n_substeps!r} must be an integer in [1, 100]")
    n_fit = int(round(n * (1 - cfg.holdout)))
    if n_fit < cfg.segment:
        raise ValueError(f"the log's {n} periods leave {n_fit} for fitting, fewer than one segment of {cfg.segment}; "
                         "shorten the segment or the hold-out")


# --------------------------------------------------------------------------------------------
# Replay

def applied_input(u: np.ndarray, delay: int, u_max: float) -> np.ndarray:
    """What reached the plant in each period: u delayed by `delay` periods (zeros before the log,
    as the loop's delay line starts) and clipped at +-u_max. u: (n,) [V] (or [N])."""
    ua = np.concatenate([np.zeros(delay), u[:len(u) - delay]]) if delay else u.copy()
    return np.clip(ua, -u_max, u_max) if math.isfinite(u_max) else ua


def _segments(n_periods: int, segment: int, start: int = 0) -> np.ndarray:
    """(K, segment) indices of whole segments in [start, start + n_periods)."""
    k = n_periods // segment
    return start + np.arange(k * segment).reshape(k, segment)


def _initial_states(log: Log, ua: np.ndarray, idx: np.ndarray, base: PlantParams, actuator: str) -> np.ndarray:
    """(K, 3) starting guesses of each segment's (y, v, i): y sampled, v by a central difference over
    +-5 periods, i the electrical steady state (u - Phi v) / R (0 on a force stage)."""
    y, dt = log.signals["y_meas"], log.dt
    s = idx[:, 0]
    lo, hi = np.maximum(s - 5, 0), np.minimum(s + 5, len(y) - 1)
    v = (y[hi] - y[lo]) / ((hi - lo) * dt)
    if actuator == "force":
        i = np.zeros_like(v)
    else:
        phi = float(base.a_hat) - float(base.b_hat) * (np.cosh(float(base.k_hat) * y[s]) - 1)
        i = (ua[s] - phi * v) / float(base.R)
    return np.stack([y[s], v, i], axis=1)


STATE_SCALE = np.array([1e-3, 1e-2, 1e-3])  # [m, m/s, A]: the nuisance coordinates' units


def _make_jacobian(base: PlantParams, coords: _Coords, dt: float, n_substeps: int, force: bool):
    """(normal, cost) for this plant and parameter set: normal(z, s, x0s, t, ua, ym, w) gives the cost
    sum (w r)^2 and the normal-equation blocks of the per-segment residuals r = ym - y (K, S) and
    their Jacobians in z (K, S, P) and in the segment states s (K, S, 3), with x0 = x0s + STATE_SCALE s;
    cost(...) gives (cost, w r). The compiled functions are shared by every call with the same
    parameter names, coordinates kinds, dt and n_substeps (the plant and coordinates are arguments)."""
    normal, cost = _compiled(coords.names, tuple(bool(x) for x in coords.log), float(dt), int(n_substeps), bool(force))
    consts = (base, jnp.asarray(coords.theta0), jnp.asarray(coords.scale))
    return (lambda *a: normal(*consts, *a)), (lambda *a: cost(*consts, *a))


@functools.lru_cache(maxsize=16)
def _compiled(names: tuple, log: tuple, dt: float, n_substeps: int, force: bool):
    log = np.asarray(log)

    def positions(base, theta0, scale, z, s_k, x0_k, t_k, ua_k):
        theta = jnp.where(log, theta0 * jnp.exp(z), theta0 + scale * z)
        p = base._replace(**{n: theta[j] for j, n in enumerate(names)})
        x0 = x0_k + STATE_SCALE * s_k

        def step(x, inp):
            t, u = inp
            return rk4_period(p, t, x, u, dt, n_substeps, force, forward_mode=True), x[0]

        return jax.lax.scan(step, x0, (t_k, ua_k))[1]  # y at each sample t_k

    jac = jax.jacfwd(positions, argnums=(3, 4))

    def one(base, theta0, scale, z, s_k, x0_k, t_k, ua_k, ym_k):
        y = positions(base, theta0, scale, z, s_k, x0_k, t_k, ua_k)
        jz, js = jac(base, theta0, scale, z, s_k, x0_k, t_k, ua_k)
        return ym_k - y, jz, js

    batched = jax.vmap(one, in_axes=(None, None, None, None, 0, 0, 0, 0, 0))

    @jax.jit
    def normal(base, theta0, scale, z, s, x0s, t, ua, ym, w):
        r, A, B = batched(base, theta0, scale, z, s, x0s, t, ua, ym)
        r, A, B = r * w, A * w, B * w
        return (jnp.sum(r * r), jnp.einsum("ksp,ksq->pq", A, A), jnp.einsum("ksp,ksq->kpq", A, B),
                jnp.einsum("ksp,ksq->kpq", B, B), jnp.einsum("ksp,ks->p", A, r), jnp.einsum("ksp,ks->kp", B, r), r)

    @jax.jit
    def cost(base, theta0, scale, z, s, x0s, t, ua, ym, w):
        y = jax.vmap(positions, in_axes=(None, None, None, None, 0, 0, 0, 0))(base, theta0, scale, z, s, x0s, t, ua)
        r = (ym - y) * w
        return jnp.sum(r * r), r

    return normal, cost


def _lm(normal, cost, z, s, data, iterations: int, tol: float, fit_z: bool = True):
    """Levenberg-Marquardt over (z, s) with the segment states eliminated by the Schur complement.
    fit_z=False fits the segment states only. Returns (z, s, cost, iterations, normal terms at the end)."""
    lam = 1e-3
    c, AtA, AtB, BtB, Atr, Btr, _ = (np.asarray(x) for x in normal(z, s, *data))
    done = 0
    for done in range(1, iterations + 1):
        improved = False
        for _ in range(12):
            M = BtB + lam * np.einsum("kii->ki", BtB)[:, :, None] * np.eye(3) + 1e-30 * np.eye(3)
            Minv = np.linalg.inv(M)
            if fit_z:
                H = AtA + lam * np.diag(np.diag(AtA)) + 1e-30 * np.eye(len(z))
                S = H - np.einsum("kpa,kab,kqb->pq", AtB, Minv, AtB)
                g = Atr - np.einsum("kpa,kab,kb->p", AtB, Minv, Btr)
                dz = np.linalg.lstsq(S, g, rcond=None)[0]
            else:
                dz = np.zeros_like(z)
            ds = np.einsum("kab,kb->ka", Minv, Btr - np.einsum("kpa,p->ka", AtB, dz))
            c_new = float(cost(z + dz, s + ds, *data)[0])
            if math.isfinite(c_new) and c_new < c:
                z, s = z + dz, s + ds
                improved = True
                lam = max(lam / 3, 1e-12)
                break
            lam *= 4
        if not improved:
            break
        c_old = c
        c, AtA, AtB, BtB, Atr, Btr, _ = (np.asarray(x) for x in normal(z, s, *data))
        if (c_old - c) <= tol * c_old:
            break
    return z, s, float(c), done, (AtA, AtB, BtB)


def _covariance(info: np.ndarray, sigma2: float):
    """(covariance, number of unseen directions, each parameter's share in them) from the information matrix J^T J (the Schur complement) and the
    residual variance. The matrix is scaled to unit diagonal; its eigenvectors with eigenvalue below
    NULL_EIGENVALUE are directions the data do not see (e.g. the exact scaling m, c, W', forces x a,
    R, L / a of the voltage stage: y is unchanged). Parameters with a component above NULL_COMPONENT
    in them (the norm of its axis projected on the unseen subspace) get an infinite variance; the rest
    the pseudo-inverse on the seen subspace. A parameter
    with no effect at all (zero diagonal) is a null direction of its own."""
    P = info.shape[0]
    dg = np.diag(info).copy()
    none = dg <= 0
    d = np.sqrt(np.where(none, 1.0, dg))
    C = info / np.outer(d, d)
    C[none, :] = 0.0
    C[:, none] = 0.0
    lam, V = np.linalg.eigh(C)
    seen = lam > NULL_EIGENVALUE * max(lam.max(), 1.0)
    Cp = (V[:, seen] / lam[seen]) @ V[:, seen].T
    cov = sigma2 * Cp / np.outer(d, d)
    touch = np.linalg.norm(V[:, ~seen], axis=1)  # |projection of each parameter's axis on the unseen subspace|
    bad = touch > NULL_COMPONENT
    cov[bad, :] = np.where(np.eye(P, dtype=bool)[bad, :], np.inf, np.nan)
    cov[:, bad] = np.where(np.eye(P, dtype=bool)[:, bad], np.inf, np.nan)
    return cov, int((~seen).sum()), touch


class Replay(NamedTuple):
    """The logged input replayed through a stage, segment by segment (each segment's initial state fitted)."""
    index: np.ndarray  # (K, S) log rows
    y_meas: np.ndarray  # (K, S) logged positions [m]
    y_sim: np.ndarray  # (K, S) replayed positions [m]

    @property
    def residual(self) -> np.ndarray:
        return self.y_meas - self.y_sim

    @property
    def residual_rms(self) -> float:
        return float(np.sqrt(np.mean(self.residual**2)))

    @property
    def fit_percent(self) -> float:
        """NRMSE fit, 100 (1 - |y - y_sim| / |y - mean y|) over all segments."""
        return float(100 * (1 - np.linalg.norm(self.residual) / np.linalg.norm(self.y_meas - self.y_meas.mean())))

    @property
    def worst_segment_fit_percent(self) -> float:
        r, y = self.residual, self.y_meas
        return float(min(100 * (1 - np.linalg.norm(r[k]) / max(np.linalg.norm(y[k] - y[k].mean()), 1e-300))
                         for k in range(len(y))))


def replay(log: Log, stage: Stage, segment: int = 500, start: int = 0, n_substeps: int = 4) -> Replay:
    """Replay the log's command through the stage's plant from row `start` on, in whole segments of
    `segment` periods, each from its own initial state fitted to the log (the plant fixed)."""
    base, force = stage.plant, stage.actuator == "force"
    ua = applied_input(log.signals["u"], int(base.delay), float(base.u_max))
    idx = _segments(len(log) - start, segment, start)
    if not idx.size:
        raise ValueError(f"the log's {len(log) - start} periods hold no whole segment of {segment}")
    coords = _coords(base, ("m",))  # no plant parameter moves (z = 0); the segment states are fitted
    normal, cost = _make_jacobian(base, coords, log.dt, n_substeps, force)
    w = 1.0 / max(float(base.noise_std), float(base.quantum) / math.sqrt(12), 1e-9)
    ym = log.signals["y_meas"]
    d = (jnp.asarray(_initial_states(log, ua, idx, base, stage.actuator)), jnp.asarray(log.signals["t"][idx]),
         jnp.asarray(ua[idx]), jnp.asarray(ym[idx]), w)
    _, s, _, _, _ = _lm(normal, cost, np.zeros(1), np.zeros((idx.shape[0], 3)), d, 10, 1e-12, fit_z=False)
    r = np.asarray(cost(np.zeros(1), s, *d)[1]) / w
    return Replay(idx, ym[idx], ym[idx] - r)


# --------------------------------------------------------------------------------------------
# The job

def identify(log: Log, start: Stage, fit=DEFAULT_FIT, config: IdentifyConfig = IdentifyConfig(),
             log_fn=None) -> IdentifyResult:
    """Fit `fit` (names of `FITTABLE` PlantParams fields) of the stage `start` to the log.

    log: a `logs.Log` of the stage running (closed loop or not); start: the stage to start from
    (its other parameters are kept, its delay and driver limit shape the replayed input).
    Returns an `IdentifyResult`. Raises ValueError naming the first bad setting.
    """
    say = log_fn or (lambda *_: None)
    fit = check_fit(fit, start.actuator)
    n = len(log)
    check_config(config, n)
    force = start.actuator == "force"
    if (log.meta["u_unit"] == "N") != force:
        raise ValueError(f"the log's u is in {log.meta['u_unit']} but the stage's actuator is '{start.actuator}'")
    base = start.plant
    dt = log.dt
    ua = applied_input(log.signals["u"], int(base.delay), float(base.u_max))
    ym, t = log.signals["y_meas"], log.signals["t"]
    n_fit = int(round(n * (1 - config.holdout)))
    idx_fit = _segments(n_fit, config.segment)
    idx_val = _segments(n - n_fit, config.segment, n_fit)
    coords = _coords(base, fit)
    # residual weight: 1 / (the sensor's own noise, or 1 nm): numbers near 1, same optimum
    w = 1.0 / max(float(base.noise_std), float(base.quantum) / math.sqrt(12), 1e-9)
    normal, cost = _make_jacobian(base, coords, dt, config.n_substeps, force)
    t0 = time.perf_counter()

    def data(idx):
        return (jnp.asarray(_initial_states(log, ua, idx, base, start.actuator)), jnp.asarray(t[idx]),
                jnp.asarray(ua[idx]), jnp.asarray(ym[idx]), w)

    d_fit = data(idx_fit)
    z0 = np.zeros(len(fit))
    s0 = np.zeros((idx_fit.shape[0], 3))
    c0 = float(cost(z0, s0, *d_fit)[0])
    say(f"identify: {len(fit)} parameters ({', '.join(fit)}) from {n_fit} periods in {idx_fit.shape[0]} segments of "
        f"{config.segment} ({n - n_fit} held out); cost at start {c0:.4g}")
    z, s, c, iters, (AtA, AtB, BtB) = _lm(normal, cost, z0, s0, d_fit, config.iterations, config.tol)
    t_fit = time.perf_counter() - t0
    n_res = idx_fit.size
    dof = n_res - len(fit) - 3 * idx_fit.shape[0]
    sigma2_w = c / dof  # residual variance in weighted units
    schur = AtA - np.einsum("kpa,kab,kqb->pq", AtB, np.linalg.inv(BtB + 1e-30 * np.eye(3)), AtB)
    cov_z, n_null, touch = _covariance(schur, sigma2_w)
    se_z = np.sqrt(np.clip(np.diag(cov_z), 0, None))
    jac = coords.dtheta_dz(z)
    theta = np.asarray(coords.theta(z))
    se = np.abs(jac) * se_z
    d = np.where((se_z > 0) & np.isfinite(se_z), se_z, 1.0)
    corr = np.where(np.isfinite(cov_z), cov_z, 0.0) / np.outer(d, d)
    np.fill_diagonal(corr, 1.0)
    residual_rms = math.sqrt(sigma2_w) / w
    q = float(base.quantum)
    noise_est = math.sqrt(max(residual_rms**2 - q * q / 12, 0.0))

    estimates = {nm: float(theta[j]) for j, nm in enumerate(fit)}
    fitted_plant = base._replace(**{nm: jnp.asarray(v, jnp.float64) for nm, v in estimates.items()})
    held = None
    if idx_val.shape[0]:
        rep = replay(log, Stage(fitted_plant, start.actuator, start.nominal, {}), config.segment, n_fit,
                     config.n_substeps)
        held = {"periods": int(rep.index.size), "residual_rms_m": rep.residual_rms, "fit_percent": rep.fit_percent,
                "fit_percent_per_segment_min": rep.worst_segment_fit_percent}
    std_errors = {nm: float(se[j]) for j, nm in enumerate(fit)}
    warnings = []
    r_fit = np.asarray(cost(z, s, *d_fit)[1])  # (K, S) weighted residuals at the optimum
    rho1 = float(np.sum(r_fit[:, 1:] * r_fit[:, :-1]) / np.sum(r_fit * r_fit))  # lag-1 autocorrelation
    sensor = math.sqrt(float(base.noise_std) ** 2 + q * q / 12)  # what the starting stage says its sensor gives
    if rho1 > WHITENESS_WARNING:
        warnings.append(f"the residual is not white (lag-1 autocorrelation {rho1:.2f}; sensor noise gives ~0): the "
                        "model misses something the log shows (fit more parameters, e.g. ripple_amp, coulomb, "
                        "cable_k, dist_const; jaxslider compare shows the residual's spectrum), and the noise "
                        "estimate and the standard errors hold that misfit")
    elif sensor > 0 and residual_rms > RESIDUAL_WARNING * sensor:
        warnings.append(f"the residual ({residual_rms:.3g} m RMS, white) is {residual_rms / sensor:.1f} x the starting "
                        f"stage's sensor noise ({sensor:.3g} m): the sensor is noisier than the stage file says")
    unseen = [fit[j] for j in np.argsort(-touch) if touch[j] > NULL_COMPONENT]
    if unseen:
        warnings.append(f"not determined: {', '.join(unseen)} change together along {n_null} direction(s) that leave y "
                        "unchanged; fix some of them from other measurements (m by weighing, R with an ohmmeter; "
                        "m, c, W' and the forces scale with the mechanical side, R and L inversely: y cannot tell)")
    for a in range(len(fit)):
        for b in range(a + 1, len(fit)):
            if abs(corr[a, b]) > CORRELATION_WARNING:
                warnings.append(f"{fit[a]} and {fit[b]}: correlation {corr[a, b]:+.3f}: the log cannot separate them "
                                "(fix one from another measurement, or excite more)")
    for j, nm in enumerate(fit):
        rel = se[j] / abs(theta[j]) if theta[j] else math.inf
        if not rel < RELATIVE_SE_WARNING and fit[j] not in unseen:
            warnings.append(f"{nm}: standard error {rel:.0%} of the estimate: not determined by this log")
        rng = PLANT_SPECS[nm]
        if not rng.contains(theta[j]):
            warnings.append(f"{nm} = {theta[j]:.4g} is outside its allowed range {rng.describe()}: the stage file keeps "
                            "the starting value")
    plant = base._replace(**{nm: jnp.asarray(v, jnp.float64) for nm, v in estimates.items()
                             if PLANT_SPECS[nm].contains(v)})
    plant = plant._replace(noise_std=jnp.asarray(noise_est, jnp.float64))
    nominal = nominal_model(plant, start.actuator, start.nominal)
    source = f"jaxslider identify: {', '.join(fit)} from a log of {n} periods ({log.meta['source']})"
    from .stage import default_provenance
    stage = Stage(plant, start.actuator, nominal, default_provenance(source))
    report = {"format": "jaxslider.identify-report/1", "fit": list(fit), "periods": n, "dt_s": dt,
              "segments": int(idx_fit.shape[0]), "segment_periods": config.segment, "iterations": iters,
              "seconds": t_fit, "start": {nm: float(coords.theta0[j]) for j, nm in enumerate(fit)},
              "estimates": estimates, "std_errors": std_errors,
              "correlation": [[float(x) for x in row] for row in corr], "residual_rms_m": residual_rms,
              "noise_std_m": noise_est, "quantum_m": q, "residual_lag1_autocorrelation": rho1, "held_out": held,
              "warnings": warnings,
              "cost_start": c0, "cost_end": c}
    out = IdentifyResult(stage, estimates, std_errors, corr, report, "")
    return out._replace(text=format_report(out))


def nominal_model(plant: PlantParams, actuator: str, fallback: dict) -> dict:
    """The controller's nominal model of a plant known as `plant` (after identification: the plant
    is the best estimate there is, with m and R measured and the rest fitted): m, c, R, L, a_hat,
    b_hat, k_hat its values, k the stiffness at y = 0 of W' (voltage stage, as Table 1's k is,
    PAPER-NOTES 2) or k_spring (force stage); `fallback`'s value where the plant's is out of range."""
    out = {nm: float(getattr(plant, nm)) for nm in NOMINAL_FIELDS if nm != "k"}
    if actuator == "force":
        out["k"] = float(plant.k_spring)
    else:
        out["k"] = float(plant.w_scale) * magnetic_shape_slope(float(plant.a_hat), float(plant.b_hat),
                                                               float(plant.k_hat), float(plant.l_y))
    from .controller import CONTROLLER_SPECS
    return {nm: (v if CONTROLLER_SPECS[nm].contains(v) else float(fallback[nm])) for nm, v in out.items()}


def format_report(res: IdentifyResult) -> str:
    r = res.report
    lines = [f"identified {len(r['fit'])} parameters from {r['periods']} periods ({r['segments']} segments of "
             f"{r['segment_periods']}) in {r['iterations']} iterations, {r['seconds']:.1f} s",
             f"{'parameter':<12}{'start':>14}{'estimate':>14}{'std error':>12}{'rel.':>8}"]
    for nm in r["fit"]:
        e, s0, se = r["estimates"][nm], r["start"][nm], r["std_errors"][nm]
        unit = PLANT_SPECS[nm].unit
        lines.append(f"{nm:<12}{s0:>14.6g}{e:>14.6g}{se:>12.3g}{(se / abs(e) if e else math.inf):>8.2%}  [{unit}]")
    lines.append(f"residual RMS {r['residual_rms_m']:.3g} m (sensor noise estimate {r['noise_std_m']:.3g} m, "
                 f"assuming the starting stage's quantum {r['quantum_m']:.3g} m)")
    h = r["held_out"]
    if h:
        lines.append(f"held out ({h['periods']} periods): residual RMS {h['residual_rms_m']:.3g} m, fit "
                     f"{h['fit_percent']:.4f} % (worst segment {h['fit_percent_per_segment_min']:.4f} %)")
    if len(r["fit"]) > 1:
        lines.append("correlation: " + "; ".join(f"{r['fit'][a]}/{r['fit'][b]} {r['correlation'][a][b]:+.3f}"
                                                 for a in range(len(r["fit"])) for b in range(a + 1, len(r["fit"]))))
    lines += [f"warning: {w}" for w in r["warnings"]]
    return "\n".join(lines)


def uncertainty_spec(estimates: dict, std_errors: dict, noise_std: float | None = None) -> dict:
    """jaxslider.uncertainty/1 spec about the estimates: relative normal, std = SE / |estimate|,
    truncated at 3 SE and inside each field's range (the spec format has no correlations: each
    parameter varies alone over its marginal error, which is wider than the joint one)."""
    params = {}
    for nm, e in estimates.items():
        if e == 0 or not math.isfinite(std_errors[nm]):
            continue
        rel = std_errors[nm] / abs(e)
        lo, hi = 1 - 3 * rel, 1 + 3 * rel
        rng = PLANT_SPECS[nm]
        if e > 0 and rng.low >= 0:
            lo = max(lo, 1e-3)
        params[nm] = {"dist": "normal", "std": rel, "low": lo, "high": hi, "relative": True,
                      "doc": f"identified: {e:.6g} +- {std_errors[nm]:.3g} {rng.unit} (1 SE)"}
    return {"format": "jaxslider.uncertainty/1", "doc": "centred on an identification's estimates, 1 SE each",
            "params": params}


def run_identify(log, stage=None, preset: str = "realistic", overrides=(), fit=DEFAULT_FIT, log_fn=print,
                 **options) -> IdentifyResult:
    """`jaxslider identify` in one call, with its defaults.

    log: a `logs.Log` or a path (.csv / .npz); stage: the starting stage (a `stage.Stage` or a path),
    else the preset's (never the stage a simulated log records: that would be the answer);
    overrides: NAME=VALUE strings as `--set` (plant.* and the controller's nominal model);
    fit: names (or 'c,L,...'); options: `IdentifyConfig` fields (segment, holdout, iterations, n_substeps, tol).
    """
    import argparse
    from .commands.common import apply_overrides, base_setup
    from .logs import read_log
    from .stage import read_stage_file, stage_of, stage_preset
    unknown = sorted(set(options) - set(IdentifyConfig._fields))
    if unknown:
        raise ValueError(f"identify: unknown option '{unknown[0]}' (known: {', '.join(IdentifyConfig._fields)})")
    if isinstance(fit, str):
        fit = tuple(x.strip() for x in fit.split(",") if x.strip())
    if not isinstance(log, Log):
        log = read_log(log)
    if isinstance(stage, Stage):
        start = stage_preset(stage)
    elif stage is not None:
        start = stage_preset(read_stage_file(stage))
    else:
        start = base_setup(argparse.Namespace(preset=preset, stage=None))
    start = stage_of(apply_overrides(start, list(overrides)))
    return identify(log, start, fit, IdentifyConfig(**options), log_fn=log_fn)
