"""Wire v2 design measurements on BROAD: history length K and encoding, burst coverage, fill error.

    .venv/bin/python benchmarks/v2_history.py [--trials all] [--seeds 5] [--rate 50]

For each K (the history word is always 64 bits: a 4-bit shared exponent and
3·K mantissas of ⌊60/3K⌋ bits) it reports, under ``ge:p=0.028,r=0.25`` with
6-sample packets: the share of bursts (and of lost packets) rebuilt at packet
resolution (bursts of ≤ K + 1 packets), and the RMS error (deg) of the node
orientation rebuilt at every lost sample (:func:`wsnmocap.hybrid.bridge.fill_gap`)
against the node's true values — the quantity ``bridge+fill`` adds to the
estimate. Pure node-side geometry: no filter involved.
"""

from __future__ import annotations

import argparse

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.evaluation.runner import loss_seed
from wsnmocap.evaluation.trials import load, resolve_trials
from wsnmocap.hybrid.bridge import fill_gap, packet_increment, recover_ends
from wsnmocap.loss import inject
from wsnmocap.node import decode_history, node_stream, q14_to_quat
from wsnmocap.node.ranges import EVAL_FULL_SCALE
from wsnmocap.node.wire_v2 import node_packets

PROFILE = "ge:p=0.028,r=0.25"


def _exact_history(q_end, i, spans):
    """The increments a lossless history with these spans would carry at packet i (upper bound)."""
    off = np.concatenate([[0], np.cumsum(spans)])
    h = np.full((len(spans), 3), np.nan)
    for j in range(len(spans)):
        a, b = i - 1 - off[j + 1], i - 1 - off[j]
        if a >= 0:
            h[j] = qt.as_rotvec(qt.multiply(qt.conjugate(q_end[a]), q_end[b]))
    return h, np.all(np.isfinite(h), axis=1), 1e-9


def parse_layout(text: str) -> tuple:
    """``"5"``: five one-packet entries; ``"1,1,2,4"``: entries spanning those packet counts."""
    return tuple([1] * int(text)) if "," not in text else tuple(int(x) for x in text.split(","))


def _one(src, rate, p, ks, seeds, exact=False, exp_bits=0):
    native = src.read()
    tr = load(src, rate)
    ns = node_stream(native.gyr, float(native.rate), float(tr.rate), tr.acc, tr.mag, EVAL_FULL_SCALE)
    dt = 1.0 / float(tr.rate)
    gyr = ns.counts[:, :3] * np.array(EVAL_FULL_SCALE.gyr_lsb)
    out = {}
    for layout in ks:
        k = len(layout)
        pk = node_packets(0, ns.counts, ns.q, p, k, spans=layout, exp_bits=exp_bits)
        m = len(pk)
        q_end = np.array([q14_to_quat(x.q_end) for x in pk])
        hist = [(_exact_history(q_end, i, layout) if exact else decode_history(x.history, k, exp_bits, layout)) for i, x in enumerate(pk)]
        cover = int(np.sum(layout)) + 1
        errs, errs_ends, bursts, covered, lost_pk, lost_cov = [], [], 0, 0, 0, 0
        beyond, within, end_err = [], [], []
        for seed in seeds:
            loss = inject(m * p, PROFILE, seed=loss_seed(seed, src.name, PROFILE), samples_per_packet=p)
            rec = loss.sample_received.reshape(-1, p).all(axis=1)
            last = None
            for i in range(m):
                if not rec[i]:
                    continue
                if last is not None and i > last + 1:
                    L = i - last - 1
                    bursts += 1
                    lost_pk += L
                    if L <= cover:
                        covered += 1
                        lost_cov += L
                    node_last = qt.multiply(q_end[i], qt.conjugate(packet_increment(gyr[i * p:(i + 1) * p], dt)))
                    h, known, step = hist[i]
                    for name, kn in (("hist", known), ("ends", np.zeros_like(known))):
                        older = np.full((cover, 4), np.nan)
                        for c in range(L, cover):
                            if i - 1 - c >= 0 and rec[i - 1 - c]:
                                older[c] = q_end[i - 1 - c]
                        er = recover_ends(q_end[last], node_last, h, kn, step, L, layout, older)
                        fill = fill_gap(er.ends, gyr[(last + 1) * p - 1], gyr[i * p], p, dt)
                        true = ns.q[(last + 1) * p:i * p]
                        e = np.degrees(qt.angle_between(fill, true))
                        (errs if name == "hist" else errs_ends).append(e)
                        if name == "hist":
                            (within if L <= cover else beyond).append(e)
                            end_err.append(e[-1])
                last = i
        e = np.concatenate(errs)
        e0 = np.concatenate(errs_ends)
        rms = lambda parts: float(np.sqrt(np.mean(np.concatenate(parts) ** 2))) if parts else float("nan")
        out[layout] = (bursts, covered, lost_pk, lost_cov, float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(e0**2))),
                       rms(within), rms(beyond), float(np.max(end_err)))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", default="all")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--k", default="2;3;4;5;6", help="';'-separated layouts: K (one-packet entries) or spans 1,1,2,4")
    ap.add_argument("--exp-bits", type=int, default=0, help="per-entry exponent bits (0: one shared exponent)")
    ap.add_argument("--exact", action="store_true", help="unquantised history (what coverage alone gives)")
    a = ap.parse_args()
    ks = [parse_layout(x) for x in a.k.split(";")]
    tot = {k: np.zeros(4) for k in ks}
    longs = {k: [] for k in ks}
    print(f"{'trial':34s} " + " ".join(f"{str(k):>20s}" for k in ks) + "   (fill RMS deg)")
    sq = {k: [] for k in ks}
    for src in resolve_trials(a.trials):
        r = _one(src, a.rate, 6, ks, range(a.seeds), a.exact, a.exp_bits)
        print(f"{src.name:34s} " + " ".join(f"{r[k][4]:20.2f}" for k in ks))
        for k in ks:
            tot[k] += np.array(r[k][:4])
            sq[k].append((r[k][4], r[k][5]))
            longs[k].append(r[k][6:])
    for k in ks:
        b, c, lp, lc = tot[k]
        print(f"spans {k} (K={len(k)}, {a.exp_bits} exponent + {(60 - len(k) * a.exp_bits) // (3 * len(k))} mantissa bits per entry): bursts within reach {c / b:.1%} "
              f"({int(c)}/{int(b)}), lost packets in them {lc / lp:.1%}; mean over trials of fill RMS "
              f"{np.mean([x[0] for x in sq[k]]):.2f} deg, ends only {np.mean([x[1] for x in sq[k]]):.2f} deg; "
              f"bursts within reach {np.nanmean([x[0] for x in longs[k]]):.2f} deg, beyond "
              f"{np.nanmean([x[1] for x in longs[k]]):.2f} deg (mean over trials); worst error at a gap's end "
              f"{max(x[2] for x in longs[k]):.4f} deg")


if __name__ == "__main__":
    main()
