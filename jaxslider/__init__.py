"""jaxslider: differentiable simulation of a linear-motor stage under sliding mode control
with a Kernel LMS uncertainty observer (MDPI 2024, "Perfect Tracking Control of Linear Sliders...").

Float64 is enabled on import: positions are ~1e-3 m and errors ~1e-8 m. XLA:CPU is asked to
compile each simulation loop as one function (`xla_flags`: ~3x faster rollouts).
"""
import warnings

from .xla_flags import apply_small_loop_threshold, jax_started

if apply_small_loop_threshold() and jax_started():
    warnings.warn("jaxslider: JAX started before `import jaxslider`, so XLA never read its loop option "
                  "(jaxslider/xla_flags.py) and rollouts run ~3x slower in this process; import jaxslider "
                  "(or tuning) before any JAX work, e.g. restart the notebook kernel", stacklevel=2)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from .controller import ControllerConfig  # noqa: E402
from .gains import Gains, make_gains  # noqa: E402
from .plant import PlantParams  # noqa: E402
from .presets import get_preset  # noqa: E402
from .reference import Reference  # noqa: E402
from .loop import RolloutError, SimConfig, Trajectory, rollout, simulate  # noqa: E402

__version__ = "0.1.0"
__all__ = ["ControllerConfig", "Gains", "make_gains", "PlantParams", "get_preset", "Reference",
           "RolloutError", "SimConfig", "Trajectory", "rollout", "simulate", "__version__"]
