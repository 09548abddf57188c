"""UdpBatchReader edges the drain tests leave open (session-8 mutation review).

* The kernel stamps are on CLOCK_REALTIME and brought onto the monotonic clock by an offset read between
  two monotonic readings. A reading the process was preempted in is not to be trusted over a clean one, and
  a clean one replaces a preempted one. Here the fake wall clock "preempts" the process after it is read: the
  monotonic clock moves on before the second reading, so the offset is off by half the stall.
* A read that empties the socket one datagram short of the bound is not a read that stopped at the bound.
"""


import pytest

from wsnmocap.streaming import udp as tr
from wsnmocap.streaming.udp import UdpBatchReader

from test_udp_drain import _FakeSocket as _Socket  # tests/test_udp_drain.py: the one fake stamped socket

OFFSET = 4900.0  # CLOCK_REALTIME − monotonic, s


class _Clocks:
    """A monotonic clock and a wall clock ``OFFSET`` ahead of it; reading the wall clock may stall the process."""

    def __init__(self, mono):
        self.mono = mono
        self.stall = 0.0

    def monotonic(self):
        return self.mono

    def wall(self):
        real = self.mono + OFFSET
        self.mono += self.stall  # preempted right after reading the wall clock
        return real


def _stamped_reader(monkeypatch, clocks):
    monkeypatch.setattr(tr.time, "time", clocks.wall)
    sock = _Socket()
    reader = UdpBatchReader(sock, None, clock=clocks.monotonic, batch_callback=lambda b: None, kernel_timestamps=True)
    assert reader.kernel_timestamps
    return sock, reader


def _arrival(sock, reader, clocks, mono, stall, stamp_mono):
    """Arrival time given to one datagram the kernel stamped at ``stamp_mono`` (monotonic), read at ``mono``."""
    clocks.mono, clocks.stall = mono, stall
    sock.queue = [(b"x", stamp_mono + OFFSET)]
    (d,) = reader.read_batch()
    return d.arrival_time


@pytest.mark.skipif(tr._SO_TIMESTAMPNS is None, reason="kernel receive stamps: Linux SO_TIMESTAMPNS")
def test_a_reading_preempted_for_milliseconds_does_not_replace_a_clean_offset(monkeypatch):
    clocks = _Clocks(100.0)
    sock, reader = _stamped_reader(monkeypatch, clocks)
    assert _arrival(sock, reader, clocks, 100.0, 0.0, 99.5) == pytest.approx(99.5, abs=1e-6)  # clean reading
    # Preempted for 10 ms while reading the wall clock: that offset is 5 ms off; the clean one is kept.
    assert _arrival(sock, reader, clocks, 101.0, 0.010, 100.6) == pytest.approx(100.6, abs=1e-6)
    assert _arrival(sock, reader, clocks, 102.0, 0.0, 101.7) == pytest.approx(101.7, abs=1e-6)


@pytest.mark.skipif(tr._SO_TIMESTAMPNS is None, reason="kernel receive stamps: Linux SO_TIMESTAMPNS")
def test_a_clean_reading_replaces_an_offset_from_a_preempted_one_even_when_close(monkeypatch):
    clocks = _Clocks(100.0)
    sock, reader = _stamped_reader(monkeypatch, clocks)
    # The first reading is preempted (1.6 ms: 0.8 ms off, under the 1 ms a clean reading's noise may move it):
    # it is all there is, so it is used.
    assert _arrival(sock, reader, clocks, 100.0, 0.0016, 99.5) == pytest.approx(99.5 + 0.0008, abs=1e-6)
    # A clean reading then replaces it: stamps are exact again.
    assert _arrival(sock, reader, clocks, 101.0, 0.0, 100.6) == pytest.approx(100.6, abs=1e-6)


def test_a_read_that_empties_the_socket_one_short_of_the_bound_is_not_a_full_batch():
    """Only a read that stopped at the bound leaves datagrams behind (counted in ``full_batches``, and their arrival
    kept at that read's time); a read of ``max_batch − 1`` found the socket empty: a later datagram gets its own
    read time."""
    now = [1.0]
    sock = _Socket()
    reader = UdpBatchReader(sock, None, clock=lambda: now[0], batch_callback=lambda b: None, max_batch=4)
    assert not reader.kernel_timestamps
    sock.queue = [(b"%d" % i, None) for i in range(3)]
    assert [d.arrival_time for d in reader.read_batch()] == [1.0] * 3
    assert reader.full_batches == 0
    now[0] = 2.0
    sock.queue = [(b"late", None)]
    (d,) = reader.read_batch()
    assert d.arrival_time == 2.0 and reader.full_batches == 0
