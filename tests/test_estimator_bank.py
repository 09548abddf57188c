"""EstimatorBank: one compiled call over many nodes' packets equals push_packet on each, bit for bit.

The reference is a deep copy of every estimator taken before the bank adopts them (independent
arrays), driven with ``push_packet`` (and ``reset``, ``settings``, ``state``) in the same order.
Quaternions are scalar first, sensor→the filter's frame.
"""

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap.filters import FilterState, make_filter
from wsnmocap.hybrid.bank import EstimatorBank, NotBankableError
from wsnmocap.hybrid.estimator import LossTolerantEstimator
from wsnmocap.hybrid.strategy import RecoverySettings

P = 6
DT = 0.02

# (filter, strategy, frame): every kind the bank takes, every strategy family, a frame other than ENU.
KINDS = [
    ("madgwick", "hold", "ENU"), ("madgwick", "slerp", "ENU"), ("madgwick", "slerp-output", "NED"),
    ("madgwick", "interp", "ENU"), ("madgwick", "gated", "ENU"), ("madgwick", "interp+gated", "NWU"),
    ("madgwick", "interp+window", "ENU"), ("madgwick", "adaptive-gain", "ENU"), ("madgwick", "dt-stretch", "ENU"),
    ("madgwick", "interp+slerp", "ENU"), ("mahony", "slerp", "ENU"), ("mahony", "interp+gated", "NED"),
    ("mahony", "adaptive-gain", "ENU"), ("mahony", "interp+window", "ENU"), ("ekf", "ekf", "ENU"), ("ekf", "slerp", "ENU"),
]

STATE_ATTRS = ("_carry", "_wcarry", "_vector", "_wvector")
FILTER_ATTRS = ("_state", "_params", "_started")


def make_estimators(kinds=KINDS):
    out = []
    for filt, strategy, frame in kinds:
        out.append(LossTolerantEstimator(make_filter(filt, frame=frame), strategy))
    return out


def random_packet(rng, nan_rate=0.05):
    """One packet of P samples near rest with random motion; some samples NaN (gyro, acc or mag)."""
    g = rng.normal(0.0, 1.5, (P, 3))
    a = rng.normal(0.0, 1.0, (P, 3)) + [0.0, 0.0, 9.81]
    m = rng.normal(0.0, 2.0, (P, 3)) + [0.0, 20.0, -40.0]
    for arr in (g, a, m):
        arr[rng.random(P) < nan_rate] = np.nan
    return g, a, m


def assert_same_estimator(e, f):
    """Every array either path reads or writes, bit for bit (NaN where NaN)."""
    for name in FILTER_ATTRS:
        assert np.array_equal(getattr(e.filter, name), getattr(f.filter, name), equal_nan=True), name
    for name in STATE_ATTRS:
        assert np.array_equal(getattr(e, name), getattr(f, name), equal_nan=True), name
    assert e.filter.initialized == f.filter.initialized
    assert e._last_t == f._last_t


def assert_same_result(res, j, ref):
    sl = slice(res.start[j], res.start[j + 1])
    assert np.array_equal(res.q[sl], ref.q, equal_nan=True)
    assert np.array_equal(res.in_gap[sl], ref.in_gap)
    assert np.array_equal(res.lam[sl], ref.lam)
    assert np.array_equal(res.mu[sl], ref.mu, equal_nan=True)


