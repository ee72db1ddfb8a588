"""Tune checkpoints: one atomic npz file (no pickle) that lets an interrupted `autotune` resume.

    meta = fingerprint(...)                     # what must match for a resume
    save_checkpoint(path, meta, z, opt_state, state, hist)
    z, opt_state, state, hist = load_checkpoint(path, meta, z_fresh, opt_fresh, fields)
"""
from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxslider.atomic import atomic_write

CHECKPOINT_FILE = "checkpoint.npz"
CHECKPOINT_FORMAT = "jaxslider.tune-checkpoint/2"  # 2: one optimizer state (no re-evaluation after a rejection)
HIST_SCALARS = ("iteration", "train_loss", "val_loss", "grad_norm", "train_diverged", "val_diverged", "elapsed",
                "val_constraints", "accepted")  # per iteration: a scalar, or one value per restart / requirement
HIST_INTS = ("iteration", "train_diverged", "val_diverged", "accepted")


def gains_dict(gains) -> dict:
    return {k: float(v) for k, v in gains._asdict().items()}


def empty_history(fields) -> dict:
    h = {k: [] for k in HIST_SCALARS}
    h["gains"] = {k: [] for k in fields}
    return h



def fingerprint(gains0, plant, config, specs, objective, train, val, freeze, bounds, clip_norm, patience,
                 validate_every, rollout_checkpoint, opt_state, learning_rate) -> dict:
    """What must be equal for a checkpoint to be resumed (everything except the iteration budget)."""
    digest = lambda r: [np.asarray(x).tolist() for x in jax.tree.leaves(r)]
    return dict(
        gains_type=type(gains0).__name__, gains0=gains_dict(gains0),
        plant={k: float(v) for k, v in plant._asdict().items()}, config=repr(config),
        specs={k: repr(v) for k, v in specs.items()}, objective=repr(objective),
        train=digest(train), val=digest(val), freeze=list(freeze),
        bounds={k: [float(b) for b in v] for k, v in (bounds or {}).items()}, clip_norm=clip_norm,
        patience=patience, validate_every=validate_every, rollout_checkpoint=rollout_checkpoint,
        optimizer_state=str(jax.tree.structure(opt_state)),
        optimizer_leaves=[list(np.shape(x)) for x in jax.tree.leaves(opt_state)], learning_rate=learning_rate)


def save_checkpoint(path, meta, z, opt_state, state, hist) -> None:
    arrays = {"format": np.asarray(CHECKPOINT_FORMAT), "meta": np.asarray(json.dumps(meta, sort_keys=True)),
              "state": np.asarray(json.dumps({k: v for k, v in state.items()}, sort_keys=True))}
    for k, v in z._asdict().items():
        arrays[f"z.{k}"] = np.asarray(v)
    for i, leaf in enumerate(jax.tree.leaves(opt_state)):
        arrays[f"opt.{i}"] = np.asarray(leaf)
    for k in HIST_SCALARS:
        arrays[f"hist.{k}"] = np.asarray(hist[k], np.float64)
    for k, v in hist["gains"].items():
        arrays[f"hist.gains.{k}"] = np.asarray(v, np.float64)
    atomic_write(path, lambda f: np.savez(f, **arrays), binary=True)


# a fresh autotune state (autotune.py): the keys a checkpoint's state must have, and their JSON types
FRESH_STATE = dict(k=0, best_val=math.inf, best_iter=-1, best={}, since=0, stopped="", elapsed=0.0)


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed; the message is one line naming the file and the entry."""


def _read_entries(path) -> dict:
    """Every array of the npz at path; CheckpointError (no numpy or zip advice) if it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as f:
            if not hasattr(f, "files"):
                raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} file (a single array, not an npz archive)")
            return {k: f[k] for k in f.files}
    except CheckpointError:
        raise
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except EOFError:
        raise CheckpointError(f"{path}: empty or truncated, not a {CHECKPOINT_FORMAT} file") from None
    except ValueError as exc:
        if "pickle" in str(exc):  # numpy's advice to load it unsafely is not given on
            raise CheckpointError(f"{path}: holds pickled data, not a {CHECKPOINT_FORMAT} file (refused)") from None
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} file ({' '.join(str(exc).split())[:120]})") from None
    except Exception as exc:  # zipfile.BadZipFile, zlib.error, a truncated member: all mean damaged
        raise CheckpointError(f"{path}: damaged or truncated, not a readable {CHECKPOINT_FORMAT} file "
                              f"({type(exc).__name__})") from None


