"""Live ``bridge`` and ``bridge+fill`` for a v2 node: packet by packet, what the batch driver does.

:func:`wsnmocap.hybrid.bridged.run_bridged` runs a node's estimator over
whole runs of packets: the lost run (held output), then at the first packet
after the gap the filter's orientation is set to the pre-gap estimate carried
across by the node's own increment, then the received run. :class:`LiveBridge`
makes the same calls in the same order for one released packet at a time:
``est.run`` on the gap's rows (none received), the bridge, then
``est.push_packet`` on the packet; the estimator gives the same result for
chunks as for one batch, so live and batch agree bit for bit
(tests/test_v2_live.py). With ``bridge+fill`` the lost samples are rebuilt
by the batch driver's own gap fill from the histories of the post-gap packet
and the ones right after it (:data:`~wsnmocap.hybrid.bridged.FILL_PACKETS`
received packets in a row, fewer when the next gap or the end of the stream
comes first), on a window of the packets kept here, as soon as the last of
them arrives, and handed back as a correction of the held rows
(:class:`~.corrections.CorrectionUpdate`): with six packets, five packet
periods (0.60 s at 50 Hz, 6 samples) after the gap's end.

A history that contradicts the node's cumulative orientation is counted
(``history_inconsistent``) and ignored, as in batch. A v1 packet at a node
whose strategy is ``bridge`` carries no orientation: it is counted
(``v1_packets``), a warning names the node once, and the packet is run as
``hold``. The receiver decodes each packet's history in the default layout
of its sequence number (:data:`~wsnmocap.node.DEFAULT_SPANS`, a cycle of two
layouts, and :data:`~wsnmocap.node.DEFAULT_EXP_BITS`), the one
``emulate --format v2`` sends.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``; estimates sensor→ENU.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .. import quaternion as qt
from ..hybrid.bridge import bridge_orientation, packet_increment
from ..hybrid.bridged import FILL_PACKETS, BridgeCounts, NodePackets, check_history, gap_fill
from ..hybrid.estimator import LossTolerantEstimator, RecoveryResult
from ..hybrid.strategy import BRIDGE, FILL, parse_strategy
from ..node import DEFAULT_EXP_BITS, DEFAULT_SPANS, decode_history
from ..node.history import history_entries, layout_cycle
from .corrections import CorrectionUpdate

__all__ = ["LiveBridge", "live_bridge_for", "correction_for", "publish_fills"]

log = logging.getLogger("wsnmocap.streaming.receiver")

# History checks run in batches of this many packets (one vectorised call instead of one per packet).
_CHECK_BATCH = 64


@dataclass(frozen=True, eq=False)
class _Kept:
    """What a received packet leaves for later gaps (its node values and gyro rows, rad/s)."""

    q_end: np.ndarray
    history: np.ndarray
    step: np.ndarray
    gyr: np.ndarray


def live_bridge_for(strategy: str, samples_per_packet: int, dt: float) -> "LiveBridge | None":
    """A :class:`LiveBridge` for a node whose strategy is ``bridge`` / ``bridge+fill``, else None."""
    return LiveBridge(strategy, samples_per_packet, dt) if parse_strategy(strategy) & BRIDGE else None


@dataclass
class _Pending:
    """A gap bridged at packet ``post`` whose fill waits for the packets after it (``posts``: received so far)."""

    pre: int
    post: int
    q_pre: np.ndarray
    node_last: np.ndarray
    posts: list


class LiveBridge:
    """One node's live bridge state (see the module docstring).

    ``strategy`` must contain ``bridge``; ``spans`` and ``exp_bits`` the
    history layout the node sends; ``fill_packets`` how many received packets
    from the first after a gap the fill combines (the batch driver's
    :data:`~wsnmocap.hybrid.bridged.FILL_PACKETS`). :meth:`push` replaces the
    estimator's ``push_packet`` for that node; :attr:`counts` accumulate over
    the whole session (restarts included), :meth:`finish` hands over the fills
    still waiting, :meth:`reset` forgets the gap state.
    """

    def __init__(self, strategy: str, samples_per_packet: int, dt: float, *, spans=DEFAULT_SPANS,
                 exp_bits: int = DEFAULT_EXP_BITS, fill_packets: int = FILL_PACKETS):
        flags = parse_strategy(strategy)
        if not flags & BRIDGE:
            raise ValueError(f"strategy {strategy!r} has no 'bridge': LiveBridge serves bridge and bridge+fill")
        self.fill = bool(flags & FILL)
        self.P = int(samples_per_packet)
        self.dt = float(dt)
        self.spans = layout_cycle(spans)
        self.k = history_entries(self.spans)
        self.exp_bits = int(exp_bits)
        self.fill_packets = int(fill_packets)
        self._reach = max(sum(sp) for sp in self.spans)
        self._span_rows = [np.array(sp, dtype=np.int64) for sp in self.spans]
        self.counts = BridgeCounts()
        self.v1_packets = 0
        self.fill_errors = 0
        self.corrections = 0
        self._checks: list[tuple] = []
        self.reset()

    def _spans_of(self, u: int) -> np.ndarray:
        """The spans of packet ``u``'s history (its layout in the cycle; :func:`~wsnmocap.node.history.packet_spans`)."""
        return self._span_rows[u % len(self._span_rows)]

    def reset(self) -> None:
        """Forget the packets kept, the pre-gap estimate and the waiting fills (a restart: the estimator was reset)."""
        self._run_checks()
        self._kept: dict[int, _Kept] = {}
        self._last_q: np.ndarray | None = None
        self._last_u = -1
        self._prev_u: int | None = None
        self._pending: list[_Pending] = []

    def as_dict(self) -> dict:
        """Counters for the node's statistics: the batch driver's gap counts plus the live ones."""
        self._run_checks()
        return {**self.counts.to_dict(), "fill": self.fill, "corrections": self.corrections,
                "fill_errors": self.fill_errors, "v1_packets": self.v1_packets, "fills_waiting": len(self._pending)}

    def push(self, est: LossTolerantEstimator, u: int, packet, gyr, acc, mag, lam: int) -> tuple[RecoveryResult, list]:
        """Run packet ``u`` (unwrapped sequence number) after ``lam`` lost samples.

        ``packet`` a receiver packet (its ``v2`` the decoded v2 packet, None for
        v1); ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT, ``(P, 3)``. Returns the
        result over the ``lam + P`` rows (held rows first, scalar first,
        sensor→ENU) and the fills completed by this packet: ``(post, q)``, the
        rebuilt orientations ``(L·P, 4)`` of the samples before packet ``post``.
        """
        node = getattr(packet, "v2", None)
        if node is None:
            done = self.finish()  # the waiting fills are complete with the v2 packets they have
            return self._push_v1(est, packet, gyr, acc, mag, lam), done
        # The layout is the packet's sequence number's (u ≡ seq mod 2**16, and the cycle's length divides 2**16).
        hist, _, step = decode_history(node.history, self.k, self.exp_bits, self._spans_of(u))
        kept = _Kept(node.quaternion, hist, step, np.array(gyr, dtype=np.float64))
        self._count_history(u, kept)
        # A fill combines consecutive packets only: a slot missing before this one completes the waiting ones.
        done = self.finish() if self._prev_u is not None and u != self._prev_u + 1 else []
        parts = []
        if lam:
            nan = np.full((lam, 3), np.nan)
            parts.append(est.run(nan, nan, nan, dt=self.dt, received=np.zeros(lam, dtype=bool)))
        if lam and self._last_q is not None and u > self._last_u + 1 and est.filter.initialized:
            self._bridge(est, u, kept)
        parts.append(est.push_packet(gyr, acc, mag, dt=self.dt, lost_before=0))
        res = parts[0] if len(parts) == 1 else RecoveryResult.concatenate(parts)
        self._kept[u] = kept
        self._prev_u = u
        if np.all(np.isfinite(res.q[-1])):
            self._last_q = res.q[-1].copy()
            self._last_u = u
        done += self._advance(u)
        self._forget(u)
        return res, done

    def finish(self) -> list:
        """Complete every waiting fill with the packets it has (the stream paused, restarted or ended)."""
        out = [self._complete(g) for g in self._pending]
        self._pending = []
        return [f for f in out if f is not None]

    def _advance(self, u: int) -> list:
        """Add packet ``u`` to the fills it continues; complete those that have their packets."""
        ready, waiting = [], []
        for g in self._pending:
            if g.post != u and u == g.posts[-1] + 1:
                g.posts.append(u)
            (ready if len(g.posts) >= self.fill_packets else waiting).append(g)
        self._pending = waiting
        out = [self._complete(g) for g in ready]
        return [f for f in out if f is not None]

    def _push_v1(self, est, packet, gyr, acc, mag, lam):
        if not self.v1_packets:
            log.warning("node %d: strategy %s needs wire format v2 (the node's orientation and history), but it sends "
                        "v%d packets; they are run as 'hold' (send v2, e.g. emulate --format v2, or choose a v1 strategy)",
                        packet.node_id, "bridge+fill" if self.fill else "bridge", packet.version)
        self.v1_packets += 1
        self.reset()  # no node values to carry a later gap across
        return est.push_packet(gyr, acc, mag, dt=self.dt, lost_before=lam)

    def _bridge(self, est, u: int, kept: _Kept) -> None:
        """Set the filter to the pre-gap estimate carried across (as run_bridged); with ``fill``, the fill waits."""
        c = self.counts
        c.gaps += 1
        pre = self._kept[self._last_u]
        node_last = qt.multiply(kept.q_end, qt.conjugate(packet_increment(kept.gyr, self.dt)))
        duration = (u - 1 - self._last_u) * self.P * self.dt
        est.filter.q = bridge_orientation(self._last_q, pre.q_end, node_last, np.zeros(3), duration)
        c.bridged += 1
        if self.fill:
            self._pending.append(_Pending(self._last_u, u, self._last_q.copy(), node_last, [u]))

    def _window(self, lo: int, hi: int) -> tuple[NodePackets, np.ndarray]:
        """The packets ``lo..hi`` as the batch driver sees them (unreceived rows NaN) and their gyro rows."""
        m = hi - lo + 1
        rec = np.zeros(m, dtype=bool)
        q_end = np.full((m, 4), np.nan)
        hist = np.full((m, self.k, 3), np.nan)
        step = np.ones((m, self.k))
        gyr = np.full((m * self.P, 3), np.nan)
        for i in range(m):
            got = self._kept.get(lo + i)
            if got is not None:
                rec[i], q_end[i], hist[i], step[i] = True, got.q_end, got.history, got.step
                gyr[i * self.P:(i + 1) * self.P] = got.gyr
        spans = np.array([self._spans_of(lo + i) for i in range(m)], dtype=np.int64).reshape(m, self.k)
        return NodePackets(rec, q_end, hist, step, spans), gyr

    def _complete(self, g: _Pending):
        """The batch driver's fill of gap ``g`` on the window of packets it reads: ``(post, q)``, or None if it failed."""
        lo = min(g.pre, g.post - 1 - self._reach)
        try:
            packets, gyr = self._window(lo, g.posts[-1])
            q = gap_fill(packets, gyr, self.dt, self.P, g.pre - lo, g.post - lo, g.q_pre, g.node_last, self.counts,
                         np.zeros(3), self.fill_packets)
        except Exception:
            # A fill that fails costs the correction only, never the live estimate.
            self.fill_errors += 1
            log.exception("bridge+fill of the gap before packet %d failed; the held rows stay", g.post)
            return None
        self.corrections += 1
        return g.post, q

    def _count_history(self, u: int, kept: _Kept) -> None:
        """Queue the batch driver's check of the packet's first history entry against the cumulative values it spans."""
        sp = self._spans_of(u)
        a, b = self._kept.get(u - 1 - int(sp[0])), self._kept.get(u - 1)
        if a is not None and b is not None:
            self._checks.append((a, b, kept, sp))
            if len(self._checks) >= _CHECK_BATCH:
                self._run_checks()

    def _run_checks(self) -> None:
        """The queued checks in one call of the batch driver's check (counted in ``history_inconsistent``).

        Each check is a block of ``s + 2`` packets (``s`` the largest first
        span of the layouts): the end the packet's first entry starts from,
        the previous packet's end, the packet; only the packet carries a
        history, so the blocks do not check each other.
        """
        if not self._checks:
            return
        m = max(sp[0] for sp in self.spans) + 2
        n = len(self._checks) * m
        rec = np.zeros(n, dtype=bool)
        q_end = np.full((n, 4), np.nan)
        hist = np.full((n, self.k, 3), np.nan)
        step = np.ones((n, self.k))
        spans = np.ones((n, self.k), dtype=np.int64)
        for i, (a, b, kept, sp) in enumerate(self._checks):
            o = i * m
            start = o + m - 2 - int(sp[0])
            rec[[start, o + m - 2, o + m - 1]] = True
            q_end[start], q_end[o + m - 2], q_end[o + m - 1] = a.q_end, b.q_end, kept.q_end
            hist[o + m - 1], step[o + m - 1], spans[o + m - 1] = kept.history, kept.step, sp
        self._checks = []
        check_history(NodePackets(rec, q_end, hist, step, spans), self.counts)

    def _forget(self, u: int) -> None:
        """Keep the packets a later gap or a waiting fill may need."""
        if len(self._kept) > 2 * (self._reach + self.fill_packets + 2):
            lo = min([u - self._reach - 1] + [min(g.pre, g.post - 1 - self._reach) for g in self._pending])
            self._kept = {i: v for i, v in self._kept.items() if i >= lo or i == self._last_u}


