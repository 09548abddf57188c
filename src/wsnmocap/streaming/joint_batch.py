"""Joints of a whole batch of released packets in one compiled call.

The per-packet receiver keeps one orientation track per segment
(``channel._Track``: the latest rows' time, quaternion, gap flag and pitch)
and, after each released packet, evaluates every joint touching its segment
(:func:`~.joint_rows.joint_span`, :func:`~.joint_rows.joint_fill`). That is
about ten Python calls per joint and packet. :class:`JointBank` keeps every
segment's track in shared 2-D arrays and does the same for any number of
packets in one compiled call (:meth:`JointBank.update`): in release order it
appends each packet's rows to its segment's track (clearing the track when
the packet starts a new session, as a restart does) and evaluates each joint
touching that segment right then. The state after the call, and every row
produced, are those of the per-packet path, bit for bit: the same kernels on
the same tracks at the same moments. The rows come back as one
:class:`JointBatch` (column form), one group of rows per joint that has new
rows; :meth:`JointBatch.updates` gives the :class:`~.updates.JointUpdate`
objects (one per joint and batch, its rows those of the per-packet updates
joined in order).

For the per-packet path, :meth:`JointBank.track` hands out a view with the
``append`` / ``view`` / ``clear`` of ``channel._Track`` (so a channel can keep
writing its track itself) and :meth:`JointBank.evaluate` evaluates one
segment's joints without appending.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU (or
segment→ENU with a calibration); angles rad; times s (receiver clock).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ..joints import pitch_s
from .joint_rows import joint_fill, joint_span
from .updates import JointUpdate, _built

__all__ = ["JointBank", "JointBatch", "JointSlice", "BankTrack", "join_banks"]


@njit(cache=True, _nrt=False)
def _append(bt, bq, bg, bp, lo, hi, with_pitch, keep, s, t, q, gap, a, b, pitch, has_pitch):
    """Rows ``a:b`` of ``t, q, gap`` onto track ``s``: ``channel._Track.append``, row for row.

    The rows' pitch is ``pitch[a:b]`` when ``has_pitch`` (computed by the caller), else computed here.
    """
    n = b - a
    if n == 0:
        return
    if n >= keep:
        a = b - keep
        n = keep
        lo[s] = 0
        hi[s] = 0
    if hi[s] + n > bt.shape[1]:
        # Keep the newest rows that still fit the window, moved to the front (destination before source).
        k = min(hi[s] - lo[s], keep - n)
        src = hi[s] - k
        for r in range(k):
            bt[s, r] = bt[s, src + r]
            for c in range(4):
                bq[s, r, c] = bq[s, src + r, c]
            bg[s, r] = bg[s, src + r]
            bp[s, r] = bp[s, src + r]
        lo[s] = 0
        hi[s] = k
    e = hi[s]
    for r in range(a, b):
        bt[s, e] = t[r]
        bq[s, e, 0] = q[r, 0]
        bq[s, e, 1] = q[r, 1]
        bq[s, e, 2] = q[r, 2]
        bq[s, e, 3] = q[r, 3]
        bg[s, e] = gap[r]
        if not with_pitch[s]:
            bp[s, e] = np.nan
        elif has_pitch:
            bp[s, e] = pitch[r]
        else:
            bp[s, e] = pitch_s(q[r, 0], q[r, 1], q[r, 2], q[r, 3])
        e += 1
    hi[s] = e
    lo[s] = max(lo[s], e - keep)


@njit(cache=True, _nrt=False)
def _evaluate(bt, bq, bg, bp, lo, hi, s, jptr, jidx, jparent, jchild, last_t,
              ev_joint, ev_start, ne, n, out_t, out_angle, out_pitch, out_gap, out_qp, out_qc):
    """Every joint touching segment ``s``, as the receiver's ``_update_joint``: rows from ``n``, events from ``ne``."""
    for m in range(jptr[s], jptr[s + 1]):
        j = jidx[m]
        P, C = jparent[j], jchild[j]
        if hi[P] == lo[P] or hi[C] == lo[C]:
            continue
        tp, qp, gp, pp = bt[P, lo[P]:hi[P]], bq[P, lo[P]:hi[P]], bg[P, lo[P]:hi[P]], bp[P, lo[P]:hi[P]]
        tc, qc, gc, pc = bt[C, lo[C]:hi[C]], bq[C, lo[C]:hi[C]], bg[C, lo[C]:hi[C]], bp[C, lo[C]:hi[C]]
        a, b = joint_span(tp, tc, last_t[j])
        if b <= a:
            continue
        last_t[j] = tc[b - 1]
        k = joint_fill(tp, qp, gp, pp, tc, qc, gc, pc, a, b, out_t[n:], out_angle[n:], out_pitch[n:], out_gap[n:])
        if k == 0:
            continue
        # The quaternion pair of each row (the ISB angles are computed from them): the last k child rows, parent held.
        for r in range(k):
            ip = np.searchsorted(tp, out_t[n + r], side="right") - 1
            for c in range(4):
                out_qp[n + r, c] = qp[ip, c]
                out_qc[n + r, c] = qc[b - k + r, c]
        ev_joint[ne] = j
        ev_start[ne] = n
        ne += 1
        n += k
    return ne, n


