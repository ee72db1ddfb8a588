"""Uncertainty specification: distributions of the plant and sensor parameters, and sampling.

A spec maps `PlantParams` field names to one distribution each; fields not named keep the base
(preset) value. Every distribution is drawn by inverse transform from a uniform u in (0, 1):
``x = F^-1(u)``, so one code path serves pseudo-random, Latin hypercube and Sobol sampling.

Distributions (keys allowed in each entry; docs/robustness.md has the full description):

  normal     mean (default: nominal), std >= 0, low, high, bounds
  lognormal  median > 0 (default: nominal), log_std >= 0 (std of ln x), low >= 0, high, bounds
  uniform    low < high (both required)
  choice     values (list), probs (list, > 0, default equal; normalised)

``relative: true`` (any distribution) reads every number of the entry (mean, std, median, low,
high, values) as a multiple of the nominal value: {"dist": "normal", "std": 0.03, "relative":
true} is "normal, mean nominal, 3 % standard deviation". log_std is dimensionless either way.

Bounds: ``bounds: "truncate"`` (default) samples the distribution conditioned on [low, high]
(inverse CDF of the truncated distribution, exact, no rejection); ``"clip"`` samples the
unbounded distribution and clips, which puts the outside mass on the bounds.

Integer-valued fields (``delay``): a continuous distribution is sampled, then rounded to the
nearest integer (half away from zero); ``choice`` with integer values is the direct way.

Sampling methods: ``random`` (jax.random uniforms from the key; default), ``lhs`` (Latin
hypercube, scipy.stats.qmc.LatinHypercube) and ``sobol`` (scrambled Sobol,
scipy.stats.qmc.Sobol; the balance properties need n a power of two). The qmc generators are
seeded with an integer drawn from the key, so the same key gives the same sample.

Stress corners (`stress_values`): every field at its q or 1 - q quantile, in the two-level design of
`stress_design`; `jaxslider tune` checks its gains there (docs/tuning.md, "Stress corners").
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.stats

from .plant import PLANT_SPECS, PlantParams

FORMAT = "jaxslider.uncertainty/1"
DISTRIBUTIONS = ("normal", "lognormal", "uniform", "choice")
METHODS = ("random", "lhs", "sobol")
BOUNDS = ("truncate", "clip")
_KEYS = {
    "normal": {"mean", "std", "low", "high", "bounds"},
    "lognormal": {"median", "log_std", "low", "high", "bounds"},
    "uniform": {"low", "high"},
    "choice": {"values", "probs"},
}
_COMMON = {"dist", "relative", "doc"}
_U_EPS = 2.0**-53  # uniforms are kept in [eps, 1 - eps]: F^-1 stays finite


class SpecError(ValueError):
    """An invalid uncertainty spec; the message is one line and names the field."""


@dataclass(frozen=True)
class Dist:
    """One parameter's distribution (see the module docstring). Frozen, hashable."""

    dist: str
    relative: bool = False
    mean: float | None = None
    std: float | None = None
    median: float | None = None
    log_std: float | None = None
    low: float | None = None
    high: float | None = None
    bounds: str = "truncate"
    values: tuple = ()
    probs: tuple = ()
    doc: str = ""

    def to_dict(self) -> dict:
        d = {"dist": self.dist}
        if self.relative:
            d["relative"] = True
        for k in ("mean", "std", "median", "log_std", "low", "high"):
            v = getattr(self, k)
            if v is not None:
                d[k] = v
        if self.dist in ("normal", "lognormal") and (self.low is not None or self.high is not None):
            d["bounds"] = self.bounds
        if self.dist == "choice":
            d["values"] = list(self.values)
            d["probs"] = list(self.probs)
        if self.doc:
            d["doc"] = self.doc
        return d


