"""jaxslider: differentiable simulation of a linear-motor stage under sliding mode control
with a Kernel LMS uncertainty observer (MDPI 2024, "Perfect Tracking Control of Linear Sliders...").

Float64 is enabled on import: positions are ~1e-3 m and errors ~1e-8 m.
"""
import jax

jax.config.update("jax_enable_x64", True)

from .controller import ControllerConfig  # noqa: E402
from .gains import Gains, make_gains  # noqa: E402
from .plant import PlantParams  # noqa: E402
from .presets import get_preset  # noqa: E402
from .reference import Reference  # noqa: E402
from .simulate import RolloutError, SimConfig, Trajectory, rollout, simulate  # noqa: E402

__version__ = "0.1.0"
__all__ = ["ControllerConfig", "Gains", "make_gains", "PlantParams", "get_preset", "Reference",
           "RolloutError", "SimConfig", "Trajectory", "rollout", "simulate", "__version__"]
