"""The writing side of a :class:`~.recorder.Recorder`: batches of rows written off the live path.

The recorder's listener methods only collect rows; at each flush it hands them
over as one :class:`~.record_batch.RecordBatch`, packed into flat arrays
(:class:`~.record_batch.PackedBatch`). :class:`BatchWriter` turns a batch into the
recording's tables (decoding each released packet, stacking estimates) and
writes them with h5py; :class:`WriterThread` does that in its own thread
behind a bounded queue, and :class:`~.record_process.WriterProcess` (what
``serve`` uses) in a child process, so the event loop that feeds the receiver
never waits for the disk:

* the queue holds at most ``max_pending`` batches (one per flush interval);
  when the disk cannot keep up, a batch that does not fit is dropped and
  counted (``dropped_batches``, ``dropped_datagrams``): only the recording
  loses rows, never the live session;
* before each batch the free space of the file's file system is checked
  (:func:`free_bytes`); below ``min_free_bytes`` plus the batch's own size the
  recording stops *before* HDF5 sees a failing write. HDF5 does not survive
  ENOSPC inside its metadata flush (h5py then segfaults), so the check comes
  first; any error of the write itself also stops the recording;
* a stopped recording is closed at once (it reads back up to the last good
  flush), later batches are counted as dropped, and :attr:`WriterThread.error`
  says what happened, for the status line and the exit code.

Quaternions are scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

import errno
import logging
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np

from ..arrays import check_int
from ..io.recording import RecordingWriter
from .body import NodeConfig
from .corrections import CorrectionTable
from .datagrams import DatagramTable
from .record_batch import PackedBatch, RecordBatch, as_one, datagram_count, pack  # noqa: F401 (RecordBatch, pack: re-exported)
from .record_index import WaitingDatagrams
from .wire import MAX_SAMPLES_PER_PACKET

__all__ = ["RecordBatch", "PackedBatch", "pack", "BatchWriter", "WriterThread", "InlineWriter", "RecordingStopped", "free_bytes", "DEFAULT_MIN_FREE_BYTES",
           "DEFAULT_RECENT_BYTES"]

log = logging.getLogger(__name__)

#: Free space kept on the recording's file system (bytes): HDF5 allocates whole chunks (the datagram
#: table's are 4096 × 117 B ≈ 0.5 MB) and its metadata on top of the rows themselves.
DEFAULT_MIN_FREE_BYTES = 4 << 20


#: Bytes of datagrams kept waiting for the receiver's verdict (about 30 s of 200 nodes' packets).
DEFAULT_RECENT_BYTES = 8 << 20


class RecordingStopped(OSError):
    """The recording stopped (disk full, write failure); the message says why."""


def free_bytes(path: Path) -> int:
    """Bytes available to this user on the file system holding ``path``."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


