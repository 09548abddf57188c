"""The fast lane's compiled passes against the numpy forms they replace, bit for bit (session 12).

``fast_path._si_rows`` is :func:`~wsnmocap.streaming.wire.counts_to_si_rows` (and the gyr / acc / mag split
of its values), ``fast_path._times_rows`` the numpy form of ``FastLane._times`` (the per-datagram path's
``_release`` arithmetic at λ = 0), including saturated counts, channels in any order and repeated ones.
"""

import numpy as np

from wsnmocap.streaming.fast_path import _si_rows, _times_rows
from wsnmocap.streaming.wire import counts_to_si_rows


def test_si_rows_is_counts_to_si_rows_bit_for_bit():
    rng = np.random.default_rng(5)
    n_chan, k, P = 7, 40, 6
    scale = rng.uniform(1e-4, 2e-2, size=(n_chan, 9))
    limit = rng.uniform(50.0, 300.0, size=(n_chan, 9)) * scale  # some counts reach full scale
    raw = rng.integers(-32768, 32768, size=(k, P, 9)).astype(np.int16)
    raw[3, 2, 4] = 32767
    raw[5] = 0  # a packet with nothing saturated
    ci = rng.integers(0, n_chan, size=k).astype(np.int64)
    # One value exactly at its limit (|v| >= limit saturates: the boundary is full scale), and one just under.
    raw[7] = 0
    raw[7, 1, 5], raw[7, 3, 5] = 1000, -999
    limit[ci[7], 5] = np.float64(raw[7, 1, 5]) * scale[ci[7], 5]
    v, sat_np = counts_to_si_rows(raw, scale[ci], limit[ci])
    gyr, acc, mag = np.empty((k, P, 3)), np.empty((k, P, 3)), np.empty((k, P, 3))
    sat, n_sat = np.empty((k, P), dtype=bool), np.empty(k, dtype=np.int64)
    anyone = _si_rows(raw, ci, scale, limit, gyr, acc, mag, sat, n_sat)
    assert np.array_equal(np.ascontiguousarray(v[:, :, 0:3]).view(np.int64), gyr.view(np.int64))
    assert np.array_equal(np.ascontiguousarray(v[:, :, 3:6]).view(np.int64), acc.view(np.int64))
    assert np.array_equal(np.ascontiguousarray(v[:, :, 6:9]).view(np.int64), mag.view(np.int64))
    assert np.array_equal(sat, sat_np) and sat.any() and not sat.all()
    assert sat[7].tolist() == [False, True, False, False, False, False] and n_sat[7] == 1
    assert np.array_equal(n_sat, np.count_nonzero(sat_np, axis=1))
    assert anyone
    quiet = np.zeros((2, P, 9), dtype=np.int16)
    assert not _si_rows(quiet, ci[:2], scale, limit, gyr[:2], acc[:2], mag[:2], sat[:2], n_sat[:2])


def _times_numpy(ci, u, counter_t, arrival_t, anchor_u_t, session_t, P, rate):
    counter, a0 = counter_t[ci], arrival_t[ci]
    c0 = counter + (u - anchor_u_t[ci]) * P
    idx = c0[:, None] + np.arange(P, dtype=np.int64)
    return idx, a0[:, None] + (idx - (counter + (P - 1))[:, None]) / rate, session_t[ci]


def test_times_rows_is_the_numpy_form_bit_for_bit():
    rng = np.random.default_rng(9)
    n_chan, k, P, rate = 11, 50, 6, 50.0
    counter_t = rng.integers(0, 10**9, size=n_chan).astype(np.int64)
    arrival_t = rng.uniform(0.0, 1e5, size=n_chan)
    anchor_u_t = rng.integers(0, 10**6, size=n_chan).astype(np.int64)
    session_t = rng.integers(0, 5, size=n_chan).astype(np.int64)
    ci = rng.integers(0, n_chan, size=k).astype(np.int64)
    u = anchor_u_t[ci] + rng.integers(-3, 5000, size=k)
    for rate_ in (rate, 285.7, 3.0):
        want = _times_numpy(ci, u, counter_t, arrival_t, anchor_u_t, session_t, P, rate_)
        idx, t, sess = np.empty((k, P), dtype=np.int64), np.empty((k, P)), np.empty(k, dtype=np.int64)
        _times_rows(ci, u, counter_t, arrival_t, anchor_u_t, session_t, P, rate_, idx, t, sess)
        assert np.array_equal(idx, want[0]) and np.array_equal(sess, want[2])
        assert np.array_equal(t.view(np.int64), want[1].view(np.int64))