def _json_entry(path, data: dict, name: str) -> dict:
    if name not in data:
        raise CheckpointError(f"{path}: entry '{name}' is missing")
    a = data[name]
    if a.shape != () or a.dtype.kind != "U":
        raise CheckpointError(f"{path}: entry '{name}' is not a text entry (dtype {a.dtype}, shape {a.shape})")
    try:
        obj = json.loads(str(a))
    except (json.JSONDecodeError, RecursionError):
        raise CheckpointError(f"{path}: entry '{name}' is not valid JSON") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: entry '{name}' is not a JSON object")
    return obj


def _array(path, data: dict, name: str, shape=None, dtype=None, ndim=None) -> np.ndarray:
    if name not in data:
        raise CheckpointError(f"{path}: entry '{name}' is missing")
    a = data[name]
    if dtype is not None and a.dtype != dtype:
        raise CheckpointError(f"{path}: entry '{name}' has dtype {a.dtype}, expected {np.dtype(dtype)}")
    if shape is not None and a.shape != tuple(shape):
        raise CheckpointError(f"{path}: entry '{name}' has shape {a.shape}, expected {tuple(shape)}")
    if ndim is not None and a.ndim != ndim:
        raise CheckpointError(f"{path}: entry '{name}' has shape {a.shape}, expected a {ndim}-D array")
    return a


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _same_json_type(v, want) -> bool:
    if isinstance(want, bool):
        return isinstance(v, bool)
    if isinstance(want, int):
        return isinstance(v, int) and not isinstance(v, bool)
    if isinstance(want, float):
        return _is_number(v)
    return isinstance(v, type(want))


def _json_type_name(want) -> str:
    if isinstance(want, bool):
        return "true or false"
    return {int: "an integer", float: "a number", str: "a string", dict: "an object", list: "a list"}.get(
        type(want), type(want).__name__)


def _check_state(path, state: dict, fresh: dict, fields) -> None:
    """state has every key of a fresh state, each of the same JSON type; counters in range."""
    for key, want in fresh.items():
        if key not in state:
            raise CheckpointError(f"{path}: entry 'state' has no '{key}'")
        if not _same_json_type(state[key], want):
            raise CheckpointError(f"{path}: entry 'state' has {key} = {json.dumps(state[key])[:40]}, "
                                  f"expected {_json_type_name(want)}")
    for key, low in (("k", 0), ("since", 0), ("best_iter", -1)):
        if key in fresh and state[key] < low:
            raise CheckpointError(f"{path}: entry 'state' has {key} = {state[key]}, expected >= {low}")
    if "k" in fresh and "best_iter" in fresh and state["best_iter"] >= state["k"]:
        raise CheckpointError(f"{path}: entry 'state' has best_iter = {state['best_iter']}, expected < k = {state['k']}")
    if "elapsed" in fresh and not (math.isfinite(state["elapsed"]) and state["elapsed"] >= 0):
        raise CheckpointError(f"{path}: entry 'state' has elapsed = {state['elapsed']}, expected a finite time >= 0")
    if "best" in fresh:
        best = state["best"]
        want = set(fresh["best"]) if fresh["best"] else set(fields)
        missing = sorted(want - set(best))
        if missing:
            raise CheckpointError(f"{path}: entry 'state' has no best.{missing[0]}")
        for k, v in best.items():
            if not (_is_number(v) and math.isfinite(v)):
                raise CheckpointError(f"{path}: entry 'state' has best.{k} = {json.dumps(v)[:40]}, expected a finite number")


