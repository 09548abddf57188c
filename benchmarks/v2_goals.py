"""Issue 11's goals from two evaluation outputs (v2 with bridge strategies, v1 for the no-loss reference).

    wsnmocap eval --trials all --seeds 5 --profiles "none;ge:p=0.028,r=0.25" --packet-format v2 \
        --strategies hold,bridge,bridge+fill --out OUT_V2
    wsnmocap eval --trials all --seeds 5 --profiles "none;ge:p=0.028,r=0.25" \
        --strategies hold,interp+gated --out OUT_V1
    .venv/bin/python benchmarks/v2_goals.py OUT_V2 OUT_V1 [FILTER]

``FILTER`` (``madgwick`` default, or ``vqf``: the ``STRATEGY@vqf`` rows) picks
the filter; an OUT_V1 without the rows leaves its columns as ``-``.

Ratios are group means of per-trial RMSE (as every table of docs/evaluation.md)
over the same filter's lossless RMSE on the same (v2) samples; the post-gap
reference is the lossless run over the same post-gap windows.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

LOSS = "ge:p=0.028,r=0.25"


def _groups(out: Path) -> dict:
    rows = {}
    for r in csv.DictReader(open(out / "groups.csv", encoding="utf-8")):
        rows[(r["label"], r["profile"], r["group"])] = r
    return rows


def main(v2_dir: str, v1_dir: str, filt: str = "madgwick") -> None:
    v2, v1 = _groups(Path(v2_dir)), _groups(Path(v1_dir)) if Path(v1_dir, "groups.csv").is_file() else {}
    at = "" if filt == "madgwick" else f"@{filt}"
    groups = [g for (lab, prof, g) in v2 if lab == "bridge" + at and prof == LOSS]

    def f(rows, lab, prof, g, k):
        lab = lab + at if lab in ("hold", "bridge", "bridge+fill") and rows is v2 else lab
        r = rows.get((lab, prof, g))
        return float(r[k] or "nan") if r else float("nan")
    print("| group | v1 no-loss° | v2 no-loss° | v2/v1 | bridge post° | lossless post° | post ratio | "
          "bridge total° | bridge+fill total° | lossless total° | fill ratio | v1 interp+gated total° |")
    print("|:---|" + "---:|" * 11)
    for g in groups:
        ll1 = f(v1, "hold", "none", g, "total_rmse_deg")
        ll2 = f(v2, "hold", "none", g, "total_rmse_deg")
        bp = f(v2, "bridge", LOSS, g, "post_gap_rmse_deg")
        lp = f(v2, "bridge", LOSS, g, "lossless_post_gap_rmse_deg")
        bt = f(v2, "bridge", LOSS, g, "total_rmse_deg")
        ft = f(v2, "bridge+fill", LOSS, g, "total_rmse_deg")
        lt = f(v2, "bridge+fill", LOSS, g, "lossless_total_rmse_deg")
        ig = f(v1, "interp+gated", LOSS, g, "total_rmse_deg")
        print(f"| {g} | {ll1:.2f} | {ll2:.2f} | {ll2 / ll1:.3f} | {bp:.2f} | {lp:.2f} | {bp / lp:.3f} | {bt:.2f} | "
              f"{ft:.2f} | {lt:.2f} | {ft / lt:.3f} | {ig:.2f} |")


if __name__ == "__main__":
    main(*sys.argv[1:4])
