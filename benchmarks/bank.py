"""EstimatorBank benchmark: µs of CPU per packet, ``push_packet`` one by one against one ``push_packets`` per batch.

Not a test. ``.venv/bin/python benchmarks/bank.py [--nodes 2000] [--seconds 3] [--batch 500] [--loss 0.1]``.

Every node runs the default Madgwick filter (MARG, ENU) with one strategy per row of the
table; its packets carry 6 samples at 50 Hz (the receiver's layout) of the benchmark's smooth
rotation (``bench_common.make_sequence``, each node from its own offset), with a fraction
``--loss`` of packets lost (``lost_before`` = 6 per lost packet). Packets are taken in arrival
order: every node's packet ``t`` (nodes shuffled), then every node's packet ``t + 1``, cut into
batches of ``--batch`` packets. The same packets run through independent copies of the
estimators with ``push_packet`` and through an :class:`EstimatorBank`, in one process, one after
the other per round (best of ``--rounds``), and the outputs are checked to be bit-identical.
Prints CPU µs per packet (``time.process_time``) and the load average; ``--json`` writes them.

``run per node`` is the floor the per-packet overhead is measured against: each node's packets
joined into one stream (lost samples as NaN rows) and run by one ``LossTolerantEstimator.run``
call per node, which gives the same outputs (checked).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time

import numpy as np

from bench_common import make_sequence, machine_info
from wsnmocap.hybrid.bank import EstimatorBank
from wsnmocap.hybrid.estimator import LossTolerantEstimator

P = 6  # samples per packet
RATE = 50.0  # Hz
STRATEGIES = ("slerp", "interp+gated")


def make_packets(nodes: int, seconds: float, loss: float, seed: int = 1):
    """Arrival-ordered packets of ``nodes`` nodes: rows, (k, P, 3) gyr/acc/mag, lost_before, dt."""
    per_node = int(seconds * RATE) // P
    seq = make_sequence(n=per_node * P + nodes, dt=1.0 / RATE)
    rng = np.random.default_rng(seed)
    rows, idx, lost_before = [], [], []
    gap = np.zeros(nodes, dtype=np.int64)
    for t in range(per_node):
        for node in rng.permutation(nodes):
            if t > 0 and rng.random() < loss:
                gap[node] += P
                continue
            rows.append(node)
            idx.append(node + t * P)
            lost_before.append(gap[node])
            gap[node] = 0
    take = np.asarray(idx)[:, None] + np.arange(P)
    k = len(rows)
    return (np.asarray(rows, dtype=np.int64), seq.gyr[take], seq.acc[take], seq.mag[take],
            np.asarray(lost_before, dtype=np.int64), np.full(k, 1.0 / RATE))


def started_estimators(strategy: str, nodes: int, packets) -> list[LossTolerantEstimator]:
    """One started estimator per node (seeded with that node's first packet, as a receiver would)."""
    rows, g, a, m, _, _ = packets
    ests = [LossTolerantEstimator("madgwick", strategy) for _ in range(nodes)]
    first = np.unique(rows, return_index=True)[1]
    for j in first:
        ests[rows[j]].push_packet(g[j], a[j], m[j], dt=1.0 / RATE)
    return ests


def run_one_by_one(ests, packets, skip):
    rows, g, a, m, lb, dt = packets
    out = []
    for j in range(rows.shape[0]):
        if skip[j]:
            continue
        out.append(ests[rows[j]].push_packet(g[j], a[j], m[j], dt=float(dt[j]), lost_before=int(lb[j])).q)
    return out


def run_bank(bank, packets, batch: int):
    rows, g, a, m, lb, dt = packets
    out = []
    for b in range(0, rows.shape[0], batch):
        sl = slice(b, b + batch)
        out.append(bank.push_packets(rows[sl], g[sl], a[sl], m[sl], lb[sl], dt[sl]))
    return out


def per_node_streams(nodes: int, packets):
    """Each node's packets joined into one stream (lost samples as NaN rows, received False), for ``run``."""
    rows, g, a, m, lb, _ = packets
    out = []
    for node in range(nodes):
        js = np.flatnonzero(rows == node)
        n = int(lb[js].sum()) + P * js.size
        G, A, M = (np.full((n, 3), np.nan) for _ in range(3))
        rec = np.zeros(n, dtype=bool)
        at = 0
        for j in js:
            at += lb[j]
            G[at:at + P], A[at:at + P], M[at:at + P] = g[j], a[j], m[j]
            rec[at:at + P] = True
            at += P
        out.append((G, A, M, rec))
    return out


def run_streams(ests, streams):
    return [e.run(G, A, M, dt=1.0 / RATE, received=rec).q for e, (G, A, M, rec) in zip(ests, streams)]


def per_node_q(results, rows, nodes: int):
    """The bank's received-sample outputs regrouped per node (in each node's order)."""
    q = np.concatenate([r.q for r in results])
    start = np.concatenate([[0], np.cumsum(np.concatenate([np.diff(r.start) for r in results]))])
    parts = [[] for _ in range(nodes)]
    for j, node in enumerate(rows.tolist()):
        parts[node].append(q[start[j]:start[j + 1]])
    return [np.concatenate(p) if p else np.empty((0, 4)) for p in parts]


def measure(strategy: str, nodes: int, packets, batch: int, rounds: int) -> dict:
    base = started_estimators(strategy, nodes, packets)
    skip = np.zeros(packets[0].shape[0], dtype=bool)
    skip[np.unique(packets[0], return_index=True)[1]] = True  # the seeding packets
    k = int((~skip).sum())
    kept = tuple(x[~skip] for x in packets)
    best = {"push_packet": np.inf, "bank": np.inf, "run_per_node": np.inf}
    streams = per_node_streams(nodes, kept)
    for _ in range(rounds):
        whole = copy.deepcopy(base)
        t0 = time.process_time()
        q_whole = run_streams(whole, streams)
        best["run_per_node"] = min(best["run_per_node"], time.process_time() - t0)
        ref = copy.deepcopy(base)
        t0 = time.process_time()
        q_ref = run_one_by_one(ref, packets, skip)
        best["push_packet"] = min(best["push_packet"], time.process_time() - t0)
        bank = EstimatorBank(copy.deepcopy(base))
        t0 = time.process_time()
        res = run_bank(bank, kept, batch)
        best["bank"] = min(best["bank"], time.process_time() - t0)
    q_bank = np.concatenate([r.q for r in res])
    if not np.array_equal(np.concatenate(q_ref), q_bank, equal_nan=True):
        raise SystemExit(f"{strategy}: bank and push_packet outputs differ")
    if not all(np.array_equal(e.filter._state, f.filter._state) for e, f in zip(ref, bank.estimators)):
        raise SystemExit(f"{strategy}: bank and push_packet states differ")
    if not all(np.array_equal(qw, qb, equal_nan=True) for qw, qb in zip(q_whole, per_node_q(res, kept[0], nodes))):
        raise SystemExit(f"{strategy}: run over each node's stream differs from the packets")
    us = {name: 1e6 * t / k for name, t in best.items()}
    return {"strategy": strategy, "packets": k, **{f"{n}_us_per_packet": v for n, v in us.items()},
            "speedup": us["push_packet"] / us["bank"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--batch", type=int, default=500, help="packets per push_packets call")
    ap.add_argument("--loss", type=float, default=0.1, help="fraction of packets lost")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    packets = make_packets(args.nodes, args.seconds, args.loss)
    rows = []
    print(f"{args.nodes} nodes, {args.seconds} s at {RATE:g} Hz, {P} samples/packet, {args.loss:.0%} packets lost, "
          f"batches of {args.batch}; CPU µs per packet, best of {args.rounds}")
    for strategy in STRATEGIES:
        r = measure(strategy, args.nodes, packets, args.batch, args.rounds)
        rows.append(r)
        print(f"  madgwick+{strategy:<14} push_packet {r['push_packet_us_per_packet']:7.2f}   "
              f"bank {r['bank_us_per_packet']:6.2f}   ({r['speedup']:.1f}×, {r['packets']} packets)   "
              f"run per node {r['run_per_node_us_per_packet']:6.2f}")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows, "machine": machine_info(),
                       "command": "benchmarks/bank.py " + " ".join(argv if argv is not None else sys.argv[1:])}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
