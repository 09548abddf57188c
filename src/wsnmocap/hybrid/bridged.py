"""``bridge`` and ``bridge+fill``: a loss-tolerant estimator driven by v2 packets.

The filter runs on the received samples as with ``hold``; at the first packet
after a gap its orientation is re-seeded with the pre-gap estimate carried
across by the node's increment (:func:`~wsnmocap.hybrid.bridge.bridge_orientation`),
at the sample before the packet, and the filter goes on. ``bridge+fill`` then
replaces the held outputs of the lost samples with the pre-gap estimate times
the node's orientation rebuilt from the history (a late correction: the live
output during the gap stays held). Quaternions are Hamilton, scalar first,
sensor→earth (the filter's frame).

The driver touches the filter only through its public ``q`` (get and set), so
any :class:`~wsnmocap.filters.FusionFilter` — or another backend with the same
property — can be bridged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bridge import bridge_orientation, closure_tolerance, fill_gap, packet_increment, recover_ends, solve_ends
from .estimator import LossTolerantEstimator, RecoveryResult
from .. import quaternion as qt

__all__ = ["NodePackets", "BridgeCounts", "run_bridged", "FILL_PACKETS", "C2_SPEED", "check_history", "gap_fill",
           "gap_ends"]

#: Received packets whose histories a gap's fill combines (the first after the gap and the next five):
#: each re-measures the lost packet ends over its own spans, shifted by one packet more (and, with the
#: default layouts alternating by sequence number, other spans). The rule, from the layout alone: the
#: smallest count after which one more packet ties no longer burst's every end to a received end (a
#: union-find over the spans, tests/test_mut_bridge_fill.py): with the default cycle six packets tie every
#: end of a burst up to 14 packets (13 when the first packet after it is odd), seven or more no longer
#: one; with session 5's single layout 1, 1, 3, 4, 4 the rule gives its 4. Leave-one-group-out CV over
#: 2–6 packets on BROAD picks 6 in every fold (benchmarks/v2_fill.py, v2_layout_cv.py; docs/evaluation.md
#: "Wire format v2"). The cost is latency: the late correction comes five packet periods (0.60 s at
#: 50 Hz, 6 samples) after the gap's end; the live output is not delayed.
FILL_PACKETS = 6

#: Mean angular speed of a gap (rad/s, over its recovered packet ends) above which the fill's tangents at
#: those ends are a C2 spline's (:func:`~wsnmocap.hybrid.bridge.c2_knot_rates`) instead of the mean of the
#: neighbouring chord rates: fast motion between sparse knots wants the smoother curve, slow motion with
#: rounded knots the local one. 4 rad/s chosen by leave-one-group-out CV (every fold; benchmarks/v2_fill.py
#: variants fill4-c2>X, benchmarks/v2_layout_cv.py; docs/evaluation.md "Wire format v2").
C2_SPEED = 4.0


@dataclass(frozen=True)
class NodePackets:
    """What the receiver decoded from one node's v2 packets, one row per packet slot.

    received : (M,) bool
        The packet arrived (and decoded).
    q_end : (M, 4)
        The node's cumulative orientation at the packet's last sample (NaN if lost).
    history : (M, K, 3)
        The history increments (rad; NaN unknown or lost).
    step : (M, K)
        The quantisation step of each history entry (rad).
    spans : (K,) or (M, K) int, or None
        Packets covered by each history entry (``None``: one each); ``(M, K)``:
        each packet's own (a cycle of layouts by sequence number,
        :func:`wsnmocap.node.history.layout_cycle`).
    """

    received: np.ndarray
    q_end: np.ndarray
    history: np.ndarray
    step: np.ndarray
    spans: np.ndarray | None = None

    def packet_spans(self, i: int) -> np.ndarray:
        """``(K,)`` the spans of packet ``i``'s history entries."""
        k = self.history.shape[1]
        if self.spans is None:
            return np.ones(k, dtype=np.int64)
        sp = np.asarray(self.spans, dtype=np.int64)
        return sp[int(i)] if sp.ndim == 2 else sp

    def span_offsets(self, i: int = 0) -> np.ndarray:
        """``(K + 1,)`` offsets back from packet ``i``'s predecessor's end at which its entries start and end."""
        return np.concatenate([[0], np.cumsum(self.packet_spans(i))])

    def first_spans(self) -> np.ndarray:
        """``(M,)`` the span of every packet's first history entry."""
        sp = np.ones((self.received.size, 1), dtype=np.int64) if self.spans is None else np.asarray(self.spans, dtype=np.int64)
        return np.broadcast_to(sp[..., 0], (self.received.size,)) if sp.ndim == 2 else np.full(self.received.size, sp[0])


