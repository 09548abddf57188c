"""EstimatorBank edges that mutation testing showed no other test checks (each test fails on the mutation named).

The reference is the receiver's loop: ``push_packet`` per packet, then ``reset`` when the filter's
orientation is not all finite (``f.initialized and not np.all(np.isfinite(f.q))``).
Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→the filter's frame.
"""

import copy

import numpy as np
import pytest

from test_estimator_bank import DT, assert_same_estimator, assert_same_result, one_packet_batch, started
from wsnmocap.hybrid.bank import EstimatorBank
from wsnmocap.hybrid.estimator import LossTolerantEstimator


def test_a_row_one_past_the_last_is_refused_before_anything_runs():
    # Mutation: the compiled range check `r >= n` became `r > n` (row n read and written past the arrays' end).
    ests = [started(LossTolerantEstimator("madgwick", "slerp")) for _ in range(2)]
    bank = EstimatorBank(ests)
    before = copy.deepcopy(ests)
    with pytest.raises(ValueError, match=r"rows must be bank rows in \[0, 2\), got 2 at packet 1"):
        bank.push_packets(*one_packet_batch([0, 2]))
    for e, f in zip(ests, before):
        assert_same_estimator(e, f)


def _receiver_needs_reset(e) -> bool:
    f = e.filter
    return bool(f.initialized and not np.all(np.isfinite(f.q)))


def test_needs_reset_looks_at_every_quaternion_component():
    """A packet of lost samples leaves the state as it was: a NaN in z alone must still be found.

    Mutation: the loop's finiteness check skipped ``state[r, 3]`` (w, x, y checked only); NaN spreads to all
    four components through any filter step, so only a packet that steps nothing shows it.
    """
    ests = [started(LossTolerantEstimator("madgwick", "hold")) for _ in range(2)]
    ref = copy.deepcopy(ests)
    bank = EstimatorBank(ests)
    for e in (ests[0], ref[0]):
        e.filter._state[3] = np.nan
    rows, g, a, m, lb, dt = one_packet_batch([0, 1])
    g[0] = a[0] = m[0] = np.nan  # row 0's packet: every sample unusable, so nothing steps its filter
    res = bank.push_packets(rows, g, a, m, lb, dt)
    expect = []
    for j in range(2):
        assert_same_result(res, j, ref[j].push_packet(g[j], a[j], m[j], dt=DT))
        expect.append(_receiver_needs_reset(ref[j]))
    assert expect == [True, False]
    assert res.needs_reset.tolist() == expect


def test_a_deferred_packet_that_leaves_its_filter_non_finite_is_reset_too():
    """With ``reset_non_finite``, a row's packets after its reset run through ``push_packet``; if one of them
    leaves the filter non-finite again it is flagged and reset like any other.

    Mutation: ``_reset_and_rerun`` did not recompute ``needs_reset`` after a deferred packet.
    The second failure is forced by writing NaN into the state after that ``push_packet`` (the shipped
    filters guard their steps; a bug elsewhere would do this), on the bank's estimator and the reference.
    """
    rng = np.random.default_rng(11)
    ests = [started(LossTolerantEstimator("madgwick", "slerp"), rng) for _ in range(2)]
    ref = copy.deepcopy(ests)
    bank = EstimatorBank(ests)

    def poison_after(e, which):
        plain = e.push_packet
        calls = []

        def push(*args, **kw):
            out = plain(*args, **kw)
            calls.append(1)
            if len(calls) == which:
                e.filter._state[:4] = np.nan
            return out
        e.push_packet = push

    for e in (ests[0], ref[0]):
        e.filter._state[:4] = np.nan  # packet 0 finds row 0 non-finite: its later packets are deferred
    poison_after(ests[0], 1)  # the bank's first push_packet on row 0 (packet 2)
    poison_after(ref[0], 2)  # the reference's second on row 0 (packet 2)
    rows, g, a, m, lb, dt = one_packet_batch([0, 1, 0, 0, 1], rng)
    res = bank.push_packets(rows, g, a, m, lb, dt, reset_non_finite=True)
    expect = []
    for j in range(len(rows)):
        f = ref[rows[j]]
        assert_same_result(res, j, f.push_packet(g[j], a[j], m[j], dt=DT, lost_before=int(lb[j])))
        expect.append(_receiver_needs_reset(f))
        if expect[-1]:
            f.reset()
    assert expect == [True, False, True, False, False]
    assert res.needs_reset.tolist() == expect
    for e, f in zip(ests, ref):
        assert_same_estimator(e, f)


def test_an_older_bank_refuses_a_row_a_newer_bank_took_in_its_batch_checks_too():
    """Mutation: adoption by a newer bank set only the older bank's reason, not its adopted flag, which the
    compiled batch check and ``bankable_rows`` read (the older bank then ran arrays the estimator no longer uses)."""
    ests = [started(LossTolerantEstimator("madgwick", "slerp")) for _ in range(2)]
    old = EstimatorBank(ests)
    EstimatorBank(ests[1:])
    assert old.bankable_rows([0, 1]).tolist() == [True, False]
    before = copy.deepcopy(ests)
    with pytest.raises(ValueError, match=r"rows: row 1 is not bankable \(a newer EstimatorBank adopted it\)"):
        old.push_packets(*one_packet_batch([0, 1]))
    for e, f in zip(ests, before):
        assert_same_estimator(e, f)