class BatchWriter:
    """Writes :class:`~.record_batch.PackedBatch` es into a :class:`~wsnmocap.io.recording.RecordingWriter` (h5py side)."""

    def __init__(self, writer: RecordingWriter, nodes: dict[int, NodeConfig], *, min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
                 fit_statistics=lambda s: s, recent_bytes: int = DEFAULT_RECENT_BYTES, hold_horizon: float = 30.0,
                 samples_per_packet: int = MAX_SAMPLES_PER_PACKET):
        self.writer = writer
        self.nodes = nodes
        # The body's packet length is decoded in bulk; any other datagram one by one (same rows, more time).
        self.recent = WaitingDatagrams(nodes, samples_per_packet, float(hold_horizon), int(recent_bytes))
        self.min_free_bytes = int(min_free_bytes)
        self.fit_statistics = fit_statistics
        self.datagrams = DatagramTable()
        self.corrections = CorrectionTable()
        self.packets_logged = 0
        self.unmatched_updates = 0
        self.write_errors = 0
        self.flushes = 0

    def check_space(self, batch: PackedBatch) -> None:
        """Raise :class:`RecordingStopped` (ENOSPC) if the batch would eat into the free-space reserve."""
        need = self.min_free_bytes + batch.nbytes()
        free = free_bytes(self.writer.path.parent)
        if free < need:
            raise RecordingStopped(errno.ENOSPC, f"disk almost full: {free} bytes free on the recording's file system, "
                                                 f"{need} needed (reserve {self.min_free_bytes})")

    def write(self, batch: PackedBatch) -> None:
        """Check the free space, then append and flush the batch's rows (errors propagate: the caller stops)."""
        self.check_space(batch)
        self._log_packets(batch)
        self._log_estimates(batch)
        self._log_joints(batch)
        if batch.corrections:
            self._log_corrections(batch)
        if batch.statistics is not None:
            self.set_statistics(batch.statistics)
        f = self.writer._f  # RecordingWriter has no public way to add a table of another kind
        self.datagrams.flush(f, batch.times, batch.sizes, batch.data)
        self.writer.flush()
        self.flushes += 1

    def _log_corrections(self, batch: PackedBatch) -> None:
        """Append bridge+fill's rebuilt gaps (.corrections); a bad table is counted, like the others' rows."""
        try:
            self.corrections.append(self.writer._f, batch.corrections)
        except ValueError:
            self.write_errors += 1
            log.exception("corrections not stored")

    def set_statistics(self, statistics: dict) -> None:
        try:
            self.writer.set_statistics(self.fit_statistics(statistics))
        except ValueError:
            self.write_errors += 1
            log.exception("statistics not stored")

    def _log_packets(self, batch: PackedBatch) -> None:
        """Log each released packet's readings in its node's tables, one call per node (packets in release order).

        Each published update names its datagram by (node, seq, arrival): the
        batch's datagrams join the waiting index first (a packet is released
        after its datagram was tapped, in this batch or an earlier one), then
        the updates take theirs out (:mod:`.record_index`), then the index sheds
        down to its bounds.
        """
        self.recent.add(batch.times, batch.sizes, batch.data)
        found = self.recent.take(batch.seg_node, batch.seg_seq, batch.seg_arrival)
        self.recent.shed()
        self.unmatched_updates += int(batch.seg_node.shape[0] - found.update.shape[0])
        node = batch.seg_node[found.update]
        order = np.argsort(node, kind="stable")
        nodes, first, counts = np.unique(node[order], return_index=True, return_counts=True)
        if isinstance(found.raw, np.ndarray) and found.raw.shape[0]:
            self._append_nodes(nodes.tolist(), counts, found.update[order], found.counter[order], found.raw[order], batch)
            return
        for nid, a, c in zip(nodes.tolist(), first.tolist(), counts.tolist()):
            sel = order[a : a + c]
            if isinstance(found.raw, np.ndarray):
                groups = [(sel, found.raw[sel])]
            else:
                raws = [found.raw[i] for i in sel.tolist()]
                same = all(r.shape == raws[0].shape for r in raws)
                # One call per node and batch when its packets are of one size (a node's never changes in a session).
                groups = [(sel, np.stack(raws))] if same else [(sel[j : j + 1], raws[j][None]) for j in range(len(raws))]
            for rows, raw in groups:
                self._append_packets(nid, found.update[rows], found.counter[rows], raw, batch)

    def _append_nodes(self, nids: list, counts: np.ndarray, update: np.ndarray, counter: np.ndarray, raw: np.ndarray,
                      batch: PackedBatch) -> None:
        """Log the packets (``raw`` (n, P, 9), nodes' packets consecutive, in node order) of every node in one call.

        The same rows as one :meth:`_append_packets` per node (:meth:`~wsnmocap.io.recording.RecordingWriter.
        append_packets_of_nodes`); counts are converted to SI once per sensor configuration, not per node.
        """
        n, k = raw.shape[:2]
        # count · lsb per axis, as SensorConfig.to_si computes it per node (the same products, bit for bit).
        lsb = np.stack([self.nodes[nid].sensors.scale for nid in nids])
        si = (raw.astype(np.float64) * np.repeat(lsb, counts, axis=0)[:, None, :]).reshape(n * k, 9)
        shape = (n, k, 3)
        refused = self.writer.append_packets_of_nodes([str(nid) for nid in nids], counts, batch.seg_arrival[update],
                                                      batch.seg_seq[update], counter, si[:, 0:3].reshape(shape),
                                                      si[:, 3:6].reshape(shape), si[:, 6:9].reshape(shape))
        for nid, exc in refused:
            # A recording must never stop a session; the datagrams themselves are in /datagrams.
            log.error("packets of node %s not logged: %s", nid, exc)
        self.write_errors += len(refused)
        missing = {nid for nid, _ in refused}
        self.packets_logged += int(sum(c for nid, c in zip(nids, counts.tolist()) if str(nid) not in missing))

    def _append_packets(self, nid: int, update: np.ndarray, counter: np.ndarray, raw: np.ndarray, batch: PackedBatch) -> None:
        n, k = raw.shape[:2]
        gyr, acc, mag = self.nodes[nid].sensors.to_si(raw.reshape(n * k, 9))
        shape = (n, k, 3)
        try:
            self.writer.append_packets(str(nid), batch.seg_arrival[update], batch.seg_seq[update], counter,
                                       gyr.reshape(shape), acc.reshape(shape), mag.reshape(shape))
            self.packets_logged += n
        except ValueError:
            # A recording must never stop a session; the datagrams themselves are in /datagrams.
            self.write_errors += 1
            log.exception("packets of node %d not logged", nid)

    def _log_estimates(self, batch: PackedBatch) -> None:
        row_node = np.repeat(batch.seg_node, batch.seg_len)
        lam = batch.estimate_rows()
        order = np.argsort(row_node, kind="stable")
        nodes, first, counts = np.unique(row_node[order], return_index=True, return_counts=True)
        known = np.isin(nodes, list(self.nodes))
        rows = order[np.repeat(known, counts)]
        if self.writer.append_estimates_of_nodes([str(nid) for nid in nodes[known].tolist()], counts[known],
                                                 batch.t[rows], batch.q[rows], batch.in_gap[rows], lam[rows]):
            return
        for nid, a, c in zip(nodes.tolist(), first.tolist(), counts.tolist()):
            if nid not in self.nodes:
                continue
            sel = order[a : a + c]
            try:
                self.writer.append_estimates(str(nid), batch.t[sel], batch.q[sel], batch.in_gap[sel], lam[sel])
            except ValueError:
                self.write_errors += 1
                log.exception("estimates of node %d not logged", nid)

    def _log_joints(self, batch: PackedBatch) -> None:
        row_joint = np.repeat(batch.joint_index, batch.joint_len)
        order = np.argsort(row_joint, kind="stable")
        idx, first, counts = np.unique(row_joint[order], return_index=True, return_counts=True)
        for j, a, c in zip(idx.tolist(), first.tolist(), counts.tolist()):
            sel = order[a : a + c]
            name = batch.joint_names[j]
            try:
                self.writer.append_joint(name, batch.joint_t[sel], np.column_stack([batch.joint_angle[sel], batch.joint_pitch[sel]]))
            except ValueError:
                self.write_errors += 1
                log.exception("joint %s not logged", name)

    def close(self, statistics: dict | None = None, stopped: str | None = None) -> None:
        """Store the final statistics (and why the recording stopped, if it did), mark it complete and close it."""
        try:
            if statistics is not None or stopped is not None:
                stats = dict(statistics or {})
                if stopped is not None:
                    stats["recording_stopped"] = stopped
                self.set_statistics(stats)
        finally:
            self.writer.close()


