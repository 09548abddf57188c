"""The receiver's sequencing state as arrays (channel.SeqTable, seq_kernel.take_rows) and the latency rings (counters.LatencyTable).

The batched path sequences a wake-up's datagrams in one compiled call over the channels' state arrays; the
per-datagram path reads and writes the same arrays. What is checked here, beyond tests/test_receiver_batch.py's
batch = one-by-one runs:

* the history remembers exactly the last ``history_packets`` numbers, whichever path released them: a copy of
  the packet ``history_packets`` behind the next one is a duplicate, one further back a stray (a restart
  candidate, dropped as stale);
* the compiled take's history slot for a negative unwrapped number is Python's ``u % H`` (numba's ``%`` on
  signed integers), so the two paths' slots agree;
* ``LatencyTable.append_rows`` holds per row what a bounded deque holds, and what ``LatencyWindow.append``
  one value at a time leaves;
* the tables' memory is written when they are built: the live loop's first write to a row costs no page fault
  (left to the system, each row's first value cost the serve process a fault, ~1 ms on a 2-core VM: 2,000
  nodes' first packets stalled it ~2 s, session 8's loopback tail of 454-835 ms).
"""

from __future__ import annotations

import sys
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from test_receiver_batch import PERIOD, SRC, arms_body, feed_part
from wsnmocap.streaming import Receiver, ReceiverSettings, VirtualClock, encode_packet, packets_from_counts
from wsnmocap.streaming.channel import SeqTable
from wsnmocap.streaming.counters import LatencyTable
from wsnmocap.streaming.seq_kernel import NO_NUMBER, take_rows

P = 6
H = 12  # history_packets


def _feed(rx, clock, items, batched: bool) -> None:
    for k in range(0, len(items), 8):
        feed_part(rx, clock, [(t, b, SRC) for t, b in items[k:k + 8]], batched)


def _history_case(batched: bool, stray_of, lose: tuple = ()) -> dict:
    """Packets 0 .. 39 of node 1 (less ``lose``), then ``stray_of(packets)``, then 40 .. 49: node 1's drop counters."""
    body = arms_body(1, receiver=ReceiverSettings(history_packets=H, reorder_packets=2, jump_tolerance=None))
    rng = np.random.default_rng(5)
    counts = rng.integers(-300, 300, size=(60 * P, 9)).astype(np.int16)
    counts[:, 5] = 1000  # gravity on z: the filter starts
    pks = packets_from_counts(1, counts, P)
    items = [(100.0 + (k + 1) * PERIOD, encode_packet(p)) for k, p in enumerate(pks[:40]) if k not in lose]
    stray = [(items[-1][0] + 0.01, encode_packet(stray_of(pks)))]
    after = [(100.0 + (k + 1) * PERIOD, encode_packet(p)) for k, p in enumerate(pks[40:50], 40)]
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    _feed(rx, clock, items, batched)
    assert rx.node_stats(1).received == 40 - len(lose) and rx._channels[1].next == 40
    _feed(rx, clock, stray + after, batched)
    s = rx.node_stats(1)
    assert s.received == 50 - len(lose) and s.restarts == 0
    return {"duplicates": s.duplicates, "stale": s.stale, "late": s.late}


def _changed(p):
    raw = p.raw.copy()
    raw[0, 0] += 1
    return type(p)(p.node_id, p.seq, p.counter, raw)


@pytest.mark.parametrize("batched", [True, False])
@pytest.mark.parametrize("behind, changed, verdict", [
    (H, False, "duplicates"),  # the oldest number still remembered, same bytes
    (H, True, "stale"),  # the oldest number still remembered, other bytes: a restart candidate, dropped
    (H + 1, False, "stale"),  # one beyond the history: a stray, whatever its bytes
])
def test_the_history_remembers_exactly_the_last_history_packets_numbers(batched, behind, changed, verdict):
    got = _history_case(batched, lambda pks: _changed(pks[40 - behind]) if changed else pks[40 - behind])
    assert got == {"duplicates": 0, "stale": 0, "late": 0, verdict: 1}