class Driver:
    """Feeds the same random packets to the bank (batched) and to the reference copies (one by one)."""

    def __init__(self, seed, kinds=KINDS):
        self.rng = np.random.default_rng(seed)
        ests = make_estimators(kinds)
        self.ref = copy.deepcopy(ests)
        self.bank = EstimatorBank(ests)
        self.batch = []
        self.n_banked = 0

    def flush(self):
        if not self.batch:
            return
        rows, g, a, m, lb, dt = (np.array(x) for x in zip(*self.batch))
        res = self.bank.push_packets(rows, g, a, m, lb, dt)
        assert res.start[0] == 0 and np.array_equal(np.diff(res.start), lb + P)
        for j in range(rows.shape[0]):
            ref = self.ref[rows[j]].push_packet(g[j], a[j], m[j], dt=float(dt[j]), lost_before=int(lb[j]))
            assert_same_result(res, j, ref)
            assert not res.needs_reset[j]
        self.n_banked += rows.shape[0]
        self.batch = []

    def packet(self, i):
        rng = self.rng
        g, a, m = random_packet(rng)
        lb = int(rng.integers(0, 40)) if rng.random() < 0.3 else 0
        dt = DT if rng.random() < 0.8 else float(rng.uniform(0.005, 0.05))
        if self.bank.bankable(i):
            self.batch.append((i, g, a, m, lb, dt))
            return
        # Not started yet: the per-estimator path (which seeds it); the bank's row sees the result.
        self.flush()
        out = self.bank.estimators[i].push_packet(g, a, m, dt=dt, lost_before=lb)
        ref = self.ref[i].push_packet(g, a, m, dt=dt, lost_before=lb)
        assert np.array_equal(out.q, ref.q, equal_nan=True) and np.array_equal(out.mu, ref.mu, equal_nan=True)

    def interleave(self, i):
        """A per-estimator call between bank calls, on both sides."""
        self.flush()
        e, f = self.bank.estimators[i], self.ref[i]
        what = self.rng.integers(5)
        if what == 0:
            e.reset()
            f.reset()
        elif what == 1:
            g, a, m = random_packet(self.rng)
            out, ref = e.push_packet(g, a, m, dt=DT, lost_before=3), f.push_packet(g, a, m, dt=DT, lost_before=3)
            assert np.array_equal(out.q, ref.q, equal_nan=True)
        elif what == 2:
            s = RecoverySettings(rho=int(self.rng.integers(1, 6)), gate_noise=float(self.rng.uniform(0.05, 0.2)))
            e.settings = s
            f.settings = s
        elif what == 3:
            g, a, m = random_packet(self.rng)
            out, ref = e.run(g, a, m, dt=DT), f.run(g, a, m, dt=DT)
            assert np.array_equal(out.q, ref.q, equal_nan=True)
        elif e.filter.initialized:
            st_ = FilterState(np.array([0.5, 0.5, 0.5, 0.5]), np.array([0.01, 0.0, -0.01]), np.eye(3) * 1e-3)
            e.filter.state = st_
            f.filter.state = st_


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_bank_equals_push_packet_bit_for_bit_with_interleaved_per_estimator_calls(seed):
    d = Driver(seed)
    n = len(d.bank)
    for _ in range(400):
        i = int(d.rng.integers(n))
        if d.rng.random() < 0.03:
            d.interleave(i)
        else:
            d.packet(i)
        if d.rng.random() < 0.05:
            d.flush()
    d.flush()
    assert d.n_banked > 200  # most packets took the compiled path
    for e, f in zip(d.bank.estimators, d.ref):
        assert_same_estimator(e, f)


def test_estimator_arrays_are_views_of_the_bank_rows():
    ests = make_estimators()
    bank = EstimatorBank(ests)
    for i, e in enumerate(ests):
        assert np.shares_memory(e.filter._state, bank.state[i]) and np.shares_memory(e._carry, bank.carry[i])
        assert np.shares_memory(e._vector, bank.settings_vectors[i]) and np.shares_memory(e.filter._started, bank._started[i:i + 1])
    e = ests[1]
    e.settings = RecoverySettings(rho=3)
    assert np.array_equal(bank.settings_vectors[1], RecoverySettings(rho=3).as_vector())


def started(est, rng=None):
    g, a, m = random_packet(rng or np.random.default_rng(0), nan_rate=0.0)
    est.push_packet(g, a, m, dt=DT)
    return est


def one_packet_batch(rows, rng=None):
    rng = rng or np.random.default_rng(1)
    k = len(rows)
    g, a, m = (np.stack(x) for x in zip(*(random_packet(rng, 0.0) for _ in range(k))))
    return np.asarray(rows), g, a, m, np.zeros(k, dtype=np.int64), np.full(k, DT)


def not_bankable_estimators():
    """(estimator, reason fragment) for every kind the bank refuses."""
    out = [
        (LossTolerantEstimator("madgwick", "bridge"), "wire-v2"),
        (LossTolerantEstimator("madgwick", "bridge+fill"), "wire-v2"),
        (LossTolerantEstimator("madgwick", "slerp", single_frame="quest"), "TRIAD"),
    ]
    try:
        import vqf  # noqa: F401
    except ImportError:
        pass
    else:
        out.append((LossTolerantEstimator("vqf", "slerp"), "VQF"))
    return [(started(e), why) for e, why in out]


