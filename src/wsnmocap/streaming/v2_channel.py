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
from the post-gap packet's history as soon as it arrives, by the batch
driver's own gap fill on a window of the packets kept here (the last
``Σ spans + 1`` received ones and the one before the gap), and handed back
as a correction of the held rows (:class:`~.corrections.CorrectionUpdate`).

A history that contradicts the node's cumulative orientation is counted
(``history_inconsistent``) and ignored, as in batch. A v1 packet at a node
whose strategy is ``bridge`` carries no orientation: it is counted
(``v1_packets``), a warning names the node once, and the packet is run as
``hold``. The receiver decodes the history with the default layout
(:data:`~wsnmocap.node.DEFAULT_SPANS`, :data:`~wsnmocap.node.DEFAULT_EXP_BITS`),
the one ``emulate --format v2`` sends.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``; estimates sensor→ENU.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .. import quaternion as qt
from ..hybrid.bridge import bridge_orientation, packet_increment
from ..hybrid.bridged import BridgeCounts, NodePackets, check_history, gap_fill
from ..hybrid.estimator import LossTolerantEstimator, RecoveryResult
from ..hybrid.strategy import BRIDGE, FILL, parse_strategy
from ..node import DEFAULT_EXP_BITS, DEFAULT_SPANS, decode_history
from ..node.history import check_spans
from .corrections import CorrectionUpdate

__all__ = ["LiveBridge", "live_bridge_for", "correction_for"]

log = logging.getLogger("wsnmocap.streaming.receiver")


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


