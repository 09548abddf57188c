"""The ``window`` strategy's evidence (wsnmocap.hybrid.window), checked against its stated formulas (mutation review).

Mutations that left tests/test_hybrid_window.py and tests/test_hybrid_hard_iron.py green: the sum of
``|acc|²`` not kept (the acc spread term of ``R_a`` then always 0), and the carried magnet's field taken
off every mag sample instead of only where that brings ``|mag|`` nearer the earth's field. The window is
fed with zero gyro from the identity, so ``q_base`` stays the identity and the rotated samples are the
samples themselves; the expected values are computed here with NumPy from the module docstring.
"""

import numpy as np
import pytest

from wsnmocap.hybrid import RecoverySettings
from wsnmocap.hybrid import window as W

DT = 0.02
G = 9.81
M_REF = 48.0
DIP = np.radians(65.0)
NORTH = M_REF * np.array([0.0, np.cos(DIP), -np.sin(DIP)])


def _fed(acc, mag, offset=None, p=0.02):
    """A window opened at the identity (prior ``p`` rad² on tilt and heading), fed these samples with zero gyro."""
    wp = RecoverySettings().window_params()
    wc = np.zeros(W.W_SIZE)
    W.window_start(wc, np.array([1.0, 0.0, 0.0, 0.0]), p, p)
    if offset is not None:
        W.window_set_offset(wc, *offset)
    out = np.empty(4)
    for k in range(len(acc)):
        W.window_update(wc, np.zeros(3), acc[k], mag[k], DT, wp, G, M_REF, DIP, k == 0, out)
    return wc, wp


def _samples(n=40, seed=0):
    rng = np.random.default_rng(seed)
    acc = np.array([0.3, -0.2, G]) + rng.normal(0.0, 1.5, (n, 3))  # body acceleration: a wide spread
    mag = NORTH + rng.normal(0.0, 3.0, (n, 3))
    return acc, mag


def test_the_noise_of_the_mean_up_direction_is_the_stated_formula():
    """``R_a = (noise² + spread²·s_a² + (acc·d_a)²) / (1 + T/tau)²`` with ``s_a²`` the variance of the acc
    vectors over their mean's square norm and ``d_a`` the mean ``| |acc|/g − 1 |``."""
    acc, mag = _samples()
    wc, wp = _fed(acc, mag)
    n = len(acc)
    mean = acc.mean(axis=0)
    s_a2 = ((acc ** 2).sum(axis=1).mean() - mean @ mean) / (mean @ mean)
    d_a = np.abs(np.linalg.norm(acc, axis=1) / G - 1.0).mean()
    ev = (1.0 + (n - 1) * DT / wp[W.WP_TAU]) ** 2
    expect = (wp[W.WP_NOISE] ** 2 + wp[W.WP_SPREAD] ** 2 * s_a2 + (wp[W.WP_ACC] * d_a) ** 2) / ev
    w_a, w_m, use_a, use_m, _, _ = W._noises(wc, wp, DIP)
    r_a = 1.0 / w_a
    assert use_a and use_m
    assert s_a2 > 0.01  # the spread term matters here
    assert r_a == pytest.approx(expect, rel=1e-9)


def test_the_carried_field_is_taken_off_only_where_it_brings_mag_nearer_the_earths():
    """Half the samples carry the magnet (+b), half do not (it was taken off): the window's mag sum is of
    ``m − b`` for the first and of ``m`` for the others, each as a unit direction."""
    acc, mag = _samples(n=30, seed=1)
    b = np.array([60.0, 0.0, 0.0])  # across the earth field: |m + b| and |m − b| are both about 77 µT
    carried = mag.copy()
    carried[:15] += b
    wc, _ = _fed(acc, carried, offset=b)
    clean = mag / np.linalg.norm(mag, axis=1)[:, None]
    assert np.allclose(wc[W.W_SM:W.W_SM + 3], clean.sum(axis=0), rtol=0, atol=1e-12)
    assert np.allclose(wc[W.W_B:W.W_B + 3], b)


def test_a_gap_before_any_usable_sample_leaves_the_learned_field_finite():
    """Samples without a usable magnetometer reading add nothing to what :mod:`.hard_iron` learns, so a gap can
    close a run that has no samples; its (empty) normal equations must add nothing, not 0/0. Mutation: the
    empty-run test ``n <= 0`` became ``n < 0`` (NaN then stayed in the sums for the rest of the session, so a
    magnet found later could never be taken off)."""
    from test_hybrid_hard_iron import B, turning
    from wsnmocap.hybrid import hard_iron as H

    hc = np.zeros(H.I_SIZE)
    _, gyr, field, _ = turning(n=400)
    for k in range(5):
        H.iron_add(hc, 0, *gyr[k], np.nan, np.nan, np.nan, DT, 10.0)  # mag missing: not learned from
    H.iron_gap(hc, 0)
    H.iron_gap(hc, 0)  # two gaps in a row: the second closes an empty run too
    for k in range(5, 400):
        H.iron_add(hc, 0, *gyr[k], *(field[k] + B), DT, 10.0)
    a = H.iron_normal(hc, 0, 1e-3)
    assert np.all(np.isfinite(hc)) and np.all(np.isfinite(a))
    b = np.linalg.solve([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]], a[6:9])
    np.testing.assert_allclose(b, B, atol=0.5)
