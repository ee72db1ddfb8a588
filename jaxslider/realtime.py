"""The real loop in numpy: the law of `controller.controller_step`, one control period per call.

This file is stand-alone: it imports only the standard library, numpy and scipy (never jax and
never the rest of the package), so it can be copied to the machine that runs the stage:

    ctrl = Controller.from_json("gains.json")   # a jaxslider.gains/1 file
    ctrl.reset()
    while running:                               # once per control period dt
        u = ctrl.step(y_measured)                # [m] -> coil voltage [V]

The controller generates its reference r(t_k), t_k = k dt, from the file's reference section.
Per step it allocates no arrays: the 100-centre kernel works in preallocated buffers (``out=``).
After each step the other signals of `controller.ControlOutput` are attributes (f_u, f_u_star,
delta_hat, s, ds, y_star, e, sigma, gamma).

Recording (jaxslider.log/1, the format `jaxslider simulate --log-out` writes) into buffers
allocated once, before the loop:

    ctrl.start_log(n_periods)                    # preallocates t, r, y_meas, u, f_u, y_ideal, delta_hat, s
    ...                                          # step() writes row k; period n_periods is refused
    ctrl.write_log("run.csv")                    # or .npz; ctrl.log() is the jaxslider.logs.Log

`log()` and a .csv `write_log` use the package's `jaxslider.logs` (imported then, not before); a
copy of this file alone writes the .npz form (one array per column and the metadata as JSON text).

``python realtime.py gains.json [--steps N]`` prints the measured time per step (`step_time`).
Equation numbers refer to the paper; the arithmetic follows controller.py operation by
operation so that the outputs agree with the JAX simulation to rounding.
"""
from __future__ import annotations

import hashlib
import json
import math
import time

import numpy as np
import scipy.linalg
from scipy.special import digamma, gammaln

SCHEMA = "jaxslider.gains/1"


class RealtimeConfigError(ValueError):
    """The gains file cannot drive the real loop (one-line message naming the field)."""


class RealtimeLogError(RuntimeError):
    """The recorder cannot take this period or has nothing to write (one-line message)."""


# --------------------------------------------------------------------------------------------
# Reading the file (light checks; `jaxslider validate FILE` is the full, strict check)

def _refuse_constant(name):
    raise RealtimeConfigError(f"non-finite number {name} is not allowed in a gains file")


def _no_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise RealtimeConfigError(f"key '{k}' appears twice in one object")
        out[k] = v
    return out


# Keys added to jaxslider.gains/1 after files had been written without them. A file that lacks one
# is read with the value that reproduces what it ran with (the behaviour before the key existed);
# every other key stays required. gainsfile.parse_gains_dict fills them in the same way.
ADDED_KEYS = {("controller", "shape", "statistic"): "pooled", ("controller", "ideal_model"): "zoh",
              ("controller", "observer"): "klms",  # the DOB and ESO came later; their gains act only with them
              ("gains", "omega_dob"): 2 * math.pi * 200.0, ("gains", "omega_eso"): 2 * math.pi * 200.0}


def fill_added_keys(obj) -> dict:
    """Fill in place each ADDED_KEYS entry that obj (a parsed gains file) lacks where its parent is an
    object; returns obj."""
    for path, value in ADDED_KEYS.items():
        cur = obj
        for part in path[:-1]:
            cur = cur.get(part) if isinstance(cur, dict) else None
        if isinstance(cur, dict) and path[-1] not in cur:
            cur[path[-1]] = value
    return obj


def load_json(path) -> dict:
    """Parse a gains file: NaN/Infinity literals and duplicate keys refused, schema checked."""
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f, parse_constant=_refuse_constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise RealtimeConfigError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(obj, dict) or obj.get("schema") != SCHEMA:
        got = obj.get("schema") if isinstance(obj, dict) else None
        raise RealtimeConfigError(f"schema = {got!r} is not supported (expected '{SCHEMA}')")
    return obj


def _get(d, dotted):
    cur = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise RealtimeConfigError(f"{dotted} is missing")
        cur = cur[part]
    return cur


def _num(d, dotted) -> float:
    v = _get(d, dotted)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RealtimeConfigError(f"{dotted} = {v!r} must be a finite number")
    return float(v)


def _str(d, dotted, allowed) -> str:
    v = _get(d, dotted)
    if v not in allowed:
        raise RealtimeConfigError(f"{dotted} = {v!r} is unknown (allowed: {', '.join(allowed)})")
    return v


