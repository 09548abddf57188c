"""Summaries of evaluation records: per trial (mean over seeds), per BROAD group, event curves, files, tables.

Aggregation follows BROAD: a trial's value is the mean over seeds of its
per-run values; a group's value is the mean over the group's trials of the
trial values (NaN values skipped). Units: degrees (``*_deg``), seconds
(``*_s``), fractions (``loss_rate``, packets lost / packets sent).
"""

from __future__ import annotations

import csv
import json
import math
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..arrays import json_safe
from ..metrics import METRIC_HEADERS
from .bounds import is_bound

__all__ = [
    "METRICS",
    "per_trial",
    "per_group",
    "event_curves",
    "order_groups",
    "goal_check",
    "write_outputs",
    "write_csv",
    "rich_overview",
    "rich_group_table",
    "markdown_group_table",
    "markdown_overview",
]

#: (field, short header, format) of the metrics summarised.
METRICS = tuple(
    (field, METRIC_HEADERS[field], fmt)
    for field, fmt in (
        ("total_rmse_deg", ".2f"), ("heading_rmse_deg", ".2f"), ("inclination_rmse_deg", ".2f"),
        ("gap_rmse_deg", ".2f"), ("post_gap_rmse_deg", ".2f"), ("mean_recovery_time_s", ".3f"),
        ("peak_error_deg", ".1f"), ("jerk_ratio", ".3g"), ("lossless_total_rmse_deg", ".2f"),
        ("lossless_post_gap_rmse_deg", ".2f"), ("loss_rate", ".3f"), ("n_events", ".1f"),
    )
)
_FIELDS = [m[0] for m in METRICS]
_META = ("strategy", "filter", "filter_options", "settings", "single_frame", "point", "rate", "samples_per_packet")


def _f(v) -> float:
    return math.nan if v is None else float(v)


