"""The recording process writes the batches of ``write_every`` s at once (issue 15: HDF5's cost is per write).

At 2,000 nodes one write a second per session took the recording processes more than one of the machine's two
cores. The child now holds the batches it takes until ``write_every`` s passed since the first, and writes them
merged; the parent's ``wait`` (and closing) makes it write at once. The file is the one the batches give one by
one (tests/test_streaming_recorder.py's merge test), and nothing handed over is lost.
"""

from __future__ import annotations

import time

from wsnmocap.io import read_recording
from wsnmocap.streaming import Receiver, VirtualClock, arm_body, encode_packet, packets_from_counts
from wsnmocap.streaming.recorder import Recorder, read_datagrams

from test_streaming_recorder import counts_of, rec  # noqa: F401  (rec is the module's fixture)


def _recording(tmp_path, write_every):
    import functools

    import wsnmocap.streaming.recorder as recmod
    from wsnmocap.streaming.record_process import WriterProcess

    body = arm_body()
    clock = VirtualClock(10.0)
    saved = recmod.WriterProcess
    recmod.WriterProcess = functools.partial(WriterProcess, write_every=write_every)
    try:
        recorder = Recorder(tmp_path / "held.h5", body, clock=clock, background="process")
    finally:
        recmod.WriterProcess = saved
    rx = Receiver(body, clock=clock, listeners=[recorder])
    return rx, recorder, clock


def _feed(rx, recorder, clock, rec, packets, first=0):
    pks = packets_from_counts(1, counts_of(rec, "humerus"))[first:first + packets]
    for k, p in enumerate(pks):
        clock.advance_to(10.0 + 0.12 * (first + k + 1))
        rx.feed(encode_packet(p), clock())
    recorder.flush(wait=False)


def _until(cond, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)
    return cond()


def test_batches_are_held_until_write_every_and_written_at_a_wait(rec, tmp_path):
    rx, recorder, clock = _recording(tmp_path, write_every=60.0)
    w = recorder._writing
    for i in range(3):
        _feed(rx, recorder, clock, rec, 10, first=10 * i)
    assert _until(lambda: w.pending and w._taken == w._submitted), "the child did not take the batches"
    time.sleep(0.3)
    # Every batch but the recorder's first (empty, waited for) taken, held, not written.
    assert w._submitted >= 4 and recorder.flushed_datagrams == 0 and w.pending == w._submitted - 1
    assert recorder.wait(timeout=30.0)  # the wait makes the child write what it holds
    assert recorder.flushed_datagrams == 30 and w.pending == 0
    _feed(rx, recorder, clock, rec, 10, first=30)
    rx.flush()
    recorder.close(rx.statistics())  # what is held at the close is written too
    r = read_recording(tmp_path / "held.h5")
    assert len(read_datagrams(tmp_path / "held.h5")) == 40 and len(r.nodes["1"].packets) == 40 and r.complete


def test_held_batches_are_written_once_write_every_passed(rec, tmp_path):
    """No wait and no close: the child writes what it holds on its own, write_every after the first batch."""
    rx, recorder, clock = _recording(tmp_path, write_every=0.5)
    _feed(rx, recorder, clock, rec, 10)
    _feed(rx, recorder, clock, rec, 10, first=10)
    assert _until(lambda: recorder.flushed_datagrams == 20), "the held batches were never written"
    rx.flush()
    recorder.close(rx.statistics())
