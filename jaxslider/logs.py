"""Logs of the control loop (schema ``jaxslider.log/1``): what the stage did, period by period.

    log = read_log(path)                         # .csv or .npz; strict: LogFileError (one line) names the field
    write_log(path, log)                         # .csv or .npz by suffix; validated, atomic
    log = log_from_trajectory(traj, config, ...) # a simulation's log (`jaxslider simulate --log-out`)

A simulated experiment and a real one write the same format (`realtime.Controller` records into a
preallocated buffer and writes it too), so identification and comparison take either.

Signals, one value per control period k (t_k = t_0 + k dt), SI:
  t [s], r [m] reference, y_meas [m] the position the controller received, u [V] the command it
  computed at t_k (before any delay and the driver's limit; [N] when ``u_unit`` is 'N', an ideal
  force actuator) are required; y [m], v [m/s], i [A], u_applied [V], f_u [N], y_ideal [m],
  delta_hat [N], s [m/s^2] are optional (a simulation knows them, a real stage may log some).
Metadata: dt [s], u_unit, source ('simulate' | 'realtime' | 'other'), the SHA-256 of the gains
file that ran (or null), the stage file's object if the log was simulated (or null), the noise
seed (or null), the package version, the creation time and a note.

CSV: line 1 ``# jaxslider.log/1``, line 2 ``# meta: {JSON}``, line 3 the column names, then one
row per period (floats written with 17 significant digits: exact). NPZ: one array per column and
``_meta`` (the JSON text); read without pickle.
"""
from __future__ import annotations

import datetime
import hashlib
import io
import json
import math
import os
from typing import NamedTuple

import numpy as np

from . import strictload
from .atomic import atomic_write

SCHEMA = "jaxslider.log/1"
REQUIRED = {"t": "s", "r": "m", "y_meas": "m", "u": "V or N (u_unit)"}
OPTIONAL = {"y": "m", "v": "m/s", "i": "A", "u_applied": "V", "f_u": "N", "y_ideal": "m", "delta_hat": "N",
            "s": "m/s^2"}
COLUMNS = {**REQUIRED, **OPTIONAL}
SOURCES = ("simulate", "realtime", "other")
META_KEYS = ("schema", "dt", "u_unit", "source", "gains_sha256", "stage", "seed", "jaxslider_version", "created",
             "note")
TIME_TOLERANCE = 1e-3  # |t_k - t_0 - k dt| allowed, as a fraction of dt


class LogFileError(ValueError):
    """A log file (or what would be written as one) is not valid; the message is one line."""


class Log(NamedTuple):
    signals: dict  # {column: (n,) float64 array}, the REQUIRED columns and any OPTIONAL ones
    meta: dict  # META_KEYS

    @property
    def dt(self) -> float:
        return float(self.meta["dt"])

    def __len__(self) -> int:
        return int(self.signals["t"].shape[0])


