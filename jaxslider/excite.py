"""Experiment design for identification (schema ``jaxslider.excitation/1``): a voltage dither for
the running closed loop.

    res = design_excitation(preset, max_error=1e-6)   # multisine sized on the simulated closed loop
    write_excitation(path, res.excitation)           # CSV; validated, atomic
    exc = read_excitation(path)                      # strict: ExcitationFileError (one line) names the field
    traj = loop.simulate(gains, plant, cfg, key, u_add=exc.u_add)

The stage is marginally stable open loop (its spring k ~ 2.5 N/m is all that holds it), so it is
excited in closed loop: u_add [V] (N on an ideal force actuator) is added to the controller's
command before the delay line and the driver's limit (`loop.rollout`, `realtime.Controller.step`).
The dither is a multisine with equal amplitudes on log-spaced lines, each an integer harmonic of
1/(n dt) (a whole number of cycles in the n-period run, so the spectrum of the run is exactly
those lines), and Schroeder's phases (`schroeder_phases`; Schroeder 1970, IEEE Trans. Inf. Theory 16(1)), which
give a low crest factor on consecutive lines (~1.7) and a modest one on sparse log-spaced lines. The band spans the dynamics the parameters act on
(`design_band`). The amplitude is the largest (up to the driver headroom) for which the simulated
closed loop keeps max |u| <= u_fraction u_max and moves y by at most max_error from where the
same run without the dither puts it (the tracking error the dither adds; the loop's own error,
~1 um on the realistic stage following Eq. 45, is reported beside it).

File: line 1 ``# jaxslider.excitation/1``, line 2 ``# meta: {JSON}`` (META_KEYS), line 3 ``t,u_add``,
then one row per control period (the CSV layout and reader of logs.py).
"""
from __future__ import annotations

import datetime
import math
import os
from typing import NamedTuple

import numpy as np

from . import strictload
from .atomic import atomic_write
from .logs import check_time_column, csv_table_text, read_csv_table

SCHEMA = "jaxslider.excitation/1"
COLUMNS = ("t", "u_add")
META_KEYS = ("schema", "dt", "u_unit", "frequencies", "amplitude", "phases", "levels", "seed", "stage",
             "jaxslider_version", "created", "note")
LEVEL_KEYS = ("max_abs_u", "u_limit", "added_error", "max_error_limit", "max_error", "max_error_without")


class ExcitationFileError(ValueError):
    """An excitation file (or what would be written as one) is not valid; the message is one line."""


class Excitation(NamedTuple):
    u_add: np.ndarray  # (n,) dither added to the command, one value per control period [V or N]
    meta: dict  # META_KEYS: dt [s], frequencies [Hz], amplitude per line [V or N], levels, ...

    @property
    def dt(self) -> float:
        return float(self.meta["dt"])

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.u_add.shape[0]) * self.dt  # (n,) [s]

    def __len__(self) -> int:
        return int(self.u_add.shape[0])


# --------------------------------------------------------------------------------------------
# The signal

def schroeder_phases(harmonics) -> np.ndarray:
    """(F,) phases [rad] of Schroeder's multisine with equal power 1/F on each of the harmonics h_k
    (F,) (sorted integers): phi_k = -2 pi sum_{l<k} (h_k - h_l) / F (Schroeder 1970, Eq. 11, with the
    power of the absent harmonics zero). On consecutive harmonics this is -pi k (k - 1) / F."""
    h = np.asarray(harmonics, np.float64)
    below = np.tril(np.ones((h.shape[0], h.shape[0])), -1)  # l < k
    return -2 * np.pi * ((below * (h[:, None] - h[None, :])).sum(axis=1)) / h.shape[0]