@dataclass(frozen=True)
class UncertaintySpec:
    """Distributions by `PlantParams` field name, in field order, and the sampling method."""

    params: tuple = ()  # ((name, Dist), ...) in PlantParams field order
    sampling: str = "random"
    doc: str = ""

    def __post_init__(self):
        if self.sampling not in METHODS:
            raise SpecError(f"spec sampling: '{self.sampling}' is unknown (allowed: {', '.join(METHODS)})")

    @property
    def names(self) -> tuple:
        return tuple(n for n, _ in self.params)

    def get(self, name: str) -> Dist | None:
        return dict(self.params).get(name)

    def to_dict(self) -> dict:
        d = {"format": FORMAT, "sampling": self.sampling, "params": {n: dd.to_dict() for n, dd in self.params}}
        if self.doc:
            d["doc"] = self.doc
        return d


def _number(field: str, key: str, v, *, allow_none=False) -> float | None:
    if v is None and allow_none:
        return None
    from .strictload import HugeInt
    if isinstance(v, HugeInt):
        raise SpecError(f"spec {field}: {key} = {v!r} is too large")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SpecError(f"spec {field}: {key} = {_short(v)} must be a number")
    try:
        v = float(v)
    except OverflowError:
        raise SpecError(f"spec {field}: {key} = {_short(v)} is too large") from None
    if not math.isfinite(v):
        raise SpecError(f"spec {field}: {key} = {v!r} must be finite")
    return v


def _short(v, n: int = 40) -> str:
    text = repr(v)
    return text if len(text) <= n else text[:n - 3] + "..."


def parse_dist(name: str, entry) -> Dist:
    """Validate one spec entry (a dict as in the JSON file) for field `name`; SpecError names it."""
    if name not in PlantParams._fields:
        raise SpecError(f"spec: unknown parameter '{name}' (known: {', '.join(PlantParams._fields)})")
    if not isinstance(entry, dict):
        raise SpecError(f"spec {name}: expected an object with a 'dist' key, got {type(entry).__name__}")
    kind = entry.get("dist")
    if kind is None:
        raise SpecError(f"spec {name}: missing 'dist' (allowed: {', '.join(DISTRIBUTIONS)})")
    if kind not in DISTRIBUTIONS:
        raise SpecError(f"spec {name}: unknown distribution '{kind}' (allowed: {', '.join(DISTRIBUTIONS)})")
    allowed = _KEYS[kind] | _COMMON
    for k in entry:
        if k not in allowed:
            raise SpecError(f"spec {name}: unknown key '{k}' for {kind} (allowed: {', '.join(sorted(allowed))})")
    relative = entry.get("relative", False)
    if not isinstance(relative, bool):
        raise SpecError(f"spec {name}: relative = {relative!r} must be true or false")
    doc = entry.get("doc", "")
    if not isinstance(doc, str):
        raise SpecError(f"spec {name}: doc must be a string")
    integer = PLANT_SPECS[name].integer
    num = lambda k, **kw: _number(name, k, entry.get(k), **kw)
    low, high = num("low", allow_none=True), num("high", allow_none=True)
    if low is not None and high is not None and not low < high:
        raise SpecError(f"spec {name}: low = {low:g} must be < high = {high:g}")
    bounds = entry.get("bounds", "truncate")
    if bounds not in BOUNDS:
        raise SpecError(f"spec {name}: bounds = {bounds!r} is unknown (allowed: {', '.join(BOUNDS)})")
    kw = dict(dist=kind, relative=relative, low=low, high=high, bounds=bounds, doc=doc)
    if kind == "normal":
        if "std" not in entry:
            raise SpecError(f"spec {name}: normal needs 'std'")
        std = num("std")
        if std < 0:
            raise SpecError(f"spec {name}: std = {std:g} must be >= 0")
        mean = num("mean", allow_none=True)
        return _check_window(name, Dist(mean=mean, std=std, **kw))
    if kind == "lognormal":
        if "log_std" not in entry:
            raise SpecError(f"spec {name}: lognormal needs 'log_std' (the standard deviation of ln x)")
        log_std = num("log_std")
        if log_std < 0:
            raise SpecError(f"spec {name}: log_std = {log_std:g} must be >= 0")
        median = num("median", allow_none=True)
        if median is not None and not median > 0:
            raise SpecError(f"spec {name}: median = {median:g} must be > 0")
        if low is not None and low < 0:
            raise SpecError(f"spec {name}: low = {low:g} must be >= 0 for a lognormal")
        return _check_window(name, Dist(median=median, log_std=log_std, **kw))
    if kind == "uniform":
        if low is None or high is None:
            raise SpecError(f"spec {name}: uniform needs both 'low' and 'high'")
        return Dist(**{**kw, "bounds": "truncate"})
    # choice
    values = entry.get("values")
    if not isinstance(values, list) or not values:
        raise SpecError(f"spec {name}: choice needs 'values', a non-empty list")
    values = tuple(_number(name, f"values[{j}]", v) for j, v in enumerate(values))
    if integer and not relative and any(v != int(v) for v in values):
        raise SpecError(f"spec {name}: values must be integers ({name} is integer-valued)")
    probs = entry.get("probs")
    if probs is None:
        probs = (1.0 / len(values),) * len(values)
    else:
        if not isinstance(probs, list) or len(probs) != len(values):
            raise SpecError(f"spec {name}: probs must be a list as long as values ({len(values)})")
        probs = tuple(_number(name, f"probs[{j}]", p) for j, p in enumerate(probs))
        if any(p <= 0 for p in probs):
            raise SpecError(f"spec {name}: probs must all be > 0")
        total = sum(probs)
        probs = tuple(p / total for p in probs)
    if low is not None or high is not None:
        raise SpecError(f"spec {name}: choice takes no low/high")
    return Dist(dist="choice", relative=relative, values=values, probs=probs, doc=doc)


