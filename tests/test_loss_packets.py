"""Packetisation, per-sample masks, λ, loss events, statistics and inject()."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.loss import (
    BurstLoss,
    LossEvent,
    inject,
    loss_events,
    loss_statistics,
    lost_run_lengths,
    n_packets,
    packetize,
    parse_profile,
    received_mask,
)

T, F = True, False


# --- packetisation ---------------------------------------------------------------------------


def test_packetize_known_answer_with_short_last_packet():
    np.testing.assert_array_equal(packetize(14, 6), [0] * 6 + [1] * 6 + [2] * 2)
    assert n_packets(14, 6) == 3
    assert n_packets(12, 6) == 2
    assert n_packets(0, 6) == 0
    assert packetize(0).shape == (0,)
    assert packetize(5).dtype == np.int64


@given(st.integers(0, 500), st.integers(1, 20))
@settings(max_examples=100, deadline=None)
def test_packetize_invariants(n, p):
    idx = packetize(n, p)
    assert idx.shape == (n,)
    if n:
        assert idx[0] == 0 and idx[-1] == n_packets(n, p) - 1
        counts = np.bincount(idx)
        assert np.all(counts[:-1] == p) and 1 <= counts[-1] <= p


def test_received_mask_known_answer():
    mask = received_mask([1, 0, 1], 14, 6)
    np.testing.assert_array_equal(mask, [T] * 6 + [F] * 6 + [T] * 2)
    assert mask.dtype == bool
    np.testing.assert_array_equal(received_mask(np.array([F, T]), 3, 2), [F, F, T])
    assert received_mask([], 0).shape == (0,)


# --- λ and loss events on hand-made masks ----------------------------------------------------

HAND_MASKS = [
    # (mask, λ, events)
    ([T, T, T], [0, 0, 0], []),
    ([F, F, T, T], [0, 0, 2, 0], [LossEvent(0, 2, 2)]),  # loss at start
    ([T, T, F, F, F], [0, 0, 0, 0, 0], [LossEvent(2, 3, None)]),  # loss at end
    (
        [F, F, T, T, F, T, F, F, F, T, F],  # start, single, triple, end
        [0, 0, 2, 0, 0, 1, 0, 0, 0, 3, 0],
        [LossEvent(0, 2, 2), LossEvent(4, 1, 5), LossEvent(6, 3, 9), LossEvent(10, 1, None)],
    ),
    ([T, F, T, F, T], [0, 0, 1, 0, 1], [LossEvent(1, 1, 2), LossEvent(3, 1, 4)]),  # consecutive gaps
    ([F, F, F], [0, 0, 0], [LossEvent(0, 3, None)]),
    ([], [], []),
]


@pytest.mark.parametrize("mask, lam, events", HAND_MASKS)
def test_lost_run_lengths_and_events_known_answers(mask, lam, events):
    got = lost_run_lengths(np.array(mask, dtype=bool))
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, np.array(lam, dtype=np.int64))
    assert loss_events(np.array(mask, dtype=bool)) == events


def test_lost_run_lengths_accepts_zero_one_integers():
    np.testing.assert_array_equal(lost_run_lengths([0, 1, 0, 0, 1]), [0, 1, 0, 0, 2])


@given(st.lists(st.booleans(), max_size=200))
@settings(max_examples=200, deadline=None)
def test_lambda_and_events_consistent(mask):
    mask = np.array(mask, dtype=bool)
    lam = lost_run_lengths(mask)
    events = loss_events(mask)
    assert np.all(lam[~mask] == 0)
    # Every gap followed by a received sample shows as exactly one λ > 0 there.
    closed = [e for e in events if e.next_received is not None]
    assert {e.next_received: e.length for e in closed} == {
        int(i): int(lam[i]) for i in np.flatnonzero(lam)
    }
    assert sum(e.length for e in events) == int((~mask).sum())
    for e in events:
        assert not mask[e.start : e.start + e.length].any()
        assert e.start == 0 or mask[e.start - 1]
        assert (e.next_received is None) == (e.start + e.length == mask.size)
    # Brute-force λ.
    for i in np.flatnonzero(mask):
        j = i
        while j > 0 and not mask[j - 1]:
            j -= 1
        assert lam[i] == i - j


# --- statistics ------------------------------------------------------------------------------


def test_loss_statistics_known_answer():
    s = loss_statistics([1, 0, 0, 1, 0, 1, 1, 0, 0, 0])
    assert (s.n_packets, s.n_lost, s.n_bursts, s.max_burst_length) == (10, 6, 3, 3)
    assert s.loss_rate == pytest.approx(0.6)
    assert s.bursts == {1: 1, 2: 1, 3: 1}
    assert list(s.bursts) == [1, 2, 3]
    assert s.mean_burst_length == pytest.approx(2.0)
    assert "6/10" in s.summary()


def test_loss_statistics_edge_cases():
    none_lost = loss_statistics(np.ones(5, dtype=bool))
    assert none_lost.loss_rate == 0.0 and none_lost.bursts == {} and none_lost.n_bursts == 0
    assert math.isnan(none_lost.mean_burst_length) and none_lost.max_burst_length == 0
    empty = loss_statistics([])
    assert empty.n_packets == 0 and math.isnan(empty.loss_rate)
    all_lost = loss_statistics([0, 0, 0])
    assert all_lost.bursts == {3: 1} and all_lost.loss_rate == 1.0


# --- inject ----------------------------------------------------------------------------------


def test_inject_paper_burst_exact():
    real = inject(200, "burst:at=80,packets=4", seed=0)
    assert real.n_packets == 34 and real.samples_per_packet == 6 and real.n_samples == 200
    expected_packets = np.ones(34, dtype=bool)
    expected_packets[14:18] = False
    np.testing.assert_array_equal(real.packet_received, expected_packets)
    expected = np.ones(200, dtype=bool)
    expected[84:108] = False
    np.testing.assert_array_equal(real.sample_received, expected)
    assert real.sample_received[:84].all()
    assert real.events == (LossEvent(84, 24, 108),)
    lam = np.zeros(200, dtype=np.int64)
    lam[108] = 24
    np.testing.assert_array_equal(real.lost_run_lengths, lam)
    assert real.statistics.bursts == {4: 1} and real.statistics.n_lost == 4
    assert real.model == BurstLoss(80, 4)


def test_inject_short_last_packet_and_trailing_gap():
    real = inject(100, BurstLoss(96, 5), seed=0)  # packet 16 carries samples 96..99 only
    assert real.n_packets == 17
    assert real.events == (LossEvent(96, 4, None),)
    assert real.lost_run_lengths.sum() == 0
    assert real.statistics.n_lost == 1


@given(st.integers(0, 400), st.integers(1, 12), st.integers(0, 2**32 - 1))
@settings(max_examples=60, deadline=None)
def test_inject_fields_consistent(n, p, seed):
    real = inject(n, parse_profile("ge:p=0.2,r=0.3"), seed, samples_per_packet=p)
    assert real.packet_received.shape == (n_packets(n, p),)
    np.testing.assert_array_equal(real.sample_received, received_mask(real.packet_received, n, p))
    np.testing.assert_array_equal(real.lost_run_lengths, lost_run_lengths(real.sample_received))
    assert list(real.events) == loss_events(real.sample_received)
    assert real.statistics == loss_statistics(real.packet_received)
    # Gaps followed by a received sample start and end on packet boundaries.
    assert np.all(real.lost_run_lengths % p == 0)


def test_inject_no_loss():
    real = inject(50, "none", seed=3)
    assert real.sample_received.all() and real.events == ()
    assert real.statistics.loss_rate == 0.0