def _bool(d, dotted) -> bool:
    v = _get(d, dotted)
    if not isinstance(v, bool):
        raise RealtimeConfigError(f"{dotted} = {v!r} must be true or false")
    return v


GAIN_NAMES = ("p1", "p2", "p3", "p4", "p5", "K1", "K2", "gamma1", "gamma2", "K_star", "Delta_bar",
              "G1", "G2", "p_y", "p_eps", "sigma", "gamma0", "eta_gamma", "omega_f", "omega_dob", "omega_eso")


# --------------------------------------------------------------------------------------------
# Special functions and helpers (same formulas as kernel.py / controller.py)

def kurtosis(gamma: float) -> float:
    """K(gamma) = Gamma(5/g) Gamma(1/g) / Gamma(3/g)^2 (Eq. 40)."""
    u = 1.0 / gamma
    return math.exp(float(gammaln(5 * u)) + float(gammaln(u)) - 2 * float(gammaln(3 * u)))


def dkurtosis_dinvgamma(gamma: float) -> float:
    """dK/d(1/gamma) (the denominator of Eq. 42)."""
    u = 1.0 / gamma
    return kurtosis(gamma) * (5 * float(digamma(5 * u)) + float(digamma(u)) - 6 * float(digamma(3 * u)))


def shape_factor(gamma: float) -> float:
    """g(gamma) = sqrt(Gamma(3/g) / Gamma(1/g)) (Eq. 16)."""
    return math.exp(0.5 * (float(gammaln(3.0 / gamma)) - float(gammaln(1.0 / gamma))))


def signed_power(x: float, p: float) -> float:
    """sign(x) |x|^p, 0 at 0 (controller.signed_power)."""
    if x == 0:
        return 0.0
    return math.copysign(1.0, x) * math.exp(p * math.log(abs(x)))


def ipow(x: float, n: int) -> float:
    """x**n for integer n >= 1 by the same repeated squaring as jax.lax.integer_pow."""
    acc = None
    while n > 0:
        if n & 1:
            acc = x if acc is None else acc * x
        n >>= 1
        if n > 0:
            x = x * x
    return acc


def ideal_model_matrices(mode, g, m, c, k, dt):
    """The ideal model over one period (controller.ideal_model_matrices): 'exact', the closed loop
    of Eq. 3 + 32 on (e*, e*'), Bd = 0; 'zoh', Eq. 3 open loop on (y*, y*') with f_u* held."""
    if mode == "exact":
        A = np.array([[0.0, 1.0], [-g["p1"] / g["p3"], -g["p2"] / g["p3"]]])
        return scipy.linalg.expm(A * dt), np.zeros(2)
    A = np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, 1.0 / m], [0.0, 0.0, 0.0]])
    E = scipy.linalg.expm(A * dt)
    return E[:2, :2].copy(), E[:2, 2].copy()


def filter_matrices(w, dt):
    """Exact ZOH of the 3rd-order state-variable differentiator (controller.filter_matrices)."""
    A = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-w**3, -3 * w**2, -3 * w, w**3], [0.0, 0.0, 0.0, 0.0]])
    E = scipy.linalg.expm(A * dt)
    return E[:3, :3].copy(), E[:3, 3].copy()


def dob_design(w, m, c, k):
    """DOB (observers.dob_design): Delta_hat = Q(s) ((m s^2 + c s + k) y - f_u), Q = w^2/(s + w)^2.
    Returns (A, By, Bf, C, Dy) of x' = A x + By y + Bf f_u, Delta_hat = C x + Dy y."""
    A = w * np.array([[-2.0, 1.0], [-1.0, 0.0]])
    return (A, np.array([w**2 * (c - 2.0 * m * w), w * (k - m * w**2)]), np.array([0.0 * w, -w]),
            np.array([1.0, 0.0]), m * w**2)


def eso_design(w, m, c, k):
    """Linear ESO on (y, v, d), error polynomial (s + w)^3 (observers.eso_design)."""
    l1 = 3.0 * w - c / m
    l2 = 3.0 * w**2 - k / m - l1 * c / m
    l3 = w**3
    A = np.array([[-l1, w, 0.0], [(-k / m - l2) / w, 0.0 - c / m, w], [-l3 / w**2, 0.0, 0.0]])
    return A, np.array([l1, l2 / w, l3 / w**2]), np.array([0.0, 1.0 / (m * w), 0.0]), np.array([0.0, 0.0, m * w**2]), 0.0


