"""Recording a live session: a receiver listener that writes wsnmocap's HDF5 recording.

:class:`Recorder` writes (:class:`~wsnmocap.io.recording.RecordingWriter`):

* every datagram fed to the receiver, as received (corrupt, duplicate,
  unknown-node and wrong-size ones included), with its arrival time, in the
  table ``/datagrams`` (:mod:`.datagrams`);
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
* the receiver statistics (updated every ``statistics_interval`` when a
  source is given, and at :meth:`Recorder.close`), the body configuration and
  the recorder settings in the root ``metadata``.

The listener methods keep what they are handed in a few C calls (the same
few steps per call, whatever it carries: :class:`~.record_batch.RecordBatch`,
the datagrams' bytes and times copied into buffers, a batch's column arrays,
not the objects the garbage collector would walk); the rows are packed into flat
arrays, one concatenation per column (:func:`~.record_batch.pack`), every
``PACK_PARTS`` objects (or ``PACK_DATAGRAMS`` datagrams) and at the flush, so
that no wake-up and no flush holds the event loop long. :meth:`Recorder.flush`
hands the packed pieces, as one batch, to the writer (:mod:`.record_writer`),
which merges them: with ``background="process"`` (what a serve session uses)
a child process, with ``"thread"`` a thread behind a bounded queue, so a slow
or full disk never stalls the live path; a batch the queue cannot take is
dropped and counted, and a disk that runs full (or any write failure) stops
the recording cleanly (:attr:`Recorder.error`). The session calls
:meth:`Recorder.maybe_flush` from a timer and the listener methods flush on
their own once ``auto_flush_after`` s have passed, so a killed process loses
at most the last ``flush_interval`` s, plus up to ``phase · slack`` s while a timer's hand-over waits for a
listener call (one timer tick once the traffic stops), plus the batches still queued. Several
recorders in one process (a session per body) pack and flush in different
wake-ups: each has a phase (:data:`_PHASE_STEP`).

The batched receive path's :class:`~.updates.SegmentBatch` (``on_segment_batch``)
and drained datagram lists (``on_datagram_batch``) go in without a Python
object per packet, and give the same file as the per-packet calls. Which datagram a
released packet came from is found by the writer (off the live path): datagrams
that name a configured node wait there, until an update names them by (node,
sequence number, arrival time), in an index bounded in bytes
(``recent_bytes``), not in time: junk naming a real node cannot grow memory;
what the bound sheds is counted (``shed_datagrams``; those datagrams stay in
``/datagrams``).

:func:`~.reevaluate.reevaluate` runs a recording again with another strategy.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import multiprocessing
import time
import weakref
from collections.abc import Callable
from pathlib import Path

from ..arrays import check_int, check_real, json_default_or_str
from ..io.recording import RecordingWriter
from .body import BodyConfig, NodeConfig, body_from_dict, body_to_dict, sensor_table
from .datagrams import DATAGRAM_BYTES, DATAGRAMS_GROUP, DatagramLog, read_datagrams
from .record_process import WriterProcess
from .record_batch import PackedBatch, RecordBatch, pack
from .record_writer import DEFAULT_MIN_FREE_BYTES, DEFAULT_RECENT_BYTES, BatchWriter, InlineWriter, WriterThread
from .reevaluate import Reevaluation, body_from_recording, reevaluate
from .transports import Datagram
from .updates import JointUpdate, SegmentBatch, SegmentUpdate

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

#: Columns of ``/joints/<name>/angle``.
JOINT_COLUMNS = ("angle_rad", "pitch_difference_rad")
_RECORDER_FORMAT = "wsnmocap-recorder"
# The format caps JSON attributes at 60000 characters; statistics of many nodes are compacted below that.
_STATS_LIMIT = 59000
#: Listener objects (segment / joint batches and updates, corrections) and datagrams collected before they are
#: packed into arrays. Packing a whole second of 200 nodes' per-packet updates at the flush held the event loop
#: 20-40 ms (more when preempted meanwhile: the soak's stall trace, benchmarks/soak.py); packing every PACK_PARTS
#: objects keeps each piece short, and the flush only hands the packed pieces on (the writer merges them). A pack's cost is nearly all per
#: object (≈ 7 µs per batch of a 250-node body at 2,000 nodes, load 4; its fixed part is small), so small pieces
#: cost no more in total, and they bound what one wake-up carries: the recorders of one process get their objects
#: in the same wake-ups (a shared receive loop feeds every body at once), and with 256 their packs ran in the same
#: wake-up, ≈ 2 ms each, 16-19 ms in a row twice a second (benchmarks/record_cpu.py --ticks).
PACK_PARTS, PACK_DATAGRAMS = 64, 2048
#: Each recorder of a process is given a phase in [0, 1): its packs come at that fraction of ``PACK_PARTS``, and a
#: timer flush with traffic flowing is handed over by the first listener call after that fraction of the timer's
#: ``slack`` (:meth:`Recorder.maybe_flush`). Recorders fed in the same wake-ups (one per body) and ticked together
#: (one session each, their tickers started together) then neither pack in the same wake-up nor flush at the same
#: tick. The phase is the golden-ratio sequence over the recorder's slot: the lowest number no other open recorder
#: of the process holds. So the recorders open together hold the first numbers, whose phases are well apart, however
#: many were made and closed before; and it is not a name's hash, which two bodies may share and which leaves some
#: phases close together. (The files do not depend on it.)
_PHASE_STEP = (math.sqrt(5) - 1) / 2
_open: "weakref.WeakSet[Recorder]" = weakref.WeakSet()


def _free_slot() -> int:
    """The lowest slot no open recorder of this process holds."""
    held = {r.slot for r in _open}
    return next(k for k in itertools.count() if k not in held)


def _same_body(a: BodyConfig, b: BodyConfig) -> bool:
    return (a.rate, a.samples_per_packet, a.receiver, a.joints, a.nodes) == (b.rate, b.samples_per_packet, b.receiver, b.joints, b.nodes)


# ------------------------------------------------------------------ statistics
def _fit_statistics(stats: dict) -> dict:
    """``stats``, compacted when its JSON would not fit an HDF5 attribute (many nodes)."""
    def size(d):
        return len(json.dumps(d, default=json_default_or_str, allow_nan=True))

    if size(stats) <= _STATS_LIMIT:
        return stats
    keys = ("packets", "received", "lost", "duplicates", "late", "stale", "reordered", "restarts", "crc_errors")
    nodes = stats.get("nodes", {})
    compact = {**stats, "nodes": {nid: {k: n.get(k) for k in keys} for nid, n in nodes.items()}, "nodes_compacted": True}
    if size(compact) <= _STATS_LIMIT:
        return compact
    totals = {k: sum(int(n.get(k) or 0) for n in nodes.values()) for k in keys}
    return {**{k: v for k, v in stats.items() if k != "nodes"}, "node_totals": totals, "n_nodes": len(nodes), "nodes_omitted": True}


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
        since the last flush (default ``flush_interval``).
    statistics : callable, optional
        Returns the statistics to store (e.g. ``receiver.statistics``);
        called at :meth:`close` and at the first flush after every
        ``statistics_interval`` s, so a killed session keeps recent ones.
    clock : callable
        Monotonic clock of the flush schedule.
    background : False, "thread" or "process" (True)
        Where the rows are written: at once in the caller's thread (False, the
        default: a library caller reads what :meth:`flush` wrote); in a thread
        behind a queue of ``max_pending`` batches; or in a child process
        (:mod:`.record_process`, what a serve session uses: h5py then neither
        takes the loop's turns nor can crash it).
    min_free_bytes : int
        Free space kept on the file system: below it plus a batch's size the
        recording stops (disk full) before HDF5 sees a failing write.
    recent_bytes : int
        Bound of the index of datagrams waiting for the receiver's verdict.

    Not thread-safe: call it from the thread that feeds the receiver.
    Quaternions stored are scalar first, sensor→ENU.
    """

    def __init__(self, path, body: BodyConfig, *, metadata: dict | None = None, flush_interval: float = 1.0,
                 auto_flush_after: float | None = None, overwrite: bool = False,
                 statistics: Callable[[], dict] | None = None, statistics_interval: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, background: bool = False, max_pending: int = 8,
                 min_free_bytes: int = DEFAULT_MIN_FREE_BYTES, recent_bytes: int = DEFAULT_RECENT_BYTES):
        if not isinstance(body, BodyConfig):
            raise ValueError(f"body must be a BodyConfig, got {type(body).__name__}")
        auto = flush_interval if auto_flush_after is None else auto_flush_after
        for name, v in (("flush_interval", flush_interval), ("auto_flush_after", auto), ("statistics_interval", statistics_interval)):
            check_real(v, name, lo=0, lo_open=True)
        for name, v in (("min_free_bytes", min_free_bytes), ("recent_bytes", recent_bytes)):
            check_int(v, name, lo=0)
        if statistics is not None and not callable(statistics):
            raise ValueError("statistics must be a callable returning a dict")
        self.body = body
        self.flush_interval = float(flush_interval)
        self._auto_flush_after = float(auto)
        self.statistics_interval = float(statistics_interval)
        self._statistics_source = statistics
        self._clock = clock
        self._last_statistics = -math.inf
        # A packet held longer than this before release is still recorded in /datagrams, not in its node's tables.
        self.hold_horizon = max(30.0, 4 * (body.receiver.reorder_timeout or 0.0))
        self._nodes: dict[int, NodeConfig] = {n.node_id: n for n in body.nodes}
        self._writing = self._start_writing(path, metadata, overwrite, background, max_pending, min_free_bytes,
                                            recent_bytes)
        self._batch = RecordBatch()
        self._packed: list[PackedBatch] = []  # pieces of the current flush interval already packed, in order
        self.pack_parts, self.pack_datagrams = PACK_PARTS, PACK_DATAGRAMS
        self.slot = _free_slot()
        self.phase = (self.slot * _PHASE_STEP) % 1.0  # see _PHASE_STEP
        _open.add(self)
        # Objects / datagrams since the last pack, counted on through flushes (which pack what they find), and
        # started at the phase: the packs of recorders fed in the same wake-ups fall in different ones.
        self._unpacked_parts = int(self.phase * PACK_PARTS)
        self._unpacked_datagrams = int(self.phase * PACK_DATAGRAMS)
        self.datagrams = 0
        self._pending_datagrams = 0  # handed to the listener since the last flush
        self._statistics_errors = 0
        self._pack_errors = 0  # collected pieces that could not be packed (left out, their datagrams counted)
        self._pack_dropped = 0  # ... and their datagrams
        self._bad_datagrams = 0  # handed over without bytes or an arrival time (record_batch.PackedBatch)
        self.flushes = 0
        self.flush_seconds = 0.0
        self._closed = False
        self._last_flush = -math.inf
        self._auto_flush_at = -math.inf  # _last_flush + auto_flush_after: one comparison per listener call
        self._due_since = math.inf  # when a timer call found the hand-over due and left it to a listener call
        self.flush()

    def _start_writing(self, path, metadata, overwrite, background, max_pending, min_free_bytes, recent_bytes):
        if background not in (False, True, "thread", "process"):
            raise ValueError(f"background must be False, 'thread' or 'process' (True), got {background!r}")
        nodes = [(str(n.node_id), n.segment, self._sensor_config(n)) for n in self.body.nodes]
        if background in (True, "process") and multiprocessing.current_process().daemon:
            log.warning("a daemonic process cannot start the recording process: writing from a thread instead")
            background = "thread"
        if background in (True, "process"):
            spec = {"path": str(path), "metadata": self._metadata(metadata), "overwrite": overwrite, "nodes": nodes,
                    "node_configs": self._nodes, "min_free_bytes": min_free_bytes, "fit_statistics": _fit_statistics,
                    "recent_bytes": recent_bytes, "hold_horizon": self.hold_horizon,
                    "samples_per_packet": self.body.samples_per_packet}
            self.writer = None  # in the child process
            self.path = Path(path)
            return WriterProcess(spec, max_pending=max_pending)
        writer = RecordingWriter(path, self._metadata(metadata), flush_interval=1e12, overwrite=overwrite)
        self.writer = writer
        self.path = writer.path
        for nid, segment, config in nodes:
            writer.add_node(nid, segment, config)
        batch_writer = BatchWriter(writer, self._nodes, min_free_bytes=min_free_bytes, fit_statistics=_fit_statistics,
                                   recent_bytes=recent_bytes, hold_horizon=self.hold_horizon,
                                   samples_per_packet=self.body.samples_per_packet)
        return WriterThread(batch_writer, max_pending=max_pending) if background == "thread" else InlineWriter(batch_writer)

    def _metadata(self, metadata: dict | None) -> dict:
        bd = body_to_dict(self.body)
        try:
            exact = _same_body(body_from_dict(bd), self.body)
        except ValueError:
            exact = False
        meta = {
            **dict(metadata or {}),
            "recorder": {"format": _RECORDER_FORMAT, "version": 1, "flush_interval": self.flush_interval,
                         "datagram_table": DATAGRAMS_GROUP, "datagram_bytes": DATAGRAM_BYTES},
            "body": bd,
            "body_exact": exact,
            "joint_columns": list(JOINT_COLUMNS),
        }
        if len(json.dumps(meta, default=json_default_or_str)) > _STATS_LIMIT:
            # Metadata is one HDF5 attribute; a body too varied to fit is left out (reevaluate then needs body=).
            meta.update(body=None, body_exact=False, body_omitted="configuration too large for the metadata attribute")
        return meta

    def _sensor_config(self, n: NodeConfig) -> dict:
        return {
            "rate": self.body.rate, "samples_per_packet": self.body.samples_per_packet,
            "counter_modulus": 1 << 16, "seq_modulus": 1 << 16, "mag": True, "node_id": n.node_id,
            **sensor_table(n.sensors),
        }

    # -- listener ------------------------------------------------------------
    # Each method keeps what it is given as record_batch.RecordBatch keeps it (a few C calls, no per-packet
    # bytecode: the datagrams' bytes and times copied into buffers, a batch's column arrays in a tuple, not the
    # objects, which the garbage collector would walk while they wait for the pack); pack() flattens it, and the
    # writer finds each released packet's datagram (node, seq, arrival) off the live path.
    def on_datagram(self, datagram: Datagram) -> None:
        """Keep the datagram's bytes (any bytes-like data, copied: a caller may reuse its buffer) and arrival time."""
        if self._closed:
            return
        self._batch.add_datagrams((datagram,))
        self._took_datagrams(1)

    def on_datagram_batch(self, datagrams: list[Datagram]) -> None:
        """Keep every datagram of a drained batch (the receiver's ``feed_batch``), as :meth:`on_datagram` each."""
        if self._closed:
            return
        self._batch.add_datagrams(datagrams)
        self._took_datagrams(len(datagrams))

    def _took_datagrams(self, n: int) -> None:
        self.datagrams += n
        self._pending_datagrams += n
        self._unpacked_datagrams += n
        if self._unpacked_datagrams >= self.pack_datagrams:
            self._pack_collected()
        if self._clock() >= self._auto_flush_at:
            self.flush(wait=False)

    def on_segment(self, update: SegmentUpdate) -> None:
        if self._closed:
            return
        self._batch.segments.append(update)
        self._took_part()

    def on_segment_batch(self, batch: SegmentBatch) -> None:
        """Keep a batch of released packets as its columns (the same rows as its packets' :meth:`on_segment`)."""
        if self._closed:
            return
        self._batch.add_segment_batch(batch)
        self._took_part()

    def on_joint(self, update: JointUpdate) -> None:
        if self._closed:
            return
        self._batch.joints.append(update)
        self._took_part()

    def on_joint_batch(self, batch) -> None:
        """Keep a :class:`~.joint_batch.JointBatch` as its columns (the same rows as its updates' :meth:`on_joint`)."""
        if self._closed:
            return
        self._batch.add_joint_batch(batch)
        self._took_part()

    def on_correction(self, correction) -> None:
        """Keep a ``bridge+fill`` correction (table ``/corrections/<node>``, :mod:`.corrections`)."""
        if self._closed:
            return
        self._batch.corrections.append(correction)
        self._took_part()

    def _took_part(self) -> None:
        self._unpacked_parts += 1
        if self._unpacked_parts >= self.pack_parts:
            self._pack_collected()
        if self._clock() >= self._auto_flush_at:
            self.flush(wait=False)

    def _pack_collected(self) -> None:
        """Pack what was collected into a piece of the coming flush."""
        self._keep_packed(self._batch)
        self._batch = RecordBatch()
        self._unpacked_parts = self._unpacked_datagrams = 0

    def _keep_packed(self, batch: RecordBatch) -> None:
        """``batch`` packed and kept as a piece of the coming flush; nothing kept if it cannot be packed (:meth:`_pack`)."""
        piece = self._pack(batch)
        if piece is not None:
            self._packed.append(piece)

    def _pack(self, batch: RecordBatch) -> PackedBatch | None:
        """``pack(batch)``; None if it fails (an object the receiver would not hand over): the piece is left out,
        counted once in ``write_errors`` and its datagrams in ``dropped_datagrams``, and not tried again (it was
        tried at every later listener call, over a growing piece, each raising into the receiver)."""
        try:
            return pack(batch)
        except Exception:
            self._pack_errors += 1
            lost = len(batch.datagrams)
            self._pack_dropped += lost
            log.exception("recording: a piece of %d listener objects and %d datagrams could not be packed and is "
                          "left out", len(batch.segments) + len(batch.joints) + len(batch.corrections), lost)
            return None

    # -- state -----------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def error(self) -> str | None:
        """Why the recording stopped (disk full, write failure), or None while it is fine."""
        return self._writing.error

    @property
    def flushed_datagrams(self) -> int:
        """Datagrams already in the file (the rest are buffered or queued)."""
        return self._writing.counts()["flushed_datagrams"]

    @property
    def pending_datagrams(self) -> int:
        """Datagrams collected since the last flush."""
        return self._pending_datagrams

    @property
    def packets_logged(self) -> int:
        return self._writing.counts()["packets_logged"]

    @property
    def unmatched_updates(self) -> int:
        """Published updates whose datagram the writer did not find (shed, or in a dropped batch)."""
        return self._writing.counts()["unmatched_updates"]

    @property
    def write_errors(self) -> int:
        return self._writing.counts()["write_errors"] + self._statistics_errors + self._pack_errors

    @property
    def bad_datagrams(self) -> int:
        """Datagrams handed over without bytes-like data or a numeric arrival time: left out of the recording."""
        return self._bad_datagrams

    @property
    def auto_flush_after(self) -> float:
        """s: a listener call flushes on its own once this long has passed since the last flush."""
        return self._auto_flush_after

    @auto_flush_after.setter
    def auto_flush_after(self, seconds: float) -> None:
        check_real(seconds, "auto_flush_after", lo=0, lo_open=True)
        self._auto_flush_after = float(seconds)
        self._auto_flush_at = self._last_flush + self._auto_flush_after

    @property
    def shed_datagrams(self) -> int:
        """Datagrams the waiting index let go (too old, or over ``recent_bytes``); they stay in ``/datagrams``."""
        return self._writing.counts()["shed_datagrams"]

    @property
    def dropped_datagrams(self) -> int:
        """Datagrams not written: their batch found the queue full or the recording stopped (or could not be packed)."""
        return self._writing.counts()["dropped_datagrams"] + self._pack_dropped

    def counters(self) -> dict:
        """The recorder's counts, for the session's result and status."""
        c = self._writing.counts()
        return {"datagrams": self.datagrams, "flushed_datagrams": c["flushed_datagrams"],
                "dropped_datagrams": c["dropped_datagrams"] + self._pack_dropped, "dropped_batches": c["dropped_batches"],
                "shed_datagrams": c["shed_datagrams"], "pending_batches": self._writing.pending,
                "packets_logged": c["packets_logged"], "unmatched_updates": c["unmatched_updates"],
                "write_errors": c["write_errors"] + self._statistics_errors + self._pack_errors,
                "bad_datagrams": self._bad_datagrams,
                "write_seconds": round(c.get("write_seconds", 0.0), 6), "error": c["error"]}

    def seconds_since_flush(self) -> float:
        return self._clock() - self._last_flush

    # -- writing ---------------------------------------------------------------
    def maybe_flush(self, slack: float = 0.0) -> bool:
        """Hand the rows over if ``flush_interval − slack`` s have passed since the last flush (not waiting for the disk).

        ``slack`` (s) is how late the caller's timer may be. With rows collected, the hand-over is left to the
        first listener call ``phase · slack`` s from now (:data:`_PHASE_STEP`: the recorders of sessions that tick
        together then flush in different wake-ups), and False returned; a later call finding that time passed
        without one (the traffic stopped) hands over at once. With nothing collected, or ``slack`` 0, at once.
        """
        if self._closed:
            return False
        now = self._clock()
        if now - self._last_flush < self.flush_interval - slack:
            return False
        if slack > 0 and self._auto_flush_at > now and (self._pending_datagrams or self._packed or len(self._batch)):
            # Never later than already set: a caller ticking more often than phase · slack would otherwise push
            # the hand-over ahead of every listener call, and the auto-flush deadline with it (review 12).
            self._auto_flush_at = min(self._auto_flush_at, now + self.phase * slack)
            self._due_since = min(self._due_since, now)
            return False
        self.flush(wait=False)
        return True

    def flush(self, wait: bool = True) -> None:
        """Hand everything collected to the writer; with ``wait``, return once it is in the file (or dropped)."""
        if self._closed:
            return
        t0 = time.perf_counter()
        batch, self._batch = self._batch, RecordBatch()
        self._pending_datagrams = 0
        if self._statistics_source is not None and self._clock() - self._last_statistics >= self.statistics_interval:
            self._last_statistics = self._clock()
            try:
                batch.statistics = self._statistics_source()
            except Exception:
                self._statistics_errors += 1
                log.exception("statistics source failed")
        self._keep_packed(batch)
        parts, self._packed = self._packed, []
        self._bad_datagrams += sum(p.bad_datagrams for p in parts)
        # The pieces as they are: the writer merges them (in the recording process, or its thread; on the caller's
        # thread only with background=False).
        if parts:
            self._writing.submit(parts[0] if len(parts) == 1 else parts)
        # A hand-over left to a listener call counts from the timer call that found it due: counted from the
        # listener call, the next tick (one tick later) found flush_interval − slack not yet passed and skipped.
        self._last_flush = min(self._clock(), self._due_since)
        self._due_since = math.inf
        self._auto_flush_at = self._last_flush + self.auto_flush_after
        self.flushes += 1
        if wait:
            self._writing.wait()
        self.flush_seconds += time.perf_counter() - t0

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until every batch handed over is written (or dropped); False on timeout."""
        return self._writing.wait(timeout)

    def set_statistics(self, statistics: dict) -> None:
        """Store ``statistics`` (JSON-compatible; compacted if too large) with the next flush."""
        self._batch.statistics = statistics

    def close(self, statistics: dict | None = None) -> None:
        """Write what is left, store the final ``statistics`` (or the source's), mark the recording complete, close it.

        Idempotent. A recording that stopped earlier stays as it was closed then.
        """
        if self._closed:
            return
        try:
            if statistics is None and self._statistics_source is not None:
                statistics = self._statistics_source()
            self._statistics_source = None
            self.flush(wait=False)
        finally:
            self._closed = True
            _open.discard(self)  # its slot (and phase) free for the next recorder
            self._writing.close(statistics)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
