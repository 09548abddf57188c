"""The VQF loop's input checks: which samples it fuses, and the dt check it shortcuts for one rate (hybrid/vqf_loop.py)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("vqf")

from wsnmocap.filters.vqf import VQFFilter, usable_runs  # noqa: E402
from wsnmocap.hybrid import LossTolerantEstimator  # noqa: E402
from wsnmocap.hybrid.vqf_loop import usable_checked  # noqa: E402

DT = 0.02


def _rows(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 0.3, (n, 3)), rng.normal(0, 0.3, (n, 3)) + [0, 0, 9.81], rng.normal(0, 1, (n, 3)) + [0, 20, -40]


def _runs_by_loop(u):
    """Runs of True, found one element at a time (the independent answer)."""
    out, start = [], None
    for i, v in enumerate(u):
        if v and start is None:
            start = i
        if not v and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(u)))
    return out


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), max_size=40))
def test_usable_runs_are_the_runs_of_true(flags):
    u = np.array(flags, dtype=bool)
    assert usable_runs(u) == _runs_by_loop(u)


def test_usable_is_received_finite_gyro_and_dt_in_range():
    g, _, _ = _rows(8)
    g[2, 1] = np.nan
    rec = np.array([1, 1, 1, 0, 1, 1, 1, 1], dtype=bool)
    d = np.full(8, DT)
    d[5] = 0.0
    d[6] = np.nan
    f = VQFFilter(ts=DT)
    np.testing.assert_array_equal(usable_checked(f, rec, g, d), [1, 1, 0, 0, 1, 0, 0, 1])
    d[:] = DT  # one rate: the min/max shortcut
    np.testing.assert_array_equal(usable_checked(f, rec, g, d), [1, 1, 0, 0, 1, 1, 1, 1])


@pytest.mark.parametrize("off", [1.01, 0.99])
def test_a_received_sample_at_another_rate_is_refused_naming_dt_and_a_lost_one_is_not(off):
    g, a, m = _rows(30)
    d = np.full(30, DT)
    d[17] = DT * off  # above and below: the shortcut must test both ends
    rec = np.ones(30, dtype=bool)
    with pytest.raises(ValueError, match="dt"):
        LossTolerantEstimator("vqf", "slerp").run(g, a, m, dt=d, received=rec)
    rec[17] = False
    q = LossTolerantEstimator("vqf", "slerp").run(g, a, m, dt=d, received=rec).q
    assert np.all(np.isfinite(q[1:]))


def test_the_first_usable_sample_sets_vqf_sample_time():
    g, _, _ = _rows(6)
    d = np.full(6, DT)
    rec = np.array([0, 0, 1, 1, 1, 1], dtype=bool)
    d[:2] = 0.5  # lost: must not set ts
    f = VQFFilter()
    usable_checked(f, rec, g, d)
    assert f.ts == DT
    assert not usable_checked(VQFFilter(), np.zeros(6, dtype=bool), g, d).any()


def test_a_gap_whose_first_sample_has_no_single_frame_estimate_keeps_vqfs_own_step():
    # No magnetometer at the first sample after the gap: TRIAD is invalid, nothing is blended,
    # and that sample's output is VQF's own step, as with hold (the only gap: identical runs).
    g, a, m = _rows(120, seed=3)
    m[71] = np.nan
    rec = np.ones(120, dtype=bool)
    rec[60:71] = False
    hold = LossTolerantEstimator("vqf", "hold").run(g, a, m, dt=DT, received=rec)
    for strategy in ("slerp", "slerp-output"):
        r = LossTolerantEstimator("vqf", strategy).run(g, a, m, dt=DT, received=rec)
        assert r.lam[71] == 11 and r.mu[71] == 1.0
        np.testing.assert_array_equal(r.q, hold.q)
