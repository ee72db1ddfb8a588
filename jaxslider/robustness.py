"""Monte Carlo robustness study: many plant realizations, several controller configurations.

    plants = uncertainty.sample_plants(base, key, n, spec)
    result = run_configuration(gains, plants, config, noise_keys, study)    # one configuration
    report = robustness_report(...)                                         # JSON-ready dict

Memory stays bounded for any count: realizations are processed in fixed-size chunks (the last
one padded, so one compilation serves all), and each chunk reduces every realization to a few
scalars *inside* the compiled function (tracking RMS, max |y - r|, max |u|, saturation and
divergence flags). Trajectories are never returned. The error envelope over time is a streaming
histogram: for each of `n_time_bins` time bins, a histogram of the signed error y - r on fixed
log-spaced bins (`StudyConfig.hist_*`); chunks add integer counts, so the result does not depend
on the chunk size, the order or the number of devices. Quantiles are read from the cumulative
counts, interpolated inside a bin (geometric for |e| bins); the bin width sets their resolution
(10^(1/hist_per_decade): 12 % at 20 per decade).

Devices: each chunk is split over a 1-D mesh of devices (``jax.shard_map`` over axis 'r'); every
device runs the same program on the same per-device chunk shape, whatever the device count, so
metrics are bit-for-bit those of one device. Works across hosts after ``jax.distributed.initialize``
(docs/robustness.md).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from .plant import PlantParams
from .loop import SimConfig, rollout

METRICS = ("tracking_rms", "max_abs_error", "max_abs_voltage")
QUANTILES = (("mean", None), ("p50", 50.0), ("p95", 95.0), ("p99", 99.0), ("max", 100.0))


@dataclass(frozen=True)
class StudyConfig:
    """Static settings of the per-realization reduction (hashable)."""

    error_bound: float = 1e-3  # |y - r| above this counts as diverged [m]
    skip: int = 1  # periods left out of RMS and max |y - r| (as metrics.summary)
    n_time_bins: int = 200  # time bins of the error envelope
    hist_min: float = 1e-12  # |e| below this falls in the centre bin [m]
    hist_max: float = 1e-2  # |e| above this falls in an overflow bin [m]
    hist_per_decade: int = 20  # log bins per decade of |e|

    def __post_init__(self):
        if not (self.error_bound > 0 and math.isfinite(self.error_bound)):
            raise ValueError(f"error bound = {self.error_bound!r} must be finite and > 0 [m]")
        if not 0 < self.hist_min < self.hist_max:
            raise ValueError("histogram range must satisfy 0 < hist_min < hist_max")
        if self.n_time_bins < 1 or self.hist_per_decade < 1 or self.skip < 0:
            raise ValueError("n_time_bins and hist_per_decade must be >= 1, skip >= 0")

    @property
    def n_mag_bins(self) -> int:
        return int(math.ceil(round(math.log10(self.hist_max / self.hist_min) * self.hist_per_decade, 9)))

    @property
    def n_codes(self) -> int:  # negative overflow, J negative, centre, J positive, positive overflow
        return 2 * self.n_mag_bins + 3


class RealizationMetrics(NamedTuple):
    """Per-realization results, each (n,)."""

    tracking_rms: jnp.ndarray  # RMS of y - r after `skip` periods [m]
    max_abs_error: jnp.ndarray  # max |y - r| after `skip` periods [m]
    max_abs_voltage: jnp.ndarray  # max |u| commanded [V] (force [N] with an ideal force actuator)
    saturated: jnp.ndarray  # bool: |u| commanded exceeded the driver limit u_max at least once
    diverged: jnp.ndarray  # bool: a signal was NaN/inf, or max |y - r| > error_bound


def error_codes(e, study: StudyConfig):
    """Histogram bin index (int32, same shape as e) of signed errors e [m] (see `bin_edges`)."""
    J = study.n_mag_bins
    centre = J + 1
    a = jnp.abs(e)
    a_safe = jnp.where(a > 0, a, study.hist_min)
    k = jnp.floor(jnp.log10(a_safe / study.hist_min) * study.hist_per_decade).astype(jnp.int32)
    k = jnp.clip(k, 0, J - 1)
    mag = jnp.where(a < study.hist_min, 0, jnp.where(a >= study.hist_max, J + 1, k + 1))
    mag = jnp.where(jnp.isfinite(e), mag, J + 1)
    sign = jnp.where(e < 0, -1, 1).astype(jnp.int32)
    return (centre + sign * mag).astype(jnp.int32)


def bin_edges(study: StudyConfig) -> np.ndarray:
    """(n_codes + 1,) edges [m] in signed error of the codes of `error_codes`; overflow bins are
    given zero width at +-hist_max (quantiles that land there read as +-hist_max)."""
    J = study.n_mag_bins
    mags = study.hist_min * 10.0 ** (np.arange(J + 1) / study.hist_per_decade)
    mags[-1] = min(mags[-1], study.hist_max)
    neg = -mags[::-1]  # -hist_max ... -hist_min
    return np.concatenate([[neg[0]], neg, mags, [mags[-1]]])


def time_bins(n_periods: int, n_bins: int) -> np.ndarray:
    """(n_periods,) time-bin index of each period."""
    n_bins = min(n_bins, n_periods)
    return (np.arange(n_periods) * n_bins) // n_periods


def _reduce(sig, study: StudyConfig):
    """One realization's signals (each (n_periods,)) to `RealizationMetrics` scalars."""
    e, u, v, i, delta_hat, u_max = sig
    es = e[study.skip:]
    rms = jnp.sqrt(jnp.mean(es**2))
    max_e = jnp.max(jnp.abs(es))
    max_u = jnp.max(jnp.abs(u))
    finite = (jnp.all(jnp.isfinite(e)) & jnp.all(jnp.isfinite(u)) & jnp.all(jnp.isfinite(v))
              & jnp.all(jnp.isfinite(i)) & jnp.all(jnp.isfinite(delta_hat)))
    diverged = ~finite | (max_e > study.error_bound)
    saturated = jnp.any(jnp.abs(u) > u_max)
    return RealizationMetrics(rms, max_e, max_u, saturated, diverged)


