"""Report writer for :mod:`wsnmocap.experiments`: figures, ``report.md``, ``table.csv``, ``results.json``.

:func:`write_report` puts everything in one folder; ``report.md`` links the
PNG figures by relative path (``figures/…``), so the folder can be moved or
zipped whole. Table columns are described by :data:`TABLE_COLUMNS` (also used
by the command-line interface for its rich table).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..arrays import json_safe

__all__ = [
    "TABLE_COLUMNS",
    "SECTION2_COLUMNS",
    "format_value",
    "markdown_table",
    "write_report",
]

#: Arm-extension table: (row key, header, format). Jerk is the humerus trajectory's.
TABLE_COLUMNS = (
    ("method", "method", "s"),
    ("peak_elbow_error_deg", "peak err (°)", ".1f"),
    ("peak_after_loss_deg", "peak after loss (°)", ".1f"),
    ("time_above_threshold_s", "time > 5° (s)", ".2f"),
    ("recovery_time_s", "recovery (s)", ".2f"),
    ("rms_elbow_error_deg", "RMS err (°)", ".2f"),
    ("peak_rotation_error_deg", "rel-rot peak (°)", ".1f"),
    ("rms_jerk_rad_s3", "jerk (rad/s³)", ".0f"),
    ("jerk_ratio", "jerk / truth", ".0f"),
    ("rms_jerk_received_rad_s3", "jerk rcvd (rad/s³)", ".0f"),
)

#: Section II table columns.
SECTION2_COLUMNS = (
    ("method", "method", "s"),
    ("max_pitch_error_deg", "max pitch err (°)", ".2f"),
    ("max_pitch_error_after_loss_deg", "max after loss (°)", ".2f"),
    ("recovery_time_s", "recovery to 1° (s)", ".2f"),
    ("rms_pitch_error_deg", "RMS pitch err (°)", ".2f"),
    ("rms_jerk_rad_s3", "jerk rcvd (rad/s³)", ".0f"),
)


def format_value(value, fmt: str) -> str:
    """Format one table cell; NaN and None show as ``-``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if fmt == "s":
        return str(value)
    return format(value, fmt)


