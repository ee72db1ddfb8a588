"""Figures of a robustness report (the JSON dict of `robustness.run_study`).

    figure(report, "study.png")                  # the three panels side by side
    cdf_plot(ax, report); envelope_plot(ax, report); sensitivity_plot(ax, report)

Everything is drawn from the report alone, so a saved report.json can be re-plotted.
"""
from __future__ import annotations

import numpy as np


def _configs(report):
    return [(name, c) for name, c in report["configurations"].items() if "same_as" not in c]


def _colours(n):
    import matplotlib.pyplot as plt
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _subtitle(report) -> str:
    return (f"{report['count']} realizations, seed {report['seed']}, {report['sampling']} sampling, "
            f"{report['duration_s']:g} s runs")


def cdf_plot(ax, report) -> None:
    """Empirical CDF of the tracking RMS per configuration (diverged realizations excluded)."""
    for (name, c), col in zip(_configs(report), _colours(len(report["configurations"]))):
        rms = np.asarray(c["rms_cdf"]["rms"], float)
        if rms.size == 0:
            continue
        p = np.asarray(c["rms_cdf"]["p"], float) * (1.0 - c["diverged_fraction"])
        div = f", {100 * c['diverged_fraction']:.1f} % diverged" if c["diverged_fraction"] else ""
        ax.step(rms * 1e9, p, where="post", color=col, label=f"{name}{div}")
    ax.set_xscale("log")
    ax.set_xlabel("tracking RMS |y - r| [nm]")
    ax.set_ylabel("fraction of realizations")
    ax.set_ylim(0, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("CDF of tracking RMS")


def envelope_plot(ax, report, names=None) -> None:
    """Median and 5-95 % band of the signed error y - r over time, per configuration."""
    cols = _colours(len(report["configurations"]))
    for (name, c), col in zip(_configs(report), cols):
        if names is not None and name not in names:
            continue
        env = c["envelope"]
        t = np.asarray(env["t"], float)
        f = lambda k: np.asarray([np.nan if v is None else v for v in env[k]], float) * 1e9
        ax.fill_between(t, f("p5"), f("p95"), color=col, alpha=0.2, linewidth=0)
        ax.plot(t, f("p50"), color=col, linewidth=1.2, label=f"{name} (median, 5-95 % band)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error y - r [nm] (symlog)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("Error envelope over time")


def sensitivity_plot(ax, report) -> None:
    """Spearman rank correlation of the tracking RMS with each sampled parameter, per configuration."""
    configs = _configs(report)
    params = list(report["spec"]["params"])
    if not params:
        ax.text(0.5, 0.5, "no sampled parameters", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return
    cols = _colours(len(report["configurations"]))
    h = 0.8 / max(len(configs), 1)
    y = np.arange(len(params))
    for j, ((name, c), col) in enumerate(zip(configs, cols)):
        rho = [c["sensitivity"].get(p) for p in params]
        rho = np.asarray([np.nan if r is None else r for r in rho], float)
        ax.barh(y + (j - (len(configs) - 1) / 2) * h, rho, height=h, color=col, label=name)
    ax.set_yticks(y, params, fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_xlim(-1, 1)
    ax.set_xlabel("Spearman rank correlation with tracking RMS [-]")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("Sensitivity of RMS to each parameter")


def save(fig, f) -> None:
    fig.savefig(f, format="png", dpi=110)


def figure(report, f, title: str | None = None) -> None:
    """The three panels in one PNG, written to the file object or path f."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n_params = len(report["spec"]["params"])
    fig, axes = plt.subplots(1, 3, figsize=(18, max(5.0, 1.8 + 0.28 * n_params)),
                             gridspec_kw={"width_ratios": [1, 1.3, 1]})
    cdf_plot(axes[0], report)
    envelope_plot(axes[1], report)
    sensitivity_plot(axes[2], report)
    fig.suptitle(f"{title or 'jaxslider robustness'}: {_subtitle(report)}", fontsize=11)
    fig.tight_layout()
    save(fig, f)
    plt.close(fig)


def single(report, which: str, f, names=None, title: str | None = None) -> None:
    """One panel ('cdf', 'envelope' or 'sensitivity') as its own PNG (for docs/img)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n_params = len(report["spec"]["params"])
    size = {"cdf": (6.4, 4.2), "envelope": (8.0, 4.2), "sensitivity": (6.4, max(4.2, 1.5 + 0.3 * n_params))}[which]
    fig, ax = plt.subplots(figsize=size)
    if which == "cdf":
        cdf_plot(ax, report)
    elif which == "envelope":
        envelope_plot(ax, report, names)
    else:
        sensitivity_plot(ax, report)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save(fig, f)
    plt.close(fig)
