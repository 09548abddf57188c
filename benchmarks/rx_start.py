"""The receiver's cost at a session's start, at 2,000 nodes: CPU per slice of traffic time, and the longest feeds.

At a session's start every node's first packet goes through the per-datagram path and is held for the
reorder timeout; a receiver that also commits memory or drains every holding channel at every datagram
then stalls the serve loop, and a live session catches up the backlog for seconds (session 8's compiled
sequencing: a 454-835 ms loopback p99 from ~2 s of page faults in its first packets). This feeds the
loopback benchmark's traffic (``realtime.make_bodies``, ``realtime._stream``: 8 bodies of 250 nodes,
each node every 0.12 s, spread over the period) through one :class:`~wsnmocap.streaming.receiver_group.ReceiverGroup`
of source-pinned receivers after ``warm_up``, in feeds of ``--batch`` datagrams on a virtual clock, no
recording, and prints the process CPU time spent in each slice of traffic time and the longest feeds.

    .venv/bin/python benchmarks/rx_start.py [--nodes 2000] [--seconds 2] [--batch 64]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

SLICES = ((0.0, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, 2.0))


def feed_times(n_nodes: int, seconds: float, batch: int) -> np.ndarray:
    """``(feeds, 2)``: each feed's first datagram's time after the traffic's start (s), and the CPU it took (s)."""
    import realtime
    from wsnmocap.streaming import Receiver, VirtualClock
    from wsnmocap.streaming.pinning import SourcePinning
    from wsnmocap.streaming.receiver_group import ReceiverGroup
    from wsnmocap.streaming.session import warm_up
    from wsnmocap.streaming.transports import Datagram

    bodies = realtime.make_bodies(n_nodes)
    warm_up(bodies[0])
    clock = VirtualClock()
    pins, merged = [], []
    for b, body in enumerate(bodies):
        pins.append(SourcePinning(Receiver(body, clock=clock)))
        merged += [(t, b, Datagram(d, t, f"udp:127.0.0.1:{40000 + b}")) for t, d in realtime._stream(body, seconds)]
    merged.sort(key=lambda x: x[0])
    group = ReceiverGroup(pins)
    out = []
    for i in range(0, len(merged), batch):
        part = merged[i:i + batch]
        clock.advance_to(part[-1][0])
        per_body = realtime.split_by_body(part, len(pins))
        c = time.process_time()
        group.feed(per_body)
        group.poll()
        out.append((part[0][0] - merged[0][0], time.process_time() - c))
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds of traffic")
    ap.add_argument("--batch", type=int, default=64, help="datagrams per feed")
    args = ap.parse_args(argv)
    import os

    f = feed_times(args.nodes, args.seconds, args.batch)
    print(f"{args.nodes} nodes, feeds of {args.batch}, load average {os.getloadavg()[0]:.2f}")
    for lo, hi in SLICES:
        m = (f[:, 0] >= lo) & (f[:, 0] < hi)
        if m.any():
            print(f"  traffic {lo:.2f}-{hi:.2f} s: CPU {f[m, 1].sum():.3f} s, longest feed {1e3 * f[m, 1].max():.1f} ms")
    top = np.argsort(-f[:, 1])[:3]
    print("  longest feeds (traffic time s, CPU ms):", [(round(float(f[i, 0]), 3), round(1e3 * float(f[i, 1]), 1)) for i in top])
    return 0


if __name__ == "__main__":
    sys.exit(main())
