"""Choose the v2 history layout by leave-one-group-out cross-validation over ``v2_fill.py`` runs.

    for s in 1,1,2,2,4 1,1,2,4,4 ...; do
        nice -n 10 .venv/bin/python benchmarks/v2_fill.py --trials all --seeds 5 --spans $s \\
            --variants fill3,exact-ends > fill_$s.txt
    done
    .venv/bin/python benchmarks/v2_layout_cv.py fill_*.txt
    .venv/bin/python benchmarks/v2_layout_cv.py --variants 'fill4,fill4-c2>.*' fill_c2.txt

Each input is one layout's ``v2_fill.py`` output (its per-trial lines: total
RMSE of each variant and the lossless total); a candidate is one variant of
one file (``--variants``, a regular expression on the variant names, default
``fill3``, the fill as built when the layouts were chosen). A layout's score on a set of trials is the mean over those trials of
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
_TRIAL = re.compile(r"^(\S+)\s+ll\s+([\d.]+) \| (.*)$")
_CELL = re.compile(r"(\S+)\s+([\d.]+)/\s*([\d.]+|nan)")
_LAYOUT = re.compile(r"spans ([\d,]+), exp bits (\d+)(?:, (\d+)-bit history)?")


def read_run(path: str, variants: str = "fill3") -> dict:
    """``{candidate label: {trial: (total, lossless total)}}`` for the variants of one ``v2_fill.py`` output."""
    rows, label = {}, path
    for line in open(path, encoding="utf-8"):
        m = _TRIAL.match(line)
        if m:
            for name, tot, _ in _CELL.findall(m.group(3)):
                if re.fullmatch(variants, name):
                    rows.setdefault(name, {})[m.group(1)] = (float(tot), float(m.group(2)))
        lm = _LAYOUT.search(line)
        if lm:
            label = f"spans {lm.group(1)}, exp {lm.group(2)}, {lm.group(3) or '64'} bits"
    return {(label if len(rows) == 1 else f"{label}, {name}"): r for name, r in rows.items()}


def score(rows: dict, trials) -> float:
    """Mean over ``trials`` of fill total / lossless total."""
    return float(np.mean([rows[t][0] / rows[t][1] for t in trials]))


def goal_ratio(rows: dict, trials) -> float:
    """Group mean of fill totals over the group mean of lossless totals (the issue's figure)."""
    return float(np.mean([rows[t][0] for t in trials]) / np.mean([rows[t][1] for t in trials]))


def main(argv) -> None:
    variants = "fill3"
    if argv and argv[0] == "--variants":
        variants, argv = argv[1].replace(",", "|"), argv[2:]
    runs = {k: v for p in argv for k, v in read_run(p, variants).items()}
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
