"""Risk measures over realizations and requirements as constraints (augmented Lagrangian).

Risk of the per-realization losses L_1..L_B (`Risk`, `--risk`):

    mean         (1/B) sum_i L_i
    cvar:ALPHA   CVaR_alpha: the mean of the worst (1 - alpha) fraction, m = (1 - alpha) B
                 realizations; when m is not an integer the boundary realization counts with
                 weight frac(m) (Rockafellar & Uryasev 2000: min_t t + sum_i max(L_i - t, 0) / m)
    worst        max_i L_i  (= CVaR with m = 1)

All three are sum_i w_i L_i with weights w (sum 1) that depend on the order of the L_i only, so
they are piecewise linear in L and their gradient is sum_i w_i grad L_i with w held fixed: the
exact gradient wherever no two losses tie, a subgradient where they do. No smoothing is needed
(or used) for the gradient; `risk_weights` returns w under stop_gradient.

Requirements (`Requirement`, `--require NAME<=BOUND`, at quantile q, `--require-quantile`):
the per-realization metric g_i (rms, max_error, max_voltage, chatter; `tuning.objective.Terms`)
must satisfy g_i <= BOUND on a fraction q of the plants. Over a batch this is the constraint

    c = ln(Q_q(g) / BOUND) <= 0,       Q_q: the ceil(q B)-th smallest g_i (numpy's 'inverted_cdf')

so c <= 0 exactly when a fraction >= q of the batch meets the bound, the fraction the report counts
(`satisfied_fraction`; with linear interpolation, numpy's default and this module's until 2026-12-25,
a p99 below the bound could go with 253 of 256 plants meeting it, 0.988). Q_q is one order statistic,
a fixed-weight combination, so its gradient is exact where no two g_i tie; the log
makes c a relative violation, O(1) even when a start misses the bound by 100x, where Q/BOUND - 1
is 100 and its penalty swamps the risk; on the one hard case measured, docs/tuning.md, neither
form reached feasibility). Each
constraint enters the tuning loss through the Powell-Hestenes-Rockafellar augmented Lagrangian

    psi(c, lam, rho) = (max(0, lam + rho c)^2 - lam^2) / (2 rho)

and its multiplier is updated from the validation realizations, lam <- max(0, lam + rho c_val),
every validation: a requirement that holds (c < 0, lam = 0) adds nothing to the loss or its
gradient, one that is violated is pushed until it holds.
"""
from __future__ import annotations

import math
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

METRICS = {  # requirement name -> (Terms field, unit, description)
    "rms": ("rms_error", "m", "tracking RMS of y - r after the settling time"),
    "max_error": ("max_error", "m", "max |y - r| after the settling time"),
    "max_voltage": ("max_abs_u", "V", "max |u| commanded over the run"),
    "chatter": ("chatter", "V", "RMS of the period-to-period change of u"),
}


class Risk(NamedTuple):
    kind: str  # 'mean' | 'cvar' | 'worst'
    alpha: float = 0.0  # cvar only, in [0, 1)

    def __str__(self):
        return f"cvar:{self.alpha:g}" if self.kind == "cvar" else self.kind

    def tail(self, n: int) -> float:
        """m: how many realizations (possibly fractional) the risk averages over."""
        if self.kind == "mean":
            return float(n)
        if self.kind == "worst":
            return 1.0
        return max((1.0 - self.alpha) * n, 1.0)


def parse_risk(text) -> Risk:
    """'mean' | 'worst' | 'cvar:ALPHA' (0 <= ALPHA < 1) -> Risk; ValueError names what is wrong."""
    if isinstance(text, Risk):
        return text
    t = str(text).strip().lower()
    if t in ("mean", "worst"):
        return Risk(t)
    m = re.fullmatch(r"cvar:(.+)", t)
    if m:
        try:
            alpha = float(m.group(1))
        except ValueError:
            alpha = math.nan
        if not (0.0 <= alpha < 1.0):
            raise ValueError(f"risk '{text}': ALPHA of cvar:ALPHA must be a number in [0, 1), e.g. cvar:0.9")
        return Risk("cvar", alpha)
    raise ValueError(f"risk '{text}' is unknown (allowed: mean, worst, cvar:ALPHA with ALPHA in [0, 1))")


def risk_weights(losses, risk: Risk):
    """(B,) weights w, sum 1, with risk(L) = sum_i w_i L_i (module docstring); no gradient."""
    losses = jax.lax.stop_gradient(losses)
    n = losses.shape[-1]
    m = risk.tail(n)
    order = jnp.argsort(-losses, axis=-1, stable=True)  # worst first; ties by index
    rank = jnp.argsort(order, axis=-1, stable=True)
    w = jnp.clip(m - rank.astype(losses.dtype), 0.0, 1.0) / m
    return w


