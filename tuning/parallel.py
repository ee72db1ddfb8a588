"""Per-realization work sharded over devices, with results that do not depend on their number.

    mesh = make_mesh(n_devices(args.devices))             # 1-D mesh 'r' (jaxslider.robustness)
    f = element_map(fn, mesh, chunk=4)                    # fn(gains, plant, key) -> pytree
    out = f(gains_e, plants_e, keys_e)                    # numpy, every leaf (E, ...), E = padded(n, ...)

The E elements are processed in groups of devices x chunk, one compiled call per group (a host
loop, as `jaxslider.robustness.run_configuration` does): each device runs `vmap` of fn over
exactly `chunk` elements and the outputs are all-gathered. The chunk size is fixed, not derived
from E / devices, so every element is computed by the same compiled per-device program whatever
the number of devices (a `lax.map` over a device's share would not be: XLA simplifies a loop of
one trip differently, and the last bits change), and every reduction (the risk, the mean
gradient) runs afterwards on the same gathered array, in one program of its own: 1 and N devices
give the same results bit for bit. Elements beyond the real count are padding (copies of element
0) and are sliced off.

On CPU, XLA runs one device's loop on one thread; `request_cpu_devices` makes one CPU device per
core (before JAX starts), as `jaxslider robustness --devices auto` does.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from jaxslider.robustness import cpu_cores, make_mesh  # noqa: F401  (re-exported)

DEFAULT_CHUNK = 4  # elements per vmap: 4 float64 lanes of AVX2


def request_cpu_devices(devices) -> None:
    """Ask XLA:CPU for one device per core ('auto') or N devices, if JAX has not started and
    XLA_FLAGS does not fix their number. No effect on GPUs; harmless once JAX has started."""
    if devices in (None, "", 1, "1"):
        return
    n = cpu_cores() if devices == "auto" else int(devices)
    if n < 2 or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # JAX has started (an in-process caller): use the devices it has
        pass


def n_devices(devices) -> int:
    """'auto' -> every visible device; an int (or its string) -> that many (checked by make_mesh)."""
    if devices in (None, "auto"):
        return len(jax.devices())
    try:
        n = int(devices)
    except (TypeError, ValueError):
        raise ValueError(f"devices '{devices}' must be 'auto' or an integer >= 1") from None
    if n < 1:
        raise ValueError(f"devices = {n} must be >= 1")
    return n


def padded(n: int, mesh, chunk: int = DEFAULT_CHUNK) -> int:
    """Smallest multiple of (devices x chunk) that holds n elements."""
    step = mesh.devices.size * chunk
    return -(-n // step) * step


def pad_index(n: int, total: int) -> np.ndarray:
    """(total,) indices 0..n-1 then 0 (padding repeats element 0)."""
    idx = np.zeros(total, np.int64)
    idx[:n] = np.arange(n)
    return idx


def put_sharded(mesh, tree):
    """Host arrays (leading axis E) as global arrays sharded over 'r' (works across processes)."""
    sharding = NamedSharding(mesh, P("r"))

    def put(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    return jax.tree.map(put, tree)


class ElementMap(NamedTuple):
    """fn over E elements, in groups of devices x chunk, one compiled call per group (`element_map`)."""

    call: object  # jit(shard_map(vmap(fn))): one group of devices x chunk elements -> replicated outputs
    mesh: object
    chunk: int

    def __call__(self, *host_args):
        """fn applied to every element of host (numpy) pytrees with a leading axis E, a multiple of
        devices x chunk; returns numpy outputs with a leading axis E."""
        n = jax.tree.leaves(host_args)[0].shape[0]
        step = self.mesh.devices.size * self.chunk
        outs = []
        for s in range(0, n, step):
            group = jax.tree.map(lambda a: a[s:s + step], host_args)
            outs.append(self.call(*put_sharded(self.mesh, group)))  # dispatched asynchronously
        outs = [jax.tree.map(lambda a: np.asarray(a.addressable_data(0)), o) for o in outs]
        return jax.tree.map(lambda *a: np.concatenate(a), *outs)


def element_map(fn, mesh, chunk: int = DEFAULT_CHUNK) -> ElementMap:
    """`ElementMap` of fn(*per-element args) -> pytree (module docstring).

    Every device runs `vmap(fn)` over exactly `chunk` elements per call and the outputs are
    all-gathered, so the compiled per-device program is the same for any number of devices.
    """
    def local(*args):
        out = jax.vmap(fn)(*args)
        return jax.tree.map(lambda a: jax.lax.all_gather(a, "r", tiled=True), out)

    # check_vma=False: rollout builds its scan carry from constants (replicated), inputs vary per device
    call = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=P("r"), out_specs=P(), check_vma=False))
    return ElementMap(call, mesh, chunk)
