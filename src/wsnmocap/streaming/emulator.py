"""Virtual IMU nodes: replay recorded or simulated samples as radio packets, in real time, with loss.

Each node of a body configuration gets a stream of raw ``(N, 9)`` int16
counts (:func:`load_source`), cut into packets exactly as its firmware would
(:func:`~.wire.packets_from_counts`). A seeded loss model per node
(:func:`~wsnmocap.loss.parse_profile` profiles) decides in advance which
packets the radio drops; optionally some packets are duplicated (a MAC
retransmission whose acknowledgement was lost) or corrupted (one reading
byte flipped, so the receiver sees a CRC error). :class:`Emulator` then sends
the rest at their deadlines through any ``send(bytes)`` callable (a
:class:`~.udp.UdpSender`, a :class:`~.transports.SerialSender`, ...).

Pacing: node ``i`` of ``n`` sends packet ``k`` at ``start + (φᵢ + (k + 1)·T)
/ speed`` with ``T = P / rate`` (0.12 s for 6 samples at 50 Hz) and phase
``φᵢ = i·T/n`` (nodes are not synchronised, so their packets interleave).
Deadlines are absolute, so a late send does not delay the following ones (no
drift); packets whose deadlines have passed are sent at once, in order.

Sources (:func:`load_source`) are in :mod:`.sources`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ..loss import LossModel, NoLoss, parse_profile
from ..arrays import check_int, check_real
from .body import BodyConfig
from ..node import DEFAULT_EXP_BITS, DEFAULT_SPANS, history_entries, half_angle_constants, integrate_counts, q30_to_float
from ..node.wire_v2 import V2_HEADER_SIZE, node_packets, v2_packet_size
from .sources import SOURCE_KINDS, NativeSignal, NodeSignal, load_source, native_stream
from .wire import encode_packet, packets_from_counts

__all__ = [
    "SOURCE_KINDS",
    "NodeSignal",
    "NativeSignal",
    "load_source",
    "parse_loss_options",
    "NodePlan",
    "NodeEmulation",
    "EmulatorResult",
    "Emulator",
]

# Bytes a corruption may hit: the readings (the header's node byte stays, so the
# receiver attributes the CRC error to the right node).
_READINGS_OFFSET = 6


def parse_loss_options(options, body: BodyConfig) -> dict[int, LossModel]:
    """Loss model per node id from ``--loss`` texts: ``PROFILE`` (every node) or ``NODE=PROFILE``.

    ``NODE`` is a segment name or node id of ``body``; a later option for the
    same node wins, node-specific options win over a global one. Nodes no
    option names get no loss. Raises ``ValueError`` naming the bad option.
    """
    seg_to_id = {n.segment: n.node_id for n in body.nodes}
    ids = {n.node_id for n in body.nodes}
    default: LossModel = NoLoss()
    per_node: dict[int, LossModel] = {}
    for text in options or ():
        if not isinstance(text, str):
            raise ValueError(f"loss option must be text, got {text!r}")
        head, sep, rest = text.partition("=")
        key = head.strip()
        target = None
        if sep and ":" not in key:
            if key in seg_to_id:
                target = seg_to_id[key]
            elif key.isdigit() and int(key) in ids:
                target = int(key)
            elif key.lower() not in ("bernoulli", "ge", "burst", "lognormal", "trace", "none"):
                raise ValueError(f"loss option {text!r}: {key!r} is no segment or node id of the body "
                                 f"(segments: {', '.join(seg_to_id)})")
        try:
            model = parse_profile(rest if target is not None else text)
        except ValueError as exc:
            raise ValueError(f"loss option {text!r}: {exc}") from None
        if target is None:
            default = model
        else:
            per_node[target] = model
    return {n.node_id: per_node.get(n.node_id, default) for n in body.nodes}


@dataclass(frozen=True, eq=False)
class NodePlan:
    """What one virtual node will do, decided before the first send.

    ``packets`` the encoded packets in order; ``exists`` False where the
    source lacks a sample of the packet; ``dropped`` True where the loss model
    drops it; ``corrupt`` and ``duplicate`` where it is sent corrupted or twice;
    ``clipped`` (v2) samples whose acc/mag counts were clipped to 12 bits.
    """

    node_id: int
    segment: str
    packets: list
    exists: np.ndarray
    dropped: np.ndarray
    corrupt: np.ndarray
    duplicate: np.ndarray
    corrupt_bytes: np.ndarray = field(repr=False)
    model: LossModel = field(default_factory=NoLoss)
    clipped: int = 0

    def __len__(self) -> int:
        return len(self.packets)


@dataclass
class NodeEmulation:
    """Counts of one virtual node after a run.

    packets
        Packet slots whose deadline came (the rest were not reached).
    sent
        Datagrams sent (corrupted ones and duplicates included).
    dropped
        Slots the loss model dropped (not sent).
    corrupted, duplicates
        Slots sent corrupted (the receiver sees a CRC error); extra copies sent.
    source_gaps
        Slots not sent because the source lacks a sample of them.
    delivered
        Slots sent intact.
    lost_between
        Slots not delivered intact between the first and the last delivered
        one: what the receiver can know of, its ``lost`` count.
    """

    node_id: int
    segment: str
    profile: str
    packets: int = 0
    sent: int = 0
    dropped: int = 0
    corrupted: int = 0
    duplicates: int = 0
    source_gaps: int = 0
    delivered: int = 0
    lost_between: int = 0

    @property
    def loss_rate(self) -> float:
        """Dropped slots / slots reached (the loss model's realised rate)."""
        return self.dropped / self.packets if self.packets else math.nan

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("node_id", "segment", "profile", "packets", "sent", "dropped", "corrupted",
                                              "duplicates", "source_gaps", "delivered", "lost_between")}


