"""Re-evaluating a recording offline with another strategy (filter, single-frame estimator, settings).

:func:`reevaluate` runs a recording again: ``method="replay"`` feeds the
recorded datagrams (``/datagrams``), with their arrival times, through a fresh
:class:`~.receiver.Receiver` on a virtual clock (jitter buffer, statistics and
joints included); ``method="batch"`` runs
:meth:`~wsnmocap.hybrid.LossTolerantEstimator.run` on each node's timeline
(:func:`~wsnmocap.io.recording.recording_to_node_data`). Both give the same
segment estimates as long as no packet arrived after its slot was given up.

A node whose strategy is ``bridge`` or ``bridge+fill`` (wire format v2) needs
the node's orientation and history, which only the datagrams carry: it is
re-evaluated by ``replay``, and its ``q_filled`` (``bridge+fill``) is ``q``
with the rebuilt gaps the fresh receiver published (:mod:`.corrections`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..hybrid import RecoverySettings
from ..hybrid.strategy import BRIDGE, parse_strategy
from ..io.recording import open_recording_file, read_recording, recording_to_node_data
from ..offline import smooth
from .body import BodyConfig, ReceiverSettings, body_from_dict
from .corrections import apply_corrections, correction_columns
from .datagrams import read_datagrams
from .receiver import Receiver
from .transports import Replay
from .updates import UpdateCollector
from .wire import Packet, encode_packet

__all__ = ["Reevaluation", "reevaluate", "body_from_recording"]


def body_from_recording(recording_path) -> BodyConfig:
    """The body configuration a :class:`Recorder` stored in a recording's metadata.

    Raises ``ValueError`` if the recording has none (it was not written by a
    :class:`Recorder`) or it cannot be rebuilt exactly.
    """
    meta = _read_metadata(recording_path)
    d = meta.get("body")
    if not isinstance(d, dict):
        raise ValueError(f"recording {recording_path}: metadata has no 'body' configuration; pass body= explicitly")
    if not meta.get("body_exact", True):
        raise ValueError(f"recording {recording_path}: the stored body configuration is not exact; pass body= explicitly")
    return body_from_dict(d, f"{recording_path}: metadata.body")


def _read_metadata(path) -> dict:
    p = Path(path)
    with open_recording_file(p) as f:
        text = f.attrs.get("metadata", "{}")
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    try:
        meta = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"recording {p}: attribute 'metadata' is not valid JSON ({exc})") from exc
    return meta if isinstance(meta, dict) else {}


@dataclass(frozen=True, eq=False)
class Reevaluation:
    """What :func:`reevaluate` computed.

    method : "replay", "batch" or "offline"
    body : BodyConfig
        The body used (the recorded one with the overrides applied).
    segments : dict
        Segment → ``{"t", "q" (scalar first, sensor→ENU; segment→ENU where the body has a
        [calibration] for the segment), "in_gap", "lam"}``
        (replay also ``"sample_index"``, ``"session"`` and ``"q_filled"``: ``q`` with the
        ``bridge+fill`` corrections applied, the live output where there were none).
    joints : dict
        Joint → ``{"t", "angle_rad", "pitch_difference_rad", "in_gap"}``
        (replay only; empty for batch).
    updates : UpdateCollector or None
        The receiver's updates (replay).
    statistics : dict
        The fresh receiver's statistics (replay), or per node the received and
        lost sample counts (batch).
    """

    method: str
    body: BodyConfig
    segments: dict
    joints: dict
    updates: UpdateCollector | None
    statistics: dict


def _override(body: BodyConfig, strategy, filter, single_frame, settings, filter_options, receiver) -> BodyConfig:
    nodes = []
    for n in body.nodes:
        e = n.estimator
        changes = {}
        if filter is not None and filter != e.filter:
            changes["filter"] = filter
            changes["filter_options"] = dict(filter_options or {})
        elif filter_options is not None:
            changes["filter_options"] = dict(filter_options)
        if strategy is not None:
            changes["strategy"] = strategy
        if single_frame is not None:
            changes["single_frame"] = single_frame
        if settings is not None:
            changes["settings"] = settings
        nodes.append(dataclasses.replace(n, estimator=dataclasses.replace(e, **changes)) if changes else n)
    return dataclasses.replace(body, nodes=tuple(nodes), receiver=receiver or body.receiver)


def _datagrams_from_nodes(path, body: BodyConfig) -> list[tuple[float, bytes]]:
    """Packet bytes rebuilt from the node tables (recordings without ``/datagrams``), by arrival time."""
    rec = read_recording(path)
    items = []
    for nid, node in rec.nodes.items():
        cfg = body.node(int(nid)) if nid.isdigit() else None
        if cfg is None:
            continue
        p, s = node.packets, node.samples
        if not len(p):
            continue
        counts = cfg.sensors.to_counts(s.gyr, s.acc, np.nan_to_num(s.mag))
        order = np.argsort(s.packet, kind="stable")
        bounds = np.searchsorted(s.packet[order], np.arange(len(p) + 1))
        for row in range(len(p)):
            rows = order[bounds[row] : bounds[row + 1]]
            if not len(rows) or p.counter[row] < 0:
                continue
            pk = Packet(int(nid), int(p.seq[row]) & 0xFFFF, int(p.counter[row]) & 0xFFFF, counts[rows])
            items.append((float(p.arrival_time[row]), len(items), encode_packet(pk)))
    items.sort()
    return [(t, b) for t, _, b in items]


def reevaluate(
    recording_path,
    strategy: str | None = None,
    *,
    filter: str | None = None,
    single_frame: str | None = None,
    settings: RecoverySettings | None = None,
    filter_options: dict | None = None,
    receiver: ReceiverSettings | None = None,
    body: BodyConfig | None = None,
    method: str = "replay",
    poll_interval: float | None = 0.05,
    offline: bool = False,
) -> Reevaluation:
    """Run a recording again with another estimator recipe and return the new estimates.

    ``strategy``, ``filter``, ``single_frame``, ``settings``
    (:class:`~wsnmocap.hybrid.RecoverySettings`) and ``filter_options``
    replace the recorded body's choices for every node (None keeps them);
    ``receiver`` replaces its :class:`~.body.ReceiverSettings` (replay only);
    ``body`` replaces the stored body configuration altogether.

    ``method="replay"`` feeds every recorded datagram at its arrival time to a
    fresh :class:`~.receiver.Receiver` on a virtual clock and, like the serve
    loop, polls it every ``poll_interval`` s of silence between datagrams (None:
    never, reorder timeouts then act only when a datagram arrives). A live
    loop polls at times of its own, so a packet arriving within a poll
    interval of its reorder timeout may be judged differently (received or
    late), and joint updates may be cut differently; segment estimates differ
    only through such packets. ``method="batch"`` runs each node's
    :class:`~wsnmocap.hybrid.LossTolerantEstimator` over its recorded timeline
    (:func:`~wsnmocap.io.recording.recording_to_node_data`, ``received`` False
    for lost samples). ``offline=True`` smooths each node's recorded timeline
    with :func:`wsnmocap.offline.smooth` (forward and backward passes of the
    node's fusion filter restarted at every gap end from the samples after it,
    gaps filled by SO(3) Hermite interpolation; the result's
    method is ``"offline"``, ``in_gap`` marks the filled samples).
    Quaternions are scalar first, sensor→ENU.
    """
    if not isinstance(offline, bool):
        raise ValueError(f"offline must be True or False, got {offline!r}")
    if method not in ("replay", "batch"):
        raise ValueError(f"method must be 'replay' or 'batch', got {method!r}")
    if body is None:
        body = body_from_recording(recording_path)
    elif not isinstance(body, BodyConfig):
        raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
    body = _override(body, strategy, filter, single_frame, settings, filter_options, receiver)
    if method == "batch" or offline:
        _check_batchable(body)
        return _reevaluate_batch(recording_path, body, offline)
    try:
        items = list(read_datagrams(recording_path).items())
    except ValueError:
        items = _datagrams_from_nodes(recording_path, body)
    if poll_interval is not None and not (isinstance(poll_interval, (int, float)) and poll_interval > 0):
        raise ValueError(f"poll_interval must be a positive number of seconds or None, got {poll_interval!r}")
    return _reevaluate_replay(items, body, poll_interval)


def _check_batchable(body: BodyConfig) -> None:
    """ValueError naming the nodes whose strategy needs the v2 node values (only the datagrams carry them)."""
    bridged = [n.node_id for n in body.nodes if parse_strategy(n.estimator.strategy) & BRIDGE]
    if bridged:
        raise ValueError(f"strategy bridge / bridge+fill of node(s) {bridged} needs the node's v2 orientation, "
                         "which only the recorded datagrams carry: use method='replay' (and offline=False)")


def _reevaluate_replay(items, body: BodyConfig, poll_interval: float | None) -> Reevaluation:
    replay = Replay(items)
    col = UpdateCollector()
    rx = Receiver(body, clock=replay.clock, listeners=[col])
    last = None
    for d in replay:
        if poll_interval is not None and last is not None:
            t = last + poll_interval
            while t < d.arrival_time:
                rx.poll(t)
                t += poll_interval
        rx.feed_datagram(d)
        last = d.arrival_time
    rx.flush()
    segments = {n.segment: _replayed_segment(col, n.segment) for n in body.nodes}
    joints = {j.name: col.joint_arrays(j.name) for j in body.joints}
    col.datagrams.clear()
    return Reevaluation("replay", body, segments, joints, col, rx.statistics())


def _replayed_segment(col: UpdateCollector, segment: str) -> dict:
    """A segment's replayed arrays, with ``lam`` and ``q_filled`` (the corrections applied)."""
    out = {**col.segment_arrays(segment), "lam": _lam_column(col, segment)}
    corr = correction_columns(c for c in col.corrections if c.segment == segment)
    out["q_filled"] = apply_corrections(out["sample_index"], out["session"], out["q"], corr)
    return out


