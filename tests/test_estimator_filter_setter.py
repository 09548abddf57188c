"""``LossTolerantEstimator.filter`` assigned after construction: checked as ``__init__`` checks it, and the backend's
carry kept right (the VQF loop's ``_vqf_carry``, the compiled loop's ``_carry`` / ``_wcarry``).

Quaternions are scalar first, sensor→ENU.
"""

import copy

import numpy as np
import pytest

from wsnmocap.filters import make_filter
from wsnmocap.hybrid.bank import EstimatorBank
from wsnmocap.hybrid.estimator import LossTolerantEstimator

from test_estimator_bank import DT, random_packet, started

N = 120


def _chunk(seed: int, lost_head: int = 0):
    """``N`` samples near rest with motion (``random_packet`` rows), the first ``lost_head`` of them lost."""
    rng = np.random.default_rng(seed)
    g, a, m = (np.concatenate(x) for x in zip(*(random_packet(rng, 0.0) for _ in range(N // 6))))
    received = np.ones(N, dtype=bool)
    received[:lost_head] = False
    return g, a, m, received


def _run(e, chunk):
    g, a, m, received = chunk
    return e.run(g, a, m, dt=DT, received=received)


@pytest.mark.parametrize("value, message", [
    ("madgwick", r"filter must be a FusionFilter, got 'madgwick'"),
    (None, r"filter must be a FusionFilter, got None"),
    (np.zeros(4), r"filter must be a FusionFilter, got array"),
])
def test_assigning_what_is_not_a_filter_is_refused_and_changes_nothing(value, message):
    """Mutation: the setter without the isinstance check (it stored the string; the next run failed far away)."""
    e = started(LossTolerantEstimator("madgwick", "slerp"))
    bank = EstimatorBank([e])
    f = e.filter
    with pytest.raises(ValueError, match=message):
        e.filter = value
    assert e.filter is f and bank.bankable(0)


@pytest.mark.parametrize("strategy, filt, options, message", [
    ("ekf", "madgwick", {}, r"strategy 'ekf' \(covariance growth\) needs the 'ekf' filter, not Madgwick"),
    ("adaptive-gain", "ekf", {}, "strategy 'adaptive-gain' needs a filter with a gain"),
    ("slerp", "madgwick", {"use_mag": False}, "strategy 'slerp' blends with a single-frame estimate"),
    ("gated", "vqf", {}, "strategy 'gated' is not available on the VQF backend"),
])
def test_a_filter_that_cannot_run_the_strategy_is_refused_as_at_construction(strategy, filt, options, message):
    """The same checks and messages as ``__init__``; the estimator keeps its filter and its bank row.
    Mutation: the setter without ``_check_filter`` (an EKF strategy ran a Madgwick filter's state as an EKF's)."""
    if filt == "vqf":
        pytest.importorskip("vqf")
    base = "ekf" if strategy == "ekf" else "madgwick"
    e = started(LossTolerantEstimator(base, strategy))
    bank = EstimatorBank([e])
    f = e.filter
    with pytest.raises(ValueError, match=message):
        LossTolerantEstimator(make_filter(filt, **options), strategy)
    with pytest.raises(ValueError, match=message):
        e.filter = make_filter(filt, **options)
    assert e.filter is f and bank.bankable(0)


def test_switching_to_vqf_and_back_starts_each_backend_afresh():
    """Madgwick → VQF → a started Madgwick: each run after a switch equals a new estimator built with that filter.

    The third chunk starts with lost samples, so ``interp`` reads the carried last sample: it must be none (the
    compiled loop's carry is from before the VQF part). Mutations: the setter left ``_vqf_carry`` as it was (the
    VQF filter went to the compiled loop: an error; back on Madgwick, the VQF loop ran it); the compiled carry was
    not cleared when leaving VQF (the gap interpolated the first chunk's gyro).
    """
    pytest.importorskip("vqf")
    e = LossTolerantEstimator("madgwick", "interp+slerp")
    _run(e, _chunk(1))
    e.filter = make_filter("vqf")
    ref = LossTolerantEstimator(make_filter("vqf"), "interp+slerp")  # a VQF filter does not deep-copy
    assert np.array_equal(_run(e, _chunk(2)).q, _run(ref, _chunk(2)).q, equal_nan=True)
    m = started(LossTolerantEstimator("madgwick", "interp+slerp")).filter
    ref = LossTolerantEstimator(copy.deepcopy(m), "interp+slerp")
    e.filter = m
    out, want = _run(e, _chunk(3, lost_head=9)), _run(ref, _chunk(3, lost_head=9))
    assert np.isfinite(out.q).all() and np.array_equal(out.q, want.q) and np.array_equal(out.lam, want.lam)


def test_the_same_backend_keeps_its_carry():
    """A Madgwick filter swapped for another (a copy of its state) goes on exactly as if nothing was swapped, the
    open gap included (the documented behaviour: the carry is the stream's, not the filter's)."""
    e, ref = LossTolerantEstimator("madgwick", "interp+gated"), LossTolerantEstimator("madgwick", "interp+gated")
    first = _chunk(4)
    first[3][-7:] = False  # a gap open at the swap
    _run(e, first), _run(ref, first)
    e.filter = copy.deepcopy(e.filter)
    assert np.array_equal(_run(e, _chunk(5, lost_head=4)).q, _run(ref, _chunk(5, lost_head=4)).q)
