"""Leave-one-BROAD-group-out cross-validation of the offline smoother's constants (issue 12).

Same data, losses and score as ``wsnmocap eval --offline`` (BROAD at 50 Hz,
6-sample packets, ``ge:p=0.028,r=0.25``, seeds 0-4, Madgwick β = 0.12; a
trial's score is its total RMSE over the movement samples, mean over seeds).
The grid is every combination of ``window``, ``balance``, ``rate_floor`` and
``iron_prior`` (:class:`wsnmocap.offline.OfflineSettings`; ``iron_tau`` stays
at the causal ``window_iron_tau``, 5 s); for each BROAD group that
partitions the trials the setting with the lowest mean over the *other* groups'
trials is scored on the group (*out-of-sample*), beside the setting chosen on
all trials (*in-sample*). Scores are cached in ``$WSNMOCAP_TUNE_CACHE``
(default ~/.cache/wsnmocap-tune), keyed by the source's identity.

    .venv/bin/python benchmarks/offline_cv.py [--jobs 2]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from offline_study import CACHE, FOLDS, RATE, bound, estimator, lossless, trials
from wsnmocap import metrics
from wsnmocap.evaluation.runner import code_identity
from wsnmocap.offline import OfflineSettings, smooth

# balance 0.45 was worse than 0.9 everywhere in the previous round (14.06-14.99° against 13.55-14.66°) and is left out.
GRID = {"window": (3.0, 5.0), "balance": (0.9, 1.8, 3.6), "rate_floor": (1.0, 3.0, 10.0),
        "iron_prior": (0.03, 0.1, 0.3, 1.0)}


def _total(q, tr):
    return metrics.rmse_deg(metrics.orientation_error(q, tr["q"]).total, tr["movement"])


def _score(args):
    kw, i = args
    tr = trials()[i]
    if kw is None:  # the bound
        q_ll = lossless(tr)
        return float(np.mean([_total(bound(tr, rec, q_ll), tr) for rec in tr["received"]]))
    s = OfflineSettings(**kw)
    return float(np.mean([_total(smooth(estimator().filter, tr["gyr"], tr["acc"], tr["mag"], 1.0 / RATE, rec, s).q, tr)
                          for rec in tr["received"]]))


def scores(configs, jobs):
    """Per-trial scores (n_configs, n_trials) of each settings dict (None: bound:true-fill), cached on disk."""
    path = CACHE / f"offline-cv-{code_identity()[:16]}.json"
    db = json.loads(path.read_text()) if path.exists() else {}
    n = len(trials())
    key = lambda kw, i: json.dumps([sorted(kw.items()) if kw else None, i])  # noqa: E731
    todo = [(kw, i) for kw in configs for i in range(n) if key(kw, i) not in db]
    if todo:
        with ProcessPoolExecutor(jobs) as pool:
            for (kw, i), v in zip(todo, pool.map(_score, todo, chunksize=1)):
                db[key(kw, i)] = v
        path.write_text(json.dumps(db))
    return np.array([[db[key(kw, i)] for i in range(n)] for kw in configs])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    trs = trials()
    folds = np.array([next(g for g in FOLDS if g in t["groups"]) for t in trs])
    grid = [dict(zip(GRID, v)) for v in itertools.product(*GRID.values())]
    sc = scores(grid + [None], args.jobs)
    sc, bnd = sc[:-1], sc[-1]
    pick_all = int(np.argmin(sc.mean(1)))
    out = np.empty(len(trs))
    print("| left-out group | trials | bound:true-fill | in-sample | out-of-sample | out/in | chosen without it |")
    print("|:---|---:|---:|---:|---:|---:|:---|")
    for g in FOLDS:
        test = folds == g
        pick = int(np.argmin(sc[:, ~test].mean(1)))
        out[test] = sc[pick, test]
        i_s, o_s = sc[pick_all, test].mean(), sc[pick, test].mean()
        print(f"| {g} | {test.sum()} | {bnd[test].mean():.2f} | {i_s:.2f} | {o_s:.2f} | {o_s / i_s:.3f} | "
              f"{', '.join(f'{k}={v}' for k, v in grid[pick].items())} |")
    i_all = sc[pick_all].mean()
    print(f"| **all trials** | {len(trs)} | {bnd.mean():.2f} | **{i_all:.2f}** | **{out.mean():.2f}** | "
          f"{out.mean() / i_all:.3f} | |")
    print(f"\nchosen on all trials: {grid[pick_all]}; ratio to bound:true-fill in-sample {i_all / bnd.mean():.3f}, "
          f"out-of-sample {out.mean() / bnd.mean():.3f}")
    print("\ngrid (mean total RMSE over all trials):")
    for kw, v in zip(grid, sc.mean(1)):
        print(f"  {kw}: {v:.2f}")
    print(f"\nload average {os.getloadavg()}")


if __name__ == "__main__":
    main()
