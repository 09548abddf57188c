"""Where the offline smoother's error is, against ``bound:true-fill``, on BROAD (issue 12).

Same data, losses and score as ``wsnmocap eval --offline`` (BROAD at 50 Hz,
6-sample packets, ``ge:p=0.028,r=0.25``, seeds 0-4, Madgwick β = 0.12,
losses from :func:`wsnmocap.evaluation.loss_seed`; total RMSE over the
movement samples, a trial's value the mean over seeds, "all" the mean over
trials). Each trial's error is split into regions: in a gap, near a gap
(received, within ``--near`` s of one) and far from gaps. An RMSE is the
square root of a region's share of the total's squared error, so the shares
add up to the total's square.

    .venv/bin/python benchmarks/offline_study.py [--near 1.0]
"""

from __future__ import annotations

import argparse
import os
import pickle
from pathlib import Path

import numpy as np

from wsnmocap import metrics
from wsnmocap.evaluation import loss_seed, resolve_trials
from wsnmocap.evaluation.bounds import true_fill
from wsnmocap.evaluation.trials import load
from wsnmocap.hybrid import LossTolerantEstimator
from wsnmocap.loss import inject

PROFILE = "ge:p=0.028,r=0.25"
SEEDS = range(5)
RATE = 50.0
BETA = 0.12
CACHE = Path(os.environ.get("WSNMOCAP_TUNE_CACHE", Path.home() / ".cache" / "wsnmocap-tune"))
FOLDS = ("rotation", "translation", "tapping", "vibration", "stationary_magnet", "attached_magnet")


def trials():
    """The BROAD trials at 50 Hz with movement masks and the eval's loss masks (cached on disk)."""
    f = CACHE / "offline50.pkl"
    if f.exists():
        return pickle.loads(f.read_bytes())
    CACHE.mkdir(parents=True, exist_ok=True)
    out = []
    for src in resolve_trials("all"):
        t = load(src, RATE)
        n = len(t.gyr)
        recs = [inject(n, PROFILE, seed=loss_seed(s, t.name, PROFILE), samples_per_packet=6).sample_received.copy()
                for s in SEEDS]
        out.append({"name": t.name, "groups": list(src.groups), "gyr": np.ascontiguousarray(t.gyr),
                    "acc": np.ascontiguousarray(t.acc), "mag": np.ascontiguousarray(t.mag),
                    "q": np.ascontiguousarray(t.quat_ref), "movement": np.asarray(t.movement, bool),
                    "received": recs, "trial": t})
    f.write_bytes(pickle.dumps(out))
    return out


def estimator(strategy="interp+window"):
    return LossTolerantEstimator("madgwick", strategy, filter_options={"beta": BETA})


def lossless(tr):
    return estimator("hold").run(tr["gyr"], tr["acc"], tr["mag"], dt=1.0 / RATE).q


def bound(tr, rec, q_ll):
    return true_fill(q_ll, tr["trial"], rec)


def regions(rec, near_s):
    """(in_gap, near, far) masks: near = received within near_s of a lost sample."""
    lost = ~rec
    k = int(round(near_s * RATE))
    idx = np.flatnonzero(lost)
    near = np.zeros(len(rec), bool)
    if idx.size:
        d = np.full(len(rec), np.inf)
        pos = np.arange(len(rec))
        j = np.searchsorted(idx, pos)
        left = idx[np.clip(j - 1, 0, idx.size - 1)]
        right = idx[np.clip(j, 0, idx.size - 1)]
        d = np.minimum(np.abs(pos - left), np.abs(pos - right))
        near = rec & (d <= k)
    return lost, near, rec & ~near


def decompose(q, tr, rec, near_s):
    """Total RMSE and each region's share (deg, sqrt of share of the mean square) and its own RMSE."""
    err = np.degrees(metrics.orientation_error(q, tr["q"]).total)
    m = tr["movement"] & np.isfinite(err)
    tot = float(np.sqrt(np.mean(err[m] ** 2)))
    out = {"total": tot}
    for name, r in zip(("gap", "near", "far"), regions(rec, near_s)):
        sel = r & m
        out[name + "_share"] = float(np.sqrt(np.sum(err[sel] ** 2) / m.sum()))
        out[name + "_rmse"] = float(np.sqrt(np.mean(err[sel] ** 2))) if sel.any() else np.nan
    return out


def table(rows_by_method, trs):
    """Mean over trials of per-trial means over seeds, for each method and field."""
    keys = ("total", "gap_share", "near_share", "far_share", "gap_rmse", "near_rmse", "far_rmse")
    print(f"{'method':22s}" + "".join(f"{k:>11s}" for k in keys))
    for name, per_trial in rows_by_method.items():
        vals = [np.mean([np.nanmean([r[k] for r in seeds]) for seeds in per_trial]) for k in keys]
        print(f"{name:22s}" + "".join(f"{v:11.2f}" for v in vals))
    print("\ntotal per fold")
    print(f"{'method':22s}" + "".join(f"{g[:10]:>11s}" for g in FOLDS))
    for name, per_trial in rows_by_method.items():
        tot = np.array([np.mean([r["total"] for r in seeds]) for seeds in per_trial])
        vals = [tot[[g in t["groups"] for t in trs]].mean() for g in FOLDS]
        print(f"{name:22s}" + "".join(f"{v:11.2f}" for v in vals))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--near", type=float, default=1.0)
    args = ap.parse_args()
    from wsnmocap.offline import smooth

    trs = trials()
    rows = {"bound:true-fill": [], "offline": [], "lossless": []}
    for tr in trs:
        q_ll = lossless(tr)
        for key in rows:
            rows[key].append([])
        for rec in tr["received"]:
            rows["bound:true-fill"][-1].append(decompose(bound(tr, rec, q_ll), tr, rec, args.near))
            rows["offline"][-1].append(decompose(smooth(estimator().filter, tr["gyr"], tr["acc"], tr["mag"], 1.0 / RATE, rec).q,
                                                 tr, rec, args.near))
            rows["lossless"][-1].append(decompose(q_ll, tr, rec, args.near))
    table(rows, trs)
    print(f"\nload average {os.getloadavg()}")


if __name__ == "__main__":
    main()