@njit(cache=True, _nrt=False)
def _update(bt, bq, bg, bp, lo, hi, sess, with_pitch, keep, seg, session, start, t, q, gap,
            jptr, jidx, jparent, jchild, last_t, ev_joint, ev_start, out_t, out_angle, out_pitch, out_gap, out_qp, out_qc):
    """Append packet ``i``'s rows ``start[i]:start[i+1]`` to track ``seg[i]`` and evaluate its joints, for each ``i``.

    ``_update``, ``_append`` and ``_evaluate`` allocate nothing, so they are compiled without numba's reference
    counting (``_nrt=False``, as the recovery loop in :mod:`wsnmocap.hybrid.kernel`): with it, every call between
    them counted each of its 13–21 arrays in and out, per packet, and the eight track views per joint too
    (session 12: about a third of the call's time at 64-packet batches). The track views live only while the
    caller holds the bank's arrays. A segment number out of range returns -1 before anything is written (the kernels
    have no bounds checks; :meth:`JointBank.update_rows` raises).
    """
    for i in range(seg.shape[0]):
        if seg[i] < 0 or seg[i] >= lo.shape[0]:
            return -1
    ne = 0
    n = 0
    for i in range(seg.shape[0]):
        s = seg[i]
        if sess[s] >= 0 and sess[s] != session[i]:
            lo[s] = 0  # a new session (restart, resync): the receiver clears the track
            hi[s] = 0
        sess[s] = session[i]
        _append(bt, bq, bg, bp, lo, hi, with_pitch, keep, s, t, q, gap, start[i], start[i + 1], t, False)
        ne, n = _evaluate(bt, bq, bg, bp, lo, hi, s, jptr, jidx, jparent, jchild, last_t, ev_joint, ev_start, ne, n,
                          out_t, out_angle, out_pitch, out_gap, out_qp, out_qc)
    ev_start[ne] = n
    return ne


@njit(cache=True)
def _group(ev_joint, ev_start, ne, owner, rank, joint, start, t, angle, pitch, gap, qp, qc,
           g_t, g_angle, g_pitch, g_gap, g_qp, g_qc):
    """Copy the rows of events ``0:ne`` into ``g_*`` grouped by joint; return the number of groups.

    Groups are ordered by ``owner`` of their joint, then by the joint's first event; within a group
    the rows keep event order (a stable sort of the rows by group). ``joint[:k]`` and ``start[:k + 1]``
    receive the groups' joints and row offsets; ``rank`` (one per joint) is scratch, left all -1.
    """
    k = 0
    for e in range(ne):
        j = ev_joint[e]
        if rank[j] < 0:
            rank[j] = k
            joint[k] = j
            k += 1
    order = np.argsort(owner[joint[:k]], kind="mergesort")
    ordered = joint[:k][order]
    for i in range(k):
        joint[i] = ordered[i]
        rank[ordered[i]] = i
    count = np.zeros(k + 1, np.int64)
    for e in range(ne):
        count[rank[ev_joint[e]] + 1] += ev_start[e + 1] - ev_start[e]
    start[0] = 0
    for i in range(k):
        start[i + 1] = start[i] + count[i + 1]
        count[i + 1] = start[i]
    for e in range(ne):
        r = rank[ev_joint[e]]
        w = count[r + 1]
        for s in range(ev_start[e], ev_start[e + 1]):
            g_t[w] = t[s]
            g_angle[w] = angle[s]
            g_pitch[w] = pitch[s]
            g_gap[w] = gap[s]
            for c in range(4):
                g_qp[w, c] = qp[s, c]
                g_qc[w, c] = qc[s, c]
            w += 1
        count[r + 1] = w
    for i in range(k):
        rank[joint[i]] = -1
    return k


