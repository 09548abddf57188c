"""The VQF backend's loss-tolerant run against ``vqf.VQF.updateBatch`` (issue 16's speed goal, ≥ 0.8×).

    nice -n 10 .venv/bin/python benchmarks/v2_vqf_speed.py [--rounds 21] [--base main]

The same synthetic sequence and loss as ``make bench`` (benchmarks/run.py's
row "wsnmocap VQF slerp, 10 % loss": 100,000 samples at 100 Hz,
``ge:p=0.028,r=0.25``, 6-sample packets), timed alone so it can be repeated
more often: interleaved rounds (every call sees the same background load),
best of the rounds, wall and CPU time (this thread's). The ratio is
updateBatch's time over ours (1.0 = as fast as vqf itself). Prints the load
average before and after. ``--base REV`` also runs that git revision's
wsnmocap (exported as in ``pipeline_ab.py``) in the same rounds and prints
the largest difference between its quaternions and this checkout's
(scalar first, sensor→ENU): a speed change must show 0 there.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

# Must precede every numba import when a base revision is exported (numba reads its configuration once).
if "--base" in sys.argv:
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="wsnmocap-ab-numba-")

import numpy as np  # noqa: E402

from bench_common import SEED, make_sequence, time_round_robin  # noqa: E402

REF = "vqf VQF updateBatch"


def calls(strategies, base: bool, seq, rec) -> dict:
    """``name -> fn``: vqf's updateBatch, then each strategy on this checkout (and on the base revision)."""
    import vqf

    import wsnmocap.hybrid

    g, acc, mag, dt = seq.gyr, seq.acc, seq.mag, seq.dt
    out = {REF: lambda: vqf.VQF(dt).updateBatch(g, acc, mag)["quat9D"]}
    pkgs = [("", wsnmocap.hybrid)]
    if base:
        import wsnmocap_base.hybrid

        pkgs.append((" base", wsnmocap_base.hybrid))
    for s in strategies:
        for tag, pkg in pkgs:
            est = pkg.LossTolerantEstimator
            out[f"{s}@vqf{tag}"] = lambda s=s, est=est: est("vqf", s).run(g, acc, mag, dt=dt, received=rec).q
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=21)
    ap.add_argument("--strategies", default="hold,slerp,slerp-output,interp,dt-stretch")
    ap.add_argument("--base", default=None, help="git revision to compare against in the same rounds (A/B)")
    a = ap.parse_args()
    if a.base:
        from pipeline_ab import export_base

        tmp = Path(tempfile.mkdtemp(prefix="wsnmocap-ab-"))
        export_base(a.base, tmp)
        sys.path.insert(0, str(tmp))
    from wsnmocap.loss import inject

    seq = make_sequence()
    n = len(seq)
    rec = inject(n, "ge:p=0.028,r=0.25", SEED, samples_per_packet=6).sample_received
    fns = calls(a.strategies.split(","), bool(a.base), seq, rec)
    for fn in fns.values():
        fn()  # warm-up
    load0 = os.getloadavg()
    t = time_round_robin(fns, n, a.rounds)
    load1 = os.getloadavg()
    ref_w, ref_c = t[REF].best, min(t[REF].cpu_times)
    gaps = int(np.count_nonzero(np.diff(rec.astype(np.int8)) == 1))
    print(f"{n} samples, {gaps} gaps, {a.rounds} interleaved rounds, nice {os.nice(0)}; load {load0[0]:.1f} before, {load1[0]:.1f} after")
    print("| call | best wall ms | ratio (wall) | best CPU ms | ratio (CPU) | per gap µs over updateBatch (CPU) |"
          + (" max abs Δq vs base |" if a.base else ""))
    print("|:---|---:|---:|---:|---:|---:|" + ("---:|" if a.base else ""))
    for k in fns:
        w, c = t[k].best, min(t[k].cpu_times)
        row = f"| {k} | {w * 1e3:.1f} | {ref_w / w:.3f} | {c * 1e3:.1f} | {ref_c / c:.3f} | {(c - ref_c) / gaps * 1e6:.1f} |"
        if a.base:
            same = k != REF and not k.endswith(" base")
            row += f" {np.nanmax(np.abs(t[k].result - t[k + ' base'].result)):.1e} |" if same else " |"
        print(row)


if __name__ == "__main__":
    main()