def _chunk(gains, plants, keys, weights, *, config: SimConfig, study: StudyConfig):
    """One device's chunk: (B,) metrics and the (n_time_bins, n_codes) int32 error histogram of the
    realizations with weight 1 that did not diverge.

    Rollouts are vmapped; the reductions over time run per realization under lax.map, so their
    summation order does not depend on the chunk size (XLA vectorises a (B, T) reduction
    differently for different B, which changes the last bit of a sum).
    """
    tr = jax.vmap(lambda p, k: rollout(gains, p, config, k))(plants, keys)
    e = tr.y - tr.r
    metrics = jax.lax.map(lambda sig: _reduce(sig, study), (e, tr.u, tr.v, tr.i, tr.delta_hat, plants.u_max))
    codes = error_codes(e, study)
    tb_h = time_bins(config.n_periods, study.n_time_bins)
    n_tb = int(tb_h[-1]) + 1
    tb = jnp.asarray(tb_h, jnp.int32)
    w = (weights * (~metrics.diverged)).astype(jnp.int32)
    counts = jnp.zeros((n_tb, study.n_codes), jnp.int32)
    counts = counts.at[jnp.broadcast_to(tb[None, :], codes.shape), codes].add(
        jnp.broadcast_to(w[:, None], codes.shape))
    return metrics, counts


def cpu_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def make_mesh(n_devices: int) -> Mesh:
    """1-D mesh 'r' over the first n_devices of jax.devices() (all processes' devices, in order)."""
    devs = jax.devices()
    if n_devices < 1:
        raise ValueError(f"devices = {n_devices} must be >= 1")
    if n_devices > len(devs):
        hint = (" (on CPU, start with XLA_FLAGS=--xla_force_host_platform_device_count=N)"
                if devs[0].platform == "cpu" else "")
        raise ValueError(f"devices = {n_devices}: only {len(devs)} device(s) visible{hint}")
    return Mesh(np.array(devs[:n_devices]), ("r",))


@functools.lru_cache(maxsize=32)
def make_chunk_fn(config: SimConfig, study: StudyConfig, mesh: Mesh):
    """jit(shard_map(_chunk)): inputs sharded over 'r', metrics all-gathered, histogram summed.
    Cached per (config, study, mesh), so repeated studies in one process reuse the compilation."""
    def local(gains, plants, keys, weights):
        metrics, counts = _chunk(gains, plants, keys, weights, config=config, study=study)
        metrics = jax.tree.map(lambda a: jax.lax.all_gather(a, "r", tiled=True), metrics)
        return metrics, jax.lax.psum(counts, "r")

    # check_vma=False: rollout builds its scan carry from constants (replicated), its inputs vary per device
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P(), P("r"), P("r"), P("r")), out_specs=(P(), P()),
                                 check_vma=False))


