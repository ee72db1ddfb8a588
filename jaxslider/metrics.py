"""Scalar summaries of a trajectory."""
from __future__ import annotations

import numpy as np

from .loop import Trajectory


def summary(traj: Trajectory, skip: int = 1) -> dict:
    """RMS and max of y - r after the first `skip` periods [m], max |u| [V] over the run."""
    e = np.asarray(traj.y)[skip:] - np.asarray(traj.r)[skip:]
    return {"rms_error": float(np.sqrt(np.mean(e**2))), "max_error": float(np.max(np.abs(e))),
            "max_abs_u": float(np.max(np.abs(np.asarray(traj.u))))}