@pytest.mark.parametrize("batched", [True, False])
def test_a_number_beyond_the_history_is_not_read_from_a_newer_slot(batched):
    """Packet 37 lost: its slot (37 mod H) says "lost". Packet 25, H behind it and beyond the history, shares the slot;
    it is a stray (stale), not a late packet of a lost slot."""
    assert _history_case(batched, lambda pks: pks[37 - H], lose=(37,)) == {"duplicates": 0, "stale": 1, "late": 0}
    # and packet 37 itself, arriving now, is late (its slot was given up)
    assert _history_case(batched, lambda pks: pks[37], lose=(37,)) == {"duplicates": 0, "stale": 0, "late": 1}


def test_the_compiled_take_puts_a_negative_number_in_pythons_slot():
    """``u % H`` for u < 0 (a session may start below 0: a reordered packet just before the first one's number)."""
    t = SeqTable(1, H)
    t.fast[0], t.next_u[0], t.highest[0], t.anchor_u[0], t.anchor_counter[0] = True, -5, -6, -6, 0
    out = np.empty(1, dtype=np.int64)
    take_rows(np.zeros(1, np.int64), np.ones(1, np.bool_), np.array([-5 & 0xFFFF]), np.array([P]), np.array([77]),
              np.array([1.0]), t.fast, t.next_u, t.highest, t.highest_arrival, t.last_arrival, t.anchor_u, t.anchor_counter,
              t.hist_key, t.hist_crc, P, 50.0, 30.0, np.inf, t.blocked, out)
    assert out[0] == -5 and t.next_u[0] == -4 and t.highest[0] == -5
    slot = -5 % H
    assert t.hist_key[0, slot] == -5 and t.hist_crc[0, slot] == 77
    assert (t.hist_key[0, np.arange(H) != slot] == NO_NUMBER).all()


@settings(max_examples=60, deadline=None)
@given(size=st.integers(1, 40), rows=st.lists(st.integers(0, 3), max_size=300))
def test_latency_rows_hold_what_a_bounded_deque_holds(size, rows):
    values = np.arange(len(rows), dtype=np.float64) * 0.5 - 7.0
    table, ones = LatencyTable(4, size), LatencyTable(4, size)
    table.append_rows(np.array(rows, dtype=np.int64), values)
    refs = [deque(maxlen=size) for _ in range(4)]
    for r, v in zip(rows, values.tolist()):
        refs[r].append(v)
        ones.window(r).append(v)
    for r in range(4):
        w, one = table.window(r), ones.window(r)
        assert len(w) == len(refs[r]) == len(one)
        assert sorted(w.values().tolist()) == sorted(refs[r])
        assert np.array_equal(w.values(), one.values())  # the same slots, not only the same values


# Tables of over 32 MB: glibc maps a block that big afresh (its largest heap threshold), so memory the table
# did not write itself is never reused from the heap already written.
_BIG_ROWS, _BIG_SIZE = 16, 320_000  # 16 rows of 2.56 MB: each row on huge pages of its own where numpy asks for them


def _page_faults(write) -> int:
    resource = pytest.importorskip("resource")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    write()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


@pytest.mark.skipif(sys.platform != "linux", reason="page-fault counts as Linux's getrusage gives them")
def test_a_latency_tables_first_value_in_each_row_costs_no_page_fault():
    rows, values = np.arange(_BIG_ROWS, dtype=np.int64), np.full(_BIG_ROWS, 0.25)
    LatencyTable(1, 4).append_rows(np.zeros(1, np.int64), np.ones(1))  # the compiled call loaded
    table = LatencyTable(_BIG_ROWS, _BIG_SIZE)
    assert _page_faults(lambda: table.append_rows(rows, values)) < _BIG_ROWS // 4, "faults"  # one a row if left to the system
    assert [len(table.window(r)) for r in range(_BIG_ROWS)] == [1] * _BIG_ROWS


@pytest.mark.skipif(sys.platform != "linux", reason="page-fault counts as Linux's getrusage gives them")
def test_a_seq_tables_history_rows_cost_no_page_fault_when_first_written():
    table = SeqTable(_BIG_ROWS, _BIG_SIZE)

    def remember_one_number_per_row():
        table.hist_key[:, 0] = 0
        table.hist_crc[:, 0] = 77

    assert _page_faults(remember_one_number_per_row) < _BIG_ROWS // 4, "faults"