def test_not_bankable_rows_report_why_and_are_refused_before_any_state_changes():
    refused = not_bankable_estimators()
    ests = [started(LossTolerantEstimator("madgwick", "slerp"))] + [e for e, _ in refused]
    ests.append(LossTolerantEstimator("mahony", "interp"))  # not started yet
    bank = EstimatorBank(ests)
    assert bank.bankable(0)
    for i, (_, why) in enumerate(refused, start=1):
        assert not bank.bankable(i) and why in bank.why_not_bankable(i)
    assert "not started" in bank.why_not_bankable(len(ests) - 1)
    assert bank.bankable_rows(np.arange(len(ests))).tolist() == [bank.bankable(i) for i in range(len(ests))]
    before = copy.deepcopy(ests[0])
    for i in range(1, len(ests)):
        with pytest.raises(ValueError, match=rf"rows: row {i} is not bankable"):
            bank.push_packets(*one_packet_batch([0, i]))
        assert_same_estimator(ests[0], before)  # row 0 came first in the batch and was not run


def test_a_newer_bank_takes_the_rows_and_the_older_one_refuses_them():
    ests = [started(LossTolerantEstimator("madgwick", "slerp")) for _ in range(2)]
    old = EstimatorBank(ests)
    old.push_packets(*one_packet_batch([0, 1]))
    ref = copy.deepcopy(ests)
    new = EstimatorBank(ests[1:])
    assert old.bankable(0) and not old.bankable(1) and "newer" in old.why_not_bankable(1)
    batch = one_packet_batch([0])
    res = new.push_packets(*batch)
    out = ref[1].push_packet(batch[1][0], batch[2][0], batch[3][0], dt=DT)
    assert np.array_equal(res.q, out.q)
    assert_same_estimator(ests[1], ref[1])


def test_a_replaced_filter_is_not_bankable():
    e = started(LossTolerantEstimator("madgwick", "slerp"))
    bank = EstimatorBank([e])
    e.filter = started(LossTolerantEstimator("madgwick", "slerp")).filter
    assert not bank.bankable(0) and "replaced" in bank.why_not_bankable(0)


def test_bankable_rows_is_bankable_row_by_row():
    """The many-row check the receiver's fast lane uses: not started, another kind, adopted by a newer bank, filter replaced."""
    ests = [started(LossTolerantEstimator("madgwick", "slerp")) for _ in range(5)]
    ests[1] = LossTolerantEstimator("madgwick", "slerp")  # not started
    ests[2] = started(LossTolerantEstimator("madgwick", "slerp", single_frame="quest"))  # a kind the bank never runs
    bank = EstimatorBank(ests)
    ests[3].filter = started(LossTolerantEstimator("madgwick", "slerp")).filter
    EstimatorBank([ests[4]])
    rows = [4, 0, 3, 2, 1, 0]
    assert bank.bankable_rows(rows).tolist() == [bank.bankable(i) for i in rows] == [False, True, False, False, False, True]



def test_the_filter_setter_tells_the_bank_so_its_array_checks_see_a_replaced_filter():
    """``bankable_rows`` and the batch's compiled check read only the bank's arrays: the estimator's ``filter`` setter
    keeps them right (off when replaced, on again when the adopted filter is assigned back; a newer bank's row stays
    refused by the older one). Mutation: the setter did not tell the bank (``bankable_rows`` said True and
    ``push_packets`` ran the row of a filter the estimator no longer uses)."""
    ests = [started(LossTolerantEstimator("madgwick", "slerp")) for _ in range(3)]
    bank = EstimatorBank(ests)
    adopted = ests[1].filter
    ests[1].filter = started(LossTolerantEstimator("madgwick", "slerp")).filter
    assert bank.bankable_rows([0, 1, 2]).tolist() == [True, False, True]
    before = copy.deepcopy(ests)
    with pytest.raises(ValueError, match=r"rows: row 1 is not bankable \(its filter was replaced"):
        bank.push_packets(*one_packet_batch([0, 1]))
    for e, f in zip(ests, before):
        assert_same_estimator(e, f)
    ests[1].filter = adopted
    assert bank.bankable_rows([0, 1, 2]).tolist() == [True, True, True]
    newer = EstimatorBank(ests[2:])
    ests[2].filter = ests[2].filter  # the adopted filter again, told to the newer bank only
    assert bank.bankable_rows([2]).tolist() == [False] and newer.bankable_rows([0]).tolist() == [True]

