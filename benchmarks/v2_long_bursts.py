"""Bursts longer than the history: is ``bridge`` still exact at the gap's end, and what does the fill degrade to?

    nice -n 10 .venv/bin/python benchmarks/v2_long_bursts.py [--trials all] [--seeds 5] [--spans LAYOUTS]

Pure node-side geometry (no filter), the real v2 path (``evaluation.packet_v2``:
node integration at the native rate → packets → bytes → decode), BROAD at
50 Hz, 6-sample packets, ``ge:p=0.028,r=0.25``, the same losses as ``eval``.
For every gap the receiver bridges:

* the **bridge's increment** ``Q_before⁻¹ ⊗ Q_after`` (the node's value at the
  last received sample before the gap and at the gap's last sample, the
  post-gap packet's value taken back by its own gyro), against the node's own
  increment over the gap: the error ``bridge`` adds at the gap's end;
* the **fill** ``bridge+fill`` writes (:func:`wsnmocap.hybrid.bridged.gap_ends`
  with :data:`~wsnmocap.hybrid.bridged.FILL_PACKETS` packets, then
  :func:`wsnmocap.hybrid.bridge.fill_gap` with
  :data:`~wsnmocap.hybrid.bridged.C2_SPEED`), against the node's own
  orientation at every lost sample, and the **end-point interpolation** of the
  same gap (Hermite between the two exact ends, no history).

Bursts fall in three classes: *every end a knot* (the fill's knots include
every lost packet end); *some ends missed* (the histories reach the gap's
start, but the spans of the packets read skip some ends, or a later loss cut
the packets read short); *longer than the history* (no history entry of the
``FILL_PACKETS`` packets from the first after the gap, all received, reaches
the first lost packet's end). Reported per class: bursts, lost packets, RMS of the fill
and of end-point interpolation over their lost samples (pooled), and the
worst bridge increment error. ``--spans``: ';'-separated layouts as
``v2_fill.py`` takes them (``1,1,3,4,4`` or a cycle ``1,1,2,2,4/2,3,4,6,8``).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.evaluation.packet_v2 import v2_trial
from wsnmocap.evaluation.runner import loss_seed
from wsnmocap.evaluation.trials import resolve_trials
from wsnmocap.hybrid.bridge import fill_gap, packet_increment
from wsnmocap.hybrid.bridged import C2_SPEED, FILL_PACKETS, BridgeCounts, gap_ends
from wsnmocap.loss import inject
from wsnmocap.node import DEFAULT_SPANS
from wsnmocap.node.history import layout_cycle

from v2_fill import node_truth, parse_layouts

PROFILE = "ge:p=0.028,r=0.25"
P = 6
CLASSES = ("every end a knot", "some ends missed", "longer than the history")


def _gap_rows(pk, gyr, dt, node_q, pre, post, fill_packets):
    """(class, lost packets, fill error², end-point error², bridge increment error) of one gap (degrees)."""
    node_last = qt.multiply(pk.q_end[post], qt.conjugate(packet_increment(gyr[post * P:(post + 1) * P], dt)))
    true_inc = qt.multiply(qt.conjugate(node_q[(pre + 1) * P - 1]), node_q[post * P - 1])
    used_inc = qt.multiply(qt.conjugate(qt.normalize(pk.q_end[pre])), node_last)
    bridge_err = float(np.degrees(qt.angle_between(used_inc, true_inc)))
    ends = gap_ends(pk, pre, post, node_last, BridgeCounts(), fill_packets)
    w0, w1 = gyr[(pre + 1) * P - 1], gyr[post * P]
    fill = fill_gap(ends, w0, w1, P, dt, C2_SPEED)
    bare = np.full_like(ends, np.nan)
    bare[0], bare[-1] = ends[0], ends[-1]
    endpoint = fill_gap(bare, w0, w1, P, dt)
    # The fill is relative to the node's value at the gap's start: compare increments, not frames.
    truth = node_q[(pre + 1) * P:post * P]
    base = qt.multiply(node_q[(pre + 1) * P - 1], qt.conjugate(ends[0]))
    ref = qt.multiply(qt.conjugate(np.broadcast_to(base, truth.shape)), truth)
    e_fill = np.degrees(qt.angle_between(fill, ref))
    e_end = np.degrees(qt.angle_between(endpoint, ref))
    reach = min(post + s - 1 - int(np.sum(pk.packet_spans(post + s))) for s in range(fill_packets)
                if post + s < pk.received.size)
    cls = CLASSES[2] if reach > pre + 1 else CLASSES[1] if not np.all(np.isfinite(ends)) else CLASSES[0]
    return cls, post - pre - 1, float(np.sum(e_fill ** 2)), float(np.sum(e_end ** 2)), e_fill.size, bridge_err


def one_trial(src, cycle, seeds, fill_packets):
    v2 = v2_trial(src, 50.0, P, cycle)
    tr = v2.trial
    ns = node_truth(src)
    n = len(tr.gyr)
    dt = 1.0 / float(tr.rate)
    rows = []
    for seed in seeds:
        loss = inject(n, PROFILE, seed=loss_seed(seed, src.name, PROFILE), samples_per_packet=P)
        rec_pk = loss.sample_received.reshape(-1, P).all(axis=1)
        pk = dataclasses.replace(v2.packets, received=rec_pk)
        got = np.flatnonzero(rec_pk)
        for pre, post in zip(got[:-1], got[1:]):
            if post > pre + 1:
                rows.append(_gap_rows(pk, tr.gyr, dt, ns.q[:n], int(pre), int(post), fill_packets))
    return rows


def summary(rows) -> dict:
    out = {}
    for c in CLASSES:
        r = [x for x in rows if x[0] == c]
        ns = sum(x[4] for x in r)
        out[c] = {"bursts": len(r), "lost_packets": sum(x[1] for x in r),
                  "fill_rms": float(np.sqrt(sum(x[2] for x in r) / ns)) if ns else float("nan"),
                  "endpoint_rms": float(np.sqrt(sum(x[3] for x in r) / ns)) if ns else float("nan"),
                  "bridge_max": max((x[5] for x in r), default=float("nan")),
                  "longest": max((x[1] for x in r), default=0), "shortest": min((x[1] for x in r), default=0)}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", default="all")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--spans", default=None, help="';'-separated layouts (default: the wire's)")
    ap.add_argument("--fill-packets", type=int, default=FILL_PACKETS)
    a = ap.parse_args()
    layouts = parse_layouts(a.spans) if a.spans else [layout_cycle(DEFAULT_SPANS)]
    for cycle in layouts:
        rows = []
        for src in resolve_trials(a.trials):
            rows += one_trial(src, cycle, range(a.seeds), a.fill_packets)
        s = summary(rows)
        lab = "/".join(",".join(map(str, sp)) for sp in cycle)
        tot_b = sum(v["bursts"] for v in s.values())
        tot_l = sum(v["lost_packets"] for v in s.values())
        print(f"\nlayout {lab}, {a.fill_packets} fill packets, {a.trials} trials, {a.seeds} seeds, {PROFILE}: {tot_b} bursts, "
              f"{tot_l} lost packets")
        print("| bursts | count | share of bursts | lost packets (share) | lengths, packets | fill RMS° | end-point "
              "interpolation RMS° | worst bridge increment error° |")
        print("|:---|---:|---:|---:|---:|---:|---:|---:|")
        for c in CLASSES:
            v = s[c]
            print(f"| {c} | {v['bursts']} | {v['bursts'] / tot_b:.1%} | {v['lost_packets']} "
                  f"({v['lost_packets'] / tot_l:.1%}) | {v['shortest']}–{v['longest']} | {v['fill_rms']:.2f} | "
                  f"{v['endpoint_rms']:.2f} | {v['bridge_max']:.4f} |")


if __name__ == "__main__":
    main()