def _nanmean(vals) -> float:
    a = np.array([_f(v) for v in vals], dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def per_trial(records) -> list[dict]:
    """One row per (label, profile, trial): metric means over seeds, ``n_seeds``, method fields."""
    buckets: OrderedDict = OrderedDict()
    for r in records:
        buckets.setdefault((r["label"], r["profile"], r["trial"]), []).append(r)
    rows = []
    for (label, profile, trial), rs in buckets.items():
        row = {"label": label, "profile": profile, "trial": trial, "groups": list(rs[0].get("groups", []))}
        row.update({k: rs[0].get(k) for k in _META})
        row["n_seeds"] = len(rs)
        for f in _FIELDS:
            row[f] = _nanmean(r.get(f) for r in rs)
        rows.append(row)
    return rows


def order_groups(names, preferred=()) -> list[str]:
    """Groups in ``preferred`` order (e.g. trials.json's), others after, ``all_trials`` first."""
    names = list(dict.fromkeys(names))
    pref = [g for g in preferred if g in names]
    rest = [g for g in names if g not in pref]
    out = pref + rest
    if "all_trials" in out:
        out.remove("all_trials")
        out.insert(0, "all_trials")
    return out


def per_group(records, group_order=()) -> list[dict]:
    """One row per (label, profile, group): metric means over the group's trials.

    Extra fields: ``n_trials``, ``n_runs`` and ``total_over_lossless`` (the
    group's total RMSE divided by the same filter's lossless total RMSE).
    """
    trials = per_trial(records)
    groups = order_groups([g for t in trials for g in t["groups"]], group_order)
    by_method: OrderedDict = OrderedDict()
    for t in trials:
        by_method.setdefault((t["label"], t["profile"]), []).append(t)
    rows = []
    for (label, profile), ts in by_method.items():
        for g in groups:
            members = [t for t in ts if g in t["groups"]]
            if not members:
                continue
            row = {"label": label, "profile": profile, "group": g}
            row.update({k: members[0].get(k) for k in _META})
            row["n_trials"] = len(members)
            row["n_runs"] = int(sum(t["n_seeds"] for t in members))
            for f in _FIELDS:
                row[f] = _nanmean(t[f] for t in members)
            ll = row["lossless_total_rmse_deg"]
            row["total_over_lossless"] = row["total_rmse_deg"] / ll if ll and math.isfinite(ll) and ll > 0 else math.nan
            row["trials"] = [t["trial"] for t in members]
            rows.append(row)
    return rows


def event_curves(records, group: str = "all_trials") -> list[dict]:
    """Error around loss events, averaged over every event of the group's runs, per (label, profile).

    Each row: ``label``, ``profile``, ``t`` (s; 0 = the first sample received
    after a gap, negative = during and before the gap), ``error_deg`` (mean
    total error), ``lossless_deg`` (the same filter without loss at the same
    samples), ``count`` (events contributing at each offset).
    """
    acc: OrderedDict = OrderedDict()
    for r in records:
        c = r.get("curve")
        if not c or group not in r.get("groups", []) or not any(c["count"]):
            continue
        key = (r["label"], r["profile"])
        a = acc.get(key)
        s, sl, n = np.array(c["sum"]), np.array(c["lossless_sum"]), np.array(c["count"])
        if a is None:
            acc[key] = [s, sl, n, c["dt"], c["pre"]]
        elif len(a[0]) == len(s) and a[4] == c["pre"]:
            a[0] = a[0] + s
            a[1] = a[1] + sl
            a[2] = a[2] + n
    rows = []
    for (label, profile), (s, sl, n, dt, pre) in acc.items():
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
            mean_ll = np.where(n > 0, sl / np.maximum(n, 1), np.nan)
        t = (np.arange(len(s)) - pre) * dt
        rows.append({"label": label, "profile": profile, "group": group, "t": t.tolist(),
                     "error_deg": mean.tolist(), "lossless_deg": mean_ll.tolist(), "count": n.tolist()})
    return rows


def goal_check(group_rows, candidate: str, profile: str = "ge:p=0.028,r=0.25", baselines=("hold", "slerp"),
               factor: float = 2.0) -> dict:
    """Does ``candidate`` beat every baseline's post-gap RMSE in every group, with total ≤ factor × lossless?

    Returns ``{"passed", "groups": [{group, candidate, best_baseline, margin_deg,
    beats, total_over_lossless, within}], "worst_margin_deg", "worst_ratio"}``;
    ``margin_deg`` is candidate minus the best baseline (negative = better).
    """
    rows = {(r["label"], r["group"]): r for r in group_rows if r["profile"] == profile}
    groups = [r["group"] for r in group_rows if r["profile"] == profile and r["label"] == candidate]
    out = []
    for g in groups:
        c = rows[(candidate, g)]
        base = {b: rows[(b, g)]["post_gap_rmse_deg"] for b in baselines if (b, g) in rows}
        best = min(base.values()) if base else math.nan
        margin = c["post_gap_rmse_deg"] - best
        ratio = c["total_over_lossless"]
        out.append({
            "group": g, "candidate_post_deg": c["post_gap_rmse_deg"], "baselines_post_deg": base,
            "margin_deg": margin, "beats": bool(margin < 0), "total_deg": c["total_rmse_deg"],
            "lossless_deg": c["lossless_total_rmse_deg"], "total_over_lossless": ratio,
            "within": bool(ratio <= factor),
        })
    return {
        "candidate": candidate, "profile": profile, "baselines": list(baselines), "factor": factor,
        "passed": bool(out) and all(g["beats"] and g["within"] for g in out),
        "worst_margin_deg": max((g["margin_deg"] for g in out), default=math.nan),
        "worst_ratio": max((g["total_over_lossless"] for g in out), default=math.nan),
        "groups": out,
    }


def _csv_value(v):
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, sort_keys=True)
    return "" if v is None else v


def write_csv(path, rows, columns=None) -> Path:
    """Rows (dicts) as CSV; nested values as JSON text, NaN/None empty."""
    path = Path(path)
    rows = list(rows)
    if columns is None:
        columns = list(OrderedDict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in columns])
    return path