def _check_window(name: str, d: Dist) -> Dist:
    """Truncation must leave probability to sample from (a window far in a tail is refused)."""
    centre_given = d.mean is not None or d.median is not None
    if d.bounds == "truncate" and (d.low is not None or d.high is not None) and (d.relative or centre_given):
        lo, hi = _std_window(d, 1.0)
        if not hi > lo:
            raise SpecError(f"spec {name}: the bounds [{d.low}, {d.high}] hold no probability of the distribution")
    return d


def parse_spec(data, *, source: str = "spec") -> UncertaintySpec:
    """Validate a spec given as a dict ({"params": {...}, "sampling": ...}) and return it."""
    if not isinstance(data, dict):
        raise SpecError(f"{source}: expected a JSON object at the top level")
    for k in data:
        if k not in ("format", "params", "sampling", "doc"):
            raise SpecError(f"spec: unknown top-level key '{k}' (allowed: format, params, sampling, doc)")
    if "format" in data and data["format"] != FORMAT:
        raise SpecError(f"spec format: '{data['format']}' is not '{FORMAT}'")
    params = data.get("params")
    if not isinstance(params, dict):
        raise SpecError("spec params: missing or not an object of {name: distribution}")
    dists = {n: parse_dist(n, e) for n, e in params.items()}
    sampling = data.get("sampling", "random")
    if not isinstance(sampling, str) or sampling not in METHODS:
        raise SpecError(f"spec sampling: '{sampling}' is unknown (allowed: {', '.join(METHODS)})")
    doc = data.get("doc", "")
    ordered = tuple((n, dists[n]) for n in PlantParams._fields if n in dists)
    return UncertaintySpec(ordered, sampling, doc if isinstance(doc, str) else "")


