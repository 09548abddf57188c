"""Figures of the experiments, drawn with matplotlib's Agg canvas (no pyplot, no display needed).

Each function writes one PNG and returns its path. Colours follow the
paper's Figs. 6–8: humerus pitch red, forearm pitch blue, elbow angle black.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["method_figure", "elbow_error_figure", "section2_figure", "figure_name"]

_LOST_COLOUR = "#f4b6b6"


def figure_name(key: str) -> str:
    """File name of method ``key``'s figure (``+`` is not kept in file names)."""
    return "elbow_" + key.replace("+", "_plus_").replace(" ", "_") + ".png"


def _new_figure(width: float, height: float, rows: int = 1):
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _shade_gaps(ax, t, events, dt, label: str | None) -> None:
    for i, ev in enumerate(events):
        start = t[ev.start] - 0.5 * dt
        end = (t[ev.next_received] if ev.next_received is not None else t[-1] + dt) - 0.5 * dt
        ax.axvspan(start, end, color=_LOST_COLOUR, alpha=0.6, lw=0, label=label if i == 0 else None)


def _sample_axis(ax, rate: float) -> None:
    sec = ax.secondary_xaxis("top", functions=(lambda s: s * rate, lambda n: n / rate))
    sec.set_xlabel("sample")


def method_figure(result, key: str, path, dpi: int = 110) -> Path:
    """Humerus pitch, forearm pitch and elbow angle (deg) of method ``key`` versus time."""
    run = result.methods[key]
    row = result.row(key)
    t = result.t
    fig, (ax,) = _new_figure(8.0, 4.6)
    _shade_gaps(ax, t, result.events, result.dt, "humerus packets lost")
    ax.plot(t, np.degrees(result.truth["pitch_humerus"]), color="0.55", ls=":", lw=1.2, label="ideal humerus/forearm pitch")
    ax.plot(t, np.degrees(run.pitch["humerus"]), color="tab:red", lw=1.6, label="humerus pitch")
    ax.plot(t, np.degrees(run.pitch["forearm"]), color="tab:blue", lw=1.2, label="forearm pitch")
    ax.plot(t, np.degrees(run.elbow), color="black", lw=1.6, label="elbow angle (pitch difference)")
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (deg)")
    ax.set_xlim(t[0], t[-1])
    # Headroom above the traces for the summary box, so it never hides the error peak.
    traces = np.concatenate([np.degrees(run.pitch["humerus"]), np.degrees(run.pitch["forearm"]), np.degrees(run.elbow)])
    lo, hi = np.nanmin(traces), np.nanmax(traces)
    ax.set_ylim(lo - 0.04 * (hi - lo), hi + 0.22 * (hi - lo))
    _sample_axis(ax, result.rate)
    ax.set_title(f"{run.label}\n90° arm extension, humerus loss: {result.profile}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    peak_after = row["peak_after_loss_deg"]
    text = f"peak elbow error {row['peak_elbow_error_deg']:.1f}°"
    if np.isfinite(peak_after):
        text += f" (after loss {peak_after:.1f}°)"
    text += f"\nerror > {result.settings['threshold_deg']:g}° for {row['time_above_threshold_s']:.2f} s"
    if np.isfinite(row["recovery_time_s"]):
        text += f", recovered {row['recovery_time_s']:.2f} s after the gap"
    ax.text(0.01, 0.97, text, transform=ax.transAxes, va="top", fontsize=8,
            bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


def elbow_error_figure(result, path, dpi: int = 110) -> Path:
    """Elbow-angle error (deg) of every method on one plot."""
    t = result.t
    fig, (ax,) = _new_figure(8.0, 4.6)
    _shade_gaps(ax, t, result.events, result.dt, "humerus packets lost")
    thr = result.settings["threshold_deg"]
    ax.axhspan(-thr, thr, color="0.9", lw=0, label=f"±{thr:g}°")
    cmap = {k: c for k, c in zip(result.methods, _palette(len(result.methods)))}
    for key, run in result.methods.items():
        style = dict(lw=2.0) if key in ("hold", "slerp", "single-frame") else dict(lw=1.0, alpha=0.85)
        ax.plot(t, np.degrees(run.elbow_error), color=cmap[key], label=key, **style)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("elbow-angle error (deg)")
    ax.set_xlim(t[0], t[-1])
    _sample_axis(ax, result.rate)
    ax.set_title(f"Elbow-angle error of every method (true elbow angle 0°), loss {result.profile}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, ncol=2, framealpha=0.9)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


def _palette(n: int):
    base = ["tab:green", "tab:red", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink",
            "tab:olive", "tab:cyan", "0.4"]
    return [base[i % len(base)] for i in range(n)]


def section2_figure(s2, path, dpi: int = 110, before: float = 4.0, after: float = 6.0) -> Path:
    """Section II analogue: humerus pitch around the loss (top) and error magnitudes (bottom)."""
    t = s2.t
    dt = 1.0 / s2.rate
    events = s2.loss.events
    if events:
        a = t[events[0].start] - before
        b = (t[events[-1].next_received] if events[-1].next_received is not None else t[-1]) + after
    else:
        a, b = t[0], t[-1]
    sel = (t >= a) & (t <= b)
    fig, (ax1, ax2) = _new_figure(8.0, 6.4, rows=2)
    colours = {"single-frame": "tab:red", "data-fusion": "tab:blue", "hybrid": "tab:green"}
    for ax in (ax1, ax2):
        _shade_gaps(ax, t, events, dt, "humerus packets lost")
        ax.grid(alpha=0.3)
    ax1.plot(t[sel], np.degrees(s2.truth_pitch[sel]), color="black", lw=1.4, label="ideal")
    for key, p in s2.pitch.items():
        ax1.plot(t[sel], np.degrees(p[sel]), color=colours.get(key, "0.4"), lw=1.6 if key != "hybrid" else 1.0,
                 ls="-" if key != "hybrid" else "--", label=s2.labels[key])
        ax2.plot(t[sel], np.degrees(np.abs(s2.pitch_error[key][sel])), color=colours.get(key, "0.4"),
                 lw=1.6 if key != "hybrid" else 1.0, ls="-" if key != "hybrid" else "--",
                 label=f"{s2.labels[key]} (max {s2.row(key)['max_pitch_error_deg']:.1f}°)")
    ax1.set_ylabel("humerus pitch (deg)")
    ax1.set_title(f"Section II analogue: linear pitch sweep, humerus loss {s2.profile}", fontsize=10)
    ax1.legend(loc="upper left", fontsize=8)
    ax2.set_ylabel("|pitch error| (deg)")
    ax2.set_xlabel("time (s)")
    ax2.set_xlim(a, b)
    ax2.legend(loc="upper right", fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path
