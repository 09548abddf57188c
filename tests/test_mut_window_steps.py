"""Mutation review (session 10) of the window's cheaper steps (session 9): the Newton renormalisation's range.

tests/test_window_cheaper_steps.py checks ``renormalize_s`` beyond its range at 1 + 2·RENORM_EPS, a point that
moves with the constant: with RENORM_EPS raised from 1e-8 to 1e-2 the one Newton step (error 3e²/8 for
|n² − 1| = e) was taken for quaternions far from unit and the suite stayed green. Whatever the cut, the result
must be unit to rounding: this pins it where one step is exact to rounding. Two more of the window's session-9
lines no test reached: the prior's precision floor (1e-12 rad²) and mag left out without a dip reference.
"""

import numpy as np
import pytest

from wsnmocap.quaternion.kernels import normalize_s, renormalize_s


@pytest.mark.parametrize("e", [1e-12, 1e-9, 3e-9, 1e-7, 1e-6, 1e-4, 1e-3, 5e-3, -1e-7, -1e-4, -5e-3])
def test_renormalize_s_gives_a_unit_quaternion_to_rounding_for_any_norm_near_one(e):
    """|n² − 1| = e: one Newton step leaves (3/8)e² (under 1e-16 only for |e| < 1e-8), so beyond that the
    exact normalisation must be taken; either way the result is unit to a few units in the last place and is
    the direction of q."""
    rng = np.random.default_rng(int(abs(np.log10(abs(e))) * 10))
    for _ in range(200):
        q = rng.normal(size=4)
        q *= np.sqrt(1.0 + e) / np.linalg.norm(q)
        got = np.array(renormalize_s(*q))
        assert abs(np.dot(got, got) - 1.0) <= 8.9e-16, (e, q)
        np.testing.assert_allclose(got, np.array(normalize_s(*q)), rtol=0, atol=4.5e-16)


def _window(acc, mag, p, dip_ref):
    """A window opened at the identity (prior ``p`` rad² on tilt and heading), fed these samples with zero gyro
    and the dip reference ``dip_ref`` (rad); its state and last output."""
    from wsnmocap.hybrid import RecoverySettings
    from wsnmocap.hybrid import window as W

    from test_mut_window import DT, G, M_REF  # tests/test_mut_window.py

    wp = RecoverySettings().window_params()
    wc = np.zeros(W.W_SIZE)
    W.window_start(wc, np.array([1.0, 0.0, 0.0, 0.0]), p, p)
    out = np.empty(4)
    for k in range(len(acc)):
        W.window_update(wc, np.zeros(3), acc[k], mag[k], DT, wp, G, M_REF, dip_ref, k == 0, out)
    return wc, out


def _tilted_samples(n=30):
    from test_mut_window import G, NORTH  # tests/test_mut_window.py

    tilt = np.array([0.0, np.sin(0.05), np.cos(0.05)]) * G  # the sensor 0.05 rad from where q_base says
    return np.tile(tilt, (n, 1)), np.tile(NORTH, (n, 1))


def test_a_tiny_prior_scales_the_correction_down_in_proportion():
    """With a prior far below the measurements' noise the MAP correction is about P/R of the error: ten times
    smaller a prior, ten times smaller a correction, down to P = 1e-10 rad² (the precisions' floor is 1e-12 rad²).
    Mutation: the floor raised to 1e-6 rad² (both priors then the same), and the suite stayed green."""
    from wsnmocap.hybrid import window as W

    acc, mag = _tilted_samples()
    d = [np.linalg.norm(_window(acc, mag, p, np.radians(65.0))[0][W.W_D:W.W_D + 3]) for p in (1e-9, 1e-10)]
    assert d[0] > 0.0 and d[0] / d[1] == pytest.approx(10.0, rel=0.02)


def test_without_a_dip_reference_the_window_does_not_use_mag():
    """No dip reference yet (NaN): north is unknown, so mag is not used and the output stays finite (the tilt is
    corrected from acc alone). Mutation: mag used with a NaN reference (NaN north: a NaN correction)."""
    from wsnmocap.hybrid import RecoverySettings
    from wsnmocap.hybrid import window as W

    acc, mag = _tilted_samples()
    wc, out = _window(acc, mag, 0.02, np.nan)
    wp = RecoverySettings().window_params()
    assert not W._noises(wc, wp, np.nan)[3]
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(wc[W.W_D:W.W_D + 3]))
    assert np.linalg.norm(wc[W.W_D:W.W_D + 2]) > 0.01  # the tilt was corrected
