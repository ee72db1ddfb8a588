"""XLA:CPU setting for the simulator's loops, applied on `import jaxslider` (before JAX compiles).

A rollout is one `lax.scan` whose body is ~70 small kernels on scalars and 100-vectors. XLA:CPU
runs a loop body kernel by kernel (one thunk each, ~100 ns of dispatch apiece, which is most of a
period's ~9 us) unless the loop is "small": then `SmallWhileLoopHoistingPass` compiles the whole
loop into one function. "Small" is a bytes-accessed estimate below the backend option
``xla_cpu_small_while_loop_byte_threshold`` (default 1024 bytes, far below any rollout). Raising
it makes one `paper` rollout ~3x faster and changes results by rounding only (LLVM contracts
multiply-adds across what were kernel boundaries).

The option can only be given through XLA_FLAGS, which XLA reads once, when the first computation
is compiled; so this module appends it there at import. It does nothing if XLA_FLAGS already
names ``xla_backend_extra_options`` (a user's own choice wins; the value would have to be merged
into theirs) or if ``JAXSLIDER_SMALL_LOOPS=0``; and it cannot act if JAX has started (made its
backends) before jaxslider was imported: then `import jaxslider` warns (`jax_started`).
"""
from __future__ import annotations

import os

# Bytes accessed by a while loop below which XLA:CPU compiles it as one function: above every
# rollout and Monte Carlo chunk of this package (a batched loop still gains: fewer, larger kernels).
SMALL_WHILE_LOOP_BYTES = 1 << 26

OPTION = f"xla_cpu_small_while_loop_byte_threshold={SMALL_WHILE_LOOP_BYTES}"


def apply_small_loop_threshold(environ=os.environ) -> bool:
    """Add the option to XLA_FLAGS in `environ`; True if it is there now because of this call."""
    if environ.get("JAXSLIDER_SMALL_LOOPS", "1").strip() == "0":
        return False
    flags = environ.get("XLA_FLAGS", "")
    if "xla_backend_extra_options" in flags:
        return False
    environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={OPTION}".strip()
    return True


def jax_started() -> bool:
    """True if JAX has made its backends already (so XLA has read XLA_FLAGS); False if it has not, or
    if this JAX does not say (the check uses JAX's internal `backends_are_initialized`)."""
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False