def markdown_table(rows, columns) -> str:
    """GitHub-flavoured Markdown table of ``rows`` (dicts) with ``columns`` ``(key, header, fmt)``."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    sep = "|" + "|".join(":---" if f == "s" else "---:" for _, _, f in columns) + "|"
    body = ["| " + " | ".join(format_value(r.get(k), f) for k, _, f in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _write_csv(path: Path, rows) -> None:
    keys = list(rows[0]) if rows else []
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})


def _get_row(rows, key):
    for r in rows:
        if r["method"] == key:
            return r
    return None


def _f(x, fmt=".1f", unit="") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt) + unit


def _paper_comparison(result) -> tuple[str, list[str]]:
    """Side-by-side table with the paper, and the explanation bullets (computed from ``result``)."""
    return "\n".join(_comparison_lines(result)), _method_notes(result) + _context_notes(result)


def _method_rows(result):
    """The rows of the hold, single-frame, SLERP and no-loss methods (``None`` when absent)."""
    rows = result.rows
    return _get_row(rows, "hold"), _get_row(rows, "single-frame"), _get_row(rows, "slerp"), _get_row(rows, "no-loss")


def _comparison_lines(result) -> list[str]:
    """Markdown rows setting the paper's figures beside this run's."""
    paper = result.paper
    thr = result.settings["threshold_deg"]
    hold, sf, sl, _ = _method_rows(result)
    lines = ["| quantity | paper | this run |", "|:---|:---|:---|"]

    if hold is not None:
        rt = hold["recovery_time_s"]
        lines.append(
            f"| data fusion alone: elbow deviation after the loss | > {paper['data_fusion_deviation_s']:g} s "
            f"(≈ {paper['data_fusion_deviation_samples']} samples) | error > {thr:g}° until {_f(rt, '.2f')} s "
            f"({_f(rt * result.rate, '.0f')} samples) after the gap; peak after the loss "
            f"{_f(hold['peak_after_loss_deg'])}° |"
        )
    if sf is not None:
        ratio = (sf["rms_jerk_received_rad_s3"] / hold["rms_jerk_received_rad_s3"]) if hold else math.nan
        lines.append(
            f"| single-frame alone: elbow error | < {paper['single_frame_peak_bound_deg']:g}°, jerky | "
            f"peak {_f(sf['peak_elbow_error_deg'])}° (during the held gap), {_f(sf['peak_after_loss_deg'])}° after it; "
            f"jerk {_f(ratio, '.1f')}× that of data fusion |"
        )
    if sl is not None:
        lines.append(
            f"| hybrid SLERP: elbow error | ≈ {paper['hybrid_error_deg']:g}° for ≈ {paper['hybrid_duration_s']:g} s | "
            f"peak after the loss {_f(sl['peak_after_loss_deg'])}°, back under {thr:g}° {_f(sl['recovery_time_s'], '.2f')} s "
            f"after the gap; > {thr:g}° for {_f(sl['time_above_threshold_s'], '.2f')} s in all (gap included) |"
        )
    s2 = result.section2
    if s2 is not None:
        for key, pk in (("single-frame", "section2_single_frame_max_deg"), ("data-fusion", "section2_data_fusion_max_deg")):
            r = s2.row(key)
            lines.append(f"| Section II max pitch error, {key} | {paper[pk]:g}° | {_f(r['max_pitch_error_deg'], '.1f')}° |")
    return lines


def _method_notes(result) -> list[str]:
    """Explanations of the gap and of each method's behaviour, from the numbers of this run."""
    thr = result.settings["threshold_deg"]
    beta = result.settings["madgwick_beta"]
    lost = ~np.asarray(result.received, dtype=bool)
    hold, sf, sl, _ = _method_rows(result)
    notes = []
    if lost.any() and hold is not None:
        in_gap = float(np.degrees(np.nanmax(np.abs(result.methods["hold"].elbow_error[lost]))))
        notes.append(
            f"**The gap itself.** Every method shows its last orientation while packets are missing (gap output "
            f"'hold'), so during the {int(lost.sum())} lost samples ({lost.sum() / result.rate:.2f} s) the humerus "
            f"freezes while the arm keeps moving and the elbow error grows to {in_gap:.1f}° for every method. "
            f"That is why the 'peak err' column is nearly the same for all of them; 'peak after loss' and "
            f"'recovery' measure what the methods actually do differently. The paper does not say what it "
            f"displayed during the gap."
        )
    if hold is not None and np.isfinite(hold["recovery_time_s"]):
        notes.append(
            f"**Data fusion alone.** Madgwick's accelerometer/magnetometer correction is bounded by 2β = "
            f"{np.degrees(2 * beta):.1f} °/s (β = {beta:g} rad/s), so the {_f(hold['peak_after_loss_deg'])}° the filter "
            f"missed take {_f(hold['recovery_time_s'], '.2f')} s to pull back: the same slow convergence the paper "
            f"reports (> 2 s). A larger β recovers faster but follows the noise and the arm's linear acceleration more."
        )
    if sf is not None and hold is not None:
        notes.append(
            f"**Single frame alone.** Outside the gap TRIAD's elbow error here comes from the arm's linear "
            f"acceleration during the extension and from sensor noise (peak {_f(sf['peak_after_loss_deg'])}° after the "
            f"loss); the simulation has no magnetic disturbances and no soft-tissue motion, so the error is well "
            f"inside the paper's 20° bound. Its humerus jerk over received samples "
            f"({_f(sf['rms_jerk_received_rad_s3'], '.0f')} rad/s³) is "
            f"{sf['rms_jerk_received_rad_s3'] / hold['rms_jerk_received_rad_s3']:.1f}× the filter's: the paper's "
            f"'unacceptably jerky' trajectories."
        )
    if sl is not None and result.loss.events:
        lam = max(ev.length for ev in result.loss.events)
        rho, tau = result.settings["rho"], result.settings["tau"]
        mu = rho / (lam / tau + rho)
        notes.append(
            f"**Hybrid.** With ρ = {rho}, τ = {tau} (this library's defaults unless set) and λ = {lam} lost samples, μ_λ = {mu:.3f}: the first sample "
            f"after the gap is {100 * (1 - mu):.0f} % TRIAD and the filter is re-seeded there, so almost nothing is "
            f"left to converge and the error is back under {thr:g}° after {_f(sl['recovery_time_s'], '.2f')} s "
            f"(paper: ≈ 10° for ≈ 1 s). The paper gives neither ρ, τ nor whether λ counts samples or packets "
            f"(λ = 4 packets would give μ = {rho / (4 / tau + rho):.2f}); its real TRIAD was also noisier than the "
            f"simulated one, and that error is what the blend inherits."
        )
    return notes


