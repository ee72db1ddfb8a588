"""Tune checkpoints: one atomic npz file (no pickle) that lets an interrupted `autotune` resume.

    meta = fingerprint(...)                     # what must match for a resume
    save_checkpoint(path, meta, z, opt_state, state, hist)
    z, opt_state, state, hist = load_checkpoint(path, meta, z_fresh, opt_fresh, fields)
"""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxslider.atomic import atomic_write

CHECKPOINT_FILE = "checkpoint.npz"
CHECKPOINT_FORMAT = "jaxslider.tune-checkpoint/1"
HIST_SCALARS = ("iteration", "train_loss", "val_loss", "grad_norm", "train_diverged", "val_diverged", "elapsed")
HIST_INTS = ("iteration", "train_diverged", "val_diverged")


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


def load_checkpoint(path, meta, z_fresh, opt_fresh, fields):
    with np.load(path, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    if str(data.get("format", "")) != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} file")
    saved = json.loads(str(data["meta"]))
    want = json.loads(json.dumps(meta, sort_keys=True))
    for key in sorted(set(saved) | set(want)):
        if saved.get(key) != want.get(key):
            raise ValueError(f"{path}: checkpoint was written with a different '{key}'; "
                             f"resume with the same settings or start afresh")
    state = json.loads(str(data["state"]))
    z = type(z_fresh)(**{k: jnp.asarray(data[f"z.{k}"], jnp.float64) for k in fields})
    leaves, treedef = jax.tree.flatten(opt_fresh)
    restored = []
    for i, fresh in enumerate(leaves):
        a = data[f"opt.{i}"]
        restored.append(jnp.asarray(a, dtype=jnp.asarray(fresh).dtype))
    opt_state = jax.tree.unflatten(treedef, restored)
    hist = empty_history(fields)
    for k in HIST_SCALARS:
        hist[k] = data[f"hist.{k}"].tolist()
        if k in HIST_INTS:
            hist[k] = [int(x) for x in hist[k]]
    for k in fields:
        hist["gains"][k] = data[f"hist.gains.{k}"].tolist()
    return z, opt_state, state, hist
