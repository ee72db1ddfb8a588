"""Gradient-based tuning of the controller gains.

    job.py           `tune(...)`: the whole `jaxslider tune` job in one call (report, plot, save)
    autotune.py      the tuner: optax in unconstrained coordinates, restarts, stages, validation
    objective.py     the loss of one realization: tracking RMS plus penalties; the quantiser model
    risk.py          risk over realizations (mean, CVaR, worst) and requirements (augmented Lagrangian)
    realizations.py  training, validation and held-out realizations from the uncertainty spec
    parallel.py      realizations sharded over devices, bit for bit independent of their number
    checkpoint.py    the resumable checkpoint file
    plots.py         the tuning history
"""
from .job import TuneReport, tune  # noqa: F401