def discretise(design, dt, k):
    """y linear between samples, f_u held (observers.discretise): (Phi, Gy, Gf, H, J, x_init) of
    xi_{k+1} = Phi xi_k + Gy y_k + Gf f_u_k, Delta_hat_k = H xi_k + J y_k, xi_0 = x_init y_0."""
    A, By, Bf, C, Dy = design
    n = A.shape[0]
    a = np.max(np.abs(A)) * dt  # input columns scaled to the size of A dt
    sy, sf = (b if b > 0 else 1.0 for b in (np.max(np.abs(By)) * dt / a, np.max(np.abs(Bf)) * dt / a))
    M = np.zeros((n + 3, n + 3))
    M[:n, :n], M[:n, n], M[:n, n + 1], M[n, n + 2] = A * dt, By * dt / sy, Bf * dt / sf, 1.0
    E = scipy.linalg.expm(M)
    Phi, G0y, G0f, G1y = E[:n, :n].copy(), E[:n, n] * sy, E[:n, n + 1] * sf, E[:n, n + 2] * sy
    Gy = G0y + (Phi - np.eye(n)) @ G1y
    x_init = np.linalg.solve(np.eye(n) - Phi, Gy + k * G0f)
    return Phi, Gy, G0f, C.copy(), float(Dy + C @ G1y), x_init


def ramp_state(differentiator, fA, w, dt):
    """The differentiator's state just before the sample at t = 0 on x = t (controller.ramp_state)."""
    if differentiator == "difference":
        return np.array([-dt, 1.0, 0.0])
    D = np.array([1.0, w, w * w])
    Ab = fA * D[None, :] / D[:, None]
    return dt * D * np.linalg.solve(Ab - np.eye(3), np.array([1.0, 0.0, 0.0]))


class ReferenceGen:
    """r, r', r'' of reference.Reference at period k (t = k dt), as floats.

    The phase of 'paper' and 'sine' is k (omega dt): the phase advance per period times the
    period count (the XLA-compiled simulation evaluates omega (k dt) in this form too)."""

    def __init__(self, ref: dict, dt: float):
        self.kind = ref["kind"]
        for name in ("amplitude", "freq", "offset", "distance", "move_time", "start"):
            setattr(self, name, float(ref[name]))
        A, w, T = self.amplitude, 2 * math.pi * self.freq, self.move_time
        self.w = w
        self.wdt = w * dt  # phase advance per period [rad]
        self.Aw, self.Aw2 = A * w, A * w**2
        self.end = self.start + T
        self.T2 = T**2

    def __call__(self, k: int, t: float):
        if self.kind == "paper":  # Eq. 45
            ph = self.wdt * k
            return self.offset + self.amplitude * (1 - math.cos(ph)), self.Aw * math.sin(ph), self.Aw2 * math.cos(ph)
        if self.kind == "sine":
            ph = self.wdt * k
            return self.offset + self.amplitude * math.sin(ph), self.Aw * math.cos(ph), -self.Aw2 * math.sin(ph)
        T, D = self.move_time, self.distance
        s = min(max((t - self.start) / T, 0.0), 1.0)
        p = 35 * ipow(s, 4) - 84 * ipow(s, 5) + 70 * ipow(s, 6) - 20 * ipow(s, 7)
        if not (t > self.start and t < self.end):
            return self.offset + D * p, 0.0, 0.0
        dp = 140 * ipow(s, 3) - 420 * ipow(s, 4) + 420 * ipow(s, 5) - 140 * ipow(s, 6)
        ddp = 420 * ipow(s, 2) - 1680 * ipow(s, 3) + 2100 * ipow(s, 4) - 840 * ipow(s, 5)
        return self.offset + D * p, D * dp / T, D * ddp / self.T2


# --------------------------------------------------------------------------------------------
# The controller