def _context_notes(result) -> list[str]:
    """Explanations of Section II, jerk, the loss profile and the data, from the numbers of this run."""
    beta = result.settings["madgwick_beta"]
    _, _, _, ref = _method_rows(result)
    s2 = result.section2
    is_paper_loss = result.profile == "burst:at=80,packets=4"
    notes = []
    if s2 is not None:
        sfr, dfr = s2.row("single-frame"), s2.row("data-fusion")
        notes.append(
            f"**Section II.** The paper does not give the loss length; this run loses {s2.profile} "
            f"({int((~s2.received).sum())} samples) of a 2 °/s sweep. Both methods hold through the gap, so both "
            f"reach about the motion missed during it ({_f(sfr['max_pitch_error_deg'], '.1f')}° single frame, "
            f"{_f(dfr['max_pitch_error_deg'], '.1f')}° data fusion). After the gap the single frame is back at once "
            f"while the filter needs {_f(dfr['recovery_time_s'], '.2f')} s to come within 1°: at 2 °/s Madgwick "
            f"(β = {beta:g}) catches up quickly, so its maximum stays close to the single frame's instead of the "
            f"paper's 14.9° vs 8.5°, which suggests a slower-converging filter in the paper."
        )
    if ref is not None:
        notes.append(
            f"**Jerk.** The true extension is minimum-jerk (RMS jerk "
            f"{ref['rms_jerk_rad_s3'] / ref['jerk_ratio']:.1f} rad/s³), while third differences of any noisy 50 Hz "
            f"estimate are hundreds to thousands of rad/s³: even the lossless filter has jerk/truth = "
            f"{_f(ref['jerk_ratio'], '.0f')}. Compare methods with each other (and with the 'no-loss' row); the "
            f"'jerk rcvd' column leaves out the jump at the end of the held gap, which dominates 'jerk'."
        )
    if not is_paper_loss:
        notes.append(f"This run used the loss profile `{result.profile}`, not the paper's `burst:at=80,packets=4`.")
    notes.append(
        "**Data.** The paper processed real recordings of one subject; here both nodes are simulated with the "
        "paper's sensor models (datasheet noise, quantisation and residual biases), a perfectly straight elbow and "
        "rigid segments, so the comparison is of behaviour, not of exact numbers."
    )
    return notes


def write_report(result, outdir, dpi: int = 110) -> Path:
    """Write figures, ``report.md``, ``table.csv`` and ``results.json`` for ``result`` into ``outdir``.

    ``result`` is an :class:`~wsnmocap.experiments.ExperimentResult`. Figures
    go to ``outdir/figures`` (one per method, an all-methods elbow-error plot
    and, when present, the Section II figure); ``section2.csv`` holds the
    Section II rows. Returns the path of ``report.md``.
    """
    from .. import __version__

    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"outdir {str(out)!r} exists and is not a folder")
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    figures, overview, s2_fig = _write_figures(result, fig_dir, dpi)

    _write_csv(out / "table.csv", result.rows)
    if result.section2 is not None:
        _write_csv(out / "section2.csv", result.section2.rows)

    rel = lambda p: p.relative_to(out).as_posix()  # noqa: E731
    _write_results_json(result, out / "results.json", __version__, rel, figures, overview, s2_fig)
    md = _setup_markdown(result, __version__) + _results_markdown(result)
    md += _figures_markdown(result, rel, figures, overview, s2_fig)
    path = out / "report.md"
    path.write_text("\n".join(md), encoding="utf-8")
    return path


def _write_figures(result, fig_dir: Path, dpi: int):
    """Every PNG figure of ``result`` into ``fig_dir``: ``(per-method paths, overview path, Section II path or None)``."""
    from .figures import elbow_error_figure, figure_name, method_figure, section2_figure

    figures = {}
    for key in result.methods:
        figures[key] = method_figure(result, key, fig_dir / figure_name(key), dpi=dpi)
    overview = elbow_error_figure(result, fig_dir / "elbow_error_all.png", dpi=dpi)
    s2_fig = section2_figure(result.section2, fig_dir / "section2_linear_pitch.png", dpi=dpi) if result.section2 else None
    return figures, overview, s2_fig


def _write_results_json(result, path: Path, version: str, rel, figures, overview, s2_fig) -> None:
    """``results.json``: settings, loss events, both tables, the paper's figures and the figure paths."""
    payload = {
        "wsnmocap_version": version,
        "experiment": "arm extension (De Vito et al., Section IV)",
        "seed": result.seed,
        "profile": result.profile,
        "loss_events": [{"start": e.start, "length": e.length, "next_received": e.next_received} for e in result.events],
        "settings": result.settings,
        "rows": result.rows,
        "section2": None if result.section2 is None else {
            "profile": result.section2.profile,
            "motion": result.section2.motion,
            "rows": result.section2.rows,
        },
        "paper": result.paper,
        "figures": {k: rel(p) for k, p in figures.items()} | {"elbow_error_all": rel(overview)}
        | ({"section2": rel(s2_fig)} if s2_fig else {}),
        "timings_s": result.timings,
    }
    with open(path, "w") as fh:
        json.dump(json_safe(payload), fh, indent=2)