def load_spec(path) -> UncertaintySpec:
    """Read a spec file: JSON (any extension) or TOML (``.toml``, via tomllib). SpecError (one line,
    starting with the path) on a file that cannot be read or bad content; duplicate keys refused."""
    from . import strictload
    path = os.fspath(path)
    if path.endswith(".toml"):
        import tomllib
        try:
            with open(path, "rb") as f:
                raw = f.read()
        except OSError as exc:
            raise SpecError(f"{path}: cannot read: {exc.strerror or exc}") from None
        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise SpecError(f"{path}: not valid TOML ({' '.join(str(exc).split())[:200]})") from None
    else:
        try:
            data = strictload.read_json(path, nonfinite="float")  # NaN/inf: refused below, naming the field
        except strictload.StrictLoadError as exc:
            raise SpecError(str(exc)) from None
        strictload.raise_duplicates(data, path, SpecError)
    try:
        return parse_spec(data, source=path)
    except SpecError as exc:
        msg = str(exc)
        raise SpecError(msg if msg.startswith(path) else f"{path}: {msg}") from None


# ---------------------------------------------------------------------------------------------
# Sampling


def _resolved(d: Dist, centre: float) -> dict:
    """The entry's numbers, with the default centre (mean or median) filled in."""
    out = dict(low=d.low, high=d.high)
    if d.dist == "normal":
        out.update(mean=centre if d.mean is None else d.mean, std=d.std)
    elif d.dist == "lognormal":
        out.update(median=centre if d.median is None else d.median, log_std=d.log_std)
    return out


def _std_window(d: Dist, centre: float):
    """(F(low), F(high)) of the unbounded distribution (for truncation)."""
    r = _resolved(d, centre)
    if d.dist == "normal":
        std = r["std"] if r["std"] > 0 else 1.0
        z = lambda x: (x - r["mean"]) / std
    elif d.dist == "lognormal":
        ls = r["log_std"] if r["log_std"] > 0 else 1.0
        z = lambda x: (math.log(x) - math.log(r["median"])) / ls if x > 0 else -math.inf
    else:
        return 0.0, 1.0
    lo = 0.0 if r["low"] is None else float(scipy.stats.norm.cdf(z(r["low"])))
    hi = 1.0 if r["high"] is None else float(scipy.stats.norm.cdf(z(r["high"])))
    return lo, hi


def inverse_cdf(name: str, d: Dist, nominal: float, u: np.ndarray) -> np.ndarray:
    """Map uniforms u (n,) in (0, 1) to samples of field `name` (absolute units, float64).

    A relative entry is sampled in multiples of the nominal value (centre 1) and then scaled.
    """
    centre = 1.0 if d.relative else nominal
    r = _resolved(d, centre)
    if d.dist == "lognormal" and not r["median"] > 0:
        raise SpecError(f"spec {name}: the lognormal median defaults to the nominal value {nominal:g}, "
                        f"which is not > 0; give 'median'")
    u = np.clip(np.asarray(u, np.float64), _U_EPS, 1.0 - _U_EPS)
    if d.dist == "uniform":
        x = r["low"] + (r["high"] - r["low"]) * u
    elif d.dist == "choice":
        cum = np.cumsum(np.asarray(d.probs))
        idx = np.minimum(np.searchsorted(cum / cum[-1], u, side="right"), len(cum) - 1)
        x = np.asarray(d.values, np.float64)[idx]
    else:
        bounded = r["low"] is not None or r["high"] is not None
        if d.bounds == "truncate" and bounded:
            lo, hi = _std_window(d, centre)
            if not hi > lo:
                raise SpecError(f"spec {name}: the bounds [{r['low']}, {r['high']}] hold no probability "
                                f"of the distribution")
            u = np.clip(lo + (hi - lo) * u, _U_EPS, 1.0 - _U_EPS)
        z = scipy.stats.norm.ppf(u)
        x = r["mean"] + r["std"] * z if d.dist == "normal" else r["median"] * np.exp(r["log_std"] * z)
        # 'clip', and rounding at the edge of a truncation window
        if r["low"] is not None:
            x = np.maximum(x, r["low"])
        if r["high"] is not None:
            x = np.minimum(x, r["high"])
    if d.relative:
        x = nominal * x
    if PLANT_SPECS[name].integer:
        x = np.sign(x) * np.floor(np.abs(x) + 0.5)  # nearest integer, half away from zero
    return x.astype(np.float64)


