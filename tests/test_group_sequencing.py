"""A ReceiverGroup sequences every member's datagrams of a wake-up in one compiled call, on its members' tables joined.

Session 9 measured the per-member fixed cost of a group feed (8 members of 250 nodes: ~0.6 ms of a 16-datagram
feed paid once per member); the sequencing was one ``take_rows`` call per member. Now the members' sequencing
tables are joined (``SeqTable.joined``: one table, each member's table a view of its rows), so one call sequences
the whole wake-up while each member's own path (``feed_batch``, the per-datagram path) keeps working on the same
state. Members whose sequencing settings differ cannot share one call: each then sequences its own part. Either
way every member gets exactly what its own ``feed_batch`` gives (bit for bit, tests/test_receiver_group.py's
comparison).
"""

from __future__ import annotations

import dataclasses

import pytest

from test_receiver_batch import PERIOD
from test_receiver_group import assert_same_per_body, bodies_and_items, run

from wsnmocap.streaming import Receiver, ReceiverSettings, VirtualClock
from wsnmocap.streaming.channel import SeqTable
from wsnmocap.streaming.receiver_group import ReceiverGroup


def test_joined_tables_copy_the_values_and_leave_each_table_a_view_of_its_rows():
    a, b = SeqTable(2, 8), SeqTable(3, 8)
    a.next_u[:] = [5, 6]
    b.highest[:] = [7, 8, 9]
    b.hist_crc[1, 3] = 1234
    joined = SeqTable.joined([a, b])
    assert joined.next_u.shape == (5,) and joined.hist_key.shape == (5, 8)
    assert joined.next_u[:2].tolist() == [5, 6] and joined.highest[2:].tolist() == [7, 8, 9] and joined.hist_crc[3, 3] == 1234
    # one state: a write through a member's table is the joined table's, and the other way round
    b.anchor_u[2] = 42
    joined.last_arrival[0] = 1.5
    assert joined.anchor_u[4] == 42 and a.last_arrival[0] == 1.5
    assert not joined.blocked.any()


def test_tables_with_different_histories_are_not_joined():
    with pytest.raises(ValueError, match="history slots"):
        SeqTable.joined([SeqTable(2, 8), SeqTable(2, 16)])


def _count_takes(monkeypatch) -> list:
    calls = []
    plain = SeqTable.take

    def counted(self, chan, *a, **kw):
        calls.append(len(chan))
        return plain(self, chan, *a, **kw)

    monkeypatch.setattr(SeqTable, "take", counted)
    return calls


def test_one_sequencing_call_per_group_feed(monkeypatch):
    bodies, items = bodies_and_items([{}, {}, {}])
    clock = VirtualClock()
    group = ReceiverGroup([Receiver(b, clock=clock) for b in bodies])
    calls = _count_takes(monkeypatch)
    feeds = 0
    for i in range(0, len(items), 12):
        part = items[i:i + 12]
        clock.advance_to(part[-1][0])
        group.feed([[d for _, m, d in part if m == k] for k in range(len(bodies))])
        feeds += 1
    # one call per feed for all three members' datagrams, not one per member
    assert len(calls) == feeds and sum(calls) == len(items)


def test_members_whose_sequencing_settings_differ_are_sequenced_each_alone(monkeypatch):
    bodies, items = bodies_and_items([{}, {"loss": 0.1, "jitter": PERIOD}, {"restart": True}])
    bodies[1] = dataclasses.replace(bodies[1], receiver=ReceiverSettings(resync_after=2.0))
    calls = _count_takes(monkeypatch)
    alone = run(bodies, items, 12, grouped=lambda k: False)
    n_alone = len(calls)
    together = run(bodies, items, 12, grouped=lambda k: True)
    assert_same_per_body(bodies, alone, together)
    # the group could not join them: as many calls as feeding each member alone (one per member with datagrams)
    assert len(calls) - n_alone == n_alone
