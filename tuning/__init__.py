"""Gradient-based tuning of the controller gains (issue #3).

    objective.py  the loss: tracking RMS over uncertainty realizations, plus penalties
    sampling.py   the realizations: perturbed plants and sensor-noise keys
    autotune.py   the tuner: optax in unconstrained coordinates, validation, checkpoints
    plots.py      the tuning history
"""
