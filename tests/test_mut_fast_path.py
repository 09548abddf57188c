"""Fast-lane cases that mutation testing showed no other test checks (each test fails on the mutation named).

As in tests/test_receiver_batch.py, the same datagrams go through ``feed_batch`` and one by one, and
every node's updates (bit for bit) and every counter must agree.
"""

from __future__ import annotations

import numpy as np

from test_receiver_batch import arms_body, assert_equal_runs, run, stream
from wsnmocap.filters import layout, make_filter
from wsnmocap.hybrid.bank import EstimatorBank


def _poisoner(nodes, when: float):
    """``between`` hook: the filters of ``nodes`` go NaN before the first part at or after ``when`` s (once per receiver)."""
    done = {}

    def poison(rx, t):
        if t >= when and id(rx) not in done:
            done[id(rx)] = rx  # kept alive: no other receiver gets its id
            for node in nodes:
                rx.estimator(node).filter._state[layout.Q] = np.nan
    return poison


def _replace_filter(node):
    """``between`` hook: node ``node``'s filter replaced once by a fresh one (the bank then refuses it: ``push_packet`` rows)."""
    done = {}

    def replace(rx, t):
        if id(rx) not in done:
            done[id(rx)] = rx
            e = rx.estimator(node)
            e.filter = make_filter("madgwick")
    return replace


def _both(*hooks):
    def run_all(rx, t):
        for h in hooks:
            h(rx, t)
    return run_all


def test_a_reset_by_the_bank_is_counted_on_its_own_node_when_a_round_has_push_packet_rows():
    """Node 1 is not bankable (its filter was replaced), so a round's banked rows are not the first rows of the
    batch; node 3's filter goes non-finite in the bank. Mutation: the bank's resets were counted on
    ``chans[r]`` (r: position among the banked rows) instead of ``chans[banked[r]]`` (node 2 got node 3's)."""
    body = arms_body(2)
    items = stream(body, seed=21, seconds=3.0)
    stats = assert_equal_runs(body, items, sizes=(4, 9), between=_both(_replace_filter(1), _poisoner((3,), 101.0)))
    assert [stats["nodes"][n]["filter_resets"] for n in (1, 2, 3, 4)] == [0, 0, 1, 0]


def test_a_non_finite_filter_on_the_push_packet_rows_is_reset_as_one_by_one():
    """Mutation: the per-row check after ``push_packet`` (``FastLane._check_state``) was skipped. The existing
    poison test only reaches bankable nodes, whose check is the bank's."""
    body = arms_body(1)
    items = stream(body, seed=22)
    hooks = _both(_replace_filter(1), _poisoner((1,), 102.0))
    stats = assert_equal_runs(body, items, sizes=(4, 16), between=hooks)
    assert stats["nodes"][1]["filter_resets"] == 1


def test_an_estimator_that_raises_on_the_push_packet_rows_is_handled_as_one_by_one():
    """Node 1's ``push_packet`` raises once: its rows are NaN and not gap rows, it is reset and counted, as one by one.

    Mutations: ``_failed`` marked the rows as gap rows; ``_failed`` did not reset the estimator.
    """
    body = arms_body(1)
    items = stream(body, seed=23)
    failing = {}

    def fail_once(rx, t):
        if t >= 102.0 and id(rx) not in failing:
            e = rx.estimator(1)
            plain = e.push_packet
            calls = []

            def push(*args, **kw):
                calls.append(1)
                if len(calls) == 2:
                    raise FloatingPointError("boom")
                return plain(*args, **kw)
            failing[id(rx)] = (rx, calls)
            e.push_packet = push

    stats = assert_equal_runs(body, items, sizes=(4, 16), between=_both(_replace_filter(1), fail_once))
    assert stats["nodes"][1]["filter_resets"] == 1


def _two_parts(body, items, head: int, batched: bool):
    """``items[:head]`` then the rest as one part each (fed with ``feed_batch`` or one by one), polled after each."""
    from test_receiver_batch import BatchTap, feed_part
    from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock
    from wsnmocap.streaming.pinning import SourcePinning

    clock = VirtualClock()
    col = UpdateCollector()
    pins = SourcePinning(Receiver(body, clock=clock, listeners=[col, BatchTap()]))
    for part in (items[:head], items[head:]):
        feed_part(pins, clock, part, batched)
    pins.flush()
    return pins, col


