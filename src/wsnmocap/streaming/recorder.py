"""Recording a live session, and re-evaluating a recording offline with another strategy.

:class:`Recorder` is a receiver listener that writes wsnmocap's HDF5
recording (:class:`~wsnmocap.io.recording.RecordingWriter`):

* every datagram fed to the receiver, as received (corrupt, duplicate,
  unknown-node and wrong-size ones included), with its arrival time, in the
  table ``/datagrams`` (below);
* every packet the receiver released to a node's estimator (each sequence
  number once, in order; not duplicates, late, stale or wrong-size ones) in
  that node's ``packets`` / ``samples`` tables, with its arrival time (SI
  values, ``value = count · lsb`` exactly, so the counts and the packet bytes
  can be rebuilt bit for bit). That is the input
  :func:`~wsnmocap.io.recording.recording_to_node_data` hands to a batch
  estimator: the node's timeline, ``received`` False where packets were
  declared lost. (The timeline has one clock per node, so packets after a
  node restart may be placed as late or rejected there; ``/datagrams``
  keeps them regardless.);
* the published estimates (``estimates``: ``t``, ``q`` scalar first
  sensor→ENU, ``in_gap``, ``lam`` at the first packet sample after a gap) and
  joint angles (``/joints/<name>``, ``angle`` ``(K, 2)``: relative rotation
  angle and pitch difference, rad);
* the receiver statistics (updated at every flush when a source is given,
  and at :meth:`Recorder.close`), the body configuration and the recorder
  settings in the root ``metadata``.

Appends only buffer rows in memory; :meth:`Recorder.flush` writes them. The
session loop calls :meth:`Recorder.maybe_flush` from a timer (so quiet
periods are flushed too) and the listener methods flush on their own once
``auto_flush_after`` s have passed, so a killed process loses at most the last
``flush_interval`` s (plus the duration of a flush it was killed in).

``/datagrams`` table
--------------------
Attribute ``n_rows`` (rows committed by the last flush, as for every table of
the format) and three datasets, one row per datagram in arrival order:
``arrival_time`` (float64, s, receiver clock), ``size`` (int32, the
datagram's true length) and ``data`` (``(D, 117)`` uint8, the first
``min(size, 117)`` bytes, zero padded). A valid packet is at most 116 bytes;
anything longer is rejected by the decoder as ``long`` whatever its contents,
so keeping 117 bytes of it reproduces the receiver's verdict exactly.
:func:`read_datagrams` reads it; :func:`~wsnmocap.io.recording.read_recording`
ignores it.

Re-evaluation
-------------
:func:`reevaluate` runs a recording again with another strategy (or filter,
single-frame estimator, recovery settings): ``method="replay"`` feeds the
recorded datagrams, with their arrival times, through a fresh
:class:`~.receiver.Receiver` on a virtual clock (jitter buffer, statistics and
joints included); ``method="batch"`` runs
:meth:`~wsnmocap.hybrid.LossTolerantEstimator.run` on each node's timeline
(:func:`~wsnmocap.io.recording.recording_to_node_data`). Both give the same
segment estimates as long as no packet arrived after its slot was given up.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..hybrid import RecoverySettings
from ..io.recording import RecordingWriter, open_recording_file, read_recording, recording_to_node_data
from .body import BodyConfig, EstimatorConfig, NodeConfig, ReceiverSettings, body_from_dict
from .receiver import Receiver
from .transports import Datagram, Replay
from .updates import JointUpdate, SegmentUpdate, UpdateCollector
from .wire import MAX_PACKET_SIZE, Packet, SensorConfig, encode_packet, try_decode_packet

__all__ = [
    "DATAGRAM_BYTES",
    "JOINT_COLUMNS",
    "Recorder",
    "DatagramLog",
    "read_datagrams",
    "body_to_dict",
    "body_from_recording",
    "Reevaluation",
    "reevaluate",
]

log = logging.getLogger(__name__)

#: Bytes of each datagram kept in ``/datagrams/data`` (one more than the longest valid packet).
DATAGRAM_BYTES = MAX_PACKET_SIZE + 1
#: Columns of ``/joints/<name>/angle``.
JOINT_COLUMNS = ("angle_rad", "pitch_difference_rad")
_DATAGRAMS = "/datagrams"
_RECORDER_FORMAT = "wsnmocap-recorder"
# The format caps JSON attributes at 60000 characters; statistics of many nodes are compacted below that.
_STATS_LIMIT = 59000


# ------------------------------------------------------------------ body <-> dict
def _sensor_dict(s: SensorConfig) -> dict:
    return {
        "gyr_lsb": list(s.gyr_lsb), "acc_lsb": list(s.acc_lsb), "mag_lsb": list(s.mag_lsb),
        "gyr_full_scale": s.gyr_full_scale, "acc_full_scale": s.acc_full_scale, "mag_full_scale": s.mag_full_scale,
    }


def _recovery_dict(settings: RecoverySettings, keep=()) -> dict:
    # Only what differs from the defaults (plus ``keep``), so a recording survives new or renamed fields.
    default = RecoverySettings()
    return {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)
            if f.name in keep or getattr(settings, f.name) != getattr(default, f.name)}


def _estimator_dict(e: EstimatorConfig, keep=()) -> dict:
    return {"filter": e.filter, "filter_options": dict(e.filter_options), "strategy": e.strategy,
            "single_frame": e.single_frame, "recovery": _recovery_dict(e.settings, keep)}


def body_to_dict(body: BodyConfig) -> dict:
    """The body configuration as the tables of its TOML file (``body_from_dict(body_to_dict(b))`` rebuilds it).

    The first node's sensors and estimator become the defaults; other nodes
    list only what differs. Recovery settings list only non-default values.
    """
    if not isinstance(body, BodyConfig):
        raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
    first = body.nodes[0]
    est0, sens0 = first.estimator, first.sensors
    top_recovery = _recovery_dict(est0.settings)
    nodes = []
    for n in body.nodes:
        d = {"id": n.node_id, "segment": n.segment}
        if n.sensors != sens0:
            d["sensors"] = _sensor_dict(n.sensors)
        if n.estimator != est0:
            # Node tables merge over the defaults (recovery key by key, hence ``keep``); a node whose
            # filter options drop a default key cannot be expressed, which Recorder detects.
            d["estimator"] = _estimator_dict(n.estimator, keep=top_recovery)
        nodes.append(d)
    return {
        "name": body.name,
        "rate": body.rate,
        "samples_per_packet": body.samples_per_packet,
        "estimator": _estimator_dict(est0),
        "sensors": _sensor_dict(sens0),
        "receiver": dataclasses.asdict(body.receiver),
        "nodes": nodes,
        "joints": [{"name": j.name, "parent": j.parent, "child": j.child} for j in body.joints],
    }


def _same_body(a: BodyConfig, b: BodyConfig) -> bool:
    return (a.rate, a.samples_per_packet, a.receiver, a.joints, a.nodes) == (b.rate, b.samples_per_packet, b.receiver, b.joints, b.nodes)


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


# ------------------------------------------------------------------ the datagram table
class _DatagramTable:
    """``/datagrams``: buffered rows, written by :meth:`flush` into an open h5py file."""

    def __init__(self, chunk_rows: int = 4096):
        self.chunk_rows = chunk_rows
        self.times: list[float] = []
        self.blobs: list[bytes] = []
        self.n_committed = 0

    @property
    def n_pending(self) -> int:
        return len(self.times)

    def add(self, t: float, data: bytes) -> None:
        self.times.append(t)
        self.blobs.append(data)

    def flush(self, f: h5py.File) -> None:
        g = f.require_group(_DATAGRAMS)
        if "data" not in g:
            g.create_dataset("arrival_time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(self.chunk_rows,))
            g.create_dataset("size", shape=(0,), maxshape=(None,), dtype=np.int32, chunks=(self.chunk_rows,))
            g.create_dataset("data", shape=(0, DATAGRAM_BYTES), maxshape=(None, DATAGRAM_BYTES), dtype=np.uint8,
                             chunks=(self.chunk_rows, DATAGRAM_BYTES))
            g.attrs["n_rows"] = np.int64(0)
            g.attrs["row_bytes"] = np.int64(DATAGRAM_BYTES)
        n = len(self.times)
        if not n:
            return
        sizes = np.fromiter((len(b) for b in self.blobs), np.int32, n)
        buf = np.zeros((n, DATAGRAM_BYTES), np.uint8)
        for i, b in enumerate(self.blobs):
            k = min(len(b), DATAGRAM_BYTES)
            buf[i, :k] = np.frombuffer(b, np.uint8, k)
        total = self.n_committed + n
        for name, arr in (("arrival_time", np.asarray(self.times, np.float64)), ("size", sizes), ("data", buf)):
            ds = g[name]
            ds.resize(total, axis=0)
            ds[self.n_committed : total] = arr
        # Written last: a reader trusts only rows below n_rows.
        g.attrs["n_rows"] = np.int64(total)
        self.n_committed = total
        self.times, self.blobs = [], []


@dataclass(frozen=True, eq=False)
class DatagramLog:
    """Every datagram a recorded receiver was fed, in arrival order.

    ``arrival_time`` (D,) s on the receiver clock; ``size`` (D,) true
    lengths; ``data`` (D, 117) uint8, the first ``min(size, 117)`` bytes of
    each.
    """

    arrival_time: np.ndarray
    size: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        return len(self.arrival_time)

    def payload(self, i: int) -> bytes:
        """Bytes of datagram ``i`` (cut to 117 bytes if it was longer)."""
        return self.data[i, : min(int(self.size[i]), DATAGRAM_BYTES)].tobytes()

    def items(self) -> Iterator[tuple[float, bytes]]:
        """``(arrival_time, bytes)`` pairs, as :class:`~.transports.Replay` takes them."""
        for i in range(len(self)):
            yield float(self.arrival_time[i]), self.payload(i)


def read_datagrams(recording_path) -> DatagramLog:
    """The ``/datagrams`` table of a recording (rows of its last flush). ``ValueError`` if it has none."""
    p = Path(recording_path)
    with open_recording_file(p) as f:
        if _DATAGRAMS not in f or not isinstance(f[_DATAGRAMS], h5py.Group):
            raise ValueError(f"recording {p}: no {_DATAGRAMS} table (not written by wsnmocap.streaming.Recorder)")
        g = f[_DATAGRAMS]
        n = g.attrs.get("n_rows")
        if n is None or int(n) < 0:
            raise ValueError(f"recording {p}: {_DATAGRAMS} has no valid 'n_rows' attribute")
        n = int(n)
        out = {}
        for name, shape in (("arrival_time", ()), ("size", ()), ("data", (DATAGRAM_BYTES,))):
            if name not in g or tuple(g[name].shape[1:]) != shape or g[name].shape[0] < n:
                raise ValueError(f"recording {p}: dataset {_DATAGRAMS}/{name} is missing, of the wrong shape or shorter than n_rows = {n}")
            out[name] = np.asarray(g[name][:n])
    return DatagramLog(out["arrival_time"].astype(np.float64), out["size"].astype(np.int64), out["data"].astype(np.uint8))


def _h5_file(writer: RecordingWriter) -> h5py.File:
    # RecordingWriter has no public way to add a table of another kind; the datagram log goes into
    # its open file, written before each of its flushes (which ends with the file's flush to disk).
    return writer._f


# ------------------------------------------------------------------ statistics
def _fit_statistics(stats: dict) -> dict:
    """``stats``, compacted when its JSON would not fit an HDF5 attribute (many nodes)."""
    def size(d):
        return len(json.dumps(d, default=_json_default, allow_nan=True))

    if size(stats) <= _STATS_LIMIT:
        return stats
    keys = ("packets", "received", "lost", "duplicates", "late", "stale", "reordered", "restarts", "crc_errors")
    nodes = stats.get("nodes", {})
    compact = {**stats, "nodes": {nid: {k: n.get(k) for k in keys} for nid, n in nodes.items()}, "nodes_compacted": True}
    if size(compact) <= _STATS_LIMIT:
        return compact
    totals = {k: sum(int(n.get(k) or 0) for n in nodes.values()) for k in keys}
    return {**{k: v for k, v in stats.items() if k != "nodes"}, "node_totals": totals, "n_nodes": len(nodes), "nodes_omitted": True}


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# ------------------------------------------------------------------ the recorder
class Recorder:
    """Receiver listener writing a recording (layout: module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.h5`` file to create (``ValueError`` if it exists, unless
        ``overwrite``).
    body : BodyConfig
        The receiver's body: its nodes are declared up front and its
        configuration stored in the metadata (for :func:`reevaluate`).
    metadata : dict, optional
        More JSON-compatible metadata (source, command line, ...).
    flush_interval : float, s
        How often :meth:`maybe_flush` (the session timer) writes.
    auto_flush_after : float, s, optional
        The listener methods flush on their own once this long has passed
        since the last flush (default ``flush_interval``; a session with its
        own timer sets it larger so flushes stay off the packet path).
    statistics : callable, optional
        Returns the statistics to store (e.g. ``receiver.statistics``);
        called at :meth:`close` and at the first flush after every
        ``statistics_interval`` s, so a killed session keeps recent ones
        (not at every flush: the latency percentiles of many nodes take a
        while, and a flush blocks the packet path).
    clock : callable
        Monotonic clock of the flush schedule.

    Not thread-safe: call it from the thread that feeds the receiver.
    Quaternions stored are scalar first, sensor→ENU.
    """

    def __init__(
        self,
        path,
        body: BodyConfig,
        *,
        metadata: dict | None = None,
        flush_interval: float = 1.0,
        auto_flush_after: float | None = None,
        overwrite: bool = False,
        statistics: Callable[[], dict] | None = None,
        statistics_interval: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not isinstance(body, BodyConfig):
            raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
        if not (isinstance(flush_interval, (int, float)) and math.isfinite(flush_interval) and flush_interval > 0):
            raise ValueError(f"flush_interval must be a positive number of seconds, got {flush_interval!r}")
        auto = flush_interval if auto_flush_after is None else auto_flush_after
        if not (isinstance(auto, (int, float)) and auto > 0):
            raise ValueError(f"auto_flush_after must be a positive number of seconds, got {auto_flush_after!r}")
        if statistics is not None and not callable(statistics):
            raise ValueError("statistics must be a callable returning a dict")
        self.body = body
        # A packet held longer than this before release is still recorded in /datagrams, not in its node's tables.
        self.hold_horizon = max(30.0, 4 * (body.receiver.reorder_timeout or 0.0))
        self.flush_interval = float(flush_interval)
        self.auto_flush_after = float(auto)
        if not (isinstance(statistics_interval, (int, float)) and statistics_interval > 0):
            raise ValueError(f"statistics_interval must be a positive number of seconds, got {statistics_interval!r}")
        self._statistics_source = statistics
        self.statistics_interval = float(statistics_interval)
        self._clock = clock
        self._last_statistics = -math.inf
        bd = body_to_dict(body)
        try:
            exact = _same_body(body_from_dict(bd), body)
        except ValueError:
            exact = False
        meta = {
            **dict(metadata or {}),
            "recorder": {"format": _RECORDER_FORMAT, "version": 1, "flush_interval": self.flush_interval,
                         "datagram_table": _DATAGRAMS, "datagram_bytes": DATAGRAM_BYTES},
            "body": bd,
            "body_exact": exact,
            "joint_columns": list(JOINT_COLUMNS),
        }
        if len(json.dumps(meta, default=_json_default)) > _STATS_LIMIT:
            # Metadata is one HDF5 attribute; a body too varied to fit is left out (reevaluate then needs body=).
            meta.update(body=None, body_exact=False, body_omitted="configuration too large for the metadata attribute")
        # The writer flushes only when told to: every flush here also writes the datagram table first.
        self.writer = RecordingWriter(path, meta, flush_interval=1e12, overwrite=overwrite)
        self.path = self.writer.path
        self._nodes: dict[int, NodeConfig] = {n.node_id: n for n in body.nodes}
        for n in body.nodes:
            self.writer.add_node(str(n.node_id), n.segment, self._sensor_config(n))
        self._datagrams = _DatagramTable()
        # Valid-looking datagrams of configured nodes by (node, seq, arrival), until their update names them.
        self._recent: dict[tuple[int, int, float], list[bytes]] = {}
        self._released: list[tuple[int, float, list[bytes]]] = []
        self._segments: list[SegmentUpdate] = []
        self._joints: list[JointUpdate] = []
        self.datagrams = 0
        self.packets_logged = 0
        self.unmatched_updates = 0
        self.write_errors = 0
        self.flushes = 0
        self.flush_seconds = 0.0
        self._closed = False
        self.flush()

    def _sensor_config(self, n: NodeConfig) -> dict:
        return {
            "rate": self.body.rate, "samples_per_packet": self.body.samples_per_packet,
            "counter_modulus": 1 << 16, "seq_modulus": 1 << 16, "mag": True, "node_id": n.node_id,
            **_sensor_dict(n.sensors),
        }

    # -- listener ------------------------------------------------------------
    def on_datagram(self, datagram: Datagram) -> None:
        """Keep the datagram (any bytes) and its arrival time."""
        if self._closed:
            return
        t, data = float(datagram.arrival_time), bytes(datagram.data)
        self._datagrams.add(t, data)
        self.datagrams += 1
        if len(data) >= 4 and data[1] in self._nodes:
            self._recent.setdefault((data[1], data[2] | data[3] << 8, t), []).append(data)
        self._auto_flush()

    def on_segment(self, update: SegmentUpdate) -> None:
        if self._closed:
            return
        self._segments.append(update)
        candidates = self._recent.pop((update.node_id, update.seq, update.arrival_time), None)
        if candidates is None:
            self.unmatched_updates += 1
        else:
            self._released.append((update.node_id, update.arrival_time, candidates))
        self._auto_flush()

    def on_joint(self, update: JointUpdate) -> None:
        if self._closed:
            return
        self._joints.append(update)

    def _auto_flush(self) -> None:
        if self._clock() - self._last_flush >= self.auto_flush_after:
            self.flush()

    # -- writing ---------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def flushed_datagrams(self) -> int:
        """Datagrams already in the file (the rest are buffered)."""
        return self._datagrams.n_committed

    @property
    def pending_datagrams(self) -> int:
        return self._datagrams.n_pending

    def seconds_since_flush(self) -> float:
        return self._clock() - self._last_flush

    def maybe_flush(self, slack: float = 0.0) -> bool:
        """Flush if ``flush_interval − slack`` s have passed since the last flush; return whether it did."""
        if self._closed or self._clock() - self._last_flush < self.flush_interval - slack:
            return False
        self.flush()
        return True

    def _log_packets(self) -> None:
        w = self.writer
        for nid, t, candidates in self._released:
            # Several datagrams can share node, sequence number and arrival time (a corrupt copy): take the valid one.
            pk = next((p for p in map(try_decode_packet, candidates) if isinstance(p, Packet) and p.node_id == nid), None)
            if pk is None:
                self.unmatched_updates += 1
                continue
            gyr, acc, mag = self._nodes[nid].sensors.to_si(pk.raw)
            try:
                w.append_packet(str(nid), t, pk.seq, pk.counter, gyr, acc, mag)
                self.packets_logged += 1
            except ValueError:
                # A recording must never stop a session; the datagram itself is in /datagrams.
                self.write_errors += 1
                log.exception("packet of node %d not logged", nid)
        self._released = []
        # Datagrams no update named (duplicates, late, corrupt, ...) are forgotten once older than any hold.
        if self._datagrams.times:
            horizon = self._datagrams.times[-1] - self.hold_horizon
            self._recent = {k: v for k, v in self._recent.items() if k[2] >= horizon}

    def _log_estimates(self) -> None:
        w = self.writer
        by_node: dict[int, list[SegmentUpdate]] = {}
        for u in self._segments:
            by_node.setdefault(u.node_id, []).append(u)
        for nid, ups in by_node.items():
            if nid not in self._nodes:
                continue
            t = np.concatenate([u.t for u in ups])
            q = np.concatenate([u.q for u in ups])
            gap = np.concatenate([u.in_gap for u in ups])
            lam = np.zeros(len(t), np.int64)
            start = 0
            for u in ups:
                if u.lam and u.lam < len(u):
                    # As the batch estimator reports it: at the first sample after the gap.
                    lam[start + u.lam] = u.lam
                start += len(u)
            try:
                w.append_estimates(str(nid), t, q, gap, lam)
            except ValueError:
                self.write_errors += 1
                log.exception("estimates of node %d not logged", nid)
        by_joint: dict[str, list[JointUpdate]] = {}
        for u in self._joints:
            by_joint.setdefault(u.name, []).append(u)
        for name, ups in by_joint.items():
            t = np.concatenate([u.t for u in ups])
            ang = np.column_stack([np.concatenate([u.angle_rad for u in ups]), np.concatenate([u.pitch_difference_rad for u in ups])])
            try:
                w.append_joint(name, t, ang)
            except ValueError:
                self.write_errors += 1
                log.exception("joint %s not logged", name)
        self._segments, self._joints = [], []

    def set_statistics(self, statistics: dict) -> None:
        """Store ``statistics`` (JSON-compatible; compacted if too large) at the next flush."""
        try:
            self.writer.set_statistics(_fit_statistics(statistics))
        except ValueError:
            self.write_errors += 1
            log.exception("statistics not stored")

    def flush(self) -> None:
        """Write everything buffered to the file and flush it to disk."""
        if self._closed:
            return
        t0 = time.perf_counter()
        self._log_packets()
        self._log_estimates()
        if self._statistics_source is not None and self._clock() - self._last_statistics >= self.statistics_interval:
            self._last_statistics = self._clock()
            try:
                self.set_statistics(self._statistics_source())
            except Exception:
                self.write_errors += 1
                log.exception("statistics source failed")
        self._datagrams.flush(_h5_file(self.writer))
        self.writer.flush()
        self._last_flush = self._clock()
        self.flushes += 1
        self.flush_seconds += time.perf_counter() - t0

    def close(self, statistics: dict | None = None) -> None:
        """Flush, store the final ``statistics`` (or the source's), mark the recording complete and close it.

        Idempotent.
        """
        if self._closed:
            return
        try:
            if statistics is None and self._statistics_source is not None:
                statistics = self._statistics_source()
            self._statistics_source = None
            if statistics is not None:
                self.set_statistics(statistics)
            self.flush()
        finally:
            self._closed = True
            self.writer.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------ re-evaluation
@dataclass(frozen=True, eq=False)
class Reevaluation:
    """What :func:`reevaluate` computed.

    method : "replay" or "batch"
    body : BodyConfig
        The body used (the recorded one with the overrides applied).
    segments : dict
        Segment → ``{"t", "q" (scalar first, sensor→ENU), "in_gap", "lam"}``
        (replay also ``"sample_index"``, ``"session"``).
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
    for lost samples). Quaternions are scalar first, sensor→ENU.
    """
    if method not in ("replay", "batch"):
        raise ValueError(f"method must be 'replay' or 'batch', got {method!r}")
    if body is None:
        body = body_from_recording(recording_path)
    elif not isinstance(body, BodyConfig):
        raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
    body = _override(body, strategy, filter, single_frame, settings, filter_options, receiver)
    if method == "batch":
        return _reevaluate_batch(recording_path, body)
    try:
        items = list(read_datagrams(recording_path).items())
    except ValueError:
        items = _datagrams_from_nodes(recording_path, body)
    if poll_interval is not None and not (isinstance(poll_interval, (int, float)) and poll_interval > 0):
        raise ValueError(f"poll_interval must be a positive number of seconds or None, got {poll_interval!r}")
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
    segments = {}
    for n in body.nodes:
        a = col.segment_arrays(n.segment)
        lam = np.zeros(len(a["t"]), np.int64)
        start = 0
        for u in col.segments:
            if u.segment != n.segment:
                continue
            if u.lam and u.lam < len(u):
                lam[start + u.lam] = u.lam
            start += len(u)
        segments[n.segment] = {**a, "lam": lam}
    joints = {j.name: col.joint_arrays(j.name) for j in body.joints}
    col.datagrams.clear()
    return Reevaluation("replay", body, segments, joints, col, rx.statistics())


def _reevaluate_batch(path, body: BodyConfig) -> Reevaluation:
    rec = read_recording(path)
    segments, stats = {}, {}
    for n in body.nodes:
        key = str(n.node_id)
        if key not in rec.nodes:
            continue
        gyr, acc, mag, received, t = recording_to_node_data(rec, key)
        r = n.estimator.build().run(gyr, acc, mag, dt=1.0 / body.rate, received=received)
        segments[n.segment] = {"t": t, "q": r.q, "in_gap": r.in_gap, "lam": r.lam}
        stats[n.node_id] = {"segment": n.segment, "samples": int(len(t)), "received_samples": int(received.sum()),
                            "lost_samples": int((~received).sum())}
    return Reevaluation("batch", body, segments, {}, None, {"nodes": stats})