@dataclass
class BridgeCounts:
    """What happened at the gaps of one run (counted, never fatal)."""

    gaps: int = 0
    bridged: int = 0
    history_closed: int = 0
    history_inconsistent: int = 0
    beyond_history: int = 0
    ends_recovered: int = 0
    ends_lost: int = 0
    per_gap: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("per_gap")
        return d


def check_history(pk: NodePackets, counts: BridgeCounts) -> None:
    """Count packets whose first history entry contradicts the cumulative values it spans (both received).

    Public for the live receiver (:mod:`wsnmocap.streaming.v2_channel`), which calls it on a window of packets.
    """
    r = np.asarray(pk.received, dtype=bool)
    s1 = pk.first_spans()
    k = np.arange(1, r.size)
    a = k - 1 - s1[k]
    k, a = k[a >= 0], a[a >= 0]
    ok = r[k] & r[k - 1] & r[a] & np.all(np.isfinite(pk.history[k, 0]), axis=1) if k.size else np.zeros(0, bool)
    k, a = k[ok], a[ok]
    if not k.size:
        return
    got = qt.multiply(qt.conjugate(qt.normalize(pk.q_end[a])), qt.normalize(pk.q_end[k - 1]))
    err = np.linalg.norm(qt.as_rotvec(qt.multiply(qt.conjugate(got), qt.from_rotvec(pk.history[k, 0]))), axis=1)
    tol = np.array([closure_tolerance(pk.step[i, :1]) for i in k])
    counts.history_inconsistent += int(np.count_nonzero(err > tol))


def run_bridged(est: LossTolerantEstimator, gyr, acc, mag, dt: float, packets: NodePackets,
                samples_per_packet: int, *, fill: bool = False,
                correct_bias: bool = False, fill_packets: int | None = None) -> tuple[RecoveryResult, BridgeCounts]:
    """Run ``est`` over whole packets with gaps bridged (and, with ``fill``, filled) from the node's values.

    ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT, ``(M·P, 3)`` sensor frame, rows of
    lost packets ignored; ``dt`` s; ``packets`` the decoded v2 values of the
    ``M`` packet slots. ``correct_bias`` takes the filter's own gyro-bias
    estimate (``est.filter.state.bias``, rad/s; Mahony's integral term, VQF's
    estimate) out of the node's increment and the fill (off by default: the
    documented evaluations ran without it). ``fill_packets`` (default
    :data:`FILL_PACKETS`): the fill of a gap uses the histories of up to that
    many received packets from the first one after it (1: that packet alone,
    the fill is ready as it arrives; each more delays it by one packet and
    measures the lost ends again). Returns the result (quaternions scalar first,
    sensor→filter frame) and the gap counts.
    """
    p = int(samples_per_packet)
    rec_pk = np.asarray(packets.received, dtype=bool)
    n = rec_pk.size * p
    rec = np.repeat(rec_pk, p)
    counts = BridgeCounts()
    check_history(packets, counts)
    parts: list[RecoveryResult] = []
    fills: list[tuple[int, np.ndarray]] = []
    k = 0
    last_q = None  # estimate at the last received sample
    last_pk = -1
    while k < rec_pk.size:
        j = k
        while j < rec_pk.size and rec_pk[j] == rec_pk[k]:
            j += 1
        sl = slice(k * p, j * p)
        if rec_pk[k] and last_q is not None and k > last_pk + 1 and est.filter.initialized:
            counts.gaps += 1
            bias = _bias(est) if correct_bias else np.zeros(3)
            node_last = qt.multiply(packets.q_end[k], qt.conjugate(packet_increment(gyr[k * p:(k + 1) * p], dt)))
            duration = (k - 1 - last_pk) * p * dt
            est.filter.q = bridge_orientation(last_q, packets.q_end[last_pk], node_last, bias, duration)
            counts.bridged += 1
            if fill:
                fills.append((last_pk, gap_fill(packets, gyr, dt, p, last_pk, k, last_q, node_last, counts, bias,
                                                 FILL_PACKETS if fill_packets is None else fill_packets)))
        res = est.run(gyr[sl], acc[sl], mag[sl], dt=dt, received=rec[sl])
        parts.append(res)
        if rec_pk[k] and np.all(np.isfinite(res.q[-1])):
            last_q = res.q[-1].copy()
            last_pk = j - 1
        k = j
    out = RecoveryResult.concatenate(parts) if parts else RecoveryResult(np.full((0, 4), np.nan), np.zeros(0, bool), np.zeros(0, np.int64), np.zeros(0))
    for pre_pk, q_fill in fills:
        s0 = (pre_pk + 1) * p
        out.q[s0:s0 + q_fill.shape[0]] = q_fill
    return out, counts


