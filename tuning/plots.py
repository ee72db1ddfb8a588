"""Figures of a tuning run: loss and gains per iteration."""
from __future__ import annotations

import math

import numpy as np

from .autotune import History


def plot_history(history: History, path=None, free=None, title: str = "", explored: dict | None = None,
                 selected: tuple[float, str] | None = None):
    """Three panels: (a) training and validation loss (of the selected restart; with several, every
    restart's validation too, and the best validated among them marked), (b) each tuned gain
    relative to its start (log scale), (c) global norm of the z-gradient before clipping. Returns the matplotlib Figure;
    saves it (PNG) to `path` (a file name or a binary file object) if given.

    free: names of the gains to draw in (b) (default: those that changed during the run).
    explored: the CMA-ES phase's record (`TuneResult.explored`): its best training risk per
    generation g is drawn in (a) at iteration g - G (the start's at -G), up to the gradient's 0.
    selected: (validation risk, how) of gains selected off the history (a corner-stable iterate, the
    repair pass, the boundary search): a dashed line at that risk in (a), labelled `how`.
    """
    import matplotlib.pyplot as plt  # no backend switch: a notebook keeps showing figures

    it = np.asarray(history.iteration)
    fig, ax = plt.subplots(1, 3, figsize=(15, 6), constrained_layout=True)
    a = ax[0]
    a.semilogy(it, history.train_loss, color="tab:blue", lw=1.2, label="training")
    v = np.asarray(history.val_loss)
    ok = np.isfinite(v)
    v_all = np.asarray(history.val_loss_all, np.float64).reshape(len(it), -1)
    multi = v_all.shape[1] > 1
    a.semilogy(it[ok], v[ok], color="tab:red", lw=1.2,
               label="validation" + (" (the selection's restart)" if multi else ""))
    for j in range(v_all.shape[1] if multi else 0):  # every restart's validation, and the best among them
        o = np.isfinite(v_all[:, j])
        a.semilogy(it[o], v_all[o, j], color="tab:red", lw=0.6, alpha=0.35,
                   label="validation, each restart" if j == 0 else None)
    cand = v_all if multi else v[:, None]
    fin = np.isfinite(cand)
    if fin.any():
        k, r = np.unravel_index(int(np.argmin(np.where(fin, cand, np.inf))), cand.shape)
        a.plot(it[k], cand[k, r], "o", color="tab:red", ms=6, mfc="none",
               label=f"best validated (iteration {it[k]}" + (f", restart {r})" if multi else ")"))
    if selected is not None:
        a.axhline(selected[0], color="tab:red", lw=0.9, ls="--", label=f"selected: {selected[1]}")
    trace = (explored or {}).get("trace") or []
    if trace:
        g, n, k = len(trace), explored.get("islands", 1), explored.get("scout", 0)
        how = f"{n} islands x {k} generations, then {g - k}" if n > 1 and k else f"{g} generations"
        a.semilogy(np.arange(-g, 1), [explored["start_risk"], *trace], color="tab:green", lw=1.2,
                   drawstyle="steps-post", label=f"CMA-ES phase: best training risk ({how})")
        a.axvline(0, color="tab:gray", lw=0.6, ls=":")
    a.set(xlabel="iteration" + (" (< 0: CMA-ES generations)" if trace else ""), ylabel="loss", title="(a) loss")
    a.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16))  # below: inside it hid the traces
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
        a.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    a = ax[2]
    a.semilogy(it, np.maximum(np.asarray(history.grad_norm), 1e-300), color="tab:gray", lw=1.0)
    a.set(xlabel="iteration", ylabel="|grad_z loss|", title="(c) gradient norm (unconstrained coordinates)")
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=110, format="png")
        plt.close(fig)
    return fig
