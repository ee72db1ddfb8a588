"""Per-realization work sharded over devices, with results that do not depend on their number.

    mesh = make_mesh(n_devices(args.devices))             # 1-D mesh 'r' (jaxslider.robustness)
    f = element_map(fn, mesh, chunk=4)                    # fn(gains, plant, key) -> pytree
    out = f(gains_e, plants_e, keys_e)                    # numpy, every leaf (E, ...), E = padded(n, ...)

The E elements are cut into slices of `chunk`; slice s runs on device s mod D as one call of a
single-device program, `jit(vmap(fn))` over exactly `chunk` elements, the same program on every
device (one host thread per local device dispatches its slices, so the devices run at once; each
device compiles it once). The chunk size is fixed, not derived from E / devices, so every element
is computed by the same compiled code whatever the number of devices, and every reduction (the
risk, the mean gradient) runs afterwards on the same gathered array, in a program of its own:
1 and N devices give the same results bit for bit. (A `shard_map` over a mesh of N devices does
not, for the gradient: its backward pass, partitioned for N devices, rounds differently in the
last bits from the one-device program; a `lax.map` over each device's share neither: XLA compiles
a one-trip loop differently.) Across hosts each process runs the slices of its own devices and
`multihost_utils.process_allgather` exchanges them. Elements beyond the real count are padding
(copies of element 0) and are sliced off.

On CPU, XLA runs one device's loop on one thread; `request_cpu_devices` makes one CPU device per
core (before JAX starts), as `jaxslider robustness --devices auto` does.
"""
from __future__ import annotations

import concurrent.futures
import os

import jax
import numpy as np

from jaxslider.robustness import cpu_cores, make_mesh  # noqa: F401  (re-exported)

DEFAULT_CHUNK = 4  # elements per vmap: 4 float64 lanes of AVX2


def request_cpu_devices(devices) -> None:
    """Ask XLA:CPU for one device per core ('auto') or N devices (at most one per core), if JAX has not started and
    XLA_FLAGS does not fix their number. No effect on GPUs; harmless once JAX has started."""
    if devices in (None, "", 1, "1"):
        return
    n = cpu_cores() if devices == "auto" else min(int(devices), cpu_cores())  # more threads than cores: no gain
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


class ElementMap:
    """fn over E elements in slices of `chunk`, slice s on device s mod D (`element_map`)."""

    def __init__(self, fn, mesh, chunk: int):
        self.call = jax.jit(jax.vmap(fn))  # one single-device program, the same on every device
        self.devices = tuple(mesh.devices.flat)
        self.mesh, self.chunk = mesh, chunk
        self._pool = None

    def _slices_of(self, process: int, n_slices: int) -> list:
        D = len(self.devices)
        return [s for s in range(n_slices) if self.devices[s % D].process_index == process]

    def __call__(self, *host_args):
        """fn applied to every element of host (numpy) pytrees with a leading axis E, a multiple of
        devices x chunk; returns numpy outputs with a leading axis E."""
        n = jax.tree.leaves(host_args)[0].shape[0]
        c, D = self.chunk, len(self.devices)
        n_slices = n // c

        def run(s):
            dev = self.devices[s % D]
            part = jax.tree.map(lambda a: jax.device_put(np.asarray(a)[s * c:(s + 1) * c], dev), host_args)
            return jax.tree.map(np.asarray, self.call(*part))

        mine = self._slices_of(jax.process_index(), n_slices)
        if self._pool is None:  # one thread per local device: their slices (and first compilations) overlap
            n_local = sum(d.process_index == jax.process_index() for d in self.devices)
            self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=n_local)
        outs = dict(zip(mine, self._pool.map(run, mine)))
        if jax.process_count() > 1:  # every process has the same number of slices (n_slices is a multiple of D)
            from jax.experimental import multihost_utils
            stacked = jax.tree.map(lambda *a: np.stack(a), *[outs[s] for s in mine])
            every = multihost_utils.process_allgather(stacked)  # (processes, slices each, chunk, ...)
            outs = {}
            for p in range(jax.process_count()):
                for k, s in enumerate(self._slices_of(p, n_slices)):
                    outs[s] = jax.tree.map(lambda a: np.asarray(a)[p, k], every)
        return jax.tree.map(lambda *a: np.concatenate(a), *[outs[s] for s in range(n_slices)])


def element_map(fn, mesh, chunk: int = DEFAULT_CHUNK) -> ElementMap:
    """`ElementMap` of fn(*per-element args) -> pytree (module docstring)."""
    return ElementMap(fn, mesh, chunk)