def default_meta(dt: float, source: str = "other", **fields) -> dict:
    from . import __version__
    meta = {"schema": SCHEMA, "dt": float(dt), "u_unit": "V", "source": source, "gains_sha256": None, "stage": None,
            "seed": None, "jaxslider_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "note": ""}
    unknown = sorted(set(fields) - set(META_KEYS))
    if unknown:
        raise LogFileError(f"meta.{unknown[0]} is an unknown key (known: {', '.join(META_KEYS)})")
    return {**meta, **fields}


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes: how a log names the gains file that ran."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


# --------------------------------------------------------------------------------------------
# Checking

def check_log(log: Log) -> Log:
    """Return the log with float64 columns, or raise LogFileError naming the first bad field."""
    meta = log.meta
    if not isinstance(meta, dict):
        raise LogFileError(f"meta is {type(meta).__name__}, expected an object")
    strictload.check_keys(meta, META_KEYS, "meta", LogFileError)
    if meta["schema"] != SCHEMA:
        raise LogFileError(f"meta.schema = {meta['schema']!r} is not supported (expected '{SCHEMA}')")
    dt = meta["dt"]
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
        raise LogFileError(f"meta.dt = {dt!r} must be a finite number > 0 [s]")
    if meta["u_unit"] not in ("V", "N"):
        raise LogFileError(f"meta.u_unit = {meta['u_unit']!r} is not allowed (allowed: 'V', 'N')")
    if meta["source"] not in SOURCES:
        raise LogFileError(f"meta.source = {meta['source']!r} is not allowed (allowed: {', '.join(SOURCES)})")
    sha = meta["gains_sha256"]
    if sha is not None and not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
        raise LogFileError(f"meta.gains_sha256 = {sha!r} must be null or 64 lower-case hex digits")
    if meta["stage"] is not None:
        from .stage import StageFileError, parse_stage_dict
        try:
            parse_stage_dict(meta["stage"])
        except StageFileError as exc:
            raise LogFileError(f"meta.stage: {exc}") from None
    seed = meta["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise LogFileError(f"meta.seed = {seed!r} must be null or an integer >= 0")
    for k in ("jaxslider_version", "created", "note"):
        if not isinstance(meta[k], str):
            raise LogFileError(f"meta.{k} = {meta[k]!r} must be a string")
    strictload.check_time(meta["created"], "meta.created", LogFileError)

    sig = log.signals
    for k in sig:
        if k not in COLUMNS:
            raise LogFileError(f"column '{k}' is unknown (known: {', '.join(COLUMNS)})")
    for k in REQUIRED:
        if k not in sig:
            raise LogFileError(f"column '{k}' is missing (required: {', '.join(REQUIRED)})")
    out = {}
    n = None
    for k in COLUMNS:
        if k not in sig:
            continue
        a = np.asarray(sig[k])
        if a.ndim != 1 or a.dtype.kind not in "fiu":
            raise LogFileError(f"column '{k}' must be a 1-D array of numbers (got shape {a.shape}, dtype {a.dtype})")
        a = a.astype(np.float64)
        if n is None:
            n = a.shape[0]
        if a.shape[0] != n:
            raise LogFileError(f"column '{k}' has {a.shape[0]} values, column 't' has {n}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise LogFileError(f"column '{k}' row {int(bad[0])}: {a[bad[0]]} is not a finite number")
        out[k] = a
    if n < 2:
        raise LogFileError(f"{n} rows: a log needs at least 2 control periods")
    check_time_column(out["t"], dt, "a log")
    return Log(out, dict(meta))


def check_time_column(t, dt: float, what: str, error=LogFileError) -> None:
    """Raise `error` naming the first row of t (n,) [s] that is not t[0] + k dt (up to TIME_TOLERANCE dt)."""
    dev = np.abs(t - t[0] - np.arange(t.shape[0]) * dt)
    worst = int(np.argmax(dev))
    if dev[worst] > TIME_TOLERANCE * dt:
        raise error(f"column 't' row {worst}: {t[worst]!r} s is not t[0] + {worst} dt (dt = meta.dt = {dt:g} s; "
                    f"allowed jitter {TIME_TOLERANCE:g} dt): {what} holds one row per control period")


# --------------------------------------------------------------------------------------------
# Reading and writing

def _kind(path: str) -> str:
    for ext in (".csv", ".npz"):
        if path.endswith(ext):
            return ext[1:]
    raise LogFileError(f"{path}: a log file must end in .csv or .npz")


def read_log(path) -> Log:
    """Load and strictly check a log (.csv or .npz); LogFileError names the file and the field."""
    path = os.fspath(path)
    kind = _kind(path)
    try:
        log = _read_csv(path) if kind == "csv" else _read_npz(path)
        return check_log(log)
    except LogFileError as exc:
        raise LogFileError(f"{path}: {exc}") from None
    except OSError as exc:
        raise LogFileError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _meta_from_text(text: str, error=LogFileError) -> dict:
    try:
        meta = strictload.loads(text)
    except (ValueError, RecursionError) as exc:
        raise error(f"meta is not valid JSON ({exc})") from None
    if isinstance(meta, dict):
        for k, v in meta.items():
            if isinstance(v, strictload.NonFinite):
                raise error(f"meta.{k} = {v!r} is not a finite number")
    return meta


def read_csv_table(path: str, schema: str, error=LogFileError) -> tuple[dict, dict]:
    """(meta, {column: (n,) float64}) of a CSV in this module's layout: line 1 ``# schema``, line 2
    ``# meta: {JSON}``, line 3 the column names, then rows of numbers. `error` (one line) names the
    line or field; the caller checks the meta and the columns. Also used by excite.py."""
    with open(path, encoding="utf-8", errors="strict", newline="") as f:
        try:
            lines = f.read().splitlines()
        except UnicodeDecodeError as exc:
            raise error(f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    if not lines or lines[0].strip() != f"# {schema}":
        raise error(f"line 1 must be '# {schema}' (got {lines[0][:40] if lines else 'an empty file'!r})")
    if len(lines) < 3 or not lines[1].startswith("# meta: "):
        raise error("line 2 must be '# meta: {...}' (the metadata as JSON)")
    meta = _meta_from_text(lines[1][len("# meta: "):], error)
    names = [c.strip() for c in lines[2].split(",")]
    if len(set(names)) != len(names):
        dup = next(c for c in names if names.count(c) > 1)
        raise error(f"column '{dup}' appears twice")
    rows = []
    for j, line in enumerate(lines[3:], start=4):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(names):
            raise error(f"line {j}: {len(cells)} values for {len(names)} columns")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise error(f"line {j}: '{bad.strip()[:30]}' is not a number") from None
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(names))
    return meta, {c: data[:, i] for i, c in enumerate(names)}


def _read_csv(path: str) -> Log:
    meta, signals = read_csv_table(path, SCHEMA)
    return Log(signals, meta)


def _is_float(c: str) -> bool:
    try:
        float(c)
        return True
    except ValueError:
        return False


def _read_npz(path: str) -> Log:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as exc:  # pickled objects, not an npz
        raise LogFileError(f"not a log npz ({exc})") from None
    except (OSError, EOFError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise LogFileError(f"not a readable npz ({exc})") from None
    if "_meta" not in arrays:
        raise LogFileError("_meta is missing (the metadata as JSON text)")
    m = arrays.pop("_meta")
    if m.shape != () or m.dtype.kind != "U":
        raise LogFileError("_meta must be one string (the metadata as JSON text)")
    return Log(arrays, _meta_from_text(str(m)))


def csv_table_text(schema: str, meta: dict, columns: dict) -> str:
    """The CSV text `read_csv_table` reads: columns {name: (n,) float64} in their order, 17 digits."""
    buf = io.StringIO()
    buf.write(f"# {schema}\n# meta: {json.dumps(meta, allow_nan=False, separators=(',', ':'))}\n")
    buf.write(",".join(columns) + "\n")
    np.savetxt(buf, np.column_stack(list(columns.values())), delimiter=",", fmt="%.17g")
    return buf.getvalue()


def _csv_text(log: Log) -> str:
    return csv_table_text(SCHEMA, log.meta, {c: log.signals[c] for c in COLUMNS if c in log.signals})


def log_writer(path, log: Log):
    """(write(f), binary) writing the log, checked as `read_log` would read it, in the format the
    suffix of path names (.csv or .npz); for `atomic.atomic_write_many` beside other outputs."""
    kind = _kind(os.fspath(path))
    log = check_log(log)
    if kind == "csv":
        text = _csv_text(log)
        return (lambda f: f.write(text)), False
    arrays = {c: log.signals[c] for c in COLUMNS if c in log.signals}
    meta = json.dumps(log.meta, allow_nan=False, separators=(",", ":"))
    return (lambda f: np.savez(f, _meta=np.asarray(meta), **arrays)), True


def write_log(path, log: Log) -> None:
    """Check the log, then write it atomically as .csv or .npz (by the suffix)."""
    write, binary = log_writer(path, log)
    atomic_write(path, write, binary)


# --------------------------------------------------------------------------------------------
# From a simulation

def log_from_trajectory(traj, config, *, stage=None, gains_sha256: str | None = None, seed: int | None = None,
                        note: str = "") -> Log:
    """The log of one simulated run. traj: a `loop.Trajectory` of (n,) signals; config: its SimConfig;
    stage: the `stage.Stage` it simulated (embedded in the metadata) or None."""
    from .stage import stage_dict
    signals = {c: np.asarray(getattr(traj, c), np.float64) for c in COLUMNS if hasattr(traj, c)}
    meta = default_meta(config.controller.dt, "simulate", u_unit="N" if config.force_actuator else "V",
                        gains_sha256=gains_sha256, stage=None if stage is None else stage_dict(stage), seed=seed,
                        note=note)
    return check_log(Log(signals, meta))
