"""The robustness figures' axes are readable: on the CDF's log axis no two tick labels overlap, for a
narrow (under two decades, where matplotlib's default also labels the minor ticks) and a wide range."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxslider.robustness_plots import cdf_plot  # noqa: E402


def _report(lo, hi):
    rms = np.geomspace(lo, hi, 50)  # [m]
    c = dict(rms_cdf=dict(p=list(np.linspace(0.02, 1.0, 50)), rms=list(rms)), diverged_fraction=0.0)
    return dict(configurations={"a": c, "b": {**c, "rms_cdf": dict(p=c["rms_cdf"]["p"], rms=list(rms * 1.3))}})


@pytest.mark.parametrize("lo, hi", [(3e-9, 60e-9), (2.5e-9, 75e-9), (1.2e-9, 1.9e-9), (1e-9, 1e-4)])
def test_cdf_tick_labels_do_not_overlap(lo, hi):
    fig, ax = plt.subplots(figsize=(4.5, 6))
    cdf_plot(ax, _report(lo, hi))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    x0, x1 = ax.get_xlim()
    labels = [t for t in ax.get_xticklabels(which="both") if t.get_visible() and t.get_text()
              and x0 <= t.get_position()[0] <= x1]
    boxes = [t.get_window_extent(renderer) for t in labels]
    plt.close(fig)
    assert len(labels) >= 2, [t.get_text() for t in labels]
    clashes = [(labels[i].get_text(), labels[j].get_text()) for i in range(len(boxes)) for j in range(i + 1, len(boxes))
               if boxes[i].overlaps(boxes[j])]
    assert not clashes, clashes
