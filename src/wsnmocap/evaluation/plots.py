"""Figures of an evaluation (matplotlib, Agg backend, PNG).

* :func:`plot_rmse_vs_loss` — total and post-gap RMSE against the measured
  loss rate, one line per method, for one group;
* :func:`plot_event_curves` — the error around loss events, averaged over all
  events, one line per method, with the lossless filter's error at the same
  samples;
* :func:`plot_heatmap` — a sweep metric over two grid axes.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from pathlib import Path

import numpy as np

__all__ = ["plot_rmse_vs_loss", "plot_event_curves", "plot_heatmap"]


def _f(v) -> float:
    """Float of a table value; None (as read back from JSON) is NaN."""
    return math.nan if v is None else float(v)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _styles(labels):
    plt = _plt()
    cmap = plt.get_cmap("tab10" if len(labels) <= 10 else "tab20")
    marks = "osD^vP*Xh<>"
    return {lb: (cmap(i % cmap.N), marks[i % len(marks)]) for i, lb in enumerate(labels)}


def plot_rmse_vs_loss(group_rows, path, group: str = "all_trials", labels=None, title: str | None = None,
                      dpi: int = 110) -> Path:
    """Total and post-gap RMSE vs measured loss rate (percent of packets), one line per method."""
    plt = _plt()
    rows = [r for r in group_rows if r["group"] == group]
    labels = labels or list(OrderedDict.fromkeys(r["label"] for r in rows))
    sty = _styles(labels)
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 4.4))
    for ax, (metric, name) in zip(axes, (("total_rmse_deg", "total RMSE"), ("post_gap_rmse_deg", "post-gap RMSE (2 s)"))):
        for lb in labels:
            pts = sorted((100.0 * _f(r["loss_rate"]), _f(r[metric])) for r in rows if r["label"] == lb
                         and math.isfinite(_f(r["loss_rate"])) and math.isfinite(_f(r[metric])))
            if not pts:
                continue
            x, y = zip(*pts)
            col, mk = sty[lb]
            ax.plot(x, y, marker=mk, color=col, label=lb, lw=1.4, ms=5)
        ax.set_xlabel("measured packet loss [%]")
        ax.set_ylabel(f"{name} [deg]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(name)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8, loc="center left", bbox_to_anchor=(0.83, 0.5), frameon=False)
    fig.suptitle(title or f"RMSE vs loss rate, group {group} (0 % = the same filter without loss)")
    fig.tight_layout(rect=(0, 0, 0.83, 1))
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_event_curves(curves, path, profile: str, labels=None, title: str | None = None, dpi: int = 110,
                      mean_gap_s: float | None = None) -> Path:
    """Mean total error vs time from the first sample received after a gap, one line per method."""
    plt = _plt()
    rows = [c for c in curves if c["profile"] == profile]
    labels = labels or [c["label"] for c in rows]
    sty = _styles(labels)
    fig, ax = plt.subplots(figsize=(10.5, 4.6))
    ll_drawn = False
    for c in rows:
        if c["label"] not in labels:
            continue
        t = np.array(c["t"])
        col, _ = sty[c["label"]]
        ax.plot(t, np.array([_f(v) for v in c["error_deg"]]), color=col, lw=1.5, label=c["label"])
        if not ll_drawn:
            ax.plot(t, np.array([_f(v) for v in c["lossless_deg"]]), color="0.3", ls="--", lw=1.2,
                    label="same filter, no loss")
            ll_drawn = True
    ax.axvline(0.0, color="k", lw=0.8)
    if mean_gap_s:
        ax.axvspan(-mean_gap_s, 0.0, color="0.85", alpha=0.6, label=f"mean gap ({mean_gap_s:.2f} s)")
    ax.set_xlabel("time from the first sample received after a gap [s]")
    ax.set_ylabel("mean total error [deg]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    ax.set_title(title or f"error around loss events, {profile}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_heatmap(rows, path, x: str, y: str, metric: str = "post_gap_rmse_deg", title: str | None = None,
                 dpi: int = 110) -> Path:
    """Heat map of ``metric`` over grid axes ``x`` × ``y`` (rows carry ``point`` dicts); the best cell marked."""
    plt = _plt()
    xs = sorted({r["point"][x] for r in rows})
    ys = sorted({r["point"][y] for r in rows})
    grid = np.full((len(ys), len(xs)), np.nan)
    for r in rows:
        grid[ys.index(r["point"][y]), xs.index(r["point"][x])] = _f(r[metric])
    fig, ax = plt.subplots(figsize=(max(6.0, 2.2 + 0.9 * len(xs)), max(3.2, 1.4 + 0.7 * len(ys))))
    im = ax.imshow(grid, origin="lower", cmap="viridis_r", aspect="auto")
    fig.colorbar(im, ax=ax, label=f"{metric} [deg]")
    ax.set_xticks(range(len(xs)), [format(v, "g") if isinstance(v, float) else str(v) for v in xs])
    ax.set_yticks(range(len(ys)), [format(v, "g") if isinstance(v, float) else str(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    finite = np.isfinite(grid)
    if finite.any():
        bi = np.unravel_index(np.nanargmin(grid), grid.shape)
        lo, hi = np.nanmin(grid), np.nanmax(grid)
        for i in range(len(ys)):
            for j in range(len(xs)):
                if finite[i, j]:
                    dark = (grid[i, j] - lo) > 0.5 * (hi - lo)
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8,
                            color="white" if dark else "black", fontweight="bold" if (i, j) == bi else "normal")
    ax.set_title(title or metric, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
