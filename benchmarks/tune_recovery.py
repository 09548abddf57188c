"""Choose the recovery strategies' default parameters by evaluation, not by guess.

Simulated forearm node (the paper's platform: L3GD20 + LSM303DLHC models, 50 Hz,
6-sample packets), smooth random arm motion (RandomMotion defaults), Gilbert-Elliott loss of about 10 %
in 4-packet bursts (``ge:p=0.028,r=0.25``), several seeds. For each parameter
grid the post-gap RMSE (2 s after each gap, against the true orientation) is
averaged over seeds; the best cell is printed with the whole grid.

    .venv/bin/python benchmarks/tune_recovery.py

The defaults in ``wsnmocap.hybrid.strategy.RecoverySettings`` come from this run
(see docs/recovery-defaults.md for the printed output), except the ``gate_*``
and ``window_*`` ones, which come from BROAD:

    .venv/bin/python benchmarks/tune_recovery.py --broad [--jobs 2]
    .venv/bin/python benchmarks/tune_recovery.py --schedule      # window_every: speed against BROAD accuracy

sensitivity of every ``gate_*`` / ``window_*`` constant (each halved and
doubled, or switched off) for ``interp+gated`` and ``interp+window``, then
leave-one-group-out cross-validation of the ``window`` constants that move the
result (benchmarks/broad_cv.py); output in docs/recovery-defaults.md and
docs/evaluation.md.
"""

from __future__ import annotations

import itertools
import sys

import numpy as np

from wsnmocap.filters import EKF, Madgwick
from wsnmocap.hybrid import LossTolerantEstimator, RecoverySettings
from wsnmocap.loss import inject
from wsnmocap.metrics import orientation_error, post_gap_rmse
from wsnmocap.simulation import RandomMotion, simulate_arm

PROFILE = "ge:p=0.028,r=0.25"
SEEDS = range(6)
LENGTH_S = 90.0
# The filters start from a single-frame estimate taken during motion; score only
# after they have converged, so the start-up transient does not drown the gaps.
SETTLE_S = 15.0


def trials():
    for seed in SEEDS:
        rec = simulate_arm(RandomMotion(seed=seed, length=LENGTH_S), seed=seed)
        node = rec.forearm
        loss = inject(len(node.gyr), PROFILE, seed=100 + seed)
        yield node, loss, rec.rate


DATA = []


def score(make_filter, strategy, **settings) -> float:
    vals = []
    for node, loss, rate in DATA:
        est = LossTolerantEstimator(make_filter(), strategy, settings=RecoverySettings(**settings))
        q = est.run(node.gyr, node.acc, node.mag, dt=1 / rate, received=loss.sample_received).q
        err = orientation_error(q, node.q).total
        settled = np.arange(len(err)) >= SETTLE_S * rate
        vals.append(post_gap_rmse(err, loss.events, rate, mask=settled))
    return float(np.degrees(np.mean(vals)))


def grid(title, make_filter, strategy, **axes):
    names = list(axes)
    results = {}
    for combo in itertools.product(*axes.values()):
        kw = dict(zip(names, combo))
        results[combo] = score(make_filter, strategy, **kw)
    best = min(results, key=results.get)
    print(f"\n{title}: post-gap RMSE [deg], {PROFILE}, {len(SEEDS)} seeds x {LENGTH_S:.0f} s")
    for combo, v in results.items():
        mark = "  <- best" if combo == best else ""
        print("  " + ", ".join(f"{n}={c}" for n, c in zip(names, combo)) + f": {v:.3f}{mark}")
    return dict(zip(names, best)), results[best]


def schedule_table(every_s=(0.0, 0.02, 0.04, 0.06, 0.12, 0.24), jobs=2) -> None:
    """``--schedule``: the window's solve schedule (``window_every``), speed against BROAD accuracy (issue 15).

    Speed: ``make bench``'s interp+window row (100 Hz, 10 % loss) over vqf's BasicVQF, CPU time, best of
    interleaved rounds in this process. Accuracy: ``tune_recovery.py --broad``'s score (50 Hz, 6-sample
    packets, ge:p=0.028,r=0.25, 5 seeds, post-gap RMSE), paired with the solve at every sample.
    """
    import os

    from bench_common import make_sequence, time_round_robin
    from broad_cv import Scorer, handover_jerk
    from run import pipeline_loss_mask
    import vqf

    seq = make_sequence()
    rec = pipeline_loss_mask(len(seq))
    g, a, m, dt = seq.gyr, seq.acc, seq.mag, seq.dt
    fns = {"BasicVQF": lambda: vqf.BasicVQF(dt).updateBatch(g, a, m)["quat9D"]}
    for e in every_s:
        st = RecoverySettings(window_every=e)
        fns[e] = lambda st=st: LossTolerantEstimator("madgwick", "interp+window", settings=st).run(
            g, a, m, dt=dt, received=rec).q
    for fn in fns.values():
        fn()
    load = os.getloadavg()[0]
    t = time_round_robin(fns, len(seq), 7)
    v = min(t["BasicVQF"].cpu_times)
    sc = Scorer("interp+window", jobs)
    scores = sc.scores([{"window_every": e} if e else {} for e in every_s])
    print(f"interp+window by window_every (load {load:.1f} -> {os.getloadavg()[0]:.1f}; bench at 100 Hz, BROAD at 50 Hz)")
    print("| window_every | bench x BasicVQF | BROAD post-gap | change | trials worse | jerk / lossless (worst) |")
    print("|---:|---:|---:|---:|---:|---:|")
    for e, sco in zip(every_s, scores):
        j = handover_jerk("interp+window", RecoverySettings(window_every=e))
        print(f"| {e:g} s | {v / min(t[e].cpu_times):.2f} | {sco.mean():.2f} | {sco.mean() - scores[0].mean():+.2f} | "
              f"{int((sco > scores[0] + 1e-9).sum())}/{len(sco)} | {j['mean']:.2f} ({max(j['ratio']):.2f}) |")


def main() -> int:
    if "--schedule" in sys.argv:
        sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
        schedule_table()
        return 0
    if "--broad" in sys.argv:
        from broad_cv_main import main as broad_main

        jobs = int(sys.argv[sys.argv.index("--jobs") + 1]) if "--jobs" in sys.argv else 2
        return broad_main(min(jobs, 2))
    DATA.extend(trials())
    madg = lambda: Madgwick(0.1)  # noqa: E731
    print(f"hold (Madgwick beta=0.1): {score(madg, 'hold'):.3f} deg")
    # mu = rho / (lambda/tau + rho) = rho*tau / (lambda + rho*tau): only the product matters,
    # which the grid shows as equal scores along each rho*tau diagonal.
    grid("slerp (Madgwick beta=0.1)", madg, "slerp", rho=[1, 2, 4, 8, 16, 32], tau=[1, 2, 4, 8])
    grid("adaptive-gain (Madgwick beta=0.1)", madg, "adaptive-gain", gain_boost=[5.0, 10.0, 20.0, 50.0, 100.0], gain_decay=[0.5, 1.0, 2.0, 4.0])
    print(f"\nhold (EKF): {score(EKF, 'hold'):.3f} deg")
    grid("ekf covariance growth", EKF, "ekf", gap_rate=[0.25, 0.5, 1.0, 2.0, 4.0])
    for s in ("dt-stretch", "interp", "interp+slerp"):
        print(f"{s} (Madgwick beta=0.1): {score(madg, s):.3f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