def log_lines(f_lo: float, f_hi: float, n_lines: int, n: int, dt: float) -> np.ndarray:
    """(F,) harmonic numbers (integers >= 1) of 1/(n dt) nearest to n_lines log-spaced frequencies in
    [f_lo, f_hi] [Hz]; duplicates (where the log spacing is finer than 1/(n dt)) are merged, so F <= n_lines."""
    f0 = 1.0 / (n * dt)
    h = np.rint(np.geomspace(f_lo, f_hi, n_lines) / f0).astype(np.int64)
    return np.unique(np.clip(h, 1, (n - 1) // 2))


def multisine(harmonics, amplitude: float, n: int) -> np.ndarray:
    """(n,) sum_k amplitude cos(2 pi h_k j / n + phi_k), j = 0..n-1, with Schroeder's phases.

    harmonics: (F,) integers, cycles per n periods; amplitude: of each line [V or N]. The phase is
    computed from (h_k j) mod n, exact in integers, so the lines stay exact over long runs."""
    h = np.asarray(harmonics, np.int64)
    phi = schroeder_phases(h)
    j = np.arange(n, dtype=np.int64)
    out = np.zeros(n)
    for hk, pk in zip(h, phi):
        out += np.cos(2 * np.pi * ((hk * j) % n) / n + pk)
    return amplitude * out


def crest_factor(x) -> float:
    """max |x| / RMS(x)."""
    x = np.asarray(x)
    return float(np.max(np.abs(x)) / np.sqrt(np.mean(x * x)))


# --------------------------------------------------------------------------------------------
# The band and the amplitude

def design_band(preset) -> dict:
    """The frequencies [Hz] the stage's parameters act on, from the preset (gains, plant, config):
    the electrical pole R/(2 pi L), the closed-loop poles of the SMC design (the ideal model
    p3 s^2 + p2 s + p1, Eq. 32, and the sliding surface s^2 + p5 s + p4 = 0, Eq. 33/35), the
    mechanical resonance sqrt(k/m)/(2 pi). Band: a decade below the slowest closed-loop or
    electrical pole to a decade above the fastest, within [1/duration, Nyquist/5]."""
    gains, plant, cfg = preset
    g = {k: float(v) for k, v in gains._asdict().items()}
    dt, duration = cfg.controller.dt, cfg.n_periods * cfg.controller.dt
    poles = {"electrical": float(plant.R) / (2 * np.pi * float(plant.L))} if not cfg.force_actuator else {}
    for name, coef in (("ideal model", (g["p3"], g["p2"], g["p1"])), ("surface", (1.0, g["p5"], g["p4"]))):
        for j, root in enumerate(sorted(np.roots(coef), key=abs)):
            poles[f"{name} {j + 1}"] = float(abs(root)) / (2 * np.pi)
    mech = float(plant.k_spring) / float(plant.m)
    dynamics = dict(poles)
    dynamics["mechanical"] = math.sqrt(mech) / (2 * np.pi) if mech > 0 else 0.0
    f_lo = max(min(poles.values()) / 10, 1.0 / duration)
    f_hi = min(max(poles.values()) * 10, 1.0 / (2 * dt) / 5)
    return {"f_lo": f_lo, "f_hi": f_hi, "poles": dynamics}


class ExciteResult(NamedTuple):
    excitation: Excitation
    levels: dict  # LEVEL_KEYS: max |u| [V] with the dither and its limit; max |y - y_without| [m] and its
    #               limit; max |y - r| [m] with and without the dither
    band: dict  # design_band
    text: str  # what the verb prints


def _max_error(traj, skip: int = 1) -> float:
    return float(np.max(np.abs(np.asarray(traj.y)[skip:] - np.asarray(traj.r)[skip:])))


def design_excitation(preset, *, seed: int = 0, max_error: float = 1e-6, u_fraction: float = 0.8,
                      n_lines: int = 30, f_lo: float | None = None, f_hi: float | None = None,
                      iterations: int = 12, stage_source: str = "", note: str = "") -> ExciteResult:
    """Size a Schroeder multisine dither for the closed loop of preset (gains, plant, config).

    max_error [m]: allowed max |y - y_without| over the run, the error the dither adds; u_fraction: allowed max |u| as a
    fraction of the driver limit u_max; n_lines: lines before merging; f_lo, f_hi [Hz]: the band
    (default `design_band`). The run (config.duration, seed's sensor noise) is simulated with the
    dither at a candidate amplitude, which is rescaled by the linear estimate of the headroom left
    (x 0.95) until both limits hold. Raises ValueError if the loop without dither breaks the u limit."""
    import jax
    from .loop import simulate
    from . import __version__
    gains, plant, cfg = preset
    dt, n = cfg.controller.dt, cfg.n_periods
    band = design_band(preset)
    f_lo = band["f_lo"] if f_lo is None else float(f_lo)
    f_hi = band["f_hi"] if f_hi is None else float(f_hi)
    nyq = 1.0 / (2 * dt)
    if not (1.0 / (n * dt) <= f_lo < f_hi < nyq):
        raise ValueError(f"band [{f_lo:g}, {f_hi:g}] Hz must satisfy 1/duration = {1 / (n * dt):g} Hz <= f_lo < "
                         f"f_hi < Nyquist = {nyq:g} Hz")
    harmonics = log_lines(f_lo, f_hi, n_lines, n, dt)
    unit_sine = multisine(harmonics, 1.0, n)
    key = jax.random.PRNGKey(seed)
    u_max = float(plant.u_max)
    u_limit = u_fraction * u_max
    base = simulate(gains, plant, cfg, key)
    u0, y0 = float(np.max(np.abs(np.asarray(base.u)))), np.asarray(base.y)
    if u0 >= u_limit:
        raise ValueError(f"without a dither the loop already reaches max |u| = {u0:.3g} {'N' if cfg.force_actuator else 'V'}, "
                         f"the limit {u_limit:.3g} ({u_fraction:g} u_max): nothing left for an excitation")
    peak1 = float(np.max(np.abs(unit_sine)))
    amp = (u_limit - u0) / peak1 if math.isfinite(u_limit) else 1.0 / peak1  # the headroom (1 V without a limit)
    for _ in range(iterations):
        traj = simulate(gains, plant, cfg, key, u_add=amp * unit_sine)
        u1 = float(np.max(np.abs(np.asarray(traj.u))))
        added = float(np.max(np.abs(np.asarray(traj.y) - y0)))
        if u1 <= u_limit and added <= max_error:
            break
        du = np.max(np.abs(np.asarray(traj.u) - np.asarray(base.u)))  # the loop is near linear in the dither
        amp *= 0.95 * min((u_limit - u0) / du if du > 0 else 1.0, max_error / added if added > 0 else 1.0, 0.99)
    else:
        raise ValueError(f"no amplitude found in {iterations} iterations (last max |u| {u1:.3g}, "
                           f"max |y - y_without| {added:.3g} m)")
    e1, e0 = _max_error(traj), _max_error(base)
    levels = {"max_abs_u": u1, "u_limit": u_limit if math.isfinite(u_limit) else None, "added_error": added, "max_error_limit": max_error,
              "max_error": e1, "max_error_without": e0}
    u_add = amp * unit_sine
    freqs = (harmonics / (n * dt)).tolist()
    meta = {"schema": SCHEMA, "dt": dt, "u_unit": "N" if cfg.force_actuator else "V", "frequencies": freqs,
            "amplitude": amp, "phases": "schroeder", "levels": levels, "seed": int(seed), "stage": stage_source,
            "jaxslider_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "note": note}
    exc = check_excitation(Excitation(u_add, meta))
    unit = meta["u_unit"]
    text = "\n".join([
        f"band {f_lo:.3g} .. {f_hi:.3g} Hz (poles: " + ", ".join(f"{k} {v:.3g}" for k, v in band["poles"].items()) + " Hz)",
        f"multisine: {len(freqs)} lines, {amp:.4g} {unit} each, peak {np.max(np.abs(u_add)):.4g} {unit}, "
        f"RMS {np.sqrt(np.mean(u_add**2)):.4g} {unit}, crest factor {crest_factor(u_add):.3f} (Schroeder phases)",
        f"closed loop with it: max |u| {u1:.4g} {unit} (limit {u_limit:.4g} {unit}), max |y - y_without| {added:.3g} m "
        f"(limit {max_error:.3g}), max |y - r| {e1:.3g} m ({e0:.3g} without)"])
    return ExciteResult(exc, levels, band, text)


# --------------------------------------------------------------------------------------------
# The file

def _number(meta, k, low=None, positive=False):
    v = meta[k]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0) \
            or (low is not None and v < low):
        rng = "> 0" if positive else f">= {low}" if low is not None else "finite"
        raise ExcitationFileError(f"meta.{k} = {v!r} must be a number {rng}")
    return float(v)


def check_excitation(exc: Excitation) -> Excitation:
    """Return exc with a float64 u_add, or raise ExcitationFileError naming the first bad field."""
    meta = exc.meta
    if not isinstance(meta, dict):
        raise ExcitationFileError(f"meta is {type(meta).__name__}, expected an object")
    strictload.check_keys(meta, META_KEYS, "meta", ExcitationFileError)
    if meta["schema"] != SCHEMA:
        raise ExcitationFileError(f"meta.schema = {meta['schema']!r} is not supported (expected '{SCHEMA}')")
    dt = _number(meta, "dt", positive=True)
    if meta["u_unit"] not in ("V", "N"):
        raise ExcitationFileError(f"meta.u_unit = {meta['u_unit']!r} is not allowed (allowed: 'V', 'N')")
    f = meta["frequencies"]
    if not isinstance(f, list) or not f or not all(
            not isinstance(x, bool) and isinstance(x, (int, float)) and 0 < x < 0.5 / dt for x in f):
        raise ExcitationFileError(f"meta.frequencies must be a non-empty list of numbers in (0, {0.5 / dt:g}) Hz "
                                  "(below Nyquist)")
    _number(meta, "amplitude", low=0.0)
    if meta["phases"] != "schroeder":
        raise ExcitationFileError(f"meta.phases = {meta['phases']!r} is not allowed (allowed: 'schroeder')")
    lv = meta["levels"]
    if not isinstance(lv, dict) or sorted(lv) != sorted(LEVEL_KEYS):
        raise ExcitationFileError(f"meta.levels must be an object with the keys {', '.join(LEVEL_KEYS)}")
    for k in LEVEL_KEYS:
        if k == "u_limit" and lv[k] is None:  # no driver limit
            continue
        if isinstance(lv[k], bool) or not isinstance(lv[k], (int, float)) or not (math.isfinite(lv[k]) and lv[k] >= 0):
            raise ExcitationFileError(f"meta.levels.{k} = {lv[k]!r} must be a number >= 0" +
                                      (" or null (no driver limit)" if k == "u_limit" else ""))
    seed = meta["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ExcitationFileError(f"meta.seed = {seed!r} must be null or an integer >= 0")
    for k in ("stage", "jaxslider_version", "created", "note"):
        if not isinstance(meta[k], str):
            raise ExcitationFileError(f"meta.{k} = {meta[k]!r} must be a string")
    u = np.asarray(exc.u_add)
    if u.ndim != 1 or u.dtype.kind not in "fiu" or u.shape[0] < 2:
        raise ExcitationFileError(f"column 'u_add' must hold at least 2 numbers (got shape {u.shape}, dtype {u.dtype})")
    u = u.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(u))
    if bad.size:
        raise ExcitationFileError(f"column 'u_add' row {int(bad[0])}: {u[bad[0]]} is not a finite number")
    return Excitation(u, dict(meta))


def read_excitation(path) -> Excitation:
    """Load and strictly check an excitation file; ExcitationFileError names the file and the field."""
    path = os.fspath(path)
    try:
        meta, cols = read_csv_table(path, SCHEMA, ExcitationFileError)
        if tuple(cols) != COLUMNS:
            raise ExcitationFileError(f"line 3: columns {','.join(cols)} (expected exactly {','.join(COLUMNS)})")
        exc = check_excitation(Excitation(cols["u_add"], meta))
        if cols["t"][0] != 0.0:
            raise ExcitationFileError(f"column 't' row 0: {cols['t'][0]!r} s (an excitation starts at t = 0)")
        check_time_column(cols["t"], exc.dt, "an excitation", ExcitationFileError)
        return exc
    except ExcitationFileError as exc:
        raise ExcitationFileError(f"{path}: {exc}") from None
    except OSError as exc:
        raise ExcitationFileError(f"{path}: cannot read: {exc.strerror or exc}") from None


def excitation_text(exc: Excitation) -> str:
    exc = check_excitation(exc)
    return csv_table_text(SCHEMA, exc.meta, {"t": exc.t, "u_add": exc.u_add})


def write_excitation(path, exc: Excitation) -> None:
    """Check, then write atomically (CSV)."""
    text = excitation_text(exc)
    atomic_write(path, lambda f: f.write(text), False)


def check_matches(exc: Excitation, config, what: str = "--excitation") -> None:
    """Raise ValueError unless exc fits the run of config (SimConfig): the same dt and n_periods."""
    dt, n = config.controller.dt, config.n_periods
    if abs(exc.dt - dt) > 1e-12 * dt:
        raise ValueError(f"{what}: meta.dt = {exc.dt:g} s, the run's controller.dt = {dt:g} s (they must be equal)")
    if len(exc) != n:
        raise ValueError(f"{what}: {len(exc)} periods, the run has {n} ({config.duration:g} s at dt {dt:g} s; they "
                         "must be equal)")

