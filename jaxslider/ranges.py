"""Allowed ranges of named numbers, with one-line error messages that name the field."""
from __future__ import annotations

import math
from typing import NamedTuple


class Range(NamedTuple):
    unit: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = True
    high_open: bool = True
    integer: bool = False
    allow_inf: bool = False  # high may be +inf itself (e.g. "no voltage limit")
    doc: str = ""

    def contains(self, v: float) -> bool:
        if math.isnan(v) or (math.isinf(v) and not (self.allow_inf and v > 0)):
            return False
        if self.integer and not (math.isfinite(v) and v == int(v)):
            return False
        lo_ok = v > self.low if self.low_open else v >= self.low
        hi_ok = v < self.high if self.high_open else v <= self.high
        return lo_ok and (hi_ok or (self.allow_inf and math.isinf(v)))

    def describe(self) -> str:
        lo = "(" if self.low_open else "["
        hi = ")" if self.high_open or math.isinf(self.high) else "]"
        fmt = lambda x: ("inf" if x > 0 else "-inf") if math.isinf(x) else f"{x:g}"
        kind = "integer in " if self.integer else ""
        return f"{kind}{lo}{fmt(self.low)}, {fmt(self.high)}{hi}"

    def check(self, field: str, v: float) -> float:
        """Return float(v), or raise ValueError naming `field` and the allowed range."""
        v = float(v)
        if not self.contains(v):
            unit = f" [{self.unit}]" if self.unit and self.unit != "-" else ""
            raise ValueError(f"{field} = {v:g} is outside its allowed range {self.describe()}{unit}")
        return v