def _bias(est) -> np.ndarray:
    """The filter's gyro-bias estimate (rad/s; zeros for filters without one)."""
    st = getattr(est.filter, "state", None)
    b = getattr(st, "bias", None)
    b = np.zeros(3) if b is None else np.asarray(b, dtype=np.float64)
    return b if b.shape == (3,) and np.all(np.isfinite(b)) else np.zeros(3)


def gap_fill(packets: NodePackets, gyr, dt, p, pre_pk, post_pk, q_pre, node_last, counts: BridgeCounts,
             bias, fill_packets: int = 1, c2_speed: float | None = C2_SPEED) -> np.ndarray:
    """The estimate at every lost sample of the gap between packets ``pre_pk`` and ``post_pk`` (scalar first).

    ``fill_packets`` > 1: the histories of up to that many received packets
    from ``post_pk`` on (consecutive, as far as ``packets`` reaches) are
    combined by least squares (:func:`_refine_ends`). Public for the live
    receiver (:mod:`wsnmocap.streaming.v2_channel`), which calls it on a
    window of packets once those have arrived. ``c2_speed``: see
    :data:`C2_SPEED` and :func:`~wsnmocap.hybrid.bridge.fill_gap`.
    """
    lost = post_pk - pre_pk - 1
    ends = gap_ends(packets, pre_pk, post_pk, node_last, counts, fill_packets)
    got = int(np.count_nonzero(np.all(np.isfinite(ends[1:-1]), axis=1))) + 1
    counts.ends_recovered += got
    counts.ends_lost += lost - got
    node = fill_gap(ends, gyr[(pre_pk + 1) * p - 1], gyr[post_pk * p], p, dt, c2_speed)
    base = qt.multiply(q_pre, qt.conjugate(qt.normalize(packets.q_end[pre_pk])))
    q = qt.multiply(np.broadcast_to(base, node.shape), node)
    if np.any(bias):
        q = qt.multiply(q, qt.from_rotvec(-bias[None, :] * (dt * np.arange(1, node.shape[0] + 1))[:, None]))
    return qt.normalize(q)


def gap_ends(packets: NodePackets, pre_pk, post_pk, node_last, counts: BridgeCounts, fill_packets: int = 1) -> np.ndarray:
    """The node's orientation ``(L + 1, 4)`` at the end of packet ``pre_pk`` and of each lost one (NaN: not recovered).

    What :func:`gap_fill` interpolates between: the first packet's history
    chained back from ``node_last`` and closed on the pre-gap value
    (:func:`~wsnmocap.hybrid.bridge.recover_ends`; a contradicting history is
    counted in ``counts`` and ignored), then refined with the histories of up
    to ``fill_packets`` received packets. Scalar first, node frame.
    """
    lost = post_pk - pre_pk - 1
    hist = packets.history[post_pk]
    known = np.all(np.isfinite(hist), axis=1)
    offs = packets.span_offsets(post_pk)
    older = np.full((int(offs[-1]) + 1, 4), np.nan)
    for c in range(lost, older.shape[0]):
        i = post_pk - 1 - c
        if i >= 0 and packets.received[i]:
            older[c] = packets.q_end[i]
    er = recover_ends(packets.q_end[pre_pk], node_last, hist, known, packets.step[post_pk], lost,
                      packets.packet_spans(post_pk), older)
    first_ok = not er.inconsistent
    if er.inconsistent:
        counts.history_inconsistent += 1
        er = recover_ends(packets.q_end[pre_pk], node_last, hist, np.zeros_like(known), 1.0, lost)
    counts.history_closed += int(er.closed)
    counts.beyond_history += int(lost > offs[-1] + 1)
    if fill_packets > 1:
        return _refine_ends(packets, pre_pk, post_pk, er.ends, int(fill_packets), first_ok, counts)
    return er.ends


