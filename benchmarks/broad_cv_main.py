"""``tune_recovery.py --broad``: sensitivity and leave-one-group-out cross-validation on BROAD (prints Markdown)."""

from __future__ import annotations

import time

import numpy as np

from broad_cv import FOLDS, Scorer, cross_validate, fold_of, sensitivity, trials
from wsnmocap.hybrid import RecoverySettings

D = RecoverySettings()

# Probe values: each constant halved and doubled, switches also off.
GATE = {n: [getattr(D, n) * 0.5, getattr(D, n) * 2.0] for n in (
    "gate_rate", "gate_noise", "gate_acc", "gate_mag", "gate_ref_tau", "gate_gyr", "gate_learn",
    "gate_disp", "gate_window")}
GATE["gate_sigma"] = [0.0, 1.5, 6.0]
# gate_min (0.01 rad) and gate_wmin (0) were probed too (halved/doubled; 0.05, 0.2; docs/recovery-defaults.md has
# those rows) and removed (issue 12): gate_min moved the result by under 0.15°, gate_wmin only made it worse.
WINDOW = {n: [getattr(D, n) * 0.5, getattr(D, n) * 2.0] for n in (
    "window_noise", "window_spread", "window_tau", "window_acc", "window_mag", "window_tmax", "window_smooth",
    "window_iron_tau", "window_iron_prior")}

# The cross-validation grid (coordinate descent, two passes).
GRID = {
    "window_noise": [0.025, 0.05, 0.1, 0.2],
    "window_spread": [0.5, 1.0, 2.0, 4.0],
    "window_tau": [0.05, 0.1, 0.2, 0.4],
    "window_acc": [0.0, 1.75, 3.5, 7.0],
    "window_mag": [1.25, 2.5, 5.0, 10.0],
    "window_tmax": [3.0, 6.0, 20.0],
    "window_iron_tau": [5.0, 10.0, 20.0, 40.0],
    # window_iron_prior is not in the grid (issue 12, session 5): its effect shows only on the attached-magnet trials
    # (0.003-0.1 s: 15.6-16.0° there, 13.53-13.66° on the others), so leaving them out always picked a prior that
    # switches the magnet model off (1 s: +26 % on that fold). It is a small ridge, fixed at 0.1 s.
    "gate_rate": [0.05, 0.1, 0.2, 0.4],
    "gate_learn": [5.0, 10.0, 20.0],
}


def _sens_table(title, rows, base):
    print(f"\n### {title}: post-gap RMSE, all trials (default {base:.2f}°)\n")
    print("| constant | value | post° | change° |\n|:---|---:|---:|---:|")
    for name, v, s, d in rows:
        print(f"| {name} | {v:g} | {s:.2f} | {d:+.2f} |")


def main(jobs: int) -> int:
    t0 = time.perf_counter()
    trials()
    for strategy, probes in (("interp+gated", GATE), ("interp+window", {**GATE, **WINDOW})):
        sc = Scorer(strategy, jobs)
        base = float(sc.scores([{}])[0].mean())
        _sens_table(strategy, sensitivity(sc, probes, {}), base)
    sc = Scorer("interp+window", jobs)
    start = {k: getattr(D, k) for k in GRID}
    cv = cross_validate(sc, GRID, start)
    print("\n### interp+window, leave one group out: post-gap RMSE [deg]\n")
    print("| left-out group | trials | in-sample | out-of-sample | ratio | constants chosen without it |")
    print("|:---|---:|---:|---:|---:|:---|")
    names = [t["name"] for t in trials()]
    for g in FOLDS:
        f = cv["folds"][g]
        n = sum(fold_of(t) == g for t in trials())
        diff = {k: v for k, v in f["chosen"].items() if v != cv["chosen_all"][k]}
        text = ", ".join(f"{k}={v:g}" for k, v in diff.items()) or "same as all"
        print(f"| {g} | {n} | {f['in_sample']:.2f} | {f['out_of_sample']:.2f} | "
              f"{f['out_of_sample'] / f['in_sample']:.3f} | {text} |")
    i_m, o_m = float(np.mean(cv["in_sample"])), float(np.mean(cv["out_of_sample"]))
    print(f"| **all trials** | {len(names)} | **{i_m:.2f}** | **{o_m:.2f}** | **{o_m / i_m:.3f}** | |")
    print("\nchosen on all trials: " + ", ".join(f"{k}={v:g}" for k, v in cv["chosen_all"].items()))
    print(f"defaults before: {float(np.mean(cv['start'])):.2f}° post-gap")
    from broad_cv import handover_jerk

    for strategy in ("hold", "interp+gated", "interp+window"):
        j = handover_jerk(strategy)
        print(f"hand-over jerk / lossless, {strategy}: mean {j['mean']:.2f}, per trial "
              + ", ".join(f"{x:.1f}" for x in j["ratio"]))
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0