class LiveBridge:
    """One node's live bridge state (see the module docstring).

    ``strategy`` must contain ``bridge``; ``spans`` and ``exp_bits`` the
    history layout the node sends. :meth:`push` replaces the estimator's
    ``push_packet`` for that node; :attr:`counts` accumulate over the whole
    session (restarts included), :meth:`reset` forgets the gap state.
    """

    def __init__(self, strategy: str, samples_per_packet: int, dt: float, *, spans=DEFAULT_SPANS,
                 exp_bits: int = DEFAULT_EXP_BITS):
        flags = parse_strategy(strategy)
        if not flags & BRIDGE:
            raise ValueError(f"strategy {strategy!r} has no 'bridge': LiveBridge serves bridge and bridge+fill")
        self.fill = bool(flags & FILL)
        self.P = int(samples_per_packet)
        self.dt = float(dt)
        self.spans = check_spans(tuple(spans), len(tuple(spans)))
        self.k = int(self.spans.size)
        self.exp_bits = int(exp_bits)
        self._reach = int(self.spans.sum())
        self.counts = BridgeCounts()
        self.v1_packets = 0
        self.fill_errors = 0
        self.corrections = 0
        self.reset()

    def reset(self) -> None:
        """Forget the packets kept and the pre-gap estimate (a restart: the estimator was reset)."""
        self._kept: dict[int, _Kept] = {}
        self._last_q: np.ndarray | None = None
        self._last_u = -1

    def as_dict(self) -> dict:
        """Counters for the node's statistics: the batch driver's gap counts plus the live ones."""
        return {**self.counts.to_dict(), "fill": self.fill, "corrections": self.corrections,
                "fill_errors": self.fill_errors, "v1_packets": self.v1_packets}

    def push(self, est: LossTolerantEstimator, u: int, packet, gyr, acc, mag, lam: int) -> tuple[RecoveryResult, np.ndarray | None]:
        """Run packet ``u`` (unwrapped sequence number) after ``lam`` lost samples.

        ``packet`` a receiver packet (its ``v2`` the decoded v2 packet, None for
        v1); ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT, ``(P, 3)``. Returns the
        result over the ``lam + P`` rows (held rows first, scalar first,
        sensor→ENU) and, with ``fill``, the rebuilt orientations of the lost
        packets' samples ``(L·P, 4)`` ending at the packet's first sample (None
        when nothing was rebuilt).
        """
        node = getattr(packet, "v2", None)
        if node is None:
            return self._push_v1(est, packet, gyr, acc, mag, lam), None
        hist, _, step = decode_history(node.history, self.k, self.exp_bits)
        kept = _Kept(node.quaternion, hist, step, np.array(gyr, dtype=np.float64))
        self._count_history(u, kept)
        parts = []
        if lam:
            nan = np.full((lam, 3), np.nan)
            parts.append(est.run(nan, nan, nan, dt=self.dt, received=np.zeros(lam, dtype=bool)))
        filled = None
        if lam and self._last_q is not None and u > self._last_u + 1 and est.filter.initialized:
            filled = self._bridge(est, u, kept)
        parts.append(est.push_packet(gyr, acc, mag, dt=self.dt, lost_before=0))
        res = parts[0] if len(parts) == 1 else RecoveryResult.concatenate(parts)
        self._kept[u] = kept
        if np.all(np.isfinite(res.q[-1])):
            self._last_q = res.q[-1].copy()
            self._last_u = u
        self._forget(u)
        return res, filled

    def _push_v1(self, est, packet, gyr, acc, mag, lam):
        if not self.v1_packets:
            log.warning("node %d: strategy %s needs wire format v2 (the node's orientation and history), but it sends "
                        "v%d packets; they are run as 'hold' (send v2, e.g. emulate --format v2, or choose a v1 strategy)",
                        packet.node_id, "bridge+fill" if self.fill else "bridge", packet.version)
        self.v1_packets += 1
        self.reset()  # no node values to carry a later gap across
        return est.push_packet(gyr, acc, mag, dt=self.dt, lost_before=lam)

    def _bridge(self, est, u: int, kept: _Kept) -> np.ndarray | None:
        """Set the filter to the pre-gap estimate carried across (as run_bridged); the fill, with ``fill``."""
        c = self.counts
        c.gaps += 1
        pre = self._kept[self._last_u]
        node_last = qt.multiply(kept.q_end, qt.conjugate(packet_increment(kept.gyr, self.dt)))
        duration = (u - 1 - self._last_u) * self.P * self.dt
        est.filter.q = bridge_orientation(self._last_q, pre.q_end, node_last, np.zeros(3), duration)
        c.bridged += 1
        if not self.fill:
            return None
        try:
            return self._fill(u, kept, node_last)
        except Exception:
            # A fill that fails costs the correction only, never the live estimate.
            self.fill_errors += 1
            log.exception("bridge+fill of a gap before packet %d failed; the held rows stay", u)
            return None

    def _window(self, u: int, kept: _Kept) -> tuple[NodePackets, np.ndarray, int]:
        """The packets from the earliest one a history entry may reach (or the pre-gap one) to ``u``, and their gyro rows."""
        w0 = min(self._last_u, u - 1 - self._reach)
        m = u - w0 + 1
        rec = np.zeros(m, dtype=bool)
        q_end = np.full((m, 4), np.nan)
        hist = np.full((m, self.k, 3), np.nan)
        step = np.ones((m, self.k))
        gyr = np.full((m * self.P, 3), np.nan)
        for i in range(m):
            got = kept if w0 + i == u else self._kept.get(w0 + i)
            if got is not None:
                rec[i], q_end[i], hist[i], step[i] = True, got.q_end, got.history, got.step
                gyr[i * self.P:(i + 1) * self.P] = got.gyr
        return NodePackets(rec, q_end, hist, step, self.spans), gyr, w0

    def _fill(self, u: int, kept: _Kept, node_last) -> np.ndarray:
        packets, gyr, w0 = self._window(u, kept)
        q = gap_fill(packets, gyr, self.dt, self.P, self._last_u - w0, u - w0, self._last_q, node_last, self.counts,
                      np.zeros(3))
        self.corrections += 1
        return q

    def _count_history(self, u: int, kept: _Kept) -> None:
        """The batch driver's check of the packet's first history entry against the cumulative values it spans."""
        s1 = int(self.spans[0])
        a, b = self._kept.get(u - 1 - s1), self._kept.get(u - 1)
        if a is None or b is None:
            return
        m = s1 + 2
        rec = np.zeros(m, dtype=bool)
        rec[[0, m - 2, m - 1]] = True
        q_end = np.full((m, 4), np.nan)
        q_end[0], q_end[m - 2], q_end[m - 1] = a.q_end, b.q_end, kept.q_end
        hist = np.full((m, self.k, 3), np.nan)
        hist[m - 1] = kept.history
        step = np.ones((m, self.k))
        step[m - 1] = kept.step
        check_history(NodePackets(rec, q_end, hist, step, self.spans), self.counts)

    def _forget(self, u: int) -> None:
        """Keep the packets a later gap may need: the last ``Σ spans + 1`` and the pre-gap one."""
        if len(self._kept) > 2 * (self._reach + 2):
            lo = u - self._reach - 1
            self._kept = {i: v for i, v in self._kept.items() if i >= lo or i == self._last_u}


def correction_for(ch, seq: int, first_index: int, q_fill: np.ndarray, now: float) -> CorrectionUpdate:
    """The :class:`CorrectionUpdate` of channel ``ch`` for rebuilt rows ``q_fill`` ending before sample ``first_index``.

    Sample indices and times follow the channel's clock model (as its segment
    updates do); the channel's [calibration] mounting is applied as to its
    estimates. Quaternions scalar first, sensor→ENU.
    """
    n = q_fill.shape[0]
    idx = np.arange(first_index - n, first_index, dtype=np.int64)
    t = ch.anchor_arrival + (idx - (ch.anchor_counter + ch.P - 1)) / ch.rate
    q = q_fill if ch.mounting_inverse is None else qt.multiply(q_fill, ch.mounting_inverse)
    return CorrectionUpdate(ch.node_id, ch.segment, int(seq), ch.session, idx, t, np.ascontiguousarray(q, dtype=np.float64), now)
