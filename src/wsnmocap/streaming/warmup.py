"""Compiling (or loading from numba's cache) every kernel a serve session will call, before it listens.

numba compiles a kernel at its first call for each type signature. In a
session that first call would come with the first datagrams, the first gap,
the first restart, ...: with a cold cache that held the event loop for seconds
while the socket buffer overflowed (the soak lost 2,929 good packets that way,
``benchmarks/soak.py``). :func:`warm_up` makes those calls first, on data
that goes nowhere:

* each distinct estimator recipe of the body, packet by packet (the
  per-datagram path), with and without a gap;
* a throwaway :class:`~.receiver.Receiver` of the same body fed synthetic
  traffic through :meth:`~.receiver.Receiver.feed_batch` and
  :meth:`~.receiver.Receiver.feed`: the start, the batched fast lane (the
  estimator bank, the joint bank, the batch decoder), losses declared by the
  reorder timeout, reordering, duplicates, corrupt and unknown datagrams, a
  node restart, saturated and all-zero (no gravity) samples, v2 packets, and
  the final flush.

:class:`~.session.Session` (``wsnmocap serve``) calls it before it opens its
inputs: nothing is listening yet, so a cold cache costs start-up time, not
packets. A session on a :class:`~.receiver_group.SharedReceiveLoop` needs
nothing more: a group runs the same kernels on the same types (one decode,
one estimator-bank and one joint-bank call for all members;
tests/test_warmup.py feeds the traffic through a group after the warm-up and
sees no new signature).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from .body import BodyConfig, EstimatorConfig
from .receiver import Receiver
from .transports import Datagram, VirtualClock
from .wire import Packet, encode_packet

__all__ = ["warm_up", "warm_up_traffic"]

log = logging.getLogger(__name__)

_SOURCE = "udp:127.0.0.1:9"


def warm_up(body: BodyConfig) -> float:
    """Run every compiled path a session of ``body`` takes once (module docstring); return the seconds it took.

    Failures are logged, never raised: a session still starts (its first
    packets then pay for what was not compiled).
    """
    if not isinstance(body, BodyConfig):
        raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
    t0 = time.perf_counter()
    _warm_estimators(body)
    try:
        rx = Receiver(_small_windows(body), clock=(clock := VirtualClock()))
        for batch in warm_up_traffic(body):
            clock.advance_to(batch[-1].arrival_time)
            if len(batch) == 1:
                rx.feed_datagram(batch[0])
            else:
                rx.feed_batch(batch)
            rx.poll()
        clock.advance_to(clock.now + 10.0)
        rx.poll()
        rx.flush()
        rx.statistics()
    except Exception:
        log.exception("warm-up of the receive path failed")
    from .. import joints as jt

    q = np.tile([1.0, 0.0, 0.0, 0.0], (body.samples_per_packet, 1))
    jt.pitch(q)
    jt.relative_rotation_angle(q, q)
    return time.perf_counter() - t0


def _small_windows(body: BodyConfig) -> BodyConfig:
    """``body`` with short latency windows: the throwaway receiver runs the same kernels on the same types.

    A full-size table (80 KB a node, written when built) freed after the warm-up would raise glibc's
    threshold for mapping big blocks afresh; the session's big arrays (≥ 4 MB, which numpy asks huge
    pages for) then came from the heap, each one's first write faulting a fresh 2 MB page in the
    live loop (~15 ms each on the 2-core VM, the joint bank's first release: 55-60 ms instead of 20).
    """
    return dataclasses.replace(body, receiver=dataclasses.replace(body.receiver, latency_window=min(64, body.receiver.latency_window)))


def _warm_estimators(body: BodyConfig) -> None:
    seen: list[EstimatorConfig] = []
    P = body.samples_per_packet
    gyr = np.full((P, 3), 0.01)
    acc = np.tile([0.3, 0.2, 9.7], (P, 1))
    mag = np.tile([20.0, 1.0, -40.0], (P, 1))
    for n in body.nodes:
        if any(n.estimator == e for e in seen):
            continue
        seen.append(n.estimator)
        try:
            est = n.estimator.build()
            est.push_packet(gyr, acc, mag, dt=body.dt)
            est.push_packet(gyr, acc, mag, dt=body.dt, lost_before=P)
        except Exception:
            log.exception("warm-up of estimator %r failed", n.estimator)


def _counts(node, P: int, k: int, kind: str) -> np.ndarray:
    """(P, 9) int16 counts of a still node turning slowly (``kind``: "still", "zeros", "saturated")."""
    if kind == "zeros":
        return np.zeros((P, 9), np.int16)
    s = node.sensors
    phase = 0.05 * (k * P + np.arange(P))
    gyr = np.column_stack([0.2 * np.sin(phase), 0.1 * np.cos(phase), np.full(P, 0.05)])
    acc = np.tile([0.4, -0.3, 9.7], (P, 1))
    mag = np.tile([20.0, 2.0, -40.0], (P, 1))
    counts = s.to_counts(gyr, acc, mag)
    if kind == "saturated":
        counts[:, :3] = 32767
    return counts


def warm_up_traffic(body: BodyConfig, packets: int = 24) -> list[list[Datagram]]:
    """Batches of synthetic datagrams for every node of ``body`` (the paths: module docstring), in arrival order.

    Per node: ``packets`` packets at the body's packet period, packet 5 lost,
    8 and 9 swapped, 11 twice, 13 all-zero counts, 15 saturated, 17 in v2, a
    corrupt copy of 3; then an unknown node's datagram; a restart (sequence
    number and counter from 0) for the last quarter. Batches hold one packet
    slot of every node (the fast lane); every seventh slot is one datagram per
    batch (the per-datagram path).
    """
    from ..node.wire_v2 import PacketV2

    P = body.samples_per_packet
    period = P / body.rate
    restart = packets - packets // 4
    slots: list[list[tuple[float, bytes]]] = [[] for _ in range(packets + 1)]
    for j, node in enumerate(body.nodes):
        offset = 1.0 + period * j / max(1, len(body.nodes))
        for k in range(packets):
            kind = "zeros" if k == 13 else "saturated" if k == 15 else "still"
            seq = k if k < restart else k - restart
            raw = _counts(node, P, k, kind)
            if k == 17:  # a v2 packet (12-bit acc/mag, the node's own orientation)
                data = encode_packet(PacketV2(node.node_id, seq % 65536, seq * P % 65536, np.clip(raw, -2048, 2047),
                                              np.array([16384, 0, 0, 0], dtype=np.int16)))
            else:
                data = encode_packet(Packet(node.node_id, seq % 65536, seq * P % 65536, raw))
            slot = {8: 9, 9: 8}.get(k, k)
            t = offset + (slot + 1) * period  # 9 arrives where 8 was due, and 8 after it
            if k == 5:
                continue
            slots[slot].append((t, data))
            if k == 11:
                slots[slot].append((t + 0.001, data))
            if k == 3:
                slots[slot].append((t + 0.002, data[:-3] + bytes([data[-3] ^ 0x5A]) + data[-2:]))
    unknown = next(i for i in range(256) if body.node(i) is None) if len(body.nodes) < 256 else None
    if unknown is not None:
        slots[packets].append((1.0 + (packets + 1) * period, encode_packet(Packet(unknown, 0, 0, np.zeros((P, 9), np.int16)))))
    batches = []
    for k, slot in enumerate(slots):
        slot.sort(key=lambda x: x[0])
        grams = [Datagram(data, t, _SOURCE) for t, data in slot]
        if k % 7 == 6:
            batches.extend([d] for d in grams)
        elif grams:
            batches.append(grams)
    return batches
