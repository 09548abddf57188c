"""EKF kernel guarantees the reference-matching tests leave open (session-8 mutation review).

tests/test_filters_ekf.py holds the kernel against a numpy matrix form on ordinary
inputs. Three documented guarantees sit outside those inputs: the Joseph form keeps P
positive definite where the cheaper ``P − K H P`` loses it to rounding; the prediction's
noise is capped at π² rad² (an absurd gyro noise cannot make P infinite, then NaN); and
a rotation too large to square still gives a finite unit quaternion.
Quaternions are Hamilton, scalar first, sensor→ENU; P in rad² (earth-frame error).
"""

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.filters import layout
from wsnmocap.filters.ekf_kernel import ekf_update

NAN3 = (np.nan, np.nan, np.nan)


def step(q, p, g, a, m, dt, noises, use_mag=True):
    state = np.zeros(layout.STATE_SIZE)
    state[layout.Q] = q
    state[layout.COV] = np.asarray(p, dtype=float).ravel()
    ekf_update(state, g[0], g[1], g[2], a[0], a[1], a[2], m[0], m[1], m[2], dt, *noises, use_mag)
    return state[layout.Q].copy(), state[layout.COV].reshape(3, 3).copy()


def test_an_update_from_an_ill_conditioned_covariance_keeps_it_positive_definite():
    """P with eigenvalues over ten decades (positive definite in float64) and measurement noise down to 1e-5:
    after one tilt + heading update P is still positive definite. The textbook ``P − K H P`` is the same update in
    exact arithmetic but gives negative eigenvalues (as large as P's largest) in about 1 of 2,000 of these cases."""
    rng = np.random.default_rng(1)
    worst = np.inf
    for case in range(20000):
        q = rng.normal(size=4)
        basis = qt.to_matrix(qt.from_rotvec(rng.normal(size=3)))
        p = basis @ np.diag(10.0 ** rng.uniform(-10, 0, 3)) @ basis.T
        p = 0.5 * (p + p.T)
        assert np.linalg.eigvalsh(p).min() > 0.0  # the starting point is positive definite as stored
        noises = (0.0, 10.0 ** rng.uniform(-5, -1), 10.0 ** rng.uniform(-5, -1))
        _, p1 = step(q / np.linalg.norm(q), p, rng.normal(0, 0.1, 3), rng.normal(size=3), rng.normal(size=3),
                     0.01, noises)
        np.testing.assert_array_equal(p1, p1.T)
        eig = np.linalg.eigvalsh(p1)
        worst = min(worst, eig.min() / eig.max())
        assert eig.min() > 0.0, f"case {case}: eigenvalues {eig}"
    assert worst < 1e-6  # the cases reach near-singular posteriors: the stress is real


def test_the_prediction_noise_is_capped_at_pi_squared_so_an_absurd_gyro_noise_keeps_p_finite():
    """A prediction adds min((σ_g·dt)², π²) to P's diagonal: beyond π² rad² the attitude is unknown anyway, and
    (σ_g·dt)² = inf would make P infinite and the next update NaN."""
    q0 = qt.from_rotvec([0.3, -0.2, 0.4])
    p0 = np.diag([0.01, 0.02, 0.03])
    for sigma, added in ((2.0, (2.0 * 0.01) ** 2), (1e3, np.pi**2), (1e200, np.pi**2)):
        q, p = step(q0, p0, (0.1, 0.2, 0.3), NAN3, NAN3, 0.01, (sigma, 0.1, 0.1))  # no acc: a prediction only
        np.testing.assert_allclose(np.diag(p) - np.diag(p0), added, rtol=1e-12)
        np.testing.assert_array_equal(p - np.diag(np.diag(p)), 0.0)
        # And the update after it stays finite.
        q, p = step(q, p, (0.1, 0.2, 0.3), (0.5, -0.3, 9.7), (20.0, 5.0, -40.0), 0.01, (sigma, 0.1, 0.1))
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(p))
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12


def test_a_rotation_too_large_to_square_gives_a_finite_unit_quaternion():
    """A corrupt gyro row (|ω·dt| beyond 1e150 rad, up to overflowing float64) still leaves q finite and unit."""
    q0 = qt.from_rotvec([0.3, -0.2, 0.4])
    for g, dt in (((1e200, 1e200, 0.0), 0.01), ((1e308, -1e308, 1e308), 10.0), ((0.0, 0.0, 1.7e308), 1.0)):
        for a in (NAN3, (0.5, -0.3, 9.7)):
            q, p = step(q0, np.eye(3) * 1e-3, g, a, NAN3, dt, (0.01, 0.1, 0.1))
            assert np.all(np.isfinite(q)) and np.all(np.isfinite(p)), (g, dt, a)
            assert abs(np.linalg.norm(q) - 1.0) < 1e-12, (g, dt, a)