def correction_for(ch, post: int, q_fill: np.ndarray, now: float) -> CorrectionUpdate:
    """The :class:`CorrectionUpdate` of channel ``ch`` for rebuilt rows ``q_fill`` before packet ``post`` (unwrapped).

    Sample indices and times follow the channel's clock model (as its segment
    updates do); the channel's [calibration] mounting is applied as to its
    estimates. Quaternions scalar first, sensor→ENU.
    """
    n = q_fill.shape[0]
    first_index = ch.anchor_counter + (post - ch.anchor_u) * ch.P
    idx = np.arange(first_index - n, first_index, dtype=np.int64)
    t = ch.anchor_arrival + (idx - (ch.anchor_counter + ch.P - 1)) / ch.rate
    q = q_fill if ch.mounting_inverse is None else qt.multiply(q_fill, ch.mounting_inverse)
    return CorrectionUpdate(ch.node_id, ch.segment, int(post) & 0xFFFF, ch.session, idx, t,
                            np.ascontiguousarray(q, dtype=np.float64), now)


def publish_fills(ch, fills) -> None:
    """Hand channel ``ch``'s completed fills ``[(post, q), ...]`` to its correction callback, as corrections."""
    if fills and ch._publish_correction is not None:
        now = ch._clock()
        for post, q in fills:
            ch._publish_correction(ch, correction_for(ch, post, q, now))
