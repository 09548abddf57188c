"""Mutation review (session 9) of the recording process's held batches (streaming/record_process.py, 9bcd0bd).

The child holds the batches it takes and writes them ``write_every`` s after the first one it holds
(tests/test_record_process_held.py: held until a wait, written after a pause). Two rules were left open:

* the write is due ``write_every`` after the *first* batch held, so a steady stream (a batch a second from a
  live session, write_every 4 s) is written every ``write_every`` s; moving the due time at every batch taken
  left the suite green, and a session's recording was then never written while it ran;
* the pipe's bound (``max_pending``) counts the batches the child has not taken yet, not those it holds until
  its next write: bounding the un-written ones dropped every batch after the 8th of a ``write_every`` interval.
"""

from __future__ import annotations

import time

from wsnmocap.io import read_recording
from wsnmocap.streaming.recorder import read_datagrams

from test_record_process_held import _feed, _recording, _until
from test_streaming_recorder import rec  # noqa: F401  (the module's fixture)


def _all_taken(w) -> bool:
    w.counts()  # reads what the child reported
    return w._taken == w._submitted


def test_a_steady_stream_is_written_write_every_after_its_first_batch_held(rec, tmp_path):
    """A batch every 0.2 s, each before the last one's write would be due: the first write comes ``write_every``
    after the first batch, while the batches keep coming (not once they pause)."""
    write_every = 1.0
    rx, recorder, clock = _recording(tmp_path, write_every)
    sent_at, seen_at = [], None
    for i in range(130):  # up to 26 s of batches, one packet each
        sent_at.append(time.monotonic())
        _feed(rx, recorder, clock, rec, 1, first=i)
        if recorder.flushed_datagrams:
            seen_at = time.monotonic()
            break
        time.sleep(0.2)
    assert seen_at is not None, "nothing was written while batches kept coming"
    # Not before write_every after the first batch (the child takes it after it is sent), and with batches
    # still being sent after that due time.
    assert seen_at - sent_at[0] >= write_every
    assert len(sent_at) >= 4
    rx.flush()
    recorder.close(rx.statistics())
    assert len(read_datagrams(tmp_path / "held.h5")) == len(sent_at)


def test_batches_held_for_the_next_write_do_not_count_against_the_pipes_bound(rec, tmp_path):
    """``max_pending`` (8) bounds the batches in the pipe: 20 batches, each taken by the child before the next is
    sent and all held for the same write, are all kept, and the wait writes them."""
    rx, recorder, clock = _recording(tmp_path, write_every=60.0)
    w = recorder._writing
    assert w.max_pending == 8
    for i in range(20):
        _feed(rx, recorder, clock, rec, 2, first=2 * i)
        assert _until(lambda: _all_taken(w)), "the child did not take the batch"
    assert recorder.dropped_datagrams == 0 and w.counts()["dropped_batches"] == 0
    assert recorder.flushed_datagrams == 0  # all held, none written yet
    assert recorder.wait(timeout=30.0)
    assert recorder.flushed_datagrams == 40
    rx.flush()
    recorder.close(rx.statistics())
    r = read_recording(tmp_path / "held.h5")
    assert len(r.nodes["1"].packets) == 40 and r.complete