@dataclass(frozen=True, eq=False)
class JointBatch:
    """New joint rows of a batch, grouped by joint, in column form.

    joint : (k,) int64
        Index (into ``names``) of each group's joint, in the order the joints
        first had new rows.
    start : (k + 1,) int64
        Group ``i`` owns rows ``start[i]:start[i + 1]`` (times ascending).
    t, angle_rad, pitch_difference_rad : (n,) float; in_gap : (n,) bool
        As in :class:`~.updates.JointUpdate`.
    isb_rad : (n, 3) float
        ISB angles (rad) for joints with a convention, NaN rows for the others.
    names, parents, children, isb_angles : tuple, one entry per joint of the bank.
    """

    joint: np.ndarray
    start: np.ndarray
    t: np.ndarray
    angle_rad: np.ndarray
    pitch_difference_rad: np.ndarray
    in_gap: np.ndarray
    isb_rad: np.ndarray
    published_time: float
    names: tuple
    parents: tuple
    children: tuple
    isb_angles: tuple

    def __len__(self) -> int:
        return int(self.joint.shape[0])

    def updates(self) -> list[JointUpdate]:
        """One :class:`~.updates.JointUpdate` per group (views into this batch's arrays)."""
        out = []
        for i, j in enumerate(self.joint.tolist()):
            a, b = int(self.start[i]), int(self.start[i + 1])
            out.append(JointUpdate(
                name=self.names[j], parent=self.parents[j], child=self.children[j], t=self.t[a:b],
                angle_rad=self.angle_rad[a:b], pitch_difference_rad=self.pitch_difference_rad[a:b],
                in_gap=self.in_gap[a:b], published_time=self.published_time, isb_angles=self.isb_angles[j],
                isb_rad=self.isb_rad[a:b] if self.isb_angles[j] else None))
        return out


class BankTrack:
    """One segment's track in a :class:`JointBank`, with the interface of ``channel._Track``."""

    def __init__(self, bank: "JointBank", index: int):
        self._bank, self.index, self.keep = bank, index, bank.keep

    @property
    def with_pitch(self) -> bool:
        return bool(self._bank.with_pitch[self.index])

    @with_pitch.setter
    def with_pitch(self, value: bool) -> None:
        self._bank.with_pitch[self.index] = bool(value)

    def clear(self) -> None:
        b = self._bank
        b.lo[self.index] = b.hi[self.index] = 0
        b.session[self.index] = -1  # whichever session comes next owns the track

    def append(self, t, q, gap, pitch=None) -> None:
        """Add rows; ``pitch`` (the rows' :func:`~wsnmocap.joints.pitch_rows`, computed by the caller) is optional."""
        b = self._bank
        t, q, gap = np.ascontiguousarray(t, np.float64), np.ascontiguousarray(q, np.float64), np.ascontiguousarray(gap, bool)
        given = pitch is not None
        p = np.ascontiguousarray(pitch, np.float64) if given else t
        _append(b.t, b.q, b.g, b.p, b.lo, b.hi, b.with_pitch, b.keep, self.index, t, q, gap, 0, t.shape[0], p, given)

    def view(self):
        """``(t, q, in_gap, pitch)`` of the rows kept, times ascending (views: do not write)."""
        b, s = self._bank, self.index
        w = slice(int(b.lo[s]), int(b.hi[s]))
        return b.t[s, w], b.q[s, w], b.g[s, w], b.p[s, w]