def test_a_push_after_the_adopted_filter_is_restored_runs_the_row_as_push_packet():
    """Row 1's filter swapped for another (which takes a packet alone, through ``push_packet``), then the adopted one
    assigned back: the bank runs the row again, bit for bit what the same sequence does on an estimator no bank holds
    (the adopted filter did not see the swapped packet; the carry, the estimator's, did).

    Mutations: ``filter_replaced`` did not put the row back (refused: not bankable); the refusal was a plain
    ValueError (``NotBankableError`` is what the receiver's fast lane catches to fall back to ``push_packet``).
    """
    ests = [started(LossTolerantEstimator("madgwick", "interp+gated")) for _ in range(2)]
    ref = copy.deepcopy(ests)
    bank = EstimatorBank(ests)
    adopted, other = ests[1].filter, started(LossTolerantEstimator("madgwick", "interp+gated"), np.random.default_rng(5)).filter
    ref_adopted, ref_other = ref[1].filter, copy.deepcopy(other)
    ests[1].filter, ref[1].filter = other, ref_other
    with pytest.raises(NotBankableError, match=r"row 1 is not bankable") as refused:
        bank.push_packets(*one_packet_batch([0, 1]))
    assert refused.value.row == 1
    g, a, m = random_packet(np.random.default_rng(6), 0.0)
    assert np.array_equal(ests[1].push_packet(g, a, m, dt=DT, lost_before=3).q, ref[1].push_packet(g, a, m, dt=DT, lost_before=3).q)
    ests[1].filter, ref[1].filter = adopted, ref_adopted
    batch = one_packet_batch([1, 0, 1], np.random.default_rng(7))
    res = bank.push_packets(*batch)
    for j, i in enumerate(batch[0].tolist()):
        out = ref[i].push_packet(batch[1][j], batch[2][j], batch[3][j], dt=DT)
        assert np.array_equal(res.q[res.start[j]:res.start[j + 1]], out.q)
    for e, f in zip(ests, ref):
        assert_same_estimator(e, f)


@pytest.mark.parametrize("field, value, message", [
    ("rows", [0, 5], r"rows must be bank rows in \[0, 2\)"),
    ("rows", [0.0, 1.0], "rows must be a 1-D integer array"),
    ("gyr", np.zeros((2, 6, 4)), r"Expected `gyr` to have shape \(2, P, 3\)"),
    ("mag", np.zeros((2, 5, 3)), r"Expected `mag` to have shape \(2, 6, 3\)"),
    ("lost_before", [0, -1], "lost_before must be >= 0"),
    ("lost_before", [0], r"lost_before must have shape \(2,\)"),
    ("dt", [0.02, 0.0], "dt must be finite and > 0"),
    ("dt", [0.02, np.nan], "dt must be finite and > 0"),
    # The compiled loop reads dt[j] and lost_before[j] for every packet without bounds checks: the shape checks
    # must hold for arrays too (an int64 lost_before takes _int_vector's fast path, which a list never does).
    ("dt", np.full(1, DT), r"dt must have shape \(2,\) like rows, got \(1,\)"),
    ("dt", np.full((2, 1), DT), r"dt must have shape \(2,\) like rows, got \(2, 1\)"),
    ("lost_before", np.zeros(1, dtype=np.int64), r"lost_before must have shape \(2,\) like rows, got \(1,\)"),
    ("lost_before", np.zeros(3, dtype=np.int64), r"lost_before must have shape \(2,\) like rows, got \(3,\)"),
])
def test_bad_arguments_are_refused_naming_the_parameter(field, value, message):
    ests = [started(LossTolerantEstimator("madgwick", "slerp")) for _ in range(2)]
    bank = EstimatorBank(ests)
    before = copy.deepcopy(ests)
    args = dict(zip(("rows", "gyr", "acc", "mag", "lost_before", "dt"), one_packet_batch([0, 1])))
    args[field] = value
    with pytest.raises(ValueError, match=message):
        bank.push_packets(**args)
    for e, f in zip(ests, before):
        assert_same_estimator(e, f)


