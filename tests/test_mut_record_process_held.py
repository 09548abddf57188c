"""Mutation review (session 9) of the recording process's held batches (streaming/record_process.py, 9bcd0bd).

The child holds the batches it takes and writes them ``write_every`` s after the first one it holds
(tests/test_record_process_held.py: held until a wait, written after a pause). Two rules were left open:

* the write is due ``write_every`` after the *first* batch held, so a steady stream (a batch a second from a
  live session, write_every 4 s) is written every ``write_every`` s; moving the due time at every batch taken
  left the suite green, and a session's recording was then never written while it ran;
* the pipe's bound (``max_pending``) counts the batches the child has not taken yet, not those it holds until
  its next write: bounding the un-written ones dropped every batch after the 8th of a ``write_every`` interval;
* by default (``WRITE_EVERY``) a session's recording process holds what it takes: a default of 0 (a write per
  batch, session 7's cost) left the suite green, every test naming its own ``write_every``;
* a wait returns once the child died (nothing more can be written): ignoring its death left the suite green, and
  a session's ``flush()`` (which waits without a timeout) would then never return;
* a child found dead at the close (its exit code not 0) is reported even when nothing looked at it before:
  leaving that check out left the suite green;
* when the session's process is killed, the child writes what it holds before it ends: leaving that write out
  left the suite green (tests/test_realtime_e2e.py's SIGKILL test kills serve right after a write, when nothing
  is held), and up to ``write_every`` s of handed-over batches were lost.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wsnmocap.io import read_recording
from wsnmocap.streaming import Receiver, VirtualClock, arm_body
from wsnmocap.streaming.record_process import WRITE_EVERY
from wsnmocap.streaming.recorder import Recorder, read_datagrams

from test_record_process_held import _feed, _recording, _until
from test_streaming_recorder import rec  # noqa: F401  (the module's fixture)


# A wait for the child (taking or writing): its first write may compile its kernels (a fresh numba cache), and a
# loaded machine starves it (it runs niced).
_WRITE_TIMEOUT = 120.0


def _all_taken(w) -> bool:
    w.counts()  # reads what the child reported
    return w._taken == w._submitted


def test_a_steady_stream_is_written_write_every_after_its_first_batch_held(rec, tmp_path):
    """A batch every 0.5 s, each before the last one's write would be due: the first write comes ``write_every``
    after the first batch, while the batches keep coming (not once they pause). 4 s and up to 64 s of batches:
    a starved child on a loaded machine still writes while they come."""
    write_every = 4.0
    rx, recorder, clock = _recording(tmp_path, write_every)
    # Two batches written first, waited for: the first feeds and writes load (or compile) their kernels, which
    # must not eat into the stream's time.
    _feed(rx, recorder, clock, rec, 1)
    _feed(rx, recorder, clock, rec, 1, first=1)
    assert recorder.wait(timeout=_WRITE_TIMEOUT) and recorder.flushed_datagrams == 2
    sent_at, seen_at = [], None
    for i in range(2, 130):  # up to 64 s of batches, one packet each
        sent_at.append(time.monotonic())
        _feed(rx, recorder, clock, rec, 1, first=i)
        if recorder.flushed_datagrams > 2:
            seen_at = time.monotonic()
            break
        time.sleep(0.5)
    assert seen_at is not None, "nothing was written while batches kept coming"
    # Not before write_every after the first batch (the child takes it after it is sent).
    assert seen_at - sent_at[0] >= write_every, (seen_at - sent_at[0], len(sent_at))
    rx.flush()
    recorder.close(rx.statistics())
    # Everything handed over is in the file or counted as dropped (the pipe's bound, if the child fell behind).
    assert len(read_datagrams(tmp_path / "held.h5")) + recorder.dropped_datagrams == 2 + len(sent_at)


def test_batches_held_for_the_next_write_do_not_count_against_the_pipes_bound(rec, tmp_path):
    """``max_pending`` (8) bounds the batches in the pipe: 20 batches, each taken by the child before the next is
    sent and all held for the same write, are all kept, and the wait writes them."""
    rx, recorder, clock = _recording(tmp_path, write_every=60.0)
    w = recorder._writing
    assert w.max_pending == 8
    for i in range(20):
        _feed(rx, recorder, clock, rec, 2, first=2 * i)
        assert _until(lambda: _all_taken(w), _WRITE_TIMEOUT), "the child did not take the batch"
    assert recorder.dropped_datagrams == 0 and w.counts()["dropped_batches"] == 0
    assert recorder.flushed_datagrams == 0  # all held, none written yet
    assert recorder.wait(timeout=_WRITE_TIMEOUT)
    assert recorder.flushed_datagrams == 40
    rx.flush()
    recorder.close(rx.statistics())
    r = read_recording(tmp_path / "held.h5")
    assert len(r.nodes["1"].packets) == 40 and r.complete


_KILLED_SESSION = """
import sys
import time