def _setup_markdown(result, version: str) -> list[str]:
    """Title and the 'Set-up' section of ``report.md``."""
    st = result.settings
    ev = result.events
    loss_text = ", ".join(f"samples {e.start}–{e.start + e.length - 1} ({e.length} samples)" for e in ev) or "none"
    return [
        "# wsnmocap demo: the arm-extension experiment of De Vito et al.",
        "",
        f"Generated by wsnmocap {version}, seed {result.seed}. All numbers below come from this run; "
        f"`table.csv`, `section2.csv` and `results.json` hold them in full precision.",
        "",
        "## Set-up",
        "",
        f"* Two nodes, humerus and forearm, at {st['rate_hz']:g} Hz, simulated with the paper's platform "
        f"(ST L3GD20 gyroscope, ST LSM303DLHC accelerometer/magnetometer: datasheet noise, quantisation, "
        f"residual biases), seed {result.seed}.",
        f"* Motion: `{st['motion']}`: 90° shoulder flexion (humerus pitch −90° → 0°, minimum jerk, 2 s) with the "
        f"elbow straight, so the ideal elbow angle is 0° throughout; {st['duration_s']:g} s, {st['n_samples']} samples.",
        f"* Loss: humerus stream `{result.profile}` ({st['samples_per_packet']} samples per packet): {loss_text}. "
        f"The forearm is lossless.",
        f"* Methods, identical on both nodes: single frame (TRIAD per sample, last value held at lost samples); "
        f"data fusion (Madgwick β = {st['madgwick_beta']:g} rad/s, the default of Madgwick's reference code: by "
        f"β = √(3/4)·ω̃ a gyro-error allowance ω̃ of {np.degrees(st['madgwick_beta'] / math.sqrt(0.75)):.1f} °/s) "
        f"with each recovery strategy; `ekf` strategies on the EKF (default noises); `no-loss` is Madgwick "
        f"on the lossless humerus (reference). Filters start converged: seeded with TRIAD of the first sample "
        f"during 1 s of rest. ρ = {st['rho']}, τ = {st['tau']}; gap output '{st['gap_output']}'.",
        "* Elbow angle: the paper's pitch difference (forearm pitch − humerus pitch); the relative-rotation angle "
        "is reported too ('rel-rot').",
        "",
    ]


def _results_markdown(result) -> list[str]:
    """The Section IV table and the comparison with the paper, with its explanations."""
    comparison, notes = _paper_comparison(result)
    st = result.settings
    return [
        "## Results (Section IV)",
        "",
        markdown_table(result.rows, TABLE_COLUMNS),
        "",
        f"*peak err*: largest |elbow error| of the run (the held gap included); *peak after loss*: largest from "
        f"the first sample received after the gap on; *time > {st['threshold_deg']:g}°*: total time with "
        f"|elbow error| > {st['threshold_deg']:g}°; *recovery*: time from the gap's end until the error stays "
        f"below {st['threshold_deg']:g}°; *rel-rot peak*: largest relative-rotation angle (truth 0°); *jerk*: RMS "
        f"angular jerk of the humerus orientation (all samples) and its ratio to the truth's; *jerk rcvd*: the same "
        f"over jerk values made only of received samples (no jump at the gap's end).",
        "",
        "## Beside the paper",
        "",
        comparison,
        "",
        "### Why the numbers differ",
        "",
        *[f"* {n}" for n in notes],
        "",
    ]


def _figures_markdown(result, rel, figures, overview, s2_fig) -> list[str]:
    """The 'Figures', Section II and 'Files' sections of ``report.md``."""
    md = [
        "## Figures",
        "",
        f"![elbow error of every method]({rel(overview)})",
        "",
    ]
    for key, p in figures.items():
        md += [f"### {result.methods[key].label} (`{key}`)", "", f"![{key}]({rel(p)})", ""]
    if result.section2 is not None:
        s2 = result.section2
        md += [
            "## Section II analogue: linear pitch sweep",
            "",
            f"{s2.description} (`{s2.motion}`); the humerus loses `{s2.profile}` (the paper: a loss after 40 s, length not given; a "
            f"4-packet gap misses < 1° of this slow motion, so a longer burst is used to make the effect visible).",
            "",
            markdown_table(s2.rows, SECTION2_COLUMNS),
            "",
            f"Paper: maximum error {result.paper['section2_single_frame_max_deg']:g}° single frame, "
            f"{result.paper['section2_data_fusion_max_deg']:g}° data fusion.",
            "",
            f"![Section II analogue]({rel(s2_fig)})",
            "",
        ]
    md += [
        "## Files",
        "",
        "* `table.csv` — the Section IV table, every metric; `section2.csv` — the Section II table;",
        "* `results.json` — settings, loss events, both tables, the paper's figures, figure paths;",
        "* `figures/` — the PNG figures linked above.",
        "",
    ]
    return md
