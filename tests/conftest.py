"""Every pytest process runs JAX on the devices it has at start: one XLA:CPU device (unless XLA_FLAGS
says otherwise). Without this, whether a worker got one device or one per core depended on which
test happened to run first in it (`tune`, `study` and the CLI commands ask for one per core, an
effect only before JAX starts); with two, every in-process tuning compiles each program once per
device and pads its realizations to a multiple of 2 x chunk, on a machine whose cores the parallel
workers already keep busy. Results do not depend on the number of devices; that is tested where it
is the point, in subprocesses that ask for 2 or 4 (test_robust_tuning.py, test_robustness.py,
test_bench.py)."""
import jaxslider  # noqa: F401  first: it puts its loop option in XLA_FLAGS, which XLA reads when JAX starts
import jax

jax.devices()  # start JAX now: later requests for more CPU devices have no effect in this process