def _following(received, post_pk: int, count: int) -> list[int]:
    """``post_pk`` and the received packets right after it, ``count`` at most."""
    out = [int(post_pk)]
    while len(out) < count and out[-1] + 1 < received.size and received[out[-1] + 1]:
        out.append(out[-1] + 1)
    return out


def _links(packets: NodePackets, i: int, lo: int, usable) -> list:
    """Packet ``i``'s history entries as links ``(a, b, h, step)`` between end indices (packet − ``lo``)."""
    offs = packets.span_offsets(i)
    out = []
    for j in range(offs.size - 1):
        a, b = i - 1 - int(offs[j + 1]) - lo, i - 1 - int(offs[j]) - lo
        if a < 0 or not np.all(np.isfinite(packets.history[i, j])):
            break
        if usable[a] and usable[b]:
            out.append((a, b, packets.history[i, j], float(packets.step[i, j])))
    return out


def _refine_ends(packets: NodePackets, pre_pk: int, post_pk: int, ends, fill_packets: int, first_ok: bool,
                 counts: BridgeCounts) -> np.ndarray:
    """The gap's packet ends (rows 0..L) by least squares over the histories of the packets after it.

    Packet ends that were received are exact and fixed; the lost ones are free.
    Each later packet's history re-measures the gap's ends over shifted spans
    (so ends the first packet's spans skip get measured, and others twice).
    A packet whose entries disagree with the solution beyond their rounding
    bound is counted as ``history_inconsistent`` and left out.
    """
    rec = np.asarray(packets.received, dtype=bool)
    posts = _following(rec, post_pk, fill_packets)
    if len(posts) == 1:
        return ends
    lost = post_pk - pre_pk - 1
    lo = max(0, min(pre_pk, min(i - 1 - int(packets.span_offsets(i)[-1]) for i in posts)))
    est = np.full((posts[-1] - lo + 1, 4), np.nan)
    fixed = np.zeros(est.shape[0], dtype=bool)
    for i in range(lo, posts[-1] + 1):
        if rec[i]:
            est[i - lo], fixed[i - lo] = qt.normalize(packets.q_end[i]), True
    est[pre_pk - lo:post_pk - lo] = ends
    fixed[post_pk - 1 - lo] = True  # exact: the post-gap value and its own gyro
    usable = fixed.copy()
    usable[pre_pk - lo:post_pk - lo] = True  # the gap's own ends (free) and the fixed ones
    by_packet = {i: _links(packets, i, lo, usable) for i in posts if i != post_pk or first_ok}
    while True:
        sol = _solve_free(est, fixed, [l for ls in by_packet.values() for l in ls])
        excess = {i: _excess(sol, ls) for i, ls in by_packet.items() if ls}
        worst = max(excess, key=excess.get, default=None)
        if worst is None or excess[worst] <= 1.0:
            return sol[pre_pk - lo:post_pk - lo]
        # One corrupt history pulls the others' residuals too: drop the worst and solve again.
        counts.history_inconsistent += 1
        by_packet.pop(worst)


def _solve_free(est, fixed, links) -> np.ndarray:
    """:func:`solve_ends` with the free rows touched by links started from their neighbours (slerp)."""
    guess = np.where(fixed[:, None], est, np.nan)
    touched = sorted({x for l in links for x in l[:2]} - set(np.flatnonzero(fixed)))
    have = np.flatnonzero(np.all(np.isfinite(est), axis=1))
    for c in touched:
        if np.all(np.isfinite(est[c])):
            guess[c] = est[c]
            continue
        a, b = have[have < c].max(), have[have > c].min()
        guess[c] = qt.slerp(est[a], est[b], (c - a) / (b - a))
    out = solve_ends(guess, fixed, links)
    keep = fixed | np.isin(np.arange(est.shape[0]), touched)
    out[~keep] = est[~keep]
    return out


def _excess(sol, links) -> float:
    """Largest link residual over what the packet's rounding allows (> 1: a corrupt or reset history)."""
    a = [l[0] for l in links]
    b = [l[1] for l in links]
    rel = qt.multiply(qt.conjugate(sol[a]), sol[b])
    # The rotation between measured and solved (not the vectors' difference: spans near π wrap; see _link_residuals).
    r = qt.as_rotvec(qt.multiply(qt.conjugate(qt.from_rotvec(np.array([l[2] for l in links]))), rel))
    return float(np.max(np.linalg.norm(r, axis=1)) / closure_tolerance([l[3] for l in links]))