def _uniforms(key, n: int, dim: int, method: str) -> np.ndarray:
    """(n, dim) uniforms in [0, 1): pseudo-random from the key, or a seeded qmc design."""
    if dim == 0:
        return np.zeros((n, 0))
    if method == "random":
        return np.asarray(jax.random.uniform(key, (n, dim), jnp.float64))
    seed = int(jax.random.randint(key, (), 0, np.iinfo(np.int32).max))
    if method == "lhs":
        return scipy.stats.qmc.LatinHypercube(d=dim, seed=seed).random(n)
    with warnings.catch_warnings():  # "balance properties need n = 2^m": documented
        warnings.simplefilter("ignore", UserWarning)
        return scipy.stats.qmc.Sobol(d=dim, scramble=True, seed=seed).random(n)


def sample_values(spec: UncertaintySpec, base: PlantParams, key, n: int, method: str | None = None) -> dict:
    """{name: (n,) float64 numpy samples} for every field in the spec (absolute units).

    Raises SpecError naming the field if a relative entry has a zero nominal value, or if any
    sample falls outside the field's physical range (`plant.PLANT_SPECS`) -- add low/high.
    """
    if n < 1:
        raise SpecError(f"number of realizations = {n} must be >= 1")
    method = method or spec.sampling
    if method not in METHODS:
        raise SpecError(f"sampling method '{method}' is unknown (allowed: {', '.join(METHODS)})")
    return _values(spec, base, _uniforms(key, n, len(spec.params), method))


