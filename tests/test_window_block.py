"""A Madgwick window's rows in blocks (``window_recovery._window_block``) give bit for bit what the loop gives row by
row.

Inside an open window nothing in a row but the window's estimate depends on the solved correction δ, so the
loop computes each block's δ-independent part first (vectorised, in ``window_recovery``) and then the δ
recursion. The same helpers in the same
order: every output and both carries must equal the row-by-row loop's (``rows`` omitted: no blocks, as the bank
calls it) for any block length, with lost rows, bad rows, windows that close by ``window_tmax`` inside a block,
``window_every`` schedules and chunked calls.
Quaternions: scalar first, sensor→ENU.
"""

import numpy as np
import pytest

from wsnmocap.filters import layout
from wsnmocap.hybrid import LossTolerantEstimator, RecoverySettings
from wsnmocap.hybrid import kernel
from wsnmocap.hybrid import window_recovery as WR
from wsnmocap.hybrid.strategy import GATED
from wsnmocap.loss import parse_profile

from rotation_scenes import smooth_turn  # tests/rotation_scenes.py

DT = 0.02


def inputs(n, seed):
    """A turning node with noise, a magnet near it for a while, a few bad rows and seeded bursty loss."""
    from wsnmocap import frames
    from wsnmocap import quaternion as qt

    q, gyr = smooth_turn(n, DT)
    rng = np.random.default_rng(seed)
    up = frames.gravity_reference(g=9.81)
    north = frames.magnetic_reference(np.radians(65.0), magnitude=48.0)
    acc = qt.rotate(qt.conjugate(q), np.tile(up, (n, 1))) + rng.normal(0, 0.3, (n, 3))
    mag = qt.rotate(qt.conjugate(q), np.tile(north, (n, 1))) + rng.normal(0, 1.0, (n, 3))
    gyr = gyr + rng.normal(0, 0.01, (n, 3))
    mag[n // 3:n // 2] += 25.0
    bad = rng.choice(n, 12, replace=False)
    mag[bad[:4]] = np.nan
    acc[bad[4:8]] = 0.0
    gyr[bad[8:]] = np.nan
    received = parse_profile("ge:p=0.03,r=0.25").sample(n, seed, samples_per_packet=1)
    return gyr, acc, mag, np.full(n, DT), received


def run(strategy, settings, data, rows, chunks=None):
    """``LossTolerantEstimator.run`` with the loop given the scratch ``rows`` (None: no blocks)."""
    est = LossTolerantEstimator("madgwick", strategy, settings=settings)

    def recover(g, a, m, d, rec, q_s, out_q, in_gap, lam, mu):
        f = est.filter
        args = (f.kind, est.flags | GATED, f._state, f._params, est._settings_vector(), est._carry, est._wcarry,
                est._wvector, g, a, m, d, rec, q_s, out_q, in_gap, lam, mu, f._params.copy(), np.empty((1, 4)))
        kernel._recovery_rows(*args) if rows is None else kernel._recovery_rows(*args, rows)

    est._recover = recover
    gyr, acc, mag, dt, received = data
    if chunks is None:
        res = [est.run(gyr, acc, mag, dt=dt, received=received)]
    else:
        cut = np.concatenate(([0], np.sort(np.random.default_rng(1).choice(np.arange(1, len(dt)), chunks, replace=False)),
                              [len(dt)]))
        res = [est.run(gyr[i:j], acc[i:j], mag[i:j], dt=dt[i:j], received=received[i:j]) for i, j in zip(cut, cut[1:])]
    out = tuple(np.concatenate([getattr(r, f) for r in res]) for f in ("q", "in_gap", "lam", "mu"))
    return out + (est._carry.copy(), est._wcarry.copy())


def same(x, y):
    return all(np.array_equal(a, b, equal_nan=True) for a, b in zip(x, y))


SETTINGS = [{}, {"window_tmax": 0.3}, {"window_every": 0.06}, {"window_smooth": 0.0}, {"gap_output": "predict"}]


def block_scratch():
    return np.full(WR.WB_SCRATCH, np.nan)


@pytest.mark.parametrize("strategy", ["interp+window", "window"])
@pytest.mark.parametrize("overrides", SETTINGS)
@pytest.mark.parametrize("seed", [1, 5])
def test_blocks_equal_rows(strategy, overrides, seed):
    data = inputs(1500, seed=len(overrides) + seed)
    settings = RecoverySettings(**overrides)
    ref = run(strategy, settings, data, None)
    rows = block_scratch()
    got = run(strategy, settings, data, rows)
    assert np.isfinite(rows[:WR.WB_AFTER]).any(), "the blocks did not run"
    assert same(ref, got)


def test_blocks_equal_rows_in_chunks_and_the_estimator_uses_them():
    data = inputs(2000, seed=9)
    settings = RecoverySettings(window_tmax=0.5)
    ref = run("interp+window", settings, data, None)
    assert same(ref, run("interp+window", settings, data, block_scratch(), chunks=40))
    # The estimator's own call (the scratch _recovery_loop allocates) and a chunked one: the same outputs.
    gyr, acc, mag, dt, received = data
    est = LossTolerantEstimator("madgwick", "interp+window", settings=settings)
    assert WR.window_blocks(layout.MADGWICK, est.flags | GATED), "the estimator's strategy would run no blocks"
    r = est.run(gyr, acc, mag, dt=dt, received=received)
    assert same(ref[:4], (r.q, r.in_gap, r.lam, r.mu))
    assert np.array_equal(ref[4], est._carry) and np.array_equal(ref[5], est._wcarry)