def write_json(path, obj) -> Path:
    path = Path(path)
    path.write_text(json.dumps(json_safe(obj), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return path


_RUN_COLUMNS = ("key", "trial", "label", "strategy", "filter", "profile", "seed", "rate", "samples_per_packet",
                "n_samples", "n_lost_samples", "loss_rate", "n_events", "total_rmse_deg", "heading_rmse_deg",
                "inclination_rmse_deg", "gap_rmse_deg", "post_gap_rmse_deg", "mean_recovery_time_s",
                "n_unrecovered", "peak_error_deg", "excess_area_deg_s", "mean_excess_area_deg_s", "jerk_rms",
                "jerk_ratio", "lossless_total_rmse_deg", "lossless_heading_rmse_deg",
                "lossless_inclination_rmse_deg", "lossless_post_gap_rmse_deg", "filter_options", "settings",
                "point", "groups", "elapsed_s")


def write_outputs(out, records, group_rows, trial_rows, curves=None, meta=None) -> dict[str, Path]:
    """runs.csv/json (per run), trials.csv, groups.csv/json (per group), curves.json, meta in groups.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [{k: v for k, v in r.items() if k != "curve"} for r in records]
    files = {
        "runs.csv": write_csv(out / "runs.csv", runs, [c for c in _RUN_COLUMNS]),
        "runs.json": write_json(out / "runs.json", runs),
        "trials.csv": write_csv(out / "trials.csv", trial_rows),
        "groups.csv": write_csv(out / "groups.csv", group_rows),
        "groups.json": write_json(out / "groups.json", {"meta": meta or {}, "groups": group_rows}),
    }
    if curves is not None:
        files["curves.json"] = write_json(out / "curves.json", curves)
    return files


def _fmt(v, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt)


def rich_overview(group_rows, group: str = "all_trials", title: str | None = None, fields=None):
    """rich Table: one row per (profile, method) of ``group``, one column per metric."""
    from rich import box
    from rich.table import Table

    cols = [m for m in METRICS if fields is None or m[0] in fields]
    table = Table(title=title or f"group {group}: means over trials of per-trial means over seeds",
                  box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("profile", no_wrap=True)
    table.add_column("method", no_wrap=True)
    for _, h, _ in cols:
        table.add_column(h, justify="right")
    last = None
    for r in group_rows:
        if r["group"] != group:
            continue
        prof = r["profile"] if r["profile"] != last else ""
        last = r["profile"]
        table.add_row(prof, r["label"], *(_fmt(r[f], fmt) for f, _, fmt in cols))
    return table


def _short(group: str) -> str:
    return {"all_trials": "all", "undisturbed": "undist", "translation": "transl", "disturbed": "dist",
            "stationary_magnet": "stat.mag", "attached_magnet": "att.mag", "no_breaks": "no_brk",
            "vibration": "vibr"}.get(group, group)


def rich_group_table(group_rows, profile: str, metric: str = "post_gap_rmse_deg", title: str | None = None):
    """rich Table: methods × groups of one metric under one profile (best per group in bold)."""
    from rich import box
    from rich.table import Table

    rows = [r for r in group_rows if r["profile"] == profile]
    groups = list(OrderedDict.fromkeys(r["group"] for r in rows))
    labels = list(OrderedDict.fromkeys(r["label"] for r in rows))
    val = {(r["label"], r["group"]): r[metric] for r in rows}
    ranked = [lb for lb in labels if not is_bound(lb)]
    best = {g: np.nanmin([_f(val.get((lb, g))) for lb in ranked]) if any(
        math.isfinite(_f(val.get((lb, g)))) for lb in ranked) else math.nan for g in groups}
    table = Table(title=title or f"{metric} per group, {profile}", box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("method", no_wrap=True)
    for g in groups:
        table.add_column(_short(g), justify="right")
    for lb in labels:
        cells = []
        for g in groups:
            v = _f(val.get((lb, g)))
            s = _fmt(v, ".2f")
            cells.append(f"[bold]{s}[/bold]" if math.isfinite(v) and v == best[g] and not is_bound(lb) else s)
        table.add_row(lb, *cells)
    return table


def markdown_group_table(group_rows, profile: str, metric: str = "post_gap_rmse_deg", labels=None,
                         fmt: str = ".2f") -> str:
    """Markdown table: methods × groups of one metric under one profile (best per group in bold)."""
    rows = [r for r in group_rows if r["profile"] == profile]
    groups = list(OrderedDict.fromkeys(r["group"] for r in rows))
    labels = labels or list(OrderedDict.fromkeys(r["label"] for r in rows))
    val = {(r["label"], r["group"]): _f(r[metric]) for r in rows}
    lines = ["| method | " + " | ".join(_short(g) for g in groups) + " |",
             "|:---|" + "---:|" * len(groups)]
    for lb in labels:
        cells = []
        for g in groups:
            v = val.get((lb, g), math.nan)
            # Bounds use the ground truth: shown for the headroom, never ranked.
            finite = [val.get((x, g), math.nan) for x in labels
                      if not is_bound(x) and math.isfinite(val.get((x, g), math.nan))]
            s = _fmt(v, fmt)
            cells.append(f"**{s}**" if math.isfinite(v) and finite and v == min(finite) and not is_bound(lb) else s)
        lines.append(f"| {lb} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_overview(group_rows, group: str = "all_trials", fields=None, labels=None) -> str:
    """Markdown table: (profile, method) rows of one group, metric columns."""
    cols = [m for m in METRICS if fields is None or m[0] in fields]
    lines = ["| profile | method | " + " | ".join(h for _, h, _ in cols) + " |",
             "|:---|:---|" + "---:|" * len(cols)]
    for r in group_rows:
        if r["group"] != group or (labels and r["label"] not in labels):
            continue
        lines.append(f"| `{r['profile']}` | {r['label']} | " + " | ".join(_fmt(r[f], fmt) for f, _, fmt in cols) + " |")
    return "\n".join(lines)
