"""A magnet carried with the sensor (wsnmocap.hybrid.hard_iron), learned from gyro and mag, and its use by ``window``."""

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import LossTolerantEstimator, RecoverySettings
from wsnmocap.hybrid import hard_iron as H
from wsnmocap.hybrid import window as W
from wsnmocap.metrics import orientation_error

from hard_iron_scene import B, DT, NORTH, learn, turning  # tests/hard_iron_scene.py, shared with test_offline_magnet


def test_the_carried_field_is_found_from_turning_across_gaps():
    q, gyr, field, _ = turning()
    rec = np.ones(len(gyr), bool)
    for a in range(150, 1500, 200):
        rec[a:a + 24] = False  # a gap every 4 s breaks the gyro chain
    b = learn(gyr, field + B, rec, prior=1e-3)
    np.testing.assert_allclose(b[-1], B, atol=0.05)
    # The ridge (prior, s) shrinks the estimate toward 0 by about prior / (prior + evidence): a few % here.
    shrunk = learn(gyr, field + B, rec, prior=0.1)[-1]
    assert 0.9 * B[2] < shrunk[2] < 0.995 * B[2]
    # The same samples without a magnet: nothing to find.
    np.testing.assert_allclose(learn(gyr, field, rec)[-1], 0.0, atol=1e-6)


def test_without_turning_nothing_can_be_told_from_the_earth_field_and_the_offset_stays_zero():
    n = 500
    q = np.tile(qt.from_axis_angle([1.0, 0.0, 0.0], 0.4), (n, 1))
    mag = qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1))) + B
    b = learn(np.zeros((n, 3)), mag, np.ones(n, bool))
    np.testing.assert_allclose(b, 0.0, atol=1e-9)


def test_the_learned_field_fades_with_iron_tau_and_the_prior_pulls_toward_zero():
    q, gyr, field, _ = turning(2000)
    rec = np.ones(2000, bool)
    mag = field.copy()
    mag[:1000] += B  # the magnet is taken off after 20 s
    fast = learn(gyr, mag, rec, tau=2.0, prior=1e-3)
    slow = learn(gyr, mag, rec, tau=40.0, prior=1e-3)
    assert np.linalg.norm(fast[999] - B) < 0.1 and np.linalg.norm(fast[-1]) < 0.01
    assert np.linalg.norm(slow[-1]) > 10.0
    # A heavy prior (much more than the evidence) keeps the estimate near zero.
    assert np.linalg.norm(learn(gyr, mag, rec, prior=1e4)[999]) < 0.1 * np.linalg.norm(B)


def test_bad_rows_are_skipped():
    """A row whose gyro or step is not finite cannot move the tracker at all. (A row with a good gyro and no mag is
    a step the sensor turned through: it turns G and adds nothing, tests/test_hard_iron_missing_mag.py.)"""
    q, gyr, field, _ = turning(400)
    mag = field + B
    clean = learn(gyr, mag, np.ones(400, bool))[-1]
    hc = np.zeros(H.I_SIZE)
    for k in range(400):
        H.iron_add(hc, 0, *gyr[k], *mag[k], DT, 10.0)
        if k == 200:
            H.iron_add(hc, 0, np.nan, 0.0, 0.0, *mag[k], DT, 10.0)
            H.iron_add(hc, 0, *gyr[k], *mag[k], np.nan, 10.0)
            H.iron_add(hc, 0, *gyr[k], *mag[k], 0.0, 10.0)
    a = H.iron_normal(hc, 0, 0.1)
    got = np.linalg.solve([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]], a[6:9])
    np.testing.assert_allclose(got, clean, atol=1e-9)


@pytest.mark.parametrize("prior", [0.1, 1e5])
def test_the_window_takes_its_heading_from_the_field_without_the_magnet(prior):
    """A magnet put on the sensor after 5 s of turning, a gap 3 s later and another 3 s after that (held: the
    turn each missed is the error; gate_rate 3 rad/s: a weak prior). With the learned field removed (prior
    0.1 s) the window finds north; without it (a prior that keeps the offset at 0) the magnet leads it off."""
    q, gyr, field, acc = turning(1000)
    mag = field.copy()
    mag[250:] += B
    rec = np.ones(1000, bool)
    rec[400:450] = False
    rec[700:750] = False
    settings = RecoverySettings(window_iron_prior=prior, window_smooth=0.0, gate_rate=3.0)
    est = LossTolerantEstimator("madgwick", "window", settings=settings, filter_options={"beta": 0.0})
    err = np.degrees(orientation_error(est.run(gyr, acc, mag, dt=DT, received=rec).q, q).heading)
    assert err[749] > 50.0  # what the hold across the gap left
    if prior < 1.0:
        assert err[760:].max() < 12.0
    else:
        assert err[760:].max() > 80.0 and err[850:].min() > 20.0
    assert W.W_IRON + H.I_SIZE == W.W_SIZE