class JointBank:
    """Every segment's orientation track and the joints between them (see the module docstring).

    Parameters
    ----------
    segments : sequence of str
        The body's segments; packets name them by index in this order.
    joints : sequence of :class:`~wsnmocap.joints.Joint` (``name``, ``parent``, ``child``)
        Evaluated, for a segment, in this order (the receiver's).
    keep : int
        Rows kept per track (the receiver's ``ceil(track_seconds · rate) + P``).
    conventions : dict, optional
        Joint name → a live ISB convention (``rows(q_parent, q_child)``, e.g.
        :func:`~wsnmocap.calibration.bodyfile.live_convention_of`) for the
        joints that have one.
    owners : sequence of int, optional
        One number per joint: a batch's groups come ordered by their joint's
        owner, then by first rows (:func:`join_banks`: the owner is the member).
    """

    def __init__(self, segments: Sequence[str], joints: Sequence, keep: int, *, conventions: dict | None = None,
                 owners: Sequence[int] | None = None):
        self.segments = tuple(segments)
        self._index = index = {s: i for i, s in enumerate(self.segments)}
        if len(index) != len(self.segments):
            raise ValueError(f"segments must be unique, got {self.segments}")
        for j in joints:
            for end in (j.parent, j.child):
                if end not in index:
                    raise ValueError(f"joint {j.name!r}: segment {end!r} is not one of {self.segments}")
        self.keep = int(keep)
        if self.keep < 1:
            raise ValueError(f"keep must be a positive number of rows, got {keep!r}")
        S, cap = len(self.segments), 2 * self.keep
        self.t, self.q = np.empty((S, cap)), np.empty((S, cap, 4))
        self.g, self.p = np.zeros((S, cap), bool), np.empty((S, cap))
        self.lo, self.hi = np.zeros(S, np.int64), np.zeros(S, np.int64)
        self.session = np.full(S, -1, np.int64)
        self.names = tuple(j.name for j in joints)
        self.parents, self.children = tuple(j.parent for j in joints), tuple(j.child for j in joints)
        self._parent = np.array([index[p] for p in self.parents], np.int64)
        self._child = np.array([index[c] for c in self.children], np.int64)
        self.with_pitch = np.zeros(S, bool)
        self.with_pitch[self._parent] = self.with_pitch[self._child] = True
        self.last_t = np.full(len(self.names), -np.inf)
        conventions = dict(conventions or {})
        self._conventions = tuple(conventions.get(n) for n in self.names)
        self.isb_angles = tuple(() if c is None else tuple(c.angles) for c in self._conventions)
        self._any_convention = any(c is not None for c in self._conventions)
        # Groups of a batch are ordered by their joint's owner first (all 0: by first rows only); see _group.
        self.owners = np.zeros(len(self.names), np.int64) if owners is None else np.array(owners, np.int64)
        if self.owners.shape != (len(self.names),) or (self.owners.size and self.owners.min() < 0):
            raise ValueError(f"owners must be one number >= 0 per joint ({len(self.names)}), got {owners!r}")
        self._rank = np.full(len(self.names), -1, np.int64)
        # Joints touching each segment, in the receiver's order (joint order; parent end, then child end).
        touching: list[list[int]] = [[] for _ in range(S)]
        for j in range(len(self.names)):
            touching[self._parent[j]].append(j)
            touching[self._child[j]].append(j)
        self._jptr = np.zeros(S + 1, np.int64)
        np.cumsum([len(x) for x in touching], out=self._jptr[1:])
        self._jidx = np.array([j for x in touching for j in x], np.int64)
        self._max_degree = max((len(x) for x in touching), default=0)
        self._out_rows = -1
        self._ensure(0, 0)

    @property
    def conventions(self) -> tuple:
        """The live ISB convention of each joint (None for a joint without one)."""
        return self._conventions

    def track(self, segment: int) -> BankTrack:
        """The track of segment number ``segment`` (for a channel that appends its rows itself)."""
        return BankTrack(self, int(segment))

    def _ensure(self, rows: int, packets: int) -> None:
        # Each joint's new rows in one call: at most its child's window before the call plus the rows appended.
        need = len(self.names) * self.keep + rows * self._max_degree
        if need > self._out_rows:
            self._out_rows = need
            self._out = (np.empty(need), np.empty(need), np.empty(need), np.empty(need, bool),
                         np.empty((need, 4)), np.empty((need, 4)))
        events = packets * self._max_degree + 1
        if not hasattr(self, "_ev") or self._ev[0].shape[0] < events:
            self._ev = (np.empty(events, np.int64), np.empty(events + 1, np.int64))

    def update(self, segment, session, start, t, q, in_gap, published_time: float) -> JointBatch | None:
        """Append the rows of ``k`` packets and evaluate their joints, in order, in one compiled call.

        ``segment``, ``session`` (k,) int: each packet's segment number and
        session; ``start`` (k + 1,) row offsets into ``t`` (n,) s, ``q`` (n, 4)
        (scalar first, sensor→ENU) and ``in_gap`` (n,). Returns the new joint
        rows (None when no joint has any).
        """
        seg = np.ascontiguousarray(segment, np.int64)
        start = np.ascontiguousarray(start, np.int64)
        t, q, gap = np.ascontiguousarray(t, np.float64), np.ascontiguousarray(q, np.float64), np.ascontiguousarray(in_gap, bool)
        if start.shape != (seg.shape[0] + 1,) or np.asarray(session).shape != seg.shape:
            raise ValueError(f"start must have one entry more than segment and session: {start.shape}, {seg.shape}")
        return self.update_rows(seg, np.ascontiguousarray(session, np.int64), start, t, q, gap, published_time)

    def update_rows(self, segment, session, start, t, q, in_gap, published_time: float) -> JointBatch | None:
        """:meth:`update` without its conversions and checks, for arrays already of its kinds (a receiver's lane builds them).

        ``segment``, ``session``, ``start``: C-contiguous int64, segment numbers in range; ``t``, ``q``:
        C-contiguous float64; ``in_gap`` C-contiguous bool; shapes as :meth:`update` says. The group's
        release calls it every feed: six conversions and two reductions that find nothing to do cost more
        than the call's own argument checks. The segment range is still checked, by the kernel before it writes
        anything (it is compiled without bounds checks, so a bad number would write past the tracks).
        """
        self._ensure(t.shape[0], segment.shape[0])
        ne = _update(self.t, self.q, self.g, self.p, self.lo, self.hi, self.session, self.with_pitch, self.keep, segment,
                     session, start, t, q, in_gap, self._jptr, self._jidx, self._parent, self._child, self.last_t,
                     *self._ev, *self._out)
        if ne < 0:
            raise ValueError(f"segment numbers must be in [0, {len(self.segments)}), got {segment.min()}..{segment.max()}")
        return self._batch(ne, published_time)

    def update_batch(self, batch, published_time: float | None = None) -> JointBatch | None:
        """:meth:`update` with the packets of a :class:`~.updates.SegmentBatch` (its segments named)."""
        index = self._index
        seg = np.fromiter((index[s] for s in batch.segment), np.int64, len(batch))
        when = batch.published_time if published_time is None else published_time
        return self.update(seg, batch.session, batch.start, batch.t, batch.q, batch.in_gap, when)

    def evaluate(self, segment: int, published_time: float) -> JointBatch | None:
        """The joints touching segment ``segment`` on the tracks as they are (its rows already appended)."""
        self._ensure(0, 1)
        ne, n = _evaluate(self.t, self.q, self.g, self.p, self.lo, self.hi, int(segment), self._jptr, self._jidx,
                          self._parent, self._child, self.last_t, *self._ev, 0, 0, *self._out)
        self._ev[1][ne] = n
        return self._batch(ne, published_time)

    def _batch(self, ne: int, published_time: float) -> JointBatch | None:
        """The events' rows grouped by joint, in the order the joints first had rows (copies of the buffers)."""
        if ne == 0:
            return None
        n = int(self._ev[1][ne])
        g = np.empty(ne, np.int64)
        start = np.empty(ne + 1, np.int64)
        cols = (np.empty(n), np.empty(n), np.empty(n), np.empty(n, bool), np.empty((n, 4)), np.empty((n, 4)))
        k = _group(self._ev[0], self._ev[1], ne, self.owners, self._rank, g, start, *self._out, *cols)
        out_t, out_angle, out_pitch, out_gap, out_qp, out_qc = cols
        ordered, start = g[:k], start[:k + 1]
        isb = np.full((n, 3), np.nan)
        if self._any_convention:
            for i, j in enumerate(ordered.tolist()):
                conv = self._conventions[j]
                if conv is not None:
                    rows = slice(int(start[i]), int(start[i + 1]))
                    isb[rows] = conv.rows(np.ascontiguousarray(out_qp[rows]), np.ascontiguousarray(out_qc[rows]))
        return _built(JointBatch, joint=ordered, start=start, t=out_t, angle_rad=out_angle, pitch_difference_rad=out_pitch,
                      in_gap=out_gap, isb_rad=isb, published_time=float(published_time), names=self.names,
                      parents=self.parents, children=self.children, isb_angles=self.isb_angles)


