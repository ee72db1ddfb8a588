"""Every pytest process runs JAX on the devices it has at start: one XLA:CPU device (unless XLA_FLAGS
says otherwise). Without this, whether a worker got one device or one per core depended on which
test happened to run first in it (`tune`, `study` and the CLI commands ask for one per core, an
effect only before JAX starts); with two, every in-process tuning compiles each program once per
device and pads its realizations to a multiple of 2 x chunk, on a machine whose cores the parallel
workers already keep busy. Results do not depend on the number of devices; that is tested where it
is the point, in subprocesses that ask for 2 or 4 (test_robust_tuning.py, test_robustness.py,
test_bench.py)."""
import os
import shutil
import tempfile

# One persistent compilation cache for the whole run, new for each run: the xdist workers, the notebook
# kernels and the CLI child processes inherit it, so a program one of them compiled (same HLO, same
# options) is loaded by the others rather than compiled again (docs/performance.md, "The test suite").
# Set JAX_COMPILATION_CACHE_DIR to use a cache of your own (then it is kept).
_CACHE_CREATED = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # in the controller (or a single process): workers inherit it
    _CACHE_CREATED = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxslider-tests-jax-cache-")

import jaxslider  # noqa: F401  first: it puts its loop option in XLA_FLAGS, which XLA reads when JAX starts
import jax

jax.devices()  # start JAX now: later requests for more CPU devices have no effect in this process


# Seconds each file took on this 2-core machine (`pytest --durations=0`, sum of its tests' setup,
# call and teardown, at b605a29; approximate, compile-bound). The parallel workers take whole files
# (--dist loadfile) in the collection order (--no-loadscope-reorder), and this puts the heaviest
# first (longest processing time first): otherwise xdist orders files by their number of tests, which
# left the 3-test notebook file (120 s) and the 1-test identify notebook (60 s) to run last, on one
# worker, while the other had nothing left. A file not listed counts 0 and keeps its place after these.
FILE_SECONDS = {
    "test_tuning.py": 167, "test_robust_tuning.py": 144, "test_notebooks.py": 122, "test_study.py": 79,
    "test_realtime.py": 69, "test_notebook_identify.py": 58, "test_robustness.py": 55, "test_loop.py": 38,
    "test_fuzz.py": 36, "test_observers.py": 35, "test_identify.py": 34,
    "test_export_c.py": 29, "test_excite.py": 28, "test_lbfgs.py": 28, "test_plant.py": 21,
    "test_ideal_model.py": 18, "test_stage.py": 13, "test_cli_simulate.py": 11, "test_reference.py": 10,
    "test_kernel.py": 9, "test_cli_export.py": 9, "test_explore.py": 20,
}


def pytest_unconfigure(config):
    if _CACHE_CREATED is not None:
        shutil.rmtree(_CACHE_CREATED, ignore_errors=True)


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))  # stable: each file keeps its order
