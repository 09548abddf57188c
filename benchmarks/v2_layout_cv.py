"""Choose the v2 history layout by leave-one-group-out cross-validation over ``v2_fill.py`` runs.

    for s in 1,1,2,2,4 1,1,2,4,4 ...; do
        nice -n 10 .venv/bin/python benchmarks/v2_fill.py --trials all --seeds 5 --spans $s \\
            --variants fill3,exact-ends > fill_$s.txt
    done
    .venv/bin/python benchmarks/v2_layout_cv.py fill_*.txt

Each input is one layout's ``v2_fill.py`` output (its per-trial lines: total
RMSE of the ``fill3`` variant, i.e. ``bridge+fill`` as built, and the lossless
total). A layout's score on a set of trials is the mean over those trials of
``bridge+fill`` total / lossless total. Folds are the BROAD leaf groups that
partition the eleven trials (as ``benchmarks/broad_cv.py``): for each, the
layout is chosen on the other groups' trials and scored on the left-out one
(*out-of-sample*), beside the layout chosen on all trials (*in-sample*). The
figures are the goal's: group mean of per-trial totals over the group mean of
lossless totals.
"""

from __future__ import annotations

import re
import sys

import numpy as np

from wsnmocap.evaluation.trials import resolve_trials

FOLDS = ("rotation", "translation", "tapping", "vibration", "stationary_magnet", "attached_magnet")
_TRIAL = re.compile(r"^(\S+)\s+ll\s+([\d.]+) \|.* fill3\s+([\d.]+)/")
_LAYOUT = re.compile(r"spans ([\d,]+), exp bits (\d+)(?:, (\d+)-bit history)?")


def read_run(path: str) -> tuple[str, dict]:
    """``(layout label, {trial: (fill3 total, lossless total)})`` from one ``v2_fill.py`` output."""
    rows, label = {}, path
    for line in open(path, encoding="utf-8"):
        m = _TRIAL.match(line)
        if m:
            rows[m.group(1)] = (float(m.group(3)), float(m.group(2)))
        lm = _LAYOUT.search(line)
        if lm:
            label = f"spans {lm.group(1)}, exp {lm.group(2)}, {lm.group(3) or '64'} bits"
    return label, rows


def score(rows: dict, trials) -> float:
    """Mean over ``trials`` of fill total / lossless total."""
    return float(np.mean([rows[t][0] / rows[t][1] for t in trials]))


def goal_ratio(rows: dict, trials) -> float:
    """Group mean of fill totals over the group mean of lossless totals (the issue's figure)."""
    return float(np.mean([rows[t][0] for t in trials]) / np.mean([rows[t][1] for t in trials]))


def main(paths) -> None:
    runs = dict(read_run(p) for p in paths)
    groups = {s.name: s.groups for s in resolve_trials("all")}
    common = sorted(set.intersection(*(set(r) for r in runs.values())))
    members = {g: [t for t in common if g in groups[t]] for g in FOLDS}
    best_all = min(runs, key=lambda k: score(runs[k], common))
    print(f"{len(runs)} layouts, {len(common)} trials; chosen on all trials (in-sample): {best_all}\n")
    print("| left-out group | layout chosen without it | out-of-sample ratio | in-sample ratio |")
    print("|:---|:---|---:|---:|")
    for g in FOLDS:
        rest = [t for t in common if t not in members[g]]
        pick = min(runs, key=lambda k: score(runs[k], rest))
        print(f"| {g} | {pick} | {goal_ratio(runs[pick], members[g]):.3f} | {goal_ratio(runs[best_all], members[g]):.3f} |")
    print("\n| layout | all trials | " + " | ".join(FOLDS) + " | mean per-trial ratio |")
    print("|:---|---:|" + "---:|" * len(FOLDS) + "---:|")
    for k, r in runs.items():
        cells = " | ".join(f"{goal_ratio(r, members[g]):.3f}" for g in FOLDS)
        print(f"| {k} | {goal_ratio(r, common):.3f} | {cells} | {score(r, common):.3f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
