"""The loop option jaxslider puts in XLA_FLAGS on import (jaxslider/xla_flags.py), and its warning when
JAX started first and XLA can no longer read it."""
import subprocess
import sys

from jaxslider.xla_flags import OPTION, apply_small_loop_threshold


def test_the_option_is_appended_unless_the_user_set_backend_options_or_opted_out():
    env = {"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}
    assert apply_small_loop_threshold(env)
    assert env["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false --xla_backend_extra_options={OPTION}"
    mine = {"XLA_FLAGS": "--xla_backend_extra_options=foo=1"}
    assert not apply_small_loop_threshold(mine) and mine["XLA_FLAGS"] == "--xla_backend_extra_options=foo=1"
    off = {"JAXSLIDER_SMALL_LOOPS": "0"}
    assert not apply_small_loop_threshold(off) and "XLA_FLAGS" not in off


def _import_jaxslider(before: str) -> subprocess.CompletedProcess:
    env_clear = "import os; os.environ.pop('XLA_FLAGS', None); os.environ.pop('JAXSLIDER_SMALL_LOOPS', None); "
    code = env_clear + before + "import jaxslider, os; print(os.environ['XLA_FLAGS'])"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_importing_jaxslider_after_jax_started_warns_that_the_option_cannot_act():
    late = _import_jaxslider("import jax; jax.devices(); ")
    assert late.returncode == 0, late.stderr
    assert "JAX started before `import jaxslider`" in late.stderr and "~3x slower" in late.stderr
    early = _import_jaxslider("import jax; ")  # imported, not started: XLA reads the flag later
    assert early.returncode == 0, early.stderr
    assert "JAX started" not in early.stderr and OPTION in early.stdout