def load_checkpoint(path, meta, z_fresh, opt_fresh, fields, state_fresh=None):
    """(z, opt_state, state, hist) of the checkpoint at path, checked against what a fresh run has:
    the settings (meta), z's fields (float64, z_fresh's shapes), the optimizer state's leaves (shapes and
    dtypes of opt_fresh's), the state's keys and types (state_fresh, default `FRESH_STATE`) and the
    history (float64, one row per iteration: state['k'] rows). CheckpointError (a ValueError, one line naming the
    file and the entry) otherwise; no pickle."""
    path = str(path)
    data = _read_entries(path)
    if "format" not in data:
        raise CheckpointError(f"{path}: entry 'format' is missing (not a {CHECKPOINT_FORMAT} file)")
    fmt = data["format"]
    if fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} file (format entry {str(fmt)[:40]!r})")
    saved = _json_entry(path, data, "meta")
    want = json.loads(json.dumps(meta, sort_keys=True))
    for key in sorted(set(saved) | set(want)):
        if saved.get(key) != want.get(key):
            raise CheckpointError(f"{path}: checkpoint was written with a different '{key}'; "
                                  f"resume with the same settings or start afresh")
    state = _json_entry(path, data, "state")
    _check_state(path, state, FRESH_STATE if state_fresh is None else state_fresh, fields)

    z = {}
    for k in fields:
        a = _array(path, data, f"z.{k}", shape=np.shape(getattr(z_fresh, k)), dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise CheckpointError(f"{path}: entry 'z.{k}' holds values that are not finite")
        z[k] = jnp.asarray(a, jnp.float64)
    z = type(z_fresh)(**z)

    leaves, treedef = jax.tree.flatten(opt_fresh)
    n_saved = sum(1 for k in data if k.startswith("opt."))
    if n_saved != len(leaves):
        raise CheckpointError(f"{path}: has {n_saved} optimizer entries (opt.*), expected {len(leaves)}")
    restored = []
    for i, fresh in enumerate(leaves):
        fresh = np.asarray(fresh)
        a = _array(path, data, f"opt.{i}", shape=fresh.shape, dtype=fresh.dtype)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise CheckpointError(f"{path}: entry 'opt.{i}' holds values that are not finite")
        restored.append(jnp.asarray(a, dtype=fresh.dtype))
    opt_state = jax.tree.unflatten(treedef, restored)

    hist = empty_history(fields)
    names = [f"hist.{k}" for k in HIST_SCALARS] + [f"hist.gains.{k}" for k in fields]
    arrays = {}
    for n in names:  # one row per iteration (a scalar, or one value per restart / requirement)
        a = _array(path, data, n, dtype=np.float64)
        if a.ndim < 1:
            raise CheckpointError(f"{path}: entry '{n}' has shape {a.shape}, expected one row per iteration")
        arrays[n] = a
    n_iter = state.get("k", len(arrays[names[0]]))
    for n, a in arrays.items():
        if len(a) != n_iter:
            raise CheckpointError(f"{path}: entry '{n}' has {len(a)} iterations, expected {n_iter} (state k)")
    for k in HIST_SCALARS:
        a = arrays[f"hist.{k}"]
        if k in HIST_INTS:
            if not np.all(np.isfinite(a) & (a == np.round(a))):
                raise CheckpointError(f"{path}: entry 'hist.{k}' holds values that are not integers")
            hist[k] = a.astype(np.int64).tolist()
        else:
            hist[k] = a.tolist()
    for k in fields:
        hist["gains"][k] = arrays[f"hist.gains.{k}"].tolist()
    return z, opt_state, state, hist