@dataclass
class EmulatorResult:
    """What an :class:`Emulator` run did: per node id a :class:`NodeEmulation`, and timing.

    ``late_max`` is the largest delay (s, wall clock) of a send behind its
    deadline; ``elapsed`` the wall time of the run; ``stopped`` True when
    stopped before the end of the source.
    """

    nodes: dict[int, NodeEmulation]
    elapsed: float = 0.0
    late_max: float = 0.0
    speed: float = 1.0
    stopped: bool = False

    @property
    def sent(self) -> int:
        return sum(n.sent for n in self.nodes.values())

    @property
    def dropped(self) -> dict[int, int]:
        """Node id → packets the loss model dropped."""
        return {nid: n.dropped for nid, n in self.nodes.items()}

    def as_dict(self) -> dict:
        return {"nodes": {str(k): v.as_dict() for k, v in self.nodes.items()}, "sent": self.sent,
                "elapsed_s": self.elapsed, "late_max_s": self.late_max, "speed": self.speed, "stopped": self.stopped}


def _probability(v, name: str) -> float:
    return check_real(v, name, lo=0.0, hi=1.0, finite=False)


class Emulator:
    """Virtual nodes of ``body`` sending ``signals`` (from :func:`load_source`) as packets, paced in real time.

    Parameters
    ----------
    body : BodyConfig
        Rate, samples per packet and the nodes (ids, segments).
    signals : dict
        Node id → :class:`NodeSignal` (every node of the body that should send).
    loss : LossModel, str or dict
        One model or profile for every node, or node id → model/profile
        (:func:`parse_loss_options` builds that from ``--loss`` options).
    seed : int
        Seeds every random draw (per node: loss, duplicates, corruption).
    speed : float
        1.0 is real time; 10 sends ten times faster (the receiver's
        real-time checks, e.g. ``jump_tolerance``, then see sample time run
        faster than wall time after a loss burst).
    duplicate, corrupt : float
        Probability that a packet sent is also sent a second time, or that a
        packet is sent with one reading byte flipped.
    seq0 : int
        First sequence number of every node (to exercise the 65535 → 0 wrap).
    packet_format : ``"v1"`` or ``"v2"``
        v2 (docs/wire-format.md): each node integrates its own gyro counts in
        fixed point (:mod:`wsnmocap.node`) and sends its cumulative orientation
        and history (:data:`~wsnmocap.node.DEFAULT_SPANS`); acc/mag are clipped
        to 12 bits (those samples are counted in :attr:`NodePlan.clipped`). The
        node integrates at its source's own rate: a BROAD trial's native rate
        (as ``wsnmocap eval --packet-format v2`` does), else the body rate (the
        simulator's and a recording's rate).
    """

    def __init__(
        self,
        body: BodyConfig,
        signals: Mapping[int, NodeSignal],
        *,
        loss: LossModel | str | Mapping = "none",
        seed: int = 0,
        speed: float = 1.0,
        duplicate: float = 0.0,
        corrupt: float = 0.0,
        seq0: int = 0,
        packet_format: str = "v1",
    ):
        if packet_format not in ("v1", "v2"):
            raise ValueError(f"packet_format must be 'v1' or 'v2', got {packet_format!r}")
        self.packet_format = packet_format
        if not isinstance(body, BodyConfig):
            raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
        check_int(seed, "seed", lo=0)
        check_real(speed, "speed", lo=0, lo_open=True)  # 1.0 = real time
        check_int(seq0, "seq0", lo=0, hi=0xFFFF)
        self.body = body
        self.seed = int(seed)
        self.speed = float(speed)
        self.duplicate = _probability(duplicate, "duplicate")
        self.corrupt = _probability(corrupt, "corrupt")
        self.seq0 = int(seq0)
        if not signals:
            raise ValueError("signals must name at least one node")
        for nid, sig in signals.items():
            if body.node(nid) is None:
                raise ValueError(f"signals: node {nid!r} is not in the body (node ids: {[n.node_id for n in body.nodes]})")
            if not isinstance(sig, NodeSignal):
                raise ValueError(f"signals[{nid}] must be a NodeSignal, got {type(sig).__name__}")
        if isinstance(loss, Mapping):
            models = {nid: parse_profile(loss.get(nid, "none")) for nid in signals}
        else:
            m = parse_profile(loss)
            models = {nid: m for nid in signals}
        self.period = body.samples_per_packet / body.rate
        self.plans = [self._plan(signals[nid], models[nid]) for nid in signals]

    def _packets(self, sig: NodeSignal) -> tuple[list, int, int, int]:
        """The node's packets, their size, the first corruptible byte, and v2 samples clipped to 12 bits."""
        P = self.body.samples_per_packet
        if self.packet_format == "v1":
            return packets_from_counts(sig.node_id, sig.counts, P, seq0=self.seq0), 8 + 18 * P, _READINGS_OFFSET, 0
        counts = sig.counts.astype(np.int64)
        clipped = int(np.count_nonzero(np.any(np.abs(counts[:, 3:]) > 2047, axis=1)))
        counts[:, 3:] = np.clip(counts[:, 3:], -2048, 2047)
        sensors = self.body.node(sig.node_id).sensors
        if sig.native is not None:
            counts, q = native_stream(sig.native, self.body.rate, sensors)
        else:
            q = q30_to_float(integrate_counts(counts[:, :3], half_angle_constants(sensors.gyr_lsb, 1.0 / self.body.rate),
                                              np.arange(1, len(counts) + 1, dtype=float)))
        pks = node_packets(sig.node_id, counts, q, P, history_entries(DEFAULT_SPANS), spans=DEFAULT_SPANS,
                           exp_bits=DEFAULT_EXP_BITS, seq0=self.seq0)
        return pks, v2_packet_size(P), V2_HEADER_SIZE, clipped

    def _plan(self, sig: NodeSignal, model: LossModel) -> NodePlan:
        P = self.body.samples_per_packet
        pks, size, first_byte, clipped = self._packets(sig)
        n = len(pks)
        exists = sig.present[: n * P].reshape(n, P).all(axis=1) if n else np.zeros(0, bool)
        ss = np.random.SeedSequence([self.seed, sig.node_id])
        loss_seed, dup_seed, cor_seed = ss.spawn(3)
        dropped = model.sample(n, np.random.default_rng(loss_seed), samples_per_packet=P)
        dropped = ~np.asarray(dropped, bool)
        rng_d = np.random.default_rng(dup_seed)
        duplicate = rng_d.random(n) < self.duplicate
        rng_c = np.random.default_rng(cor_seed)
        corrupt = rng_c.random(n) < self.corrupt
        pos = rng_c.integers(first_byte, size - 2, n) if n else np.zeros(0, np.int64)
        bit = rng_c.integers(0, 8, n) if n else np.zeros(0, np.int64)
        return NodePlan(sig.node_id, sig.segment, [encode_packet(p) for p in pks], exists, dropped,
                        corrupt & ~dropped & exists, duplicate & ~dropped & exists & ~corrupt,
                        np.stack([pos, bit], axis=1) if n else np.zeros((0, 2), np.int64), model, clipped)

    @property
    def n_packets(self) -> int:
        return max((len(p) for p in self.plans), default=0)

    @property
    def duration(self) -> float:
        """Wall-clock length of a full run, s."""
        return self.n_packets * self.period / self.speed

    def schedule(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(offset_s, plan_index, packet_index)`` of every slot, by deadline (wall-clock offsets from start)."""
        n_nodes = len(self.plans)
        offs, who, which = [], [], []
        for i, plan in enumerate(self.plans):
            k = np.arange(len(plan))
            offs.append((i * self.period / n_nodes + (k + 1) * self.period) / self.speed)
            who.append(np.full(len(plan), i))
            which.append(k)
        off = np.concatenate(offs) if offs else np.zeros(0)
        order = np.argsort(off, kind="stable")
        return off[order], np.concatenate(who)[order], np.concatenate(which)[order]

    def run(
        self,
        send: Callable[[bytes], None],
        *,
        stop: threading.Event | None = None,
        duration: float | None = None,
        start: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        on_send: Callable[[int, int, float], None] | None = None,
    ) -> EmulatorResult:
        """Send every planned packet at its deadline through ``send(bytes)``; return the counts.

        Stops early when ``stop`` is set; ``duration`` (s of *source* time,
        i.e. sample time) sends only the packets whose samples lie in each
        node's first ``duration`` s.
        ``start`` is the wall-clock time (``clock``) of slot 0's period start
        (default: now). ``on_send(node_id, packet_index, deadline)`` is called
        after each intact packet is sent (benchmarks use it).
        A ``send`` that raises ``OSError`` (e.g. nobody listening on a
        connected socket) counts the datagram as not sent and goes on.
        """
        off, who, which = self._schedule_within(duration)
        t0 = clock() if start is None else float(start)
        counts = {p.node_id: NodeEmulation(p.node_id, p.segment, p.model.to_string()) for p in self.plans}
        reached = [0] * len(self.plans)
        late_max = 0.0
        stopped = False
        i, n = 0, len(off)
        plans = self.plans
        while i < n:
            if stop is not None and stop.is_set():
                stopped = True
                break
            now = clock()
            wait = t0 + off[i] - now
            if wait > 0:
                # Short sleeps keep a stop request responsive.
                sleep(min(wait, 0.05))
                continue
            # Everything due now goes out in order.
            while i < n and t0 + off[i] <= now:
                late_max = max(late_max, now - (t0 + off[i]))
                plan = plans[who[i]]
                k = int(which[i])
                reached[who[i]] = k + 1
                self._emit(plan, k, send, counts[plan.node_id], on_send, t0 + off[i])
                i += 1
        self._count_delivered(counts, reached)
        return EmulatorResult(counts, clock() - t0, late_max, self.speed, stopped)

    def _schedule_within(self, duration: float | None):
        """:meth:`schedule`, cut to the whole packets within each node's first ``duration`` s of samples."""
        off, who, which = self.schedule()
        if duration is not None:
            if not (isinstance(duration, (int, float)) and duration > 0):
                raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
            keep = (which + 1) * self.period <= duration + 1e-9
            off, who, which = off[keep], who[keep], which[keep]
        return off, who, which

    def _emit(self, plan: NodePlan, k: int, send, c: NodeEmulation, on_send, deadline: float) -> None:
        """Packet ``k`` of ``plan`` as planned: a source gap, dropped, corrupted, or sent (and maybe again)."""
        c.packets += 1
        if not plan.exists[k]:
            c.source_gaps += 1
        elif plan.dropped[k]:
            c.dropped += 1
        elif plan.corrupt[k]:
            b = bytearray(plan.packets[k])
            pos, bit = plan.corrupt_bytes[k]
            b[int(pos)] ^= 1 << int(bit)
            if self._send(send, bytes(b)):
                c.sent += 1
            c.corrupted += 1
        else:
            data = plan.packets[k]
            if self._send(send, data):
                c.sent += 1
            if on_send is not None:
                on_send(plan.node_id, k, deadline)
            if plan.duplicate[k]:
                if self._send(send, data):
                    c.sent += 1
                c.duplicates += 1

    def _count_delivered(self, counts: dict, reached: list[int]) -> None:
        """Delivered and lost-between counts of the packets each node reached."""
        for j, plan in enumerate(self.plans):
            c = counts[plan.node_id]
            m = reached[j]
            ok = plan.exists[:m] & ~plan.dropped[:m] & ~plan.corrupt[:m]
            c.delivered = int(ok.sum())
            idx = np.flatnonzero(ok)
            c.lost_between = int((idx[-1] - idx[0] + 1) - len(idx)) if len(idx) else 0

    @staticmethod
    def _send(send, data: bytes) -> bool:
        try:
            send(data)
        except OSError:
            return False
        return True