class JointSlice:
    """A member's part of a shared :class:`JointBank` (:func:`join_banks`), with the interface the receiver uses.

    Segments ``seg0 ..`` and joints ``joint0 ..`` of the shared bank are the member's, in its order;
    ``t, q, g, p, lo, hi, session, with_pitch, last_t`` are views of its rows. What it returns names the
    member's own joints.
    """

    def __init__(self, shared: JointBank, member: int, seg0: int, segments: tuple, joint0: int, names: tuple,
                 parents: tuple, children: tuple):
        self.shared, self.member, self.seg0, self.segments, self.joint0 = shared, member, seg0, segments, joint0
        self.names, self.parents, self.children = names, parents, children
        self._index = {s: i for i, s in enumerate(segments)}
        self.keep = shared.keep
        rows, joints = slice(seg0, seg0 + len(segments)), slice(joint0, joint0 + len(names))
        self.t, self.q, self.g, self.p = shared.t[rows], shared.q[rows], shared.g[rows], shared.p[rows]
        self.lo, self.hi, self.session = shared.lo[rows], shared.hi[rows], shared.session[rows]
        self.with_pitch, self.last_t = shared.with_pitch[rows], shared.last_t[joints]
        self.conventions = shared.conventions[joints]
        self.isb_angles = shared.isb_angles[joints]

    def track(self, segment: int) -> BankTrack:
        return self.shared.track(self.seg0 + int(segment))

    def evaluate(self, segment: int, published_time: float) -> JointBatch | None:
        joints = self.shared.evaluate(self.seg0 + int(segment), published_time)
        return None if joints is None else self.local(joints, self.shared.owners[joints.joint])

    def update_batch(self, batch, published_time: float | None = None) -> JointBatch | None:
        """:meth:`JointBank.update_batch` of a batch of this member's packets."""
        seg = np.fromiter((self.seg0 + self._index[s] for s in batch.segment), np.int64, len(batch))
        when = batch.published_time if published_time is None else published_time
        joints = self.shared.update(seg, batch.session, batch.start, batch.t, batch.q, batch.in_gap, when)
        return None if joints is None else self.local(joints, self.shared.owners[joints.joint])

    def local(self, joints: JointBatch, group_owners: np.ndarray) -> JointBatch | None:
        """This member's groups of the shared bank's ``joints`` (owners of its groups: ``group_owners``), renamed."""
        a, b = np.searchsorted(group_owners, [self.member, self.member + 1]).tolist()  # groups come ordered by owner
        return self.part(joints, a, b)

    def part(self, joints: JointBatch, a: int, b: int, published_time: float | None = None) -> JointBatch | None:
        """Groups ``a:b`` of the shared bank's ``joints`` (this member's), renamed; None when there are none.

        ``published_time`` (s) stamps the part (None: that of ``joints``).
        """
        if a == b:
            return None
        start = joints.start
        r0, r1, j0 = int(start[a]), int(start[b]), self.joint0
        when = joints.published_time if published_time is None else float(published_time)
        return _built(JointBatch, joint=joints.joint[a:b] - j0, start=joints.start[a:b + 1] - r0, t=joints.t[r0:r1],
                          angle_rad=joints.angle_rad[r0:r1], pitch_difference_rad=joints.pitch_difference_rad[r0:r1],
                          in_gap=joints.in_gap[r0:r1], isb_rad=joints.isb_rad[r0:r1], published_time=when,
                          names=self.names, parents=self.parents, children=self.children, isb_angles=self.isb_angles)


