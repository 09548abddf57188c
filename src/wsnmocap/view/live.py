"""The live feed: receiver updates and counters as page messages (``docs/view.md``).

:class:`LiveFeed` is a receiver listener. Each released packet of a node
(``on_segment``) becomes one ``seg`` message with its sample rows, each joint
update one ``joint`` message, sent at once: the page draws every segment's
latest row as soon as it arrives, so what it shows lags the packet by the
transport and one animation frame only. At most every ``status_interval``
seconds (checked on each update) a ``status`` message carries the per-node
link panel (:func:`node_status`) and the session's counts.

Listener calls come from the receiver's thread; :meth:`LiveFeed.statistics`
(the receiver's ``statistics()``) is read from that thread too, so the
receiver is never read concurrently.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

import numpy as np

from .corrections import RecentRows, joints_touching, rebuilt_joint_rows

__all__ = ["LiveFeed", "node_status", "rows_message", "correction_message"]

#: Seconds of rows the feed keeps per segment for late corrections (the page's chart shows 10 s).
CORRECTION_HORIZON_S = 12.0


def _finite_rows(q: np.ndarray) -> list:
    rows = q.tolist()
    if not np.isfinite(q).all():
        rows = [[v if math.isfinite(v) else None for v in r] for r in rows]
    return rows


def _finite_list(x: np.ndarray) -> list:
    vals = x.tolist()
    if not np.isfinite(x).all():
        vals = [v if math.isfinite(v) else None for v in vals]
    return vals


def rows_message(segment: str, node_id: int, t, q, in_gap, index, *, lam: int = 0,
                 arrival_wall: float | None = None, released_wall: float | None = None) -> dict:
    """A ``seg`` message: rows of one segment (``q`` Hamilton, scalar first, sensor → ENU; NaN → null).

    ``arrival_wall`` / ``released_wall``: epoch s when the packet arrived and
    when the feed got the estimator's rows (the page's latency breakdown).
    """
    t = np.asarray(t, dtype=np.float64)
    return {
        "type": "seg", "segment": segment, "node_id": int(node_id),
        "t": _finite_list(t), "q": _finite_rows(np.asarray(q, dtype=np.float64)),
        "in_gap": np.asarray(in_gap, dtype=bool).tolist(), "index": np.asarray(index, dtype=np.int64).tolist(),
        "lam": int(lam), "arrival_wall": arrival_wall, "released_wall": released_wall,
    }


def joint_message(name: str, t, angle, in_gap, isb_angles=(), isb_rad=None) -> dict:
    """A ``joint`` message: angles (rad; NaN → null) at times ``t`` (s) and their gap flags.

    With ``isb_angles`` names and ``isb_rad`` ``(n, 3)`` (rad) the message also
    carries ``isb``: ``{name: [values]}`` (the joint's ISB angles).
    """
    msg = {"type": "joint", "name": name, "t": _finite_list(np.asarray(t, dtype=np.float64)),
           "angle": _finite_list(np.asarray(angle, dtype=np.float64)),
           "in_gap": np.asarray(in_gap, dtype=bool).tolist()}
    if isb_rad is not None and len(isb_angles):
        cols = np.asarray(isb_rad, dtype=np.float64)
        msg["isb"] = {a: _finite_list(cols[:, k]) for k, a in enumerate(isb_angles)}
    return msg


def correction_message(u, joints, *, released_wall: float | None = None, index=None) -> dict:
    """A ``correction`` message: rebuilt rows of ``u`` (a receiver ``on_correction`` update) and ``joints``.

    ``joints`` is ``[(name, t, angle)]``: the joint rows the correction
    changed (rad; NaN → null); ``index`` the rows' sample counters as the
    page numbers them (default ``u.sample_index``). Quaternions Hamilton,
    scalar first, sensor → ENU.
    """
    index = u.sample_index if index is None else index
    return {
        "type": "correction", "segment": u.segment, "node_id": int(u.node_id), "session": int(u.session),
        "seq": int(u.seq), "index": np.asarray(index, dtype=np.int64).tolist(),
        "t": _finite_list(np.asarray(u.t, dtype=np.float64)), "q": _finite_rows(np.asarray(u.q, dtype=np.float64)),
        "joints": [{"name": n, "t": _finite_list(t), "angle": _finite_list(a)} for n, t, a in joints],
        "released_wall": released_wall,
    }


def node_status(counts: Mapping, *, since_last_s: float | None, packets_per_s: float, packet_period_s: float,
                lam: int) -> dict:
    """One row of the link panel from a node's receiver counters (``Receiver.statistics()["nodes"][id]``).

    ``loss_pct`` is lost / (lost + received) over the session; the node is
    ``in_gap`` when its latest packet is more than 1.5 packet periods old (one
    is missing), and ``gap_s`` is then the time without data beyond the
    normal period. ``conflicts`` counts packets that did not fit the node's
    stream (``stale``) plus the new sessions they forced (restarts,
    resyncs): two nodes sharing an id show up there.
    """
    received, lost = int(counts.get("received", 0)), int(counts.get("lost", 0))
    in_gap = since_last_s is None or since_last_s > 1.5 * packet_period_s
    return {
        "node_id": None, "segment": counts.get("segment"),
        "packets_per_s": round(float(packets_per_s), 2),
        "received": received, "lost": lost,
        "loss_pct": None if received + lost == 0 else round(100.0 * lost / (received + lost), 2),
        "since_last_s": None if since_last_s is None else round(float(since_last_s), 4),
        "in_gap": bool(in_gap),
        "gap_s": None if since_last_s is None else round(max(0.0, since_last_s - packet_period_s) if in_gap else 0.0, 4),
        "lam": int(lam),
        "crc_errors": int(counts.get("crc_errors", 0)),
        "duplicates": int(counts.get("duplicates", 0)),
        "conflicts": int(counts.get("stale", 0)) + int(counts.get("restarts", 0)) + int(counts.get("resyncs", 0)),
        "session": int(counts.get("session", 0)),
    }


class LiveFeed:
    """Receiver listener publishing page messages to a :class:`~.server.ViewServer` (or any ``publish(list)``).

    ``layout`` is the page layout (:func:`~.layout.body_layout`);
    ``statistics`` returns the receiver's ``statistics()`` dict (may be set
    later, once the receiver exists). ``clock`` is the receiver's clock (its
    ``arrival_time`` values), ``wall`` the epoch clock the page compares with
    to measure latency.
    """

    def __init__(self, server, layout: dict, *, statistics: Callable[[], dict] | None = None,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time,
                 status_interval: float = 0.5) -> None:
        if not (isinstance(status_interval, (int, float)) and status_interval > 0):
            raise ValueError(f"status_interval must be a positive number of seconds, got {status_interval!r}")
        self.server, self.layout, self.statistics = server, layout, statistics
        self.clock, self.wall = clock, wall
        self.status_interval = float(status_interval)
        self.period = float(layout["packet_period_s"])
        self._last_arrival: dict[int, float] = {}
        self._lam: dict[int, int] = {}
        self._prev: tuple[float, dict[int, int]] | None = None
        self._rates: dict[int, float] = {}
        self._next_status = -math.inf
        keep = max(1, int(CORRECTION_HORIZON_S * float(layout["rate"])))
        self._recent = {s["name"]: RecentRows(keep) for s in layout["segments"]}
        self._joints_of = joints_touching(layout)

    def hello(self) -> dict:
        return {"type": "hello", "version": 1, "mode": "live", **self.layout}

    def on_segment(self, u) -> None:
        self._last_arrival[u.node_id] = float(u.arrival_time)
        self._lam[u.node_id] = int(u.lam)
        recent = self._recent.get(u.segment)
        if recent is not None and self._joints_of[u.segment]:
            recent.append(int(getattr(u, "session", 0)), u.t, u.q, u.sample_index)
        now_wall = self.wall()
        arrival_wall = float(u.arrival_time) - self.clock() + now_wall  # receiver clock → epoch
        msgs = [rows_message(u.segment, u.node_id, u.t, u.q, u.in_gap, u.sample_index, lam=u.lam,
                             arrival_wall=arrival_wall, released_wall=now_wall)]
        self._maybe_status(msgs)
        self.server.publish(msgs)

    def on_segment_batch(self, batch) -> None:
        """The packets of a :class:`~wsnmocap.streaming.updates.SegmentBatch`: one ``seg`` message each, one publish.

        The messages are those of :meth:`on_segment` per packet (the page
        already takes several per WebSocket message); ``released_wall`` is the
        batch's, the moment the feed got its rows, and a ``status`` message
        that is due follows the batch's rows.
        """
        now_wall, now = self.wall(), self.clock()
        start = batch.start.tolist()
        msgs = []
        for i, (segment, nid, lam, session, arrival) in enumerate(zip(
                batch.segment, batch.node_id.tolist(), batch.lam.tolist(), batch.session.tolist(),
                batch.arrival_time.tolist())):
            rows = slice(start[i], start[i + 1])
            self._last_arrival[nid] = arrival
            self._lam[nid] = lam
            recent = self._recent.get(segment)
            if recent is not None and self._joints_of[segment]:
                recent.append(session, batch.t[rows], batch.q[rows], batch.sample_index[rows])
            msgs.append(rows_message(segment, nid, batch.t[rows], batch.q[rows], batch.in_gap[rows],
                                     batch.sample_index[rows], lam=lam, arrival_wall=arrival - now + now_wall,
                                     released_wall=now_wall))
        self._maybe_status(msgs)
        self.server.publish(msgs)

    def on_correction(self, u) -> None:
        """Publish a late correction (wire v2: rows the receiver rebuilt) with the joint rows it changes."""
        recent = self._recent.get(u.segment)
        joints = []
        if recent is not None and self._joints_of[u.segment]:
            changed = recent.apply(int(u.session), u.sample_index, u.q)
            joints = rebuilt_joint_rows(self._recent, self._joints_of[u.segment], u.segment, changed)
        self.server.publish([correction_message(u, joints, released_wall=self.wall())])

    def on_joint(self, u) -> None:
        self.server.publish([joint_message(u.name, u.t, u.angle_rad, u.in_gap,
                                           getattr(u, "isb_angles", ()), getattr(u, "isb_rad", None))])

    def _maybe_status(self, msgs: list) -> None:
        now = self.clock()
        if now < self._next_status or self.statistics is None:
            return
        self._next_status = now + self.status_interval
        msgs.append(self.status(now))

    def status(self, now: float | None = None) -> dict:
        """The ``status`` message at receiver-clock time ``now``."""
        now = self.clock() if now is None else float(now)
        stats = self.statistics() if self.statistics is not None else {"nodes": {}}
        nodes = stats.get("nodes", {})
        received = {int(k): int(v.get("received", 0)) for k, v in nodes.items()}
        if self._prev is not None and now > self._prev[0]:
            dt = now - self._prev[0]
            self._rates = {k: (n - self._prev[1].get(k, 0)) / dt for k, n in received.items()}
        self._prev = (now, received)
        rows = []
        for nid, counts in nodes.items():
            nid = int(nid)
            last = self._last_arrival.get(nid)
            row = node_status(counts, since_last_s=None if last is None else now - last,
                              packets_per_s=self._rates.get(nid, 0.0), packet_period_s=self.period,
                              lam=self._lam.get(nid, 0))
            row["node_id"] = nid
            rows.append(row)
        session = {k: stats.get(k) for k in ("datagrams", "segment_updates", "joint_updates", "listener_errors")}
        session["decode_errors"] = int(sum(stats.get("decode_errors", {}).values()))
        session["unknown_nodes"] = int(sum(stats.get("unknown_nodes", {}).values()))
        return {"type": "status", "t": now, "wall": self.wall(), "nodes": rows, "session": session,
                "strategy": self.layout.get("strategy", "")}