def _lam_column(col: UpdateCollector, segment: str) -> np.ndarray:
    """λ of each update at its first sample after the gap, as the batch estimator reports it (0 elsewhere)."""
    ups = [u for u in col.segments if u.segment == segment]
    lam = np.zeros(sum(len(u) for u in ups), np.int64)
    start = 0
    for u in ups:
        if u.lam and u.lam < len(u):
            lam[start + u.lam] = u.lam
        start += len(u)
    return lam


def _reevaluate_batch(path, body: BodyConfig, offline: bool = False) -> Reevaluation:
    rec = read_recording(path)
    segments, stats = {}, {}
    for n in body.nodes:
        key = str(n.node_id)
        if key not in rec.nodes:
            continue
        gyr, acc, mag, received, t = recording_to_node_data(rec, key)
        r = n.estimator.build().run(gyr, acc, mag, dt=1.0 / body.rate, received=received)
        cal = body.biomechanics.calibration if body.biomechanics is not None else None
        q = cal.apply({n.segment: r.q})[n.segment] if cal and n.segment in cal.segments else r.q  # as the Receiver does
        segments[n.segment] = {"t": t, "q": q, "in_gap": r.in_gap, "lam": r.lam}
        if offline:
            sm = smooth(n.estimator.build().filter, gyr, acc, mag, 1.0 / body.rate, received)
            q = cal.apply({n.segment: sm.q})[n.segment] if cal and n.segment in cal.segments else sm.q
            segments[n.segment].update(q=q, in_gap=sm.in_gap)
        stats[n.node_id] = {"segment": n.segment, "samples": int(len(t)), "received_samples": int(received.sum()),
                            "lost_samples": int((~received).sum())}
    return Reevaluation("offline" if offline else "batch", body, segments, {}, None, {"nodes": stats})