def risk_value(losses, risk: Risk):
    """risk(L) of (..., B) losses: sum_i w_i L_i, differentiable (weights fixed)."""
    return jnp.sum(risk_weights(losses, risk) * losses, axis=-1)


def quantile_rank(n: int, q: float) -> int:
    """The 0-based rank of Q_q among n sorted values: the ceil(q n)-th smallest (the first for q = 0), so
    Q_q <= BOUND exactly when at least a fraction q of the n meet BOUND (numpy's method='inverted_cdf')."""
    return min(max(math.ceil(q * n - 1e-9), 1), n) - 1


def quantile_weights(x, q: float):
    """(B,) weights w with Q_q(x) = sum_i w_i x_i: 1 on the value of rank `quantile_rank(B, q)` (NaN ranks
    last), 0 elsewhere; no gradient."""
    x = jax.lax.stop_gradient(x)
    order = jnp.argsort(x, axis=-1, stable=True)
    rank = jnp.argsort(order, axis=-1, stable=True)
    return jnp.where(rank == quantile_rank(x.shape[-1], q), 1.0, 0.0)


def requirement_quantile(g, q: float) -> float:
    """Q_q of the (B,) metric values g in numpy (held-out and line-search checks): the same order
    statistic as `quantile_weights`, NaN ranking last."""
    g = np.sort(np.asarray(g, np.float64))
    return float(g[quantile_rank(g.size, q)])


class Requirement(NamedTuple):
    metric: str  # key of METRICS
    bound: float  # in the metric's unit

    def __str__(self):
        return f"{self.metric}<={self.bound:g}"

    @property
    def field(self) -> str:
        return METRICS[self.metric][0]

    @property
    def unit(self) -> str:
        return METRICS[self.metric][1]


def parse_requirement(text) -> Requirement:
    """'NAME<=BOUND' -> Requirement; ValueError names the metric and the allowed forms."""
    if isinstance(text, Requirement):
        return text
    m = re.fullmatch(r"\s*([a-z_]+)\s*<=\s*(\S+)\s*", str(text))
    if not m:
        raise ValueError(f"requirement '{text}': expected NAME<=BOUND, e.g. max_error<=80e-9 "
                         f"(NAME one of {', '.join(METRICS)})")
    name, raw = m.groups()
    if name not in METRICS:
        raise ValueError(f"requirement '{text}': unknown metric '{name}' (allowed: {', '.join(METRICS)})")
    try:
        bound = float(raw)
    except ValueError:
        bound = math.nan
    if not (math.isfinite(bound) and bound > 0):
        raise ValueError(f"requirement '{text}': BOUND must be a finite number > 0 [{METRICS[name][1]}]")
    return Requirement(name, bound)


def constraint_quantile(g, q: float):
    """Q_q(g) over the last axis (differentiable, weights fixed), floored at 1e-300 (c stays finite)."""
    return jnp.maximum(jnp.sum(jnp.where(quantile_weights(g, q) > 0, g, 0.0), axis=-1), 1e-300)  # no 0 * inf


def constraint_value(g, req: Requirement, q: float):
    """c = ln(Q_q(g) / bound) for (..., B) metric values g; c <= 0 where the requirement holds."""
    return jnp.log(constraint_quantile(g, q) / req.bound)


def update_multiplier(lam, c, rho):
    return np.maximum(0.0, lam + rho * c)


def satisfied_fraction(g: np.ndarray, req: Requirement) -> float:
    """Fraction of realizations whose metric meets the bound (non-finite values fail)."""
    g = np.asarray(g, np.float64)
    return float(np.mean(np.isfinite(g) & (g <= req.bound))) if g.size else math.nan


CHECK_CONFIDENCE = 0.95  # of the statements below on what n realizations that all meet a requirement show


def miss_bound(n: int, confidence: float = CHECK_CONFIDENCE) -> float:
    """The largest fraction of plants missing a requirement that n realizations all meeting it leave open:
    the one-sided Clopper-Pearson upper bound for 0 failures in n draws, 1 - (1 - confidence)^(1/n)
    (p such that all n pass with probability 1 - confidence). 16 realizations: 0.17."""
    return 1.0 - (1.0 - confidence) ** (1.0 / n)


def realizations_to_check(q: float, confidence: float = CHECK_CONFIDENCE) -> int:
    """The fewest realizations, all meeting a requirement, that show it holds on a fraction q of plants at
    `confidence`: the least n with miss_bound(n) <= 1 - q, ceil(ln(1 - confidence) / ln(q)). 0.99: 299;
    q = 1 (every plant): no finite number, math.inf."""
    return math.inf if q >= 1.0 else math.ceil(math.log(1.0 - confidence) / math.log(q) - 1e-9)