def test_the_same_estimator_twice_is_refused():
    e = LossTolerantEstimator()
    with pytest.raises(ValueError, match="appears twice"):
        EstimatorBank([e, e])


def poisoned_batch(rng, ests):
    """Rows 0, 1, 0, 0, 1, and row 0's filter state made non-finite before it.

    The shipped filters guard their steps, so finite samples cannot do this (channel._release
    checks it anyway); the state is written directly, as a bug elsewhere would.
    """
    for e in ests:
        e.filter._state[:4] = np.nan
    rows, g, a, m, lb, dt = one_packet_batch([0, 1, 0, 0, 1], rng)
    lb[3] = 4
    return rows, g, a, m, lb, dt


def check_against_receiver_loop(strategy, seed, reset_non_finite):
    """The poisoned batch through the bank and through push_packet per packet (resetting as channel._release
    does when ``reset_non_finite``); returns the bank's needs_reset and the reference's."""
    rng = np.random.default_rng(seed)
    ests = [started(LossTolerantEstimator("madgwick", strategy), rng) for _ in range(2)]
    ref = copy.deepcopy(ests)
    bank = EstimatorBank(ests)
    batch = poisoned_batch(rng, [ests[0], ref[0]])
    res = bank.push_packets(*batch, reset_non_finite=reset_non_finite)
    rows, g, a, m, lb, dt = batch
    resets = []
    for j in range(len(rows)):
        f = ref[rows[j]]
        assert_same_result(res, j, f.push_packet(g[j], a[j], m[j], dt=DT, lost_before=int(lb[j])))
        resets.append(f.filter.initialized and not np.all(np.isfinite(f.filter.q)))
        if resets[-1] and reset_non_finite:
            f.reset()
    for e, f in zip(ests, ref):
        assert_same_estimator(e, f)
    return res.needs_reset.tolist(), resets, bank


def test_needs_reset_marks_the_packets_that_leave_a_filter_non_finite():
    needs_reset, resets, _ = check_against_receiver_loop("slerp", 5, reset_non_finite=False)
    assert needs_reset == resets == [True, False, True, True, False]


def test_reset_non_finite_does_what_the_receiver_does_after_each_packet():
    needs_reset, resets, bank = check_against_receiver_loop("interp+gated", 6, reset_non_finite=True)
    assert needs_reset == resets == [True, False, False, False, False]
    assert bank.estimators[0].filter.initialized and bank.bankable(0)  # re-seeded by its next packet after the reset


def test_push_packets_into_writes_what_push_packets_returns_into_the_given_arrays():
    """The receiver's form: no lost samples, reset_non_finite on, outputs written into the caller's arrays;
    bit for bit push_packets on a twin bank (a poisoned row included, so the reset and re-run path writes there too)."""
    rng = np.random.default_rng(12)
    ests = [started(LossTolerantEstimator("madgwick", s), rng) for s in ("slerp", "interp+gated", "hold")]
    twins = copy.deepcopy(ests)
    bank, twin = EstimatorBank(ests), EstimatorBank(twins)
    for e in (ests[1], twins[1]):
        e.filter._state[:4] = np.nan
    rows, g, a, m, lb, dt = one_packet_batch([0, 1, 2, 1, 0], rng)
    want = twin.push_packets(rows, g, a, m, lb, dt, reset_non_finite=True)
    q, in_gap = np.full((len(rows) * P, 4), 7.0), np.zeros(len(rows) * P, dtype=bool)
    got = bank.push_packets_into(rows.astype(np.int64), g, a, m, dt, q, in_gap)
    assert got.q is q and got.in_gap is in_gap
    for name in BankResultFields:
        assert np.array_equal(getattr(got, name), getattr(want, name), equal_nan=True), name
    for e, f in zip(ests, twins):
        assert_same_estimator(e, f)
    with pytest.raises(ValueError, match="shapes do not fit"):
        bank.push_packets_into(rows.astype(np.int64), g, a, m, dt, q[:-1], in_gap)


BankResultFields = ("q", "in_gap", "lam", "mu", "start", "needs_reset")
