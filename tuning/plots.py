"""Figures of a tuning run: loss and gains per iteration."""
from __future__ import annotations

import math

import numpy as np

from .autotune import History


def plot_history(history: History, path=None, free=None, title: str = "", explored: dict | None = None):
    """Three panels: (a) training and validation loss, (b) each tuned gain relative to its start
    (log scale), (c) global norm of the z-gradient before clipping. Returns the matplotlib Figure;
    saves it (PNG) to `path` (a file name or a binary file object) if given.

    free: names of the gains to draw in (b) (default: those that changed during the run).
    explored: the CMA-ES phase's record (`TuneResult.explored`): its best training risk per
    generation g is drawn in (a) at iteration g - G (the start's at -G), up to the gradient's 0.
    """
    import matplotlib.pyplot as plt  # no backend switch: a notebook keeps showing figures

    it = np.asarray(history.iteration)
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5), constrained_layout=True)
    a = ax[0]
    a.semilogy(it, history.train_loss, color="tab:blue", lw=1.2, label="training")
    v = np.asarray(history.val_loss)
    ok = np.isfinite(v)
    a.semilogy(it[ok], v[ok], color="tab:red", lw=1.2, label="validation")
    if ok.any():
        b = int(np.argmin(np.where(ok, v, np.inf)))
        a.plot(it[b], v[b], "o", color="tab:red", ms=6, mfc="none", label=f"best (iteration {it[b]})")
    trace = (explored or {}).get("trace") or []
    if trace:
        g = len(trace)
        a.semilogy(np.arange(-g, 1), [explored["start_risk"], *trace], color="tab:green", lw=1.2,
                   drawstyle="steps-post", label=f"CMA-ES phase: best training risk ({g} generations)")
        a.axvline(0, color="tab:gray", lw=0.6, ls=":")
    a.set(xlabel="iteration" + (" (< 0: CMA-ES generations)" if trace else ""), ylabel="loss", title="(a) loss")
    a.legend(fontsize=8)
    a = ax[1]
    names = free if free is not None else [k for k, x in history.gains.items() if len(x) and np.ptp(x) > 0]
    cmap = plt.get_cmap("tab20")
    for j, name in enumerate(names):
        x = np.asarray(history.gains[name])
        if len(x) == 0 or x[0] == 0 or not math.isfinite(x[0]):
            continue
        a.semilogy(it, np.abs(x / x[0]), lw=1.0, color=cmap(j % 20), label=name)
    a.set(xlabel="iteration", ylabel="gain / start", title="(b) tuned gains, relative to the start")
    if names:
        a.legend(fontsize=7, ncol=2)
    a = ax[2]
    a.semilogy(it, np.maximum(np.asarray(history.grad_norm), 1e-300), color="tab:gray", lw=1.0)
    a.set(xlabel="iteration", ylabel="|grad_z loss|", title="(c) gradient norm (unconstrained coordinates)")
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=110, format="png")
        plt.close(fig)
    return fig