class Controller:
    """controller.controller_step in numpy. Build with `from_json(path)` or `from_dict(obj)`."""

    def __init__(self, obj: dict):
        if obj.get("schema") != SCHEMA:
            raise RealtimeConfigError(f"schema = {obj.get('schema')!r} is not supported (expected '{SCHEMA}')")
        fill_added_keys(obj)  # a file written before a key existed runs as it ran then
        self.g = {n: _num(obj, f"gains.{n}") for n in GAIN_NAMES}
        C = "controller."
        self.dt = _num(obj, C + "dt")
        self.m, self.c, self.k = (_num(obj, C + "nominal_model." + n) for n in ("m", "c", "k"))
        fv = C + "force_to_voltage."
        self.f2v = _str(obj, fv + "mode", ("deadbeat", "static", "none"))
        self.R, self.L, self.a_hat, self.b_hat, self.k_hat = (_num(obj, fv + n) for n in ("R", "L", "a_hat", "b_hat", "k_hat"))
        self.differentiator = _str(obj, C + "differentiator", ("difference", "filtered"))
        self.compensation = _bool(obj, C + "compensation")
        self.observer = _str(obj, C + "observer", ("klms", "dob", "eso"))
        self.surface = _str(obj, C + "surface", ("consistent", "literal"))
        self.ideal_init = _str(obj, C + "ideal_init", ("reference", "plant"))
        self.ideal_model = _str(obj, C + "ideal_model", ("exact", "zoh"))
        kn = C + "kernel."
        off, scl = _get(obj, kn + "state_offset"), _get(obj, kn + "state_scale")
        if not (isinstance(off, list) and len(off) == 2 and isinstance(scl, list) and len(scl) == 2):
            raise RealtimeConfigError(f"{kn}state_offset and state_scale must be lists of 2 numbers")
        self.offset = tuple(float(x) for x in off)
        self.scale = tuple(float(x) for x in scl)
        self.eps_norm = _num(obj, kn + "eps_norm")
        centres = np.asarray(_get(obj, kn + "centres"), dtype=np.float64)
        if centres.ndim != 2 or centres.shape[1] != 2 or not np.all(np.isfinite(centres)):
            raise RealtimeConfigError(f"{kn}centres must be a list of [y, v] pairs of finite numbers")
        sh = C + "shape."
        self.adapt_sigma, self.adapt_gamma = _bool(obj, sh + "adapt_sigma"), _bool(obj, sh + "adapt_gamma")
        self.prior_count, self.min_rate = _num(obj, sh + "prior_count"), _num(obj, sh + "min_rate")
        self.gamma_min, self.gamma_max = _num(obj, sh + "gamma_min"), _num(obj, sh + "gamma_max")
        self.statistic = _str(obj, sh + "statistic", ("component", "pooled"))
        ref = _get(obj, C + "reference")
        if not isinstance(ref, dict):
            raise RealtimeConfigError(f"{C}reference must be an object")
        _str(obj, C + "reference.kind", ("paper", "sine", "scurve"))
        for n in ("amplitude", "freq", "offset", "distance", "move_time", "start"):
            _num(obj, C + "reference." + n)
        self.reference = ReferenceGen(ref, self.dt)

        # derived once (controller.controller_constants)
        self.n = centres.shape[0]
        self.centres = centres
        self._cy = np.ascontiguousarray(centres[:, 0])
        self._cv = np.ascontiguousarray(centres[:, 1])
        self.ideal_Ad, self.ideal_Bd = ideal_model_matrices(self.ideal_model, self.g, self.m, self.c, self.k, self.dt)
        if self.differentiator == "filtered":
            self.filt_Ad, self.filt_Bd = filter_matrices(self.g["omega_f"], self.dt)
        else:
            self.filt_Ad, self.filt_Bd = np.eye(3), np.zeros(3)
        self._fA, self._fB = self.filt_Ad.tolist(), self.filt_Bd.tolist()
        self.diff_ramp = ramp_state(self.differentiator, self.filt_Ad, self.g["omega_f"], self.dt)
        self._ramp = self.diff_ramp.tolist()
        self._iA, self._iB = self.ideal_Ad.tolist(), self.ideal_Bd.tolist()
        self.elec_a = math.exp(-self.R * self.dt / self.L)
        if self.observer != "klms":  # DOB / ESO: one linear filter (observers.py)
            design = (dob_design(self.g["omega_dob"], self.m, self.c, self.k) if self.observer == "dob"
                      else eso_design(self.g["omega_eso"], self.m, self.c, self.k))
            self.lin = discretise(design, self.dt, self.k)
            self._lPhi, self._lGy, self._lGf, self._lH, self._lJ, self._lx0 = (
                x.tolist() if isinstance(x, np.ndarray) else x for x in self.lin)
        self._half_t2 = 0.5 * self.dt**2
        self.gfac0 = shape_factor(self.g["gamma0"])  # g(gamma0), Eq. 16
        self.kurt0 = kurtosis(self.g["gamma0"])  # K(gamma0), Eq. 40
        # preallocated state and work buffers
        self.w = np.zeros(self.n)
        self._kx = np.zeros(self.n)
        self._b = np.zeros(self.n)
        self.gains_sha256 = None  # of the file, when built by from_json: the log names what ran
        self._rec = None  # the recorder's buffers (start_log)
        self.reset()

    @classmethod
    def from_json(cls, path) -> "Controller":
        ctrl = cls(load_json(path))
        with open(path, "rb") as f:
            ctrl.gains_sha256 = hashlib.sha256(f.read()).hexdigest()
        return ctrl

    @classmethod
    def from_dict(cls, obj: dict) -> "Controller":
        return cls(obj)

    def reset(self) -> None:
        """Back to the state of controller.controller_init (the next step is period 0)."""
        g = self.g
        self.k_count = 0
        self.ideal = (0.0, 0.0)  # (e*, e*') for 'exact', (y*, y*') for 'zoh' (ControllerState.ideal)
        self.y_hat = self.v_hat = 0.0
        self.w.fill(0.0)
        self.obs_x = [0.0] * len(self._lx0) if self.observer != "klms" else []  # DOB / ESO state xi
        self._gfac, self._gamma_cached = self.gfac0, g["gamma0"]
        # shape_init
        self.sh_count = self.prior_count
        self.sh_mean0 = self.sh_mean1 = 0.0
        self.sh_m2_0 = self.sh_m2_1 = g["sigma"] * g["sigma"]
        self.sh_m4_0 = self.sh_m4_1 = self.kurt0 * (self.sh_m2_0 * self.sh_m2_0)
        self.sh_sigma, self.sh_gamma = g["sigma"], g["gamma0"]
        self.diff_y = [0.0, 0.0, 0.0]
        self.diff_e = [0.0, 0.0, 0.0]
        self.s_prev = self.f_q = self.df_q = self.i_model = 0.0
        # outputs of the last step
        self.u = self.f_u = self.f_u_star = self.delta_hat = self.s = self.ds = 0.0
        self.y_star = self.e = self.sigma = self.gamma = 0.0
        if self._rec is not None:
            self._rec_count = 0  # the log restarts with period 0

    # ----------------------------------------------------------------------------------------
    # Recording

    LOG_COLUMNS = ("t", "r", "y_meas", "u", "f_u", "y_ideal", "delta_hat", "s")  # logs.COLUMNS this loop knows

    def start_log(self, n_periods: int) -> None:
        """Allocate the recorder for n_periods control periods (each column (n_periods,) float64) and
        record from the next step on; reset() also empties it. The step after n_periods is refused."""
        if isinstance(n_periods, bool) or not isinstance(n_periods, (int, np.integer)) or n_periods < 2:
            raise RealtimeLogError(f"start_log: n_periods = {n_periods!r} must be an integer >= 2 (a log needs 2 periods)")
        self._rec = {c: np.zeros(int(n_periods)) for c in self.LOG_COLUMNS}
        self._rec_rows = tuple(self._rec[c] for c in self.LOG_COLUMNS)
        self._rec_count = 0

    def _record(self, t, r, y_meas) -> None:
        k = self._rec_count
        t_, r_, y_, u_, f_, ys_, dh_, s_ = self._rec_rows
        t_[k], r_[k], y_[k], u_[k] = t, r, y_meas, self.u
        f_[k], ys_[k], dh_[k], s_[k] = self.f_u, self.y_star, self.delta_hat, self.s
        self._rec_count = k + 1

    def recorded(self) -> dict:
        """{column: (k,) array}: views of the rows recorded so far (not copies)."""
        if self._rec is None:
            raise RealtimeLogError("nothing recorded: call start_log(n_periods) before the loop")
        return {c: a[:self._rec_count] for c, a in self._rec.items()}

    def log_meta(self, note: str = "") -> dict:
        """The log's metadata (jaxslider.log/1): source 'realtime', the gains file's SHA-256."""
        import datetime
        try:
            from . import __version__ as version
        except ImportError:  # this file copied alone
            version = "realtime.py (stand-alone)"
        return {"schema": "jaxslider.log/1", "dt": self.dt, "u_unit": "N" if self.f2v == "none" else "V",
                "source": "realtime", "gains_sha256": self.gains_sha256, "stage": None, "seed": None,
                "jaxslider_version": version,
                "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "note": note}

    def log(self, note: str = ""):
        """The recorded periods as a checked `jaxslider.logs.Log` (copies of the buffers)."""
        from .logs import Log, check_log
        return check_log(Log({c: a.copy() for c, a in self.recorded().items()}, self.log_meta(note)))

    def write_log(self, path, note: str = "") -> None:
        """Write the recorded periods as a log file (.csv or .npz by the suffix; checked, atomic)."""
        try:
            from .logs import write_log
        except ImportError:  # this file copied alone: the .npz form, unchecked
            if not str(path).endswith(".npz"):
                raise RealtimeLogError(f"{path}: this stand-alone copy writes .npz logs only (.csv needs jaxslider.logs)")
            np.savez(path, _meta=np.asarray(json.dumps(self.log_meta(note), allow_nan=False)), **self.recorded())
            return
        write_log(path, self.log(note))

    def _differentiate(self, z, x, first, dx0=0.0):
        if first:  # the steady state on the ramp through x with slope dx0
            rz = self._ramp
            z = [x + dx0 * rz[0], 0.0 * x + dx0 * rz[1], 0.0 * x + dx0 * rz[2]]
        if self.differentiator == "difference":
            d1 = (x - z[0]) / self.dt
            return [x, d1, (d1 - z[1]) / self.dt]
        A, B = self._fA, self._fB
        return [A[i][0] * z[0] + A[i][1] * z[1] + A[i][2] * z[2] + B[i] * x for i in range(3)]

    def _shape_update(self, x0, x1):
        """kernel.shape_update (Section 5.3, Steps 2-6)."""
        count = self.sh_count + 1.0
        rate = max(1.0 / count, self.min_rate)
        mean0 = self.sh_mean0 + rate * (x0 - self.sh_mean0)
        mean1 = self.sh_mean1 + rate * (x1 - self.sh_mean1)
        d0, d1 = x0 - mean0, x1 - mean1
        d0s, d1s = d0 * d0, d1 * d1
        m2_0 = self.sh_m2_0 + rate * (d0s - self.sh_m2_0)  # Eq. 38-39, m = 1, per component
        m2_1 = self.sh_m2_1 + rate * (d1s - self.sh_m2_1)
        m4_0 = self.sh_m4_0 + rate * (d0s * d0s - self.sh_m4_0)  # m = 2
        m4_1 = self.sh_m4_1 + rate * (d1s * d1s - self.sh_m4_1)
        m2 = (m2_0 + m2_1) / 2
        sigma = math.sqrt(m2) if self.adapt_sigma else self.sh_sigma  # Step 5
        if self.adapt_gamma:
            if self.statistic == "component":  # Eq. 40, each component standardised
                phi = (m4_0 / (m2_0 * m2_0) + m4_1 / (m2_1 * m2_1)) / 2
            else:  # Eq. 40, components pooled
                phi = ((m4_0 + m4_1) / 2) / (m2 * m2)
            g = self.sh_gamma
            inv_g = 1.0 / g + self.dt * self.g["eta_gamma"] * (phi - kurtosis(g)) / dkurtosis_dinvgamma(g)  # Eq. 42
            inv_g = min(max(inv_g, 1.0 / self.gamma_max), 1.0 / self.gamma_min)
            gamma = 1.0 / inv_g
        else:
            gamma = self.sh_gamma
        self.sh_count, self.sh_mean0, self.sh_mean1 = count, mean0, mean1
        self.sh_m2_0, self.sh_m2_1, self.sh_m4_0, self.sh_m4_1 = m2_0, m2_1, m4_0, m4_1
        self.sh_sigma, self.sh_gamma = sigma, gamma

    def _kernel(self, x0, x1, sigma, gamma):
        """kernel.generalized_gaussian into self._kx (no allocation)."""
        if gamma != self._gamma_cached:
            self._gfac, self._gamma_cached = shape_factor(gamma), gamma
        r = self._gfac / sigma
        kx, b = self._kx, self._b
        np.subtract(x0, self._cy, out=kx)
        np.multiply(kx, kx, out=kx)
        np.subtract(x1, self._cv, out=b)
        np.multiply(b, b, out=b)
        np.add(kx, b, out=kx)  # ||x - x~||^2
        np.multiply(kx, r * r, out=kx)  # q
        if kx.min() > 0:
            np.log(kx, out=kx)
            np.multiply(kx, 0.5 * gamma, out=kx)
            np.exp(kx, out=kx)  # q^(gamma/2)
        else:  # the state sits exactly on a centre: q^(gamma/2) = 0 there
            with np.errstate(divide="ignore"):
                np.log(kx, out=kx)
            np.multiply(kx, 0.5 * gamma, out=kx)
            np.exp(kx, out=kx)
        np.negative(kx, out=kx)
        np.exp(kx, out=kx)  # Eq. 15
        return kx

    def f0(self, y, v):
        return -self.c * v - self.k * y

    def step(self, y_meas: float, u_add: float = 0.0) -> float:
        """One control period: measured position y_meas [m] -> the command to send to the driver,
        coil voltage [V] (force [N] with mode 'none'): the law's output plus the excitation u_add
        [V or N] (`jaxslider excite`; as loop.rollout adds it before the delay line). Recorded
        (start_log) as the log's u."""
        if self._rec is not None and self._rec_count == self._rec_rows[0].shape[0]:
            raise RealtimeLogError(f"log buffer full: start_log({self._rec_count}) holds {self._rec_count} periods, "
                                   f"period {self._rec_count} cannot be recorded (write_log, then start_log again)")
        g = self.g
        T = self.dt
        y_meas = float(y_meas)
        first = self.k_count == 0
        r, dr, ddr = self.reference(self.k_count, self.k_count * T)
        if first:
            y0_star, v0_star = (r, dr) if self.ideal_init == "reference" else (y_meas, 0.0 * y_meas)
            q = (y0_star - r, v0_star - dr) if self.ideal_model == "exact" else (y0_star, v0_star)
        else:
            q = self.ideal
        if self.ideal_model == "exact":  # q = (e*, e*')
            e_star, de_star = q
            y_star, v_star = r + e_star, dr + de_star
        else:  # q = (y*, y*')
            y_star, v_star = q
            e_star, de_star = y_star - r, v_star - dr

        # Steps 1-2 (e starts with e' = -y*': y starts at rest)
        diff_y = self._differentiate(self.diff_y, y_meas, first)
        v_meas = diff_y[1]
        e = y_meas - y_star  # Eq. 4
        diff_e = self._differentiate(self.diff_e, e, first, -v_star)
        de, dde_meas = diff_e[1], diff_e[2]

        # Step 3: kernel shape
        x0 = (y_meas - self.offset[0]) / self.scale[0]
        x1 = (v_meas - self.offset[1]) / self.scale[1]
        self._shape_update(x0, x1)
        sigma, gamma = self.sh_sigma, self.sh_gamma

        # Step 4: estimate
        if self.observer == "klms":
            kx = self._kernel(x0, x1, sigma, gamma)  # Eq. 14
            delta_hat = float(np.dot(self.w, kx))  # Eq. 13
        else:  # DOB / ESO: Delta_hat = H xi + J y (observers._linear_estimate)
            xi = [a * y_meas for a in self._lx0] if first else self.obs_x
            H = self._lH
            delta_hat = sum(H[i] * xi[i] for i in range(len(xi))) + self._lJ * y_meas

        # Step 5: ideal model input
        f0s = self.f0(y_star, v_star)
        f_u_star = self.m / g["p3"] * (-g["p1"] * e_star - g["p2"] * de_star) - f0s + self.m * ddr  # Eq. 32
        dde_star = (-g["p1"] * e_star - g["p2"] * de_star) / g["p3"]  # Eq. 28, closed form (controller.py)

        # Step 6: surface and control input
        if self.surface == "consistent":
            s = g["p1"] * e_star + g["p2"] * de_star + g["p3"] * dde_star + g["p4"] * e + g["p5"] * de + dde_meas
        else:
            s = g["p1"] * e + g["p2"] * de + g["p3"] * dde_meas + g["p4"] * e_star + g["p5"] * de_star + dde_star
        ds = 0.0 if first else (s - self.s_prev) / T
        ddf_q = g["K1"] * signed_power(s, g["gamma1"]) + (g["K2"] + g["Delta_bar"]) * signed_power(ds, g["gamma2"])  # Eq. 37
        comp = g["K_star"] * delta_hat if self.compensation else 0.0
        f_u = f_u_star + self.m * (-g["p4"] * e - g["p5"] * de) - self.f0(e, de) - comp - self.m * self.f_q  # Eq. 33

        # force to voltage
        phi = self.a_hat - self.b_hat * (math.cosh(self.k_hat * y_meas) - 1.0)
        i_des = f_u / phi
        if self.f2v == "deadbeat":
            a = self.elec_a
            u = phi * v_meas + self.R * (i_des - a * self.i_model) / (1.0 - a)
        elif self.f2v == "static":
            u = self.R * i_des + phi * v_meas
        else:
            u = f_u
        u = u + u_add

        # observer over the period with f_u held
        if self.observer == "klms":  # Eq. 20, 23-25, forward Euler; weights in place
            ey, ev = y_meas - self.y_hat, v_meas - self.v_hat
            v1 = g["G1"] * ey
            v2 = g["p_y"] * ey + self.f0(ey, ev) / self.m + g["G2"] * ev
            kk = float(np.dot(kx, kx))
            b = self._b
            np.multiply(kx, ev, out=b)
            np.divide(b, self.m * g["p_eps"] * (self.eps_norm + kk), out=b)  # v3 (Eq. 25, regularised)
            np.multiply(b, T, out=b)
            np.add(self.w, b, out=self.w)
            y_hat, v_hat = self.y_hat, self.v_hat
            self.y_hat = y_hat + T * (v_hat + v1)
            self.v_hat = v_hat + T * ((self.f0(y_hat, v_hat) + delta_hat + f_u) / self.m + v2)
        else:  # DOB / ESO: xi <- Phi xi + Gy y + Gf f_u (observers._linear_update)
            P, Gy, Gf = self._lPhi, self._lGy, self._lGf
            n = len(xi)
            self.obs_x = [sum(P[i][j] * xi[j] for j in range(n)) + Gy[i] * y_meas + Gf[i] * f_u for i in range(n)]

        Ad, Bd = self._iA, self._iB
        q0, q1 = (e_star, de_star) if self.ideal_model == "exact" else (y_star, v_star)
        self.ideal = (Ad[0][0] * q0 + Ad[0][1] * q1 + Bd[0] * f_u_star, Ad[1][0] * q0 + Ad[1][1] * q1 + Bd[1] * f_u_star)
        self.k_count += 1
        self.diff_y, self.diff_e, self.s_prev = diff_y, diff_e, s
        self.f_q, self.df_q = self.f_q + T * self.df_q + self._half_t2 * ddf_q, self.df_q + T * ddf_q
        self.i_model = i_des
        self.u, self.f_u, self.f_u_star, self.delta_hat, self.s, self.ds = u, f_u, f_u_star, delta_hat, s, ds
        self.y_star, self.e, self.sigma, self.gamma = y_star, e, sigma, gamma
        if self._rec is not None:
            self._record((self.k_count - 1) * T, r, y_meas)
        return u

    def run(self, y_meas_seq) -> np.ndarray:
        """reset(), then step through a whole sequence of measurements; returns u, (n,)."""
        self.reset()
        out = np.empty(len(y_meas_seq))
        for i, y in enumerate(y_meas_seq):
            out[i] = self.step(y)
        return out


def step_time(ctrl: Controller, n_steps: int = 20000) -> dict:
    """Time `step` over n_steps periods fed with the reference itself (state reset before and after).

    Returns seconds per step: mean, median, p99 and max."""
    ctrl.reset()
    times = np.empty(n_steps)
    clock = time.perf_counter_ns
    for i in range(n_steps):
        y = ctrl.reference(i, i * ctrl.dt)[0]
        t0 = clock()
        ctrl.step(y)
        times[i] = clock() - t0
    ctrl.reset()
    times *= 1e-9
    return {"mean": float(times.mean()), "median": float(np.median(times)),
            "p99": float(np.percentile(times, 99)), "max": float(times.max()), "n_steps": n_steps}


def print_step_time(ctrl: Controller, n_steps: int = 20000) -> dict:
    """Print and return `step_time` (microseconds per step) beside the control period."""
    st = step_time(ctrl, n_steps)
    print(f"realtime step over {n_steps} periods: mean {st['mean'] * 1e6:.1f} us, median {st['median'] * 1e6:.1f} us, "
          f"p99 {st['p99'] * 1e6:.1f} us, max {st['max'] * 1e6:.1f} us (period {ctrl.dt * 1e6:g} us)")
    return st


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(description="time the numpy real loop of a jaxslider gains file")
    p.add_argument("gains", help="jaxslider.gains/1 file")
    p.add_argument("--steps", type=int, default=20000)
    a = p.parse_args(argv)
    print_step_time(Controller.from_json(a.gains), a.steps)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
