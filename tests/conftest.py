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
    # every program, not only those compiling in over 1 s (JAX's default): a tuning has ~35 of them below
    # that, ~3 s in all; a process that finds them all cached tunes in 21 s instead of 24 s (a quick tune)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jaxslider  # noqa: F401  first: it puts its loop option in XLA_FLAGS, which XLA reads when JAX starts
import jax

jax.devices()  # start JAX now: later requests for more CPU devices have no effect in this process


# Seconds each file took on this 2-core machine (`pytest --durations=0`, sum of its tests' setup,
# call and teardown, on the AMD machine of 2026-12-24, at a747290: 1007 s in all; approximate, compile-bound). The parallel workers
# take whole files (--dist loadfile) in the collection order (--no-loadscope-reorder), and this puts the
# heaviest first (longest processing time first): otherwise xdist orders files by their number of tests,
# which left the notebook files to run last, on one worker, while the other had nothing left. A file not
# listed counts 0 and keeps its place after these. test_notebooks.py comes after test_tuning.py: the
# autotune notebook's quick tunings are test_tuning.py's CLI runs (CLI_TUNE), whose programs it then finds
# in the shared cache (58 s in the suite; 150 s with its former quick budget, which shared nothing).
FILE_SECONDS = {
    "test_robust_tuning.py": 195, "test_tuning.py": 152, "test_realtime.py": 82, "test_study.py": 81,
    "test_robustness.py": 67, "test_fuzz.py": 62, "test_gauss_newton.py": 47, "test_identify.py": 41,
    "test_notebooks.py": 39, "test_loop.py": 28, "test_stress.py": 26, "test_export_c.py": 23,
    "test_observers.py": 22, "test_excite.py": 19, "test_plant.py": 17, "test_ideal_model.py": 16,
    "test_cli_export.py": 13, "test_cli_simulate.py": 12, "test_lbfgs.py": 10, "test_stage.py": 9,
    "test_reference.py": 8, "test_kernel.py": 6, "test_baseline.py": 6, "test_xla_flags.py": 6, "test_bad_input.py": 6,
}


def pytest_unconfigure(config):
    if _CACHE_CREATED is not None:
        shutil.rmtree(_CACHE_CREATED, ignore_errors=True)


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))  # stable: each file keeps its order