def test_a_replay_sized_batch_goes_through_the_bank_one_round_per_packet_of_a_node(monkeypatch):
    """After a first small batch has started the sessions, one batch of seconds of packets per node takes the fast
    lane: each bank call has distinct rows (the lane's rounds), and the result is the one-by-one result.

    Distinct rows are why a bank call's failure or reset stays with one round and why ``_reset_and_rerun``
    never needs ``push_packet`` on the receiver's path. Mutation: the rounds put every row of a node into the
    first round (outputs stay equal, as the bank defers a row's later packets after a reset, so only the calls
    show it). (A batch of the whole stream, as in tests/test_receiver_batch.py, goes one by one: each node's
    first packet is held, and its later packets of that batch follow it.)
    """
    from test_receiver_batch import _stats, assert_same_updates

    calls = []
    plain = EstimatorBank._push  # what push_packets and push_packets_into both call

    def spy(self, rows, *args, **kwargs):
        calls.append(np.asarray(rows).tolist())
        return plain(self, rows, *args, **kwargs)

    body = arms_body(1)
    items = stream(body, seed=24, seconds=6.0)
    ref_pins, ref = _two_parts(body, items, 10, batched=False)
    monkeypatch.setattr(EstimatorBank, "_push", spy)
    pins, col = _two_parts(body, items, 10, batched=True)
    assert_same_updates(ref.segments, col.segments)
    assert _stats(ref_pins) == _stats(pins)
    assert len(calls) > 20 and max(len(c) for c in calls) == 2  # many rounds of one packet per node
    assert all(len(set(c)) == len(c) for c in calls)


def test_a_failing_bank_call_reinitialises_the_nodes_of_its_round_only(monkeypatch):
    """A bank call that raises (a bug: valid rows never make it) costs its round's packets, as ``push_packet``
    raising costs one packet on the per-datagram path: NaN rows (not gap rows), the estimators reset and
    counted, the session going on. Only the nodes of that round are touched (the bank cannot say which
    node failed; on the receiver's path it never calls ``push_packet``, see the test above).

    Mutation: the failure handler skipped ``_failed`` (rows left as uninitialised memory, nothing reset).
    """
    from wsnmocap.streaming import Receiver, UpdateCollector, VirtualClock
    from wsnmocap.streaming.transports import Datagram

    body = arms_body(2)
    items = stream(body, seed=25, seconds=4.0)
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])

    def feed(part):
        clock.advance_to(part[-1][0])
        rx.feed_batch([Datagram(b, t, s) for t, b, s in part])

    feed(items[:40])
    assert all(rx.estimator(n.node_id).filter.initialized for n in body.nodes)
    before = len(col.segments)
    plain = EstimatorBank._push  # what push_packets and push_packets_into both call
    failed = []

    def fail_first(self, rows, *args, **kwargs):
        if not failed:
            failed.append(np.asarray(rows).tolist())
            raise MemoryError("boom")
        return plain(self, rows, *args, **kwargs)

    monkeypatch.setattr(EstimatorBank, "_push", fail_first)
    part = items[40:40 + 6]  # nodes 1-4, then 1-2 again: two rounds
    assert [b[1] for _, b, _ in part] == [1, 2, 3, 4, 1, 2]
    feed(part)
    new = col.segments[before:]
    assert [u.node_id for u in new] == [1, 2, 3, 4, 1, 2] and failed == [[0, 1, 2, 3]]
    for u in new[:4]:  # the failed round
        assert np.isnan(u.q).all() and not u.in_gap.any()
    for u in new[4:]:  # the next round re-seeds nodes 1 and 2 through push_packet
        assert np.isfinite(u.q).all()
    assert [rx.node_stats(n).filter_resets for n in (1, 2, 3, 4)] == [1, 1, 1, 1]
    assert rx.statistics()["internal_errors"] == 0
    feed(items[46:80])
    assert all(np.isfinite(u.q).all() for u in col.segments[-20:])