def _global(mesh: Mesh, host: np.ndarray, spec) -> jax.Array:
    """A global array from a host copy every process holds (each process supplies its shards)."""
    host = np.asarray(host)
    return jax.make_array_from_callback(host.shape, NamedSharding(mesh, spec), lambda idx: host[idx])


def _host(x) -> np.ndarray:
    """A replicated global array as numpy (works on every process)."""
    return np.asarray(x.addressable_data(0))


class ConfigurationResult(NamedTuple):
    metrics: dict  # name -> (n,) numpy array (RealizationMetrics fields)
    counts: np.ndarray  # (n_time_bins, n_codes) int64 error histogram (non-diverged realizations)
    compile_s: float
    run_s: float


def run_configuration(gains, plants: PlantParams, config: SimConfig, noise_keys, study: StudyConfig = StudyConfig(),
                      *, chunk: int = 32, n_devices: int = 1, progress: bool = False, desc: str = "") -> ConfigurationResult:
    """All realizations of one controller configuration.

    gains: the law's gains pytree (scalars); plants: PlantParams of (n,) leaves; noise_keys: (n, 2)
    PRNG keys for sensor noise; chunk: realizations per device per compiled call, >= 2 (the last
    call is padded to the same shape; capped at what n needs). Any chunk >= 2 gives the same
    metrics bit for bit; a vmap of one realization does not (XLA picks unbatched kernels).
    progress: tqdm bar with rate and time left.
    """
    n = int(np.shape(plants.m)[0])
    if chunk < 2:
        raise ValueError(f"chunk = {chunk} must be >= 2 (a batch of one compiles to kernels that round differently)")
    chunk = max(2, min(chunk, -(-n // n_devices)))  # no more padding than one chunk needs
    mesh = make_mesh(n_devices)
    step = chunk * n_devices
    n_steps = -(-n // step)
    plants_h = jax.tree.map(np.asarray, plants)
    keys_h = np.asarray(noise_keys)
    fn = make_chunk_fn(config, study, mesh)
    gains_g = jax.tree.map(lambda a: _global(mesh, np.asarray(a), P()), gains)

    def inputs(s):
        idx = np.arange(s * step, (s + 1) * step)
        valid = idx < n
        idx = np.where(valid, idx, s * step)  # pad with the chunk's first realization, weight 0
        pl = jax.tree.map(lambda a: _global(mesh, a[idx], P("r")), plants_h)
        return pl, _global(mesh, keys_h[idx], P("r")), _global(mesh, valid.astype(np.int32), P("r")), valid

    t0 = time.perf_counter()
    pl, ks, ws, valid = inputs(0)
    compiled = fn.lower(gains_g, pl, ks, ws).compile()
    compile_s = time.perf_counter() - t0
    out = {f: [] for f in RealizationMetrics._fields}
    counts = None
    bar = None
    if progress and jax.process_index() == 0:
        from tqdm import tqdm
        bar = tqdm(total=n, desc=desc or "realizations", unit="real", smoothing=0.1, dynamic_ncols=True)
    def collect(result, valid):
        nonlocal counts
        m, c = result
        m = jax.tree.map(_host, m)
        for f in RealizationMetrics._fields:
            out[f].append(getattr(m, f)[valid])
        c = _host(c).astype(np.int64)
        counts = c if counts is None else counts + c
        if bar is not None:
            bar.update(int(valid.sum()))

    t1 = time.perf_counter()
    pending = (compiled(gains_g, pl, ks, ws), valid)  # dispatch is asynchronous: the next chunk's
    for s in range(1, n_steps):                       # inputs are built while this one runs
        pl, ks, ws, valid = inputs(s)
        nxt = (compiled(gains_g, pl, ks, ws), valid)
        collect(*pending)
        pending = nxt
    collect(*pending)
    run_s = time.perf_counter() - t1
    if bar is not None:
        bar.close()
    metrics = {f: np.concatenate(v) for f, v in out.items()}
    return ConfigurationResult(metrics, counts, compile_s, run_s)


# ---------------------------------------------------------------------------------------------
# Statistics


def stats(x: np.ndarray) -> dict:
    """{mean, p50, p95, p99, max} of the finite values of x; None for each if there are none."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {k: None for k, _ in QUANTILES}
    return {k: float(np.mean(x)) if q is None else float(np.percentile(x, q)) for k, q in QUANTILES}


def histogram_quantiles(counts: np.ndarray, edges: np.ndarray, qs) -> np.ndarray:
    """(len(qs), n_time_bins) quantiles [m] from per-time-bin histograms (NaN where empty).

    Inside a bin the value is interpolated linearly in the CDF: geometrically in |e| for the log
    bins, linearly for the centre bin (-hist_min, hist_min).
    """
    counts = np.asarray(counts, np.float64)
    cum = np.cumsum(counts, axis=1)
    total = cum[:, -1]
    out = np.full((len(qs), counts.shape[0]), np.nan)
    lo_e, hi_e = edges[:-1], edges[1:]
    for j, q in enumerate(qs):
        for t in range(counts.shape[0]):
            if total[t] <= 0:
                continue
            target = q * total[t]
            b = int(np.searchsorted(cum[t], target, side="left"))
            b = min(b, counts.shape[1] - 1)
            below = cum[t, b] - counts[t, b]
            frac = 0.0 if counts[t, b] == 0 else (target - below) / counts[t, b]
            lo, hi = lo_e[b], hi_e[b]
            if lo > 0 and hi > lo:
                out[j, t] = lo * (hi / lo) ** frac
            elif hi < 0 and lo < hi:
                out[j, t] = -((-lo) * ((-hi) / (-lo)) ** frac)
            else:
                out[j, t] = lo + (hi - lo) * frac
    return out


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman rank correlation (None when x or y is constant); non-finite y ranks as +inf (worst)."""
    import scipy.stats
    x = np.asarray(x, np.float64)
    y = np.where(np.isfinite(y), y, np.inf)
    if np.ptp(x) == 0 or np.all(y == y[0]):
        return None
    return float(scipy.stats.spearmanr(x, y).statistic)


def summarize(result: ConfigurationResult, study: StudyConfig, config: SimConfig, sampled: dict) -> dict:
    """JSON-ready summary of one configuration (SI units)."""
    m = result.metrics
    n = int(m["diverged"].size)
    ok = ~m["diverged"]
    summary = {k: stats(np.where(ok, m[k], np.nan)) for k in METRICS}
    summary["saturated_fraction"] = float(np.mean(m["saturated"]))
    summary["diverged_fraction"] = float(np.mean(m["diverged"]))
    summary["n_diverged"] = int(np.sum(m["diverged"]))
    rms_ok = np.sort(m["tracking_rms"][ok])
    p = np.linspace(0.0, 1.0, 101)
    summary["rms_cdf"] = {"p": p.tolist(), "rms": (np.quantile(rms_ok, p).tolist() if rms_ok.size else [])}
    tb = time_bins(config.n_periods, study.n_time_bins)
    n_tb = int(tb[-1]) + 1
    t_centre = [(float(np.mean(np.nonzero(tb == b)[0])) + 0.5) * config.controller.dt for b in range(n_tb)]
    qs = histogram_quantiles(result.counts, bin_edges(study), (0.05, 0.5, 0.95))
    nan_to_none = lambda a: [None if not np.isfinite(v) else float(v) for v in a]
    summary["envelope"] = {"t": t_centre, "p5": nan_to_none(qs[0]), "p50": nan_to_none(qs[1]), "p95": nan_to_none(qs[2]),
                           "n": result.counts.sum(axis=1).astype(int).tolist()}
    summary["sensitivity"] = {name: spearman(x, np.where(ok, m["tracking_rms"], np.inf)) for name, x in sampled.items()}
    summary["timings"] = {"compile_s": result.compile_s, "run_s": result.run_s,
                          "per_realization_s": result.run_s / max(n, 1),
                          "estimate_1e5_s": result.run_s / max(n, 1) * 1e5}
    return summary


# ---------------------------------------------------------------------------------------------
# The study


class Configuration(NamedTuple):
    """One column of the comparison: a control law with its gains and static settings."""

    name: str
    label: str
    gains: object  # Gains or baseline.PIDGains
    config: SimConfig


def noise_keys(key, n: int):
    """(n, 2) sensor-noise keys: fold_in(key, i) for realization i (independent of chunking)."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n, dtype=jnp.uint32))


def study_keys(seed: int):
    """(plant key, noise key) of a study seed."""
    k_plants, k_noise = jax.random.split(jax.random.PRNGKey(seed))
    return k_plants, k_noise


def _identity(c: Configuration):
    leaves = tuple(float(x) for x in jax.tree.leaves(c.gains))
    return (type(c.gains).__name__, leaves, c.config)


def run_study(configurations, base: PlantParams, spec, n: int, seed: int = 0, *, study: StudyConfig = StudyConfig(),
              chunk: int = 32, n_devices: int = 1, method: str | None = None, progress: bool = False,
              log=None, sampled: dict | None = None) -> tuple[dict, dict]:
    """Run every configuration on the same n realizations (same plants, same sensor noise).

    Returns (report dict, raw) where raw = {"plants": {name: (n,)}, "metrics": {config: {...}}}.
    Identical configurations (same law, gains and settings) are computed once ("same_as").
    sampled: the parameter draws of `uncertainty.sample_values(spec, base, study_keys(seed)[0], n,
    method)` if already made (the command line draws them first to refuse a bad spec early).
    """
    from . import uncertainty
    t0 = time.perf_counter()
    k_plants, k_noise = study_keys(seed)
    if sampled is None:
        sampled = uncertainty.sample_values(spec, base, k_plants, n, method)
    plants = uncertainty.stack_plants(base, sampled, n)
    keys = noise_keys(k_noise, n)
    max_delay = int(np.max(np.asarray(plants.delay)))
    sample_s = time.perf_counter() - t0
    report = {"format": "jaxslider.robustness/1", "seed": seed, "count": n,
              "sampling": method or spec.sampling, "spec": spec.to_dict(),
              "error_bound_m": study.error_bound, "devices": n_devices, "chunk": chunk,
              "units": {"tracking_rms": "m", "max_abs_error": "m",
                        "max_abs_voltage": "V (N with an ideal force actuator)", "envelope": "m, t in s"},
              "configurations": {}}
    raw = {"plants": sampled, "metrics": {}}
    done = {}
    for c in configurations:
        cfg = dataclasses.replace(c.config, max_delay=max(c.config.max_delay, max_delay))
        ident = _identity(c._replace(config=cfg))
        entry = {"label": c.label, "law": cfg.law, "gains": {k: float(v) for k, v in c.gains._asdict().items()}}
        if ident in done:
            first = done[ident]
            entry.update({k: v for k, v in report["configurations"][first].items() if k not in ("label", "gains", "law")})
            entry["same_as"] = first
            raw["metrics"][c.name] = raw["metrics"][first]
        else:
            if log:
                log(f"{c.name}: {c.label}")
            res = run_configuration(c.gains, plants, cfg, keys, study, chunk=chunk, n_devices=n_devices,
                                    progress=progress, desc=c.name)
            entry.update(summarize(res, study, cfg, sampled))
            done[ident] = c.name
            raw["metrics"][c.name] = res.metrics
        report["configurations"][c.name] = entry
    report["duration_s"] = configurations[0].config.duration if configurations else None
    report["dt_s"] = configurations[0].config.controller.dt if configurations else None
    report["timings"] = {"sample_s": sample_s, "total_s": time.perf_counter() - t0}
    return report, raw


def strip_timings(report: dict) -> dict:
    """The report without timings and run-layout fields (devices, chunk): for comparisons."""
    out = {k: v for k, v in report.items() if k not in ("timings", "devices", "chunk")}
    out["configurations"] = {name: {k: v for k, v in c.items() if k != "timings"}
                             for name, c in report["configurations"].items()}
    return out


def robustness_study(preset: str = "realistic", **options):
    """`jaxslider robustness` in one call, with the verb's defaults (256 realizations of the preset's
    spec, every configuration, seed 0): keyword options as `commands.robustness.robustness` takes
    them (stage, gains, spec, overrides, realizations, compare, seed, sampling, duration, ...).
    Returns a `StudyResult`: `.report`, `.text`, `.plot(path=None)`, `.save(out, plot=..., samples=...)`."""
    from .commands.robustness import robustness
    return robustness(preset, **options)