def join_banks(banks: Sequence) -> tuple[JointBank, list[JointSlice]]:
    """One :class:`JointBank` holding the segments, joints and current state of ``banks`` (JointBanks or JointSlices).

    Member ``m``'s segments and joints keep their order, after those of the members before it; its
    joints' owner is ``m``. Returns the shared bank and each member's :class:`JointSlice` of it. The
    members' ``keep`` must be equal (the tracks are rows of one array).
    """
    keeps = {b.keep for b in banks}
    if len(keeps) != 1:
        raise ValueError(f"banks must keep the same number of rows per track to share one bank, got {sorted(keeps)}")
    segments, joints, conventions, owners, spans = [], [], {}, [], []
    for m, b in enumerate(banks):
        spans.append((len(segments), len(joints)))
        segments += [f"{m}:{s}" for s in b.segments]
        for name, parent, child, conv in zip(b.names, b.parents, b.children, b.conventions):
            joints.append(_JointNames(f"{m}:{name}", f"{m}:{parent}", f"{m}:{child}"))
            if conv is not None:
                conventions[joints[-1].name] = conv
        owners += [m] * len(b.names)
    shared = JointBank(segments, joints, keeps.pop(), conventions=conventions, owners=owners)
    slices = []
    for m, (b, (s0, j0)) in enumerate(zip(banks, spans)):
        part = JointSlice(shared, m, s0, tuple(b.segments), j0, tuple(b.names), tuple(b.parents), tuple(b.children))
        for name in ("t", "q", "g", "p", "lo", "hi", "session", "with_pitch", "last_t"):
            getattr(part, name)[...] = getattr(b, name)
        slices.append(part)
    return shared, slices


class _JointNames(NamedTuple):
    name: str
    parent: str
    child: str