if __name__ == "__main__":
    from pathlib import Path

    sys.path.insert(0, sys.argv[2])
    from wsnmocap.simulation import RandomMotion, simulate_arm
    from test_record_process_held import _feed, _recording

    rec = simulate_arm(RandomMotion(seed=3, length=16.0), seed=7)  # test_streaming_recorder's rec fixture
    rx, recorder, clock = _recording(Path(sys.argv[1]), write_every=60.0)
    w = recorder._writing
    for i in range(3):
        _feed(rx, recorder, clock, rec, 10, first=10 * i)
    while w.counts() and w._taken != w._submitted:
        time.sleep(0.02)
    print(w._proc.pid, recorder.flushed_datagrams, flush=True)
    time.sleep(600)
"""


def _gone(pid: int) -> bool:
    """The process ended (no entry, or a zombie nobody reaped yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return True


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc to see the recording process end")
def test_the_batches_held_when_the_session_is_killed_are_written(tmp_path):
    """A session (a process of its own) hands three batches of 10 packets to its recording process, which holds
    them (write_every 60 s); then the session is SIGKILLed. The recording process notices, writes the 30 and ends;
    the file is readable, not marked complete."""
    script = tmp_path / "session.py"
    script.write_text(_KILLED_SESSION)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path), str(Path(__file__).parent)],
                            stdout=subprocess.PIPE, text=True)
    child = None
    try:
        assert select.select([proc.stdout], [], [], 120.0)[0], "the session did not hand its batches over"
        child, flushed = map(int, proc.stdout.readline().split())
        assert flushed == 0  # all held
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        assert _until(lambda: _gone(child), timeout=_WRITE_TIMEOUT), "the recording process outlived its session"
    finally:
        if proc.poll() is None:
            proc.kill()
        if child is not None and not _gone(child):
            os.kill(child, signal.SIGKILL)
        proc.stdout.close()
    assert len(read_datagrams(tmp_path / "held.h5")) == 30
    r = read_recording(tmp_path / "held.h5")
    assert len(r.nodes["1"].packets) == 30 and not r.complete


def _child_killed_holding_a_batch(rec, tmp_path):
    """A recorder whose recording process took one batch of 10 datagrams (held: write_every 60 s) and was then
    SIGKILLed; (receiver, recorder, its writer)."""
    rx, recorder, clock = _recording(tmp_path, write_every=60.0)
    w = recorder._writing
    _feed(rx, recorder, clock, rec, 10)
    assert _until(lambda: _all_taken(w), _WRITE_TIMEOUT), "the child did not take the batch"
    os.kill(w._proc.pid, signal.SIGKILL)
    w._proc.join(30.0)
    return rx, recorder, w


def test_a_wait_returns_at_once_when_the_recording_process_died(rec, tmp_path):
    """The child is killed holding a batch: the wait cannot be met, so it returns (True: nothing is pending that
    could still be written) instead of waiting out its timeout, and the error says the process died."""
    rx, recorder, w = _child_killed_holding_a_batch(rec, tmp_path)
    t0 = time.monotonic()
    assert recorder.wait(timeout=20.0)
    assert time.monotonic() - t0 < 10.0
    assert "recording process died" in recorder._writing.error and recorder.flushed_datagrams == 0
    recorder.close(rx.statistics())  # closing after the death neither raises nor waits


def test_a_sessions_recording_process_holds_its_batches_by_default(rec, tmp_path):
    """A recorder as a session makes it (background process, no write_every given): a batch taken is not written
    within 0.5 s (under WRITE_EVERY), and a wait writes it."""
    assert WRITE_EVERY >= 1.0
    body = arm_body()
    clock = VirtualClock(10.0)
    recorder = Recorder(tmp_path / "held.h5", body, clock=clock, background="process")
    rx = Receiver(body, clock=clock, listeners=[recorder])
    w = recorder._writing
    _feed(rx, recorder, clock, rec, 10)
    assert _until(lambda: _all_taken(w), _WRITE_TIMEOUT), "the child did not take the batch"
    time.sleep(0.5)
    assert recorder.flushed_datagrams == 0 and w.pending == w._submitted - 1  # all but the first (empty, waited for)
    assert recorder.wait(timeout=_WRITE_TIMEOUT) and recorder.flushed_datagrams == 10
    rx.flush()
    recorder.close(rx.statistics())


def test_a_recording_process_found_dead_at_the_close_is_reported(rec, tmp_path):
    """The child dies holding a batch and nothing asks about it until the writer's close: the close says it died
    (its own look at the child, while closing, does not count a child that ended as a death)."""
    rx, recorder, w = _child_killed_holding_a_batch(rec, tmp_path)
    w.close(rx.statistics())
    assert w.error == "recording stopped: the recording process died (exit code -9)"
