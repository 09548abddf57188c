"""Replay a recording in the page: the live feed's messages, played from the file at a chosen speed.

:class:`Replay` reads a recording (:func:`wsnmocap.io.read_recording`): each
node's estimates (``t``, ``q`` Hamilton scalar first sensor → ENU,
``in_gap``, ``lam``), its packet arrival times, the joints, the final
statistics. Playing, every ``tick`` seconds it sends the rows whose time
passed since the last tick (``seg`` and ``joint`` messages, as live), every
``status_interval`` a ``status`` computed at the replay position, and a
``replay`` message with the position, duration, speed and pause state.

Commands from the page (``docs/view.md``): ``{"cmd": "pause"}``,
``{"cmd": "play"}``, ``{"cmd": "seek", "t": s}`` (seconds from the start),
``{"cmd": "speed", "value": x}`` (0.1 … 16). A seek (and a new client) resets
the page and sends the ``window`` seconds before the new position at once,
so the strip chart is full.

Joint angles are recorded without gap flags; a joint row counts as in a gap
when its parent's or child's latest estimate at that time is.

Late corrections (wire v2, ``bridge+fill``; the recording's ``/corrections``
tables, passed in as ``corrections``) are replayed as live: each gap's rebuilt
rows go out as a ``correction`` message, with the joint rows they change, when
the replay reaches the arrival of the last packet the fill reads (the
``FILL_PACKETS``-th after the gap, as live; when the next gap or the end comes
sooner, live sends it sooner).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass

import numpy as np

from .layout import layout_from_recording_metadata
from ..hybrid.bridged import FILL_PACKETS
from .corrections import RecentRows, joints_touching, rebuilt_joint_rows
from .live import correction_message, joint_message, node_status, rows_message

__all__ = ["Replay", "SPEEDS"]

#: Allowed replay speeds (inclusive range).
SPEEDS = (0.1, 16.0)


@dataclass(frozen=True, eq=False)
class _Track:
    node_id: int
    segment: str
    t: np.ndarray
    q: np.ndarray
    in_gap: np.ndarray
    index: np.ndarray
    lam_cum: np.ndarray  # samples lost up to and including each row
    arrivals: np.ndarray  # packet arrival times, sorted
    counts: dict


@dataclass(frozen=True, eq=False)
class _Correction:
    at: float  # recording time the live page got it: the arrival of the last packet the fill read
    message: dict


def _correction_events(tracks, corrections, layout) -> list[_Correction]:
    """The recording's corrections as page messages, in the order the session published them.

    ``corrections``: node id → columns ``sample_index, session, seq, t, q``
    (:func:`wsnmocap.streaming.corrections.read_corrections`). Rows are matched
    to the replayed rows by time (the replay numbers samples from its own
    ``t``); each gap's joint rows are recomputed with every earlier correction
    applied. Rows no replayed row matches are left out.
    """
    by_id = {tr.node_id: tr for tr in tracks}
    groups = []
    for nid, c in (corrections or {}).items():
        tr = by_id.get(int(nid))
        if tr is None or not len(c["t"]):
            continue
        key = np.stack([np.asarray(c["session"]), np.asarray(c["seq"])], axis=1)
        starts = np.flatnonzero(np.r_[True, np.any(key[1:] != key[:-1], axis=1)])
        for lo, hi in zip(starts, np.r_[starts[1:], len(key)]):
            t = np.asarray(c["t"][lo:hi], np.float64)
            pos = np.clip(np.searchsorted(tr.t, t - 0.25 / float(layout["rate"])), 0, len(tr.t) - 1)
            ok = np.abs(tr.t[pos] - t) <= 0.25 / float(layout["rate"])
            if ok.any():
                # Live, the correction follows the last packet the fill reads: the FILL_PACKETS-th after the gap.
                after = int(np.searchsorted(tr.arrivals, t[ok][-1], side="right")) + FILL_PACKETS - 1
                at = float(tr.arrivals[min(after, len(tr.arrivals) - 1)]) if len(tr.arrivals) else float(t[ok][-1])
                groups.append((at, tr, int(c["session"][lo]), int(c["seq"][lo]), pos[ok], np.asarray(c["q"][lo:hi])[ok]))
    groups.sort(key=lambda g: g[0])
    recent = {tr.segment: RecentRows(len(tr.t) + 1) for tr in tracks}
    for tr in tracks:
        recent[tr.segment].append(0, tr.t, tr.q, tr.index)
    joints_of = joints_touching(layout)
    out = []
    for at, tr, session, seq, pos, q in groups:
        changed = recent[tr.segment].apply(0, tr.index[pos], q)
        joints = rebuilt_joint_rows(recent, [j for j in joints_of.get(tr.segment, []) if j["parent"] in recent
                                             and j["child"] in recent], tr.segment, changed)
        u = _Rows(tr.node_id, tr.segment, session, seq, tr.index[pos], tr.t[pos], q)
        out.append(_Correction(at, correction_message(u, joints)))
    return out


@dataclass(frozen=True)
class _Rows:  # what correction_message reads of a correction
    node_id: int
    segment: str
    session: int
    seq: int
    sample_index: np.ndarray
    t: np.ndarray
    q: np.ndarray


def _gap_at(track: _Track, times: np.ndarray) -> np.ndarray:
    i = np.searchsorted(track.t, times, side="right") - 1
    out = np.ones(times.shape, bool)
    ok = i >= 0
    out[ok] = track.in_gap[i[ok]]
    return out


class Replay:
    """Messages of a recording for a :class:`~.server.ViewServer` (see the module docstring).

    ``recording`` is a :class:`wsnmocap.io.Recording`. Raises
    :class:`ValueError` when it has no estimates to show.
    """

    def __init__(self, recording, *, speed: float = 1.0, window: float = 10.0, tick: float = 0.02,
                 status_interval: float = 0.5, wall=time.time, corrections=None) -> None:
        self._check_speed(speed)
        self.speed, self.window, self.tick, self.status_interval = float(speed), float(window), float(tick), float(status_interval)
        self.wall = wall
        rate = next(iter(recording.nodes.values())).rate if recording.nodes else 50.0
        self.layout = layout_from_recording_metadata(recording.metadata, {k: n.segment for k, n in recording.nodes.items()}, rate)
        stats_nodes = (recording.statistics or {}).get("nodes", {})
        self.tracks = [self._track(nid, n, stats_nodes) for nid, n in recording.nodes.items() if len(n.estimates)]
        if not self.tracks:
            raise ValueError(f"recording {recording.path}: no node has estimates to replay")
        by_segment = {tr.segment: tr for tr in self.tracks}
        self.joints = []
        for j in self.layout["joints"]:
            jt = recording.joints.get(j["name"])
            if jt is None or not len(jt) or j["parent"] not in by_segment or j["child"] not in by_segment:
                continue
            angle = np.asarray(jt.angle, np.float64)
            angle = angle[:, 0] if angle.ndim == 2 else angle
            gap = _gap_at(by_segment[j["parent"]], jt.t) | _gap_at(by_segment[j["child"]], jt.t)
            self.joints.append((j["name"], np.asarray(jt.t, np.float64), angle, gap))
        self.corrections = _correction_events(self.tracks, corrections, self.layout)
        self._correction_at = np.array([c.at for c in self.corrections])
        self.statistics = recording.statistics or {}
        self.t0 = min(float(tr.t[0]) for tr in self.tracks)
        self.t1 = max(float(tr.t[-1]) for tr in self.tracks)
        self.position = self.t0  # recording time
        self.paused = False
        self._sent_to = self.t0 - 1e-9
        self.server = None

    @staticmethod
    def _check_speed(speed) -> float:
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not SPEEDS[0] <= speed <= SPEEDS[1]:
            raise ValueError(f"speed must be a number in {SPEEDS[0]}..{SPEEDS[1]}, got {speed!r}")
        return float(speed)

    def _track(self, nid, node, stats_nodes) -> _Track:
        e = node.estimates
        t = np.asarray(e.t, np.float64)
        order = np.argsort(t, kind="stable")
        index = np.rint((t[order] - node.t0) * node.rate).astype(np.int64)
        pk = node.packets
        arrivals = np.sort(np.asarray(pk.arrival_time, np.float64)[np.asarray(pk.status) != 2])
        return _Track(int(nid), node.segment, t[order], np.asarray(e.q, np.float64)[order],
                      np.asarray(e.in_gap, bool)[order], index, np.cumsum(np.asarray(e.lam, np.int64)[order]),
                      arrivals, dict(stats_nodes.get(str(nid), stats_nodes.get(nid, {}))))

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    def hello(self) -> dict:
        return {"type": "hello", "version": 1, "mode": "replay", "duration": self.duration, **self.layout}

    # -- messages at a position --------------------------------------------------
    def rows_between(self, a: float, b: float) -> list[dict]:
        """``seg`` and ``joint`` messages of the rows with ``a < t <= b`` (recording time), then the
        ``correction`` messages published in that time (a correction comes after its rows, so a page
        refilled from ``a`` gets every correction of the rows it has)."""
        now_wall = self.wall()
        out = []
        for tr in self.tracks:
            lo, hi = np.searchsorted(tr.t, [a, b], side="right")
            if hi > lo:
                out.append(rows_message(tr.segment, tr.node_id, tr.t[lo:hi], tr.q[lo:hi], tr.in_gap[lo:hi],
                                        tr.index[lo:hi], arrival_wall=now_wall))
        for name, t, angle, gap in self.joints:
            lo, hi = np.searchsorted(t, [a, b], side="right")
            if hi > lo:
                out.append(joint_message(name, t[lo:hi], angle[lo:hi], gap[lo:hi]))
        lo, hi = np.searchsorted(self._correction_at, [a, b], side="right")
        out += [c.message for c in self.corrections[lo:hi]]
        return out

    def status(self) -> dict:
        """The ``status`` message at the replay position (counts up to it; CRC and conflicts: session totals)."""
        p = self.position
        P = self.layout["samples_per_packet"]
        rows = []
        for tr in self.tracks:
            n_arr = int(np.searchsorted(tr.arrivals, p, side="right"))
            recent = n_arr - int(np.searchsorted(tr.arrivals, p - 1.0, side="right"))
            i = int(np.searchsorted(tr.t, p, side="right")) - 1
            lost = int(tr.lam_cum[i]) // P if i >= 0 else 0
            counts = {**tr.counts, "segment": tr.segment, "received": n_arr, "lost": lost}
            row = node_status(counts, since_last_s=(p - float(tr.arrivals[n_arr - 1])) if n_arr else None,
                              packets_per_s=float(recent), packet_period_s=self.layout["packet_period_s"],
                              lam=0)
            row["node_id"] = tr.node_id
            rows.append(row)
        s = self.statistics
        session = {k: s.get(k) for k in ("datagrams", "segment_updates", "joint_updates", "listener_errors")}
        session["decode_errors"] = int(sum((s.get("decode_errors") or {}).values()))
        session["unknown_nodes"] = int(sum((s.get("unknown_nodes") or {}).values()))
        return {"type": "status", "t": p, "wall": self.wall(), "nodes": rows, "session": session,
                "strategy": self.layout.get("strategy", "")}

    def state(self) -> dict:
        return {"type": "replay", "position": self.position - self.t0, "duration": self.duration,
                "speed": self.speed, "paused": self.paused}

    # -- control (on the server loop) --------------------------------------------
    def command(self, cmd: dict) -> None:
        """Apply a page command (module docstring); raises ValueError for a bad one (the server counts it)."""
        kind = cmd.get("cmd")
        if kind == "pause":
            self.paused = True
        elif kind == "play":
            if self.position >= self.t1:
                self.seek(0.0)
            self.paused = False
        elif kind == "seek":
            t = float(cmd.get("t"))
            if not math.isfinite(t):
                raise ValueError("seek: t must be a finite number of seconds")
            self.seek(t)
        elif kind == "speed":
            self.speed = self._check_speed(float(cmd.get("value")))
        else:
            raise ValueError(f"unknown command {kind!r}")
        self._publish([self.state()])

    def seek(self, t_from_start: float) -> None:
        """Jump to ``t_from_start`` s (clipped to the recording); the page is reset and refilled."""
        self.position = min(max(self.t0 + float(t_from_start), self.t0), self.t1)
        start = self.position - self.window
        self._publish([{"type": "reset"}, *self.rows_between(start, self.position), self.status(), self.state()])
        self._sent_to = self.position

    def _publish(self, msgs: list) -> None:
        if self.server is not None:
            self.server.publish(msgs)

    async def play(self) -> None:
        """Run on the server loop until cancelled: advance the position in real time × speed."""
        last = time.monotonic()
        next_status = 0.0
        while True:
            await asyncio.sleep(self.tick)
            now = time.monotonic()
            if not self.paused:
                self.position = min(self.position + (now - last) * self.speed, self.t1)
                msgs = self.rows_between(self._sent_to, self.position)
                self._sent_to = self.position
                if self.position >= self.t1:
                    self.paused = True
                    msgs.append(self.state())
                if msgs:
                    self._publish(msgs)
            last = now
            if now >= next_status:
                next_status = now + self.status_interval
                self._publish([self.status(), self.state()])
