"""Figures of a robustness report (the JSON dict of `robustness.run_study`).

    figure(report, "study.png")                  # the three panels side by side
    single(report, "cdf" | "envelope" | "sensitivity", "panel.png")
    cdf_plot(ax, report); envelope_plot(ax, report, name); sensitivity_plot(ax, report)

Everything is drawn from the report alone, so a saved report.json can be re-plotted.
"""
from __future__ import annotations

import numpy as np


def _configs(report):
    return [(name, c) for name, c in report["configurations"].items() if "same_as" not in c]


def _display(report, name: str) -> str:
    """The configuration's name, with those computed as the same configuration ('paper = gaussian')."""
    same = [n for n, c in report["configurations"].items() if c.get("same_as") == name]
    return " = ".join([name, *same])


def _colours(n):
    import matplotlib.pyplot as plt
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _subtitle(report) -> str:
    return (f"{report['count']} realizations, seed {report['seed']}, {report['sampling']} sampling, "
            f"{report['duration_s']:g} s runs")


def cdf_plot(ax, report) -> None:
    """Empirical CDF of the tracking RMS per configuration (diverged realizations excluded)."""
    for (name, c), col in zip(_configs(report), _colours(len(_configs(report)))):
        rms = np.asarray(c["rms_cdf"]["rms"], float)
        if rms.size == 0:
            continue
        p = np.asarray(c["rms_cdf"]["p"], float) * (1.0 - c["diverged_fraction"])
        div = f", {100 * c['diverged_fraction']:.1f} % diverged" if c["diverged_fraction"] else ""
        ax.step(rms * 1e9, p, where="post", color=col, label=f"{_display(report, name)}{div}")
    ax.set_xscale("log")
    lo, hi = ax.get_xlim()
    if hi < 100 * lo:  # under two decades the default labels minor ticks too (2x10^0, 3x10^0, ...), overlapping
        from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
        ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0) if hi >= 5 * lo else np.arange(1.0, 10.0)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("tracking RMS |y - r| [nm]")
    ax.set_ylabel("fraction of realizations")
    ax.set_ylim(0, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("CDF of tracking RMS")


def envelope_plot(ax, report, name: str, colour=None, xlabel: bool = True) -> None:
    """Median and 5-95 % band of the signed error y - r over time for one configuration [nm]."""
    c = report["configurations"][name]
    env = c["envelope"]
    t = np.asarray(env["t"], float)
    f = lambda k: np.asarray([np.nan if v is None else v for v in env[k]], float) * 1e9
    ax.fill_between(t, f("p5"), f("p95"), color=colour, alpha=0.25, linewidth=0, label="5-95 %")
    ax.plot(t, f("p50"), color=colour, linewidth=1.2, label="median")
    ax.axhline(0.0, color="k", linewidth=0.5)
    ax.set_ylabel("y - r [nm]", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(True, alpha=0.3)
    div = f", {100 * c['diverged_fraction']:.1f} % diverged (left out)" if c["diverged_fraction"] else ""
    ax.text(0.01, 0.95, f"{_display(report, name)}{div}", transform=ax.transAxes, fontsize=9, va="top", ha="left",
            bbox=dict(facecolor="white", alpha=0.7, linewidth=0))
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    if xlabel:
        ax.set_xlabel("time [s]")


def envelope_column(fig, spec, report, names=None):
    """One envelope axis per configuration, stacked, sharing the time axis, in a gridspec cell."""
    from matplotlib.gridspec import GridSpecFromSubplotSpec
    configs = [n for n, _ in _configs(report) if names is None or n in names]
    cols = dict(zip([n for n, _ in _configs(report)], _colours(len(report["configurations"]))))
    inner = GridSpecFromSubplotSpec(len(configs), 1, subplot_spec=spec, hspace=0.08)
    axes = []
    for j, name in enumerate(configs):
        ax = fig.add_subplot(inner[j], sharex=axes[0] if axes else None)
        envelope_plot(ax, report, name, cols[name], xlabel=(j == len(configs) - 1))
        if j < len(configs) - 1:
            ax.tick_params(labelbottom=False)
        axes.append(ax)
    if axes:
        axes[0].set_title("Error envelope over time (per time bin, over realizations)")
    return axes


def sensitivity_plot(ax, report) -> None:
    """Spearman rank correlation of the tracking RMS with each sampled parameter, per configuration."""
    configs = _configs(report)
    params = list(report["spec"]["params"])
    if not params:
        ax.text(0.5, 0.5, "no sampled parameters", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return
    cols = _colours(len(configs))
    h = 0.8 / max(len(configs), 1)
    y = np.arange(len(params))
    for j, ((name, c), col) in enumerate(zip(configs, cols)):
        rho = [c["sensitivity"].get(p) for p in params]
        rho = np.asarray([np.nan if r is None else r for r in rho], float)
        ax.barh(y + (j - (len(configs) - 1) / 2) * h, rho, height=h, color=col, label=_display(report, name))
    ax.set_yticks(y, params, fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_xlim(-1, 1)
    ax.set_xlabel("Spearman rank correlation with tracking RMS [-]")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("Sensitivity of RMS to each parameter")


def save(fig, f) -> None:
    fig.savefig(f, format="png", dpi=110)


def figure(report, f=None, title: str | None = None):
    """The three panels: written as PNG to the file object or path f and closed, or (f None) returned
    as a matplotlib Figure (a notebook shows it)."""
    import matplotlib.pyplot as plt  # no backend switch: a notebook keeps showing figures
    n_params = len(report["spec"]["params"])
    n_cfg = len(_configs(report))
    fig = plt.figure(figsize=(18, max(5.5, 1.8 + 0.28 * n_params, 1.0 + 1.3 * n_cfg)))
    gs = fig.add_gridspec(1, 3, width_ratios=[1, 1.3, 1], wspace=0.3)
    cdf_plot(fig.add_subplot(gs[0]), report)
    envelope_column(fig, gs[1], report)
    sensitivity_plot(fig.add_subplot(gs[2]), report)
    fig.suptitle(f"{title or 'jaxslider robustness'}: {_subtitle(report)}", fontsize=11)
    fig.subplots_adjust(left=0.05, right=0.98, top=0.9, bottom=0.1)
    if f is None:
        return fig
    save(fig, f)
    plt.close(fig)
    return None


def single(report, which: str, f, names=None, title: str | None = None, dpi: int = 90) -> None:
    """One panel ('cdf', 'envelope' or 'sensitivity') as its own PNG (for docs/img)."""
    import matplotlib.pyplot as plt  # no backend switch: a notebook keeps showing figures
    n_params = len(report["spec"]["params"])
    n_cfg = len([n for n, _ in _configs(report) if names is None or n in names])
    size = {"cdf": (6.4, 4.2), "envelope": (8.0, 1.0 + 1.25 * n_cfg),
            "sensitivity": (6.4, max(4.2, 1.5 + 0.3 * n_params))}[which]
    fig = plt.figure(figsize=size)
    if which == "cdf":
        ax = fig.add_subplot(111)
        cdf_plot(ax, report)
    elif which == "envelope":
        ax = envelope_column(fig, fig.add_gridspec(1, 1)[0], report, names)[0]
    else:
        ax = fig.add_subplot(111)
        sensitivity_plot(ax, report)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(f, format="png", dpi=dpi)
    plt.close(fig)