_CLOSE = object()


class _Writing:
    """What both ways of writing share: the failure rule (stop, close, count every later batch as dropped)."""

    def __init__(self, batch_writer: BatchWriter):
        self.batch_writer = batch_writer
        self.error: str | None = None
        self.dropped_batches = 0
        self.dropped_datagrams = 0
        self.written_batches = 0
        self.write_seconds = 0.0

    def counts(self) -> dict:
        """What was written: rows committed, packets logged, unmatched updates, write errors; and the state."""
        bw = self.batch_writer
        return {"flushed_datagrams": bw.datagrams.n_committed, "packets_logged": bw.packets_logged,
                "shed_datagrams": bw.recent.shed_count,
                "unmatched_updates": bw.unmatched_updates, "write_errors": bw.write_errors,
                "written_batches": self.written_batches, "dropped_batches": self.dropped_batches,
                "dropped_datagrams": self.dropped_datagrams, "write_seconds": self.write_seconds, "error": self.error}

    def _drop(self, batch) -> None:
        self.dropped_batches += 1
        self.dropped_datagrams += datagram_count(batch)

    def _write(self, batch) -> bool:
        """Write ``batch`` (a :class:`PackedBatch`, or a flush's pieces: a list of them, merged here)."""
        if self.error is not None:
            self._drop(batch)
            return False
        t0 = time.perf_counter()
        try:
            self.batch_writer.write(as_one(batch))
        except Exception as exc:
            self.error = f"recording stopped: {exc}"
            self._drop(batch)
            log.error("%s", self.error)
            try:
                self.batch_writer.close(stopped=self.error)
            except Exception:
                log.exception("closing the stopped recording failed (it reads back up to its last good flush)")
            return False
        self.write_seconds += time.perf_counter() - t0
        self.written_batches += 1
        return True

    def _finish(self, statistics: dict | None) -> None:
        if self.error is not None:
            return  # closed when it stopped
        try:
            self.batch_writer.close(statistics)
        except Exception as exc:
            self.error = f"recording stopped: closing failed: {exc}"
            log.exception("closing the recording failed")


class InlineWriter(_Writing):
    """Writes each batch at once in the caller's thread (library use, tests); same failure rule as :class:`WriterThread`."""

    pending = 0

    def submit(self, batch) -> bool:
        """Write ``batch`` (a :class:`PackedBatch` or a list of them, one flush's pieces) now."""
        return self._write(batch)

    def wait(self, timeout: float | None = None) -> bool:
        return True

    def close(self, statistics: dict | None = None, timeout: float = 30.0) -> None:
        self._finish(statistics)


class WriterThread(_Writing):
    """Runs a :class:`BatchWriter` in a thread behind a queue of at most ``max_pending`` batches.

    :meth:`submit` never blocks. After a failure (:attr:`error`), the file is
    closed and every later batch is dropped and counted.
    """

    def __init__(self, batch_writer: BatchWriter, *, max_pending: int = 8, name: str = "wsnmocap-recorder"):
        check_int(max_pending, "max_pending", lo=1)
        super().__init__(batch_writer)
        self._queue: queue.Queue = queue.Queue(maxsize=max_pending)
        self._handled = 0
        self._submitted = 0
        self._idle = threading.Condition()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def pending(self) -> int:
        """Batches waiting to be written."""
        return self._queue.qsize()

    def submit(self, batch) -> bool:
        """Queue ``batch`` (as :meth:`InlineWriter.submit`) for writing; False (and counted) if the queue is full or the recording stopped."""
        if self.error is None and self._thread.is_alive():
            with self._idle:
                try:
                    self._queue.put_nowait(batch)
                    self._submitted += 1
                    return True
                except queue.Full:
                    log.warning("recording behind the disk: a batch of %d datagrams dropped", datagram_count(batch))
        self._drop(batch)
        return False

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until every submitted batch is written (or dropped); False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._idle:
            while self._handled < self._submitted and self._thread.is_alive():
                left = 0.1 if deadline is None else deadline - time.monotonic()
                if left <= 0:
                    return False
                self._idle.wait(min(left, 0.1))
        return True

    def close(self, statistics: dict | None = None, timeout: float = 30.0) -> None:
        """Write what is queued, then the final statistics; close the file and end the thread."""
        self._queue.put((_CLOSE, statistics), timeout=timeout)
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise TimeoutError(f"the recording thread did not finish within {timeout} s")

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if isinstance(item, tuple) and item[0] is _CLOSE:
                self._finish(item[1])
                return
            self._write(item)
            with self._idle:
                self._handled += 1
                self._idle.notify_all()
