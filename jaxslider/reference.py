"""Set-points r(t) with their derivatives.

Each reference maps times ``t: (T,) [s]`` to a `RefSample` of ``(T,)`` arrays: position [m],
velocity [m/s], acceleration [m/s^2], jerk [m/s^3]. `Reference` is a hashable static description.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp


class RefSample(NamedTuple):
    r: jnp.ndarray  # position [m]
    dr: jnp.ndarray  # velocity [m/s]
    ddr: jnp.ndarray  # acceleration [m/s^2]
    dddr: jnp.ndarray  # jerk [m/s^3]


@dataclass(frozen=True)
class Reference:
    """kind: 'paper' (Eq. 45), 'sine', or 'scurve'.

    paper:  r = amplitude (1 - cos(2 pi freq t)), amplitude 1 mm, freq 2 Hz (Eq. 45: 1 - cos(4 pi t) mm).
    sine:   r = offset + amplitude sin(2 pi freq t).
    scurve: a point-to-point move of `distance` starting at `start` [s] with jerk-limited
            (7th-order polynomial, zero velocity, acceleration and jerk at both ends) profile of
            duration `move_time` [s], then held.
    """

    kind: str = "paper"
    amplitude: float = 1e-3  # [m]
    freq: float = 2.0  # [Hz]
    offset: float = 0.0  # [m]
    distance: float = 2e-3  # [m]
    move_time: float = 0.5  # [s]
    start: float = 0.1  # [s]

    def __post_init__(self):
        if self.kind not in ("paper", "sine", "scurve"):
            raise ValueError(f"reference kind '{self.kind}' is unknown (allowed: paper, sine, scurve)")
        for name in ("amplitude", "freq", "offset", "distance", "move_time", "start"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"reference {name} = {getattr(self, name)} must be finite")
        if self.kind == "scurve" and not self.move_time > 0:
            raise ValueError(f"reference move_time = {self.move_time} must be > 0 [s]")
        if self.kind in ("paper", "sine") and not self.freq >= 0:
            raise ValueError(f"reference freq = {self.freq} must be >= 0 [Hz]")

    def __call__(self, t) -> RefSample:
        t = jnp.asarray(t, jnp.float64)
        if self.kind in ("paper", "sine"):
            w = 2 * math.pi * self.freq
            A = self.amplitude
            if self.kind == "paper":  # Eq. 45
                return RefSample(self.offset + A * (1 - jnp.cos(w * t)), A * w * jnp.sin(w * t),
                                 A * w**2 * jnp.cos(w * t), -A * w**3 * jnp.sin(w * t))
            return RefSample(self.offset + A * jnp.sin(w * t), A * w * jnp.cos(w * t),
                             -A * w**2 * jnp.sin(w * t), -A * w**3 * jnp.cos(w * t))
        # scurve: minimum-jerk-like septic 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 (C3-smooth)
        T, D = self.move_time, self.distance
        s = jnp.clip((t - self.start) / T, 0.0, 1.0)
        inside = (t > self.start) & (t < self.start + T)
        p = 35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7
        dp = 140 * s**3 - 420 * s**4 + 420 * s**5 - 140 * s**6
        ddp = 420 * s**2 - 1680 * s**3 + 2100 * s**4 - 840 * s**5
        dddp = 840 * s - 5040 * s**2 + 8400 * s**3 - 4200 * s**4
        z = jnp.zeros_like(t)
        return RefSample(self.offset + D * p, jnp.where(inside, D * dp / T, z),
                         jnp.where(inside, D * ddp / T**2, z), jnp.where(inside, D * dddp / T**3, z))