def stress_design(dim: int) -> np.ndarray:
    """(n, dim) levels +-1 of a two-level resolution-IV design for dim >= 1 factors, n = 2^(ceil(log2 dim) + 1).

    The columns are those of the Sylvester-Hadamard matrix of order n whose index has its top bit
    set. Column i is (-1)^popcount(i & row), so the product of columns i and j is column i ^ j,
    whose top bit is clear: no chosen column is the product of two others (no main effect aliased
    with a two-factor interaction). Every column is balanced and every pair of columns takes each
    of its four level combinations n / 4 times.
    """
    if isinstance(dim, bool) or int(dim) != dim or dim < 1:
        raise ValueError(f"stress design: dim = {dim!r} must be an integer >= 1")
    n = 2 << (int(dim) - 1).bit_length()
    return scipy.linalg.hadamard(n)[:, n // 2:n // 2 + int(dim)].astype(np.int8)


def stress_values(spec: UncertaintySpec, base: PlantParams, q: float) -> dict:
    """{name: (n,) float64} stress corners: field j of corner i at its quantile 1 - q where
    `stress_design`[i, j] = +1, else at q (q in (0, 0.5); absolute units, the spec's own bounds and
    truncation). {} for a spec without fields."""
    if not (isinstance(q, (int, float)) and 0 < q < 0.5):
        raise SpecError(f"stress quantile = {q!r} must be in (0, 0.5)")
    if not spec.params:
        return {}
    return _values(spec, base, np.where(stress_design(len(spec.params)) > 0, 1.0 - q, float(q)))


def _values(spec: UncertaintySpec, base: PlantParams, u: np.ndarray) -> dict:
    """{name: (n,) samples} of the spec's fields from the (n, dim) uniforms u (sample_values' checks)."""
    n = u.shape[0]
    out = {}
    for j, (name, d) in enumerate(spec.params):
        nominal = float(getattr(base, name))
        if d.relative and not (math.isfinite(nominal) and nominal != 0.0):
            raise SpecError(f"spec {name}: relative to a nominal value of {nominal:g}; give absolute values")
        x = inverse_cdf(name, d, nominal, u[:, j])
        rng = PLANT_SPECS[name]
        bad = ~_contains_vec(rng, x)
        if bad.any():
            raise SpecError(f"spec {name}: {int(bad.sum())} of {n} samples (e.g. {x[bad][0]:g}) fall outside the "
                            f"allowed range {rng.describe()} [{rng.unit}]; add low/high bounds")
        out[name] = x
    return out


def _contains_vec(rng, x: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x) | (rng.allow_inf & (x == np.inf))
    ok &= (x > rng.low) if rng.low_open else (x >= rng.low)
    ok &= ((x < rng.high) if rng.high_open else (x <= rng.high)) | (rng.allow_inf & np.isinf(x))
    if rng.integer:
        ok &= np.isfinite(x) & (x == np.round(x))
    return ok


def stack_plants(base: PlantParams, values: dict, n: int) -> PlantParams:
    """A PlantParams of (n,) float64 leaves: the sampled fields from `values`, the rest = base."""
    return PlantParams(**{f: jnp.asarray(values[f] if f in values else np.full(n, float(getattr(base, f))), jnp.float64)
                          for f in PlantParams._fields})


def sample_plants(base: PlantParams, key, n: int, spec: UncertaintySpec | dict | None = None,
                  method: str | None = None) -> PlantParams:
    """n plant realizations: a `PlantParams` whose leaves are (n,) float64 arrays.

    base: the nominal plant (scalar leaves); key: PRNG key; spec: an `UncertaintySpec`, a dict
    in the file format, or None for `DEFAULT_SPEC` (the realistic preset's spec, written to be
    valid around any preset); method: overrides spec.sampling ('random', 'lhs', 'sobol').
    """
    if spec is None:
        spec = DEFAULT_SPEC
    elif isinstance(spec, dict):
        spec = parse_spec(spec)
    return stack_plants(base, sample_values(spec, base, key, n, method), n)


# ---------------------------------------------------------------------------------------------
# Default specs per preset (reasons in docs/robustness.md, "Default specs")

_TWO_PI = 2 * math.pi

PAPER_SPEC = parse_spec({
    "doc": "paper: small parametric errors of the Table 1 quantities only (identification accuracy)",
    "params": {
        "m": {"dist": "normal", "std": 0.01, "low": 0.97, "high": 1.03, "relative": True},
        "c": {"dist": "normal", "std": 0.05, "low": 0.85, "high": 1.15, "relative": True},
        "R": {"dist": "normal", "std": 0.01, "low": 0.97, "high": 1.03, "relative": True},
        "L": {"dist": "normal", "std": 0.02, "low": 0.94, "high": 1.06, "relative": True},
        "a_hat": {"dist": "normal", "std": 0.01, "low": 0.97, "high": 1.03, "relative": True},
        "b_hat": {"dist": "normal", "std": 0.02, "low": 0.94, "high": 1.06, "relative": True},
        "k_hat": {"dist": "normal", "std": 0.01, "low": 0.97, "high": 1.03, "relative": True},
        "w_scale": {"dist": "normal", "std": 0.05, "low": 0.85, "high": 1.15, "relative": True},
    }})

REALISTIC_SPEC = parse_spec({
    "doc": "realistic: what a built stage varies by, around the realistic preset (reasons in docs/robustness.md)",
    "params": {
        "m": {"dist": "normal", "std": 0.03, "low": 0.9, "high": 1.1, "relative": True,
              "doc": "payload and carriage mass: 3 % (fixtures, cables)"},
        "c": {"dist": "lognormal", "log_std": 0.3, "low": 0.3, "high": 3.0, "relative": True,
              "doc": "air-film viscous friction: factor 1.35 (temperature, gap)"},
        "R": {"dist": "normal", "std": 0.04, "low": 0.88, "high": 1.12, "relative": True,
              "doc": "copper resistance: 0.39 %/K over +-10 K"},
        "L": {"dist": "normal", "std": 0.05, "low": 0.85, "high": 1.15, "relative": True,
              "doc": "inductance: 5 % (position, saturation)"},
        "a_hat": {"dist": "normal", "std": 0.02, "low": 0.94, "high": 1.06, "relative": True,
                  "doc": "magnet remanence tolerance 2 %"},
        "b_hat": {"dist": "normal", "std": 0.05, "low": 0.85, "high": 1.15, "relative": True,
                  "doc": "flux fall-off: 5 % (fit of Eq. 8)"},
        "k_hat": {"dist": "normal", "std": 0.02, "low": 0.94, "high": 1.06, "relative": True,
                  "doc": "flux spatial rate: 2 % (fit of Eq. 8)"},
        "w_scale": {"dist": "lognormal", "log_std": 0.2, "low": 0.5, "high": 2.0, "relative": True,
                    "doc": "scale of W' (Eq. 9): the least known quantity (PAPER-NOTES 2)"},
        "ripple_amp": {"dist": "uniform", "low": 0.0, "high": 4e-4,
                       "doc": "cogging/ripple amplitude [N]: 0 to twice the preset's 0.2 mN"},
        "ripple_phase": {"dist": "uniform", "low": 0.0, "high": _TWO_PI,
                         "doc": "magnet track offset against the scale zero [rad]: unknown"},
        "coulomb": {"dist": "lognormal", "median": 5e-5, "log_std": 0.5, "low": 5e-6, "high": 5e-4,
                    "doc": "residual dry friction (cable, seals) [N]"},
        "dist_const": {"dist": "normal", "mean": 0.0, "std": 2e-4, "low": -6e-4, "high": 6e-4,
                       "doc": "constant force [N]: cable drag, 0.3 mrad tilt (m g theta ~ 0.2 mN)"},
        "dist_amp": {"dist": "uniform", "low": 0.0, "high": 1e-4, "doc": "floor vibration force [N]"},
        "dist_freq": {"dist": "uniform", "low": 5.0, "high": 50.0, "doc": "its frequency [Hz]"},
        "noise_std": {"dist": "lognormal", "median": 2e-9, "log_std": 0.3, "low": 5e-10, "high": 1e-8,
                      "doc": "laser sensor noise [m]"},
        "quantum": {"dist": "choice", "values": [5e-10, 1e-9, 2e-9], "probs": [0.25, 0.5, 0.25],
                    "doc": "sensor resolution [m]: interpolation setting"},
    }})

NOMINAL_SPEC = UncertaintySpec(doc="nominal: no uncertainty (the Delta = 0 check); pass --spec for a study")

# disturbed: the realistic spec's spreads, with the disturbed preset's own forces varied about their values
DISTURBED_SPEC = parse_spec({
    "doc": "disturbed: the realistic spreads about the disturbed preset, its cogging, cable and friction forces "
           "varied about their own values (reasons in docs/robustness.md)",
    "params": {**{n: d.to_dict() for n, d in REALISTIC_SPEC.params if n not in ("ripple_amp", "coulomb")},
               "ripple_amp": {"dist": "uniform", "low": 0.5, "high": 1.5, "relative": True,
                              "doc": "cogging amplitude: +-50 % (magnet and lamination tolerances)"},
               "cable_k": {"dist": "normal", "std": 0.2, "low": 0.4, "high": 1.6, "relative": True,
                           "doc": "cable carrier's stiffness: 20 % (cable routing, temperature)"},
               "coulomb": {"dist": "lognormal", "log_std": 0.3, "low": 0.3, "high": 3.0, "relative": True,
                           "doc": "cable bending hysteresis and seals: factor 1.35"}}})

DEFAULT_SPECS = {"paper": PAPER_SPEC, "nominal": NOMINAL_SPEC, "realistic": REALISTIC_SPEC, "disturbed": DISTURBED_SPEC}
DEFAULT_SPEC = REALISTIC_SPEC


def default_spec(preset: str) -> UncertaintySpec:
    if preset not in DEFAULT_SPECS:
        raise SpecError(f"no default uncertainty spec for preset '{preset}' (known: {', '.join(DEFAULT_SPECS)})")
    return DEFAULT_SPECS[preset]
