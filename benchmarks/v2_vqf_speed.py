"""The VQF backend's loss-tolerant run against ``vqf.VQF.updateBatch`` (issue 16's speed goal, ≥ 0.8×).

    nice -n 10 .venv/bin/python benchmarks/v2_vqf_speed.py [--rounds 21]

The same synthetic sequence and loss as ``make bench`` (benchmarks/run.py's
row "wsnmocap VQF slerp, 10 % loss": 100,000 samples at 100 Hz,
``ge:p=0.028,r=0.25``, 6-sample packets), timed alone so it can be repeated
more often: interleaved rounds (every call sees the same background load),
best of the rounds, wall and CPU time. The ratio is updateBatch's time over
ours (1.0 = as fast as vqf itself). Prints the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from bench_common import SEED, make_sequence, time_round_robin


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=21)
    ap.add_argument("--strategies", default="hold,slerp,slerp-output,interp,dt-stretch")
    a = ap.parse_args()
    import vqf

    from wsnmocap.hybrid import LossTolerantEstimator
    from wsnmocap.loss import inject

    seq = make_sequence()
    g, acc, mag, dt, n = seq.gyr, seq.acc, seq.mag, seq.dt, len(seq)
    rec = inject(n, "ge:p=0.028,r=0.25", SEED, samples_per_packet=6).sample_received
    calls = {"vqf VQF updateBatch": lambda: vqf.VQF(dt).updateBatch(g, acc, mag)["quat9D"]}
    for s in a.strategies.split(","):
        calls[f"{s}@vqf"] = lambda s=s: LossTolerantEstimator("vqf", s).run(g, acc, mag, dt=dt, received=rec).q
    for fn in calls.values():
        fn()  # warm-up
    load0 = os.getloadavg()
    cpu = {k: [] for k in calls}
    wall = time_round_robin({k: (lambda k=k, f=f: _cpu(cpu[k], f)) for k, f in calls.items()}, n, a.rounds)
    load1 = os.getloadavg()
    ref_w, ref_c = wall["vqf VQF updateBatch"].best, min(cpu["vqf VQF updateBatch"])
    gaps = int(np.count_nonzero(np.diff(rec.astype(np.int8)) == 1))
    print(f"{n} samples, {gaps} gaps, {a.rounds} interleaved rounds; load {load0[0]:.1f} before, {load1[0]:.1f} after")
    print("| call | best wall ms | ratio (wall) | best CPU ms | ratio (CPU) | per gap µs over updateBatch (CPU) |")
    print("|:---|---:|---:|---:|---:|---:|")
    for k in calls:
        w, c = wall[k].best, min(cpu[k])
        print(f"| {k} | {w * 1e3:.1f} | {ref_w / w:.3f} | {c * 1e3:.1f} | {ref_c / c:.3f} | {(c - ref_c) / gaps * 1e6:.1f} |")


def _cpu(sink: list, fn):
    t0 = time.process_time()
    out = fn()
    sink.append(time.process_time() - t0)
    return out


if __name__ == "__main__":
    main()
