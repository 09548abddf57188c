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


def _spy_bank_rows(monkeypatch, calls: list) -> None:
    """Record the bank rows of every bank call (``_push``: what push_packets and push_packets_into both call)."""
    plain = EstimatorBank._push

    def spy(self, rows, *args, **kwargs):
        calls.append(np.asarray(rows).tolist())
        return plain(self, rows, *args, **kwargs)
    monkeypatch.setattr(EstimatorBank, "_push", spy)


def test_a_filter_replaced_after_the_lanes_check_takes_the_per_packet_path(monkeypatch, caplog):
    """Another thread assigns node 1's filter (a copy of it, same state) between the lane's ``bankable_rows`` and its
    bank call: the bank refuses the round before anything ran, and its packets go through ``push_packet``; nothing
    is lost, every update and counter is the one-by-one run's (where the copy changes nothing).

    Mutation: the refusal handled as a bank failure (the round's rows NaN, every estimator of it reset and counted).
    """
    import copy
    import logging

    from test_receiver_batch import _stats, assert_same_updates

    body = arms_body(1)
    items = stream(body, seed=26, seconds=4.0)
    ref_pins, ref, _ = run(body, items, 16, batched=False)
    plain = EstimatorBank.bankable_rows
    raced, calls = [], []

    def race(self, rows):
        ok = plain(self, rows)
        if not raced and len(rows) > 1 and ok.all():
            e = self.estimators[int(rows[0])]
            e.filter = copy.deepcopy(e.filter)  # after the answer, before the bank call
            raced.append((int(rows[0]), len(calls)))
        return ok
    monkeypatch.setattr(EstimatorBank, "bankable_rows", race)
    _spy_bank_rows(monkeypatch, calls)
    with caplog.at_level(logging.WARNING, logger="wsnmocap"):
        pins, col, _ = run(body, items, 16)
    assert raced and not caplog.records
    (row, at), = raced
    # The refused call had the row; no later call has it (the copy is not the adopted filter: push_packet from now on).
    assert row in calls[at] and len(calls) > at + 10 and all(row not in c for c in calls[at + 1:])
    assert_same_updates(ref.segments, col.segments)
    assert _stats(ref_pins) == _stats(pins)
    assert all(n["filter_resets"] == 0 for n in _stats(pins)["nodes"].values())


def _swap_and_restore(node: int, swap_at: float, restore_at: float, phase: list):
    """``between`` hook: node ``node``'s filter swapped for a copy at ``swap_at`` s, the adopted one back at
    ``restore_at`` s (once each per receiver); ``phase[0]`` says which holds (0 before, 1 swapped, 2 restored)."""
    import copy

    held = {}

    def hook(rx, t):
        e = rx.estimator(node)
        if t >= swap_at and id(rx) not in held:
            held[id(rx)] = (rx, e.filter)
            e.filter = copy.deepcopy(e.filter)
            phase[0] = 1
        elif t >= restore_at and held.get(id(rx)) and phase[0] == 1:
            e.filter = held[id(rx)][1]
            phase[0] = 2
    return hook


def test_the_fast_lane_puts_a_restored_filter_back_on_the_compiled_path(monkeypatch):
    """Node 1's filter swapped (its packets then go through ``push_packet`` on the copy), then the adopted filter
    assigned back: the bank runs node 1 again, and every update is the one-by-one run's with the same swaps (the
    adopted filter missed the swapped packets on both paths alike).

    Mutation: ``filter_replaced`` never put a row back (node 1 stayed on ``push_packet`` after the restore).
    """
    from test_receiver_batch import _stats, assert_same_updates

    body = arms_body(1)
    items = stream(body, seed=27, seconds=4.0)
    ref_pins, ref, _ = run(body, items, 8, batched=False, between=_swap_and_restore(1, 101.0, 102.0, [0]))
    phase, calls = [0], []
    plain = EstimatorBank._push

    def spy(self, rows, *args, **kwargs):
        calls.append((phase[0], np.asarray(rows).tolist()))
        return plain(self, rows, *args, **kwargs)
    monkeypatch.setattr(EstimatorBank, "_push", spy)
    pins, col, _ = run(body, items, 8, between=_swap_and_restore(1, 101.0, 102.0, phase))
    assert phase[0] == 2
    by_phase = {p: [r for q, rows in calls if q == p for r in rows] for p in (0, 1, 2)}
    assert 0 in by_phase[0] and 0 not in by_phase[1] and by_phase[1] and by_phase[2].count(0) > 10
    assert_same_updates(ref.segments, col.segments)
    assert _stats(ref_pins) == _stats(pins)
