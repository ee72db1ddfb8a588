"""Figures: the reproduction of the paper's Figure 5."""
from __future__ import annotations

import numpy as np

from .loop import Trajectory


def figure5(with_comp: Trajectory, without_comp: Trajectory, path=None, title: str = ""):
    """Figure 5's four panels: (a) position, (b) voltage, (c) tracking error with and without
    compensation, (d) command force against the uncertainty. Returns the matplotlib Figure;
    saves it to `path` if given."""
    import matplotlib.pyplot as plt  # no backend switch: a notebook keeps showing figures

    fig, ax = plt.subplots(2, 2, figsize=(12, 7.5), constrained_layout=True)
    t = np.asarray(with_comp.t)
    mm, um = 1e3, 1e6
    a = ax[0, 0]
    a.plot(t, np.asarray(with_comp.r) * mm, "k--", lw=2.0, label="reference r")
    a.plot(t, np.asarray(without_comp.y) * mm, color="tab:blue", lw=1.2, label="y, without compensation")
    a.plot(t, np.asarray(with_comp.y) * mm, color="tab:red", lw=1.0, ls=":", label="y, with compensation")
    a.set(xlabel="time [s]", ylabel="position [mm]", title="(a) stage position")
    a.legend(loc="upper right", fontsize=8)
    a = ax[0, 1]
    a.plot(t, np.asarray(without_comp.u), color="tab:blue", lw=1.0, label="without compensation")
    a.plot(t, np.asarray(with_comp.u), color="tab:red", lw=0.8, alpha=0.8, label="with compensation")
    a.set(xlabel="time [s]", ylabel="coil voltage u [V]", title="(b) input voltage")
    a.legend(loc="upper right", fontsize=8)
    a = ax[1, 0]
    a.plot(t, (np.asarray(without_comp.y) - np.asarray(without_comp.r)) * um, color="tab:blue", lw=1.0,
           label="without compensation")
    a.plot(t, (np.asarray(with_comp.y) - np.asarray(with_comp.r)) * um, color="tab:red", lw=0.8,
           label="with compensation")
    a.set(xlabel="time [s]", ylabel="tracking error y - r [µm]", title="(c) tracking error")
    a.legend(loc="upper right", fontsize=8)
    a = ax[1, 1]
    a.plot(t, np.asarray(with_comp.f_u) * 1e3, color="tab:green", lw=1.0, label="command force f_u")
    a.plot(t, np.asarray(with_comp.delta) * 1e3, color="tab:purple", lw=0.8, label="uncertainty Δ (true)")
    a.plot(t, np.asarray(with_comp.delta_hat) * 1e3, color="tab:orange", lw=1.0, ls="--", label="estimate Δ̂")
    a.set(xlabel="time [s]", ylabel="force [mN]", title="(d) command force vs. uncertainty")
    a.legend(loc="upper right", fontsize=8)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig
