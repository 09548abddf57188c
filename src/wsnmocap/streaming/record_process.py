"""A recording written by a child process: HDF5 cannot stall the session's loop, nor crash it.

:class:`WriterProcess` has the interface of :class:`~.record_writer.WriterThread`
(``submit``, ``wait``, ``close``, ``counts``, ``error``) but runs the
:class:`~.record_writer.BatchWriter` in a process of its own (``spawn``):

* the child has its own interpreter, so h5py's work (hundreds of small
  dataset writes a second for 200 nodes, all of them holding the GIL) never
  takes the event loop's turn; the parent only pickles batches, each packed
  into a few flat arrays (:class:`~.record_batch.PackedBatch`), so the
  queue's feeder thread copies buffers instead of walking objects;
* the child writes the batches of ``write_every`` s (``WRITE_EVERY``, 4)
  at once, merged (:func:`~.record_batch.merge`), as it does with batches
  that queued up while it was writing: the per-table cost of HDF5, not the
  bytes, is most of a write (at 2,000 nodes, one write a second per session
  took more than a core), so fewer writes cost less, and a child that fell
  behind catches up. :meth:`WriterProcess.wait` (and closing) writes what it
  holds at once;
* at most ``max_pending`` batches are in the pipe (sent, not yet taken by the
  child); another one is dropped and counted, so a slow disk costs recording
  rows, never packets;
* the child runs ``CHILD_NICENESS`` (10) nicer than the session, so when
  the cores are short the scheduler serves the live path first;
* the child creates the file while the session starts (the parent checks
  first what it can: an existing file without ``overwrite``, a missing
  directory; any other failure stops the recording), checks the free space
  before every batch and stops the recording below the reserve, exactly as
  in a thread;
* if the child dies anyway (a crash inside HDF5), the parent notices at its
  next look, sets :attr:`error` and carries on; the file reads back up to its
  last good flush;
* if the session dies without closing (SIGKILL), the child notices within a
  second, writes the batches it holds and ends, leaving the file as of the
  last batch it was handed (flushed, not marked complete).
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import queue
import time
from pathlib import Path

from ..arrays import check_int, check_real
from .record_batch import PackedBatch, datagram_count, merge
from .record_writer import BatchWriter, InlineWriter, free_bytes

__all__ = ["WriterProcess", "CHILD_NICENESS", "WRITE_EVERY"]

#: How much nicer (lower priority) than the session the recording process runs.
CHILD_NICENESS = 10

#: Seconds of batches the recording process writes at once (the session hands one over per ``flush_interval``).
#: HDF5's cost is per table and write: at 2,000 nodes (8 sessions of 250) a write per second cost the recording
#: processes ≈ 80 µs of CPU per packet, more than one of the machine's two cores; the live path competed with them.
#: What is held is written when the session waits for it, closes or dies.
WRITE_EVERY = 4.0

log = logging.getLogger(__name__)

def _child(spec: dict, inbox, outbox, write_every: float = 0.0) -> None:
    """The child: open the file, then write the batches it was sent (each ``write_every`` s at most) and report."""
    from ..io.recording import RecordingWriter

    try:
        # Below the session in the scheduler's eyes: on a busy machine the live path gets the cores first
        # and the recording, behind its bounded queue, is what falls behind (and is counted).
        os.nice(CHILD_NICENESS)
    except OSError:
        pass
    try:
        writer = RecordingWriter(spec["path"], spec["metadata"], flush_interval=1e12, overwrite=spec["overwrite"])
        for nid, segment, config in spec["nodes"]:
            writer.add_node(nid, segment, config)
        # The node groups and their attributes now, before the session listens (as an inline writer's first,
        # empty, flush does), not in the first write with traffic.
        writer.flush()
        bw = BatchWriter(writer, spec["node_configs"], min_free_bytes=spec["min_free_bytes"],
                         fit_statistics=spec["fit_statistics"], recent_bytes=spec["recent_bytes"],
                         hold_horizon=spec["hold_horizon"], samples_per_packet=spec["samples_per_packet"])
        writing = InlineWriter(bw)
        # Before the session listens: in the first write, with traffic, this cost ~0.1 s of CPU per child.
        bw.recent.warm_up()
    except Exception as exc:
        outbox.put(("failed", f"{exc}"))
        return
    outbox.put(("ready", writing.counts()))
    _serve(writing, inbox, outbox, write_every, mp.parent_process())


def _write_held(writing: InlineWriter, held: list, outbox) -> None:
    """The batches held, in one write (merged), and one acknowledgement per batch (a flush's pieces are one batch)."""
    if not held:
        return
    pieces = [p for b in held for p in (b if isinstance(b, list) else (b,))]
    merged = pieces[0] if len(pieces) == 1 else merge(pieces)
    bw = writing.batch_writer
    if len(held) > 1 and free_bytes(bw.writer.path.parent) < bw.min_free_bytes + merged.nbytes():
        # Near the free-space reserve: batch by batch, so the recording stops at the batch that does not fit,
        # as it did with one write a flush, not at the first of the seconds held.
        for batch in held:
            writing.submit(batch)
            outbox.put(("written", writing.counts()))
    else:
        writing.submit(merged)
        for _ in held:
            outbox.put(("written", writing.counts()))
    held.clear()


def _serve(writing: InlineWriter, inbox, outbox, write_every: float, parent) -> None:
    """Take batches as they come (each acknowledged as taken), write them at most every ``write_every`` s.

    HDF5's cost is per table and write, not per byte (at 2,000 nodes a write a
    second per session took the recording processes more than a core), so the
    batches of ``write_every`` s go in one write: merged, as those that queued
    up behind a slow write always were. A ``sync`` (the parent's
    :meth:`WriterProcess.wait`), ``close`` or the parent's death writes what is
    held at once.
    """
    held: list = []
    due = math.inf  # when the oldest batch held must be written
    while True:
        try:
            kind, item = inbox.get(timeout=max(0.0, min(1.0, due - time.monotonic())))
        except queue.Empty:
            if parent is not None and not parent.is_alive():
                # The session was killed: write what it had handed over, and leave the file (not marked complete, as
                # after a kill of the whole process) without touching it again.
                _write_held(writing, held, outbox)
                os._exit(0)
            kind, item = "tick", None
        if kind == "batch":
            if not held:
                due = time.monotonic() + write_every
            held.append(item)
            outbox.put(("taken", None))
        if kind == "close":
            _write_held(writing, held, outbox)
            writing.close(item)
            outbox.put(("closed", writing.counts()))
            return
        if held and (kind == "sync" or time.monotonic() >= due):
            _write_held(writing, held, outbox)
            due = math.inf


class WriterProcess:
    """Writes a recording's batches in a child process (see the module docstring)."""

    def __init__(self, spec: dict, *, max_pending: int = 8, write_every: float = WRITE_EVERY):
        check_int(max_pending, "max_pending", lo=1)
        check_real(write_every, "write_every", lo=0)
        path = Path(spec["path"])
        if path.exists() and not spec["overwrite"]:
            raise ValueError(f"recording file {path} exists; pass overwrite=True to replace it")
        if not path.parent.is_dir():
            raise ValueError(f"cannot create recording file {path}: no directory {path.parent}")
        ctx = mp.get_context("spawn")
        self._inbox, self._outbox = ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=_child, args=(spec, self._inbox, self._outbox, float(write_every)),
                                 name="wsnmocap-recorder", daemon=True)
        self._proc.start()
        self.max_pending = max_pending
        self._submitted = self._acked = self._taken = 0
        self._counts: dict = {}
        self._local_dropped = [0, 0]  # batches, datagrams dropped here (queue full, stopped)
        self._died: str | None = None
        self._closing = False
        self._path = spec["path"]
        self._counts = {"flushed_datagrams": 0, "packets_logged": 0, "shed_datagrams": 0, "unmatched_updates": 0,
                        "write_errors": 0,
                        "written_batches": 0, "dropped_batches": 0, "dropped_datagrams": 0, "write_seconds": 0.0,
                        "error": None}

    def _refresh(self) -> None:
        while True:
            try:
                kind, info = self._outbox.get_nowait()
            except queue.Empty:
                break
            if kind == "failed":
                # The child could not create the file (the parent checked what it could before starting it).
                self._died = f"recording stopped: cannot create recording file {self._path}: {info}"
                log.error("%s", self._died)
                continue
            if kind == "taken":
                self._taken += 1
                continue
            self._counts = info
            if kind == "written":
                self._acked += 1
        if self._died is None and not self._closing and not self._proc.is_alive():
            self._died = f"recording stopped: the recording process died (exit code {self._proc.exitcode})"
            log.error("%s", self._died)

    @property
    def error(self) -> str | None:
        self._refresh()
        return self._counts.get("error") or self._died

    @property
    def pending(self) -> int:
        """Batches handed over and not yet in the file (in the pipe, or held by the child until its next write)."""
        self._refresh()
        return self._submitted - self._acked

    def counts(self) -> dict:
        self._refresh()
        c = dict(self._counts)
        c["dropped_batches"] = c.get("dropped_batches", 0) + self._local_dropped[0]
        c["dropped_datagrams"] = c.get("dropped_datagrams", 0) + self._local_dropped[1]
        c["error"] = c.get("error") or self._died
        return c

    def submit(self, batch: PackedBatch | list[PackedBatch]) -> bool:
        """Send ``batch`` (without blocking); False and counted if ``max_pending`` are in the pipe or it stopped.

        ``batch`` is a :class:`PackedBatch` or a flush's pieces (a list of them, in order), merged by the child.

        The bound is on batches the child has not taken yet (a slow disk or a starved child): those it holds until
        its next write are bounded by ``write_every``.
        """
        if self.error is None and self._submitted - self._taken < self.max_pending:
            self._inbox.put(("batch", batch))
            self._submitted += 1
            return True
        self._local_dropped[0] += 1
        self._local_dropped[1] += datagram_count(batch)
        return False

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until every batch sent is written (or the child died); False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        if self._proc.is_alive() and not self._closing:
            self._inbox.put(("sync", None))  # what the child holds is written now, not at its next write
        while True:
            self._refresh()
            if self._acked >= self._submitted or self._died:
                return True
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.005)

    def close(self, statistics: dict | None = None, timeout: float = 60.0) -> None:
        """Write what was sent, then the final statistics; close the file and end the child."""
        self._closing = True
        if self._proc.is_alive():
            self._inbox.put(("close", statistics))
            deadline = time.monotonic() + timeout
            while self._proc.is_alive() and time.monotonic() < deadline:
                self._refresh()
                self._proc.join(0.05)
        self._refresh()
        if self._proc.is_alive():
            self._proc.kill()
            raise TimeoutError(f"the recording process did not finish within {timeout} s")
        if self._proc.exitcode != 0 and self._died is None:
            self._died = f"recording stopped: the recording process died (exit code {self._proc.exitcode})"
        self._inbox.close()
