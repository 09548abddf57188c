"""The compiled EKF kernel against a plain-numpy statement of the same equations.

``ekf_kernel`` writes the 3×3 algebra out on scalars for speed; ``reference_step``
below is the matrix form from its docstring, written for clarity. One algorithm,
two implementations: they must agree sample by sample to round-off, and the
kernel must keep q unit and P symmetric positive definite.
Quaternions are Hamilton, scalar first, sensor→ENU.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import quaternion as qt
from wsnmocap.filters import EKF
from wsnmocap.filters import layout
from wsnmocap.filters.ekf_kernel import ekf_update

UP = np.array([0.0, 0.0, 1.0])
TOL = 1e-12


# ----------------------------------------------------------------------------- reference
def skew(v):
    """``[v×]``, so that ``skew(v) @ u == np.cross(v, u)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def unit_or_none(v):
    """``v / |v|``, or None when the norm is zero or not finite (the row is unusable)."""
    n = np.linalg.norm(v)
    return v / n if np.isfinite(n) and n > 0.0 else None


def vector_update(q, p, meas, h, r):
    """Kalman update of q and P for a unit measurement ``meas`` predicted as ``h`` (noise r·I)."""
    big_h = skew(h)
    s = big_h @ p @ big_h.T + r * np.eye(3)
    k = p @ big_h.T @ np.linalg.inv(s)
    dtheta = k @ (meas - h)
    q = qt.multiply(q, np.concatenate([[1.0], dtheta / 2]))
    q = q / np.linalg.norm(q)
    a = np.eye(3) - k @ big_h
    return q, a @ p @ a.T + r * k @ k.T


def reference_step(q, p, gyr, acc, mag, dt, gyr_noise, acc_noise, mag_noise, use_mag):
    """One EKF step in matrix form: returns the new (q, P)."""
    rotvec = gyr * dt
    angle = np.linalg.norm(rotvec)
    if angle > 1e-12:
        delta = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * rotvec / angle])
    else:
        delta = np.concatenate([[1.0], rotvec / 2])
    q = qt.multiply(q, delta)
    f = qt.to_matrix(delta).T
    p = f @ p @ f.T + (gyr_noise * dt) ** 2 * np.eye(3)
    a = unit_or_none(acc)
    if a is not None:
        q, p = vector_update(q, p, a, qt.to_matrix(q).T @ UP, acc_noise**2)
        m = unit_or_none(mag)
        if use_mag and m is not None:
            r = qt.to_matrix(q)
            m_earth = r @ m
            b = np.array([0.0, np.hypot(m_earth[0], m_earth[1]), m_earth[2]])
            q, p = vector_update(q, p, m, r.T @ b, mag_noise**2)
    return q, (p + p.T) / 2


# ----------------------------------------------------------------------------- data
def random_rows(n, seed):
    """Noisy 9-axis rows with NaN acc rows, NaN mag rows, partial-NaN and zero rows mixed in."""
    rng = np.random.default_rng(seed)
    gyr = rng.normal(0.0, 1.5, (n, 3))
    acc = rng.normal(0.0, 2.0, (n, 3)) + [0.0, 0.0, 9.81]
    mag = rng.normal(0.0, 8.0, (n, 3)) + [0.0, 24.0, -41.0]
    dt = rng.uniform(0.002, 0.05, n)
    acc[rng.random(n) < 0.08] = np.nan
    mag[rng.random(n) < 0.12] = np.nan
    acc[rng.random(n) < 0.02, 1] = np.nan
    mag[rng.random(n) < 0.02, 2] = np.nan
    acc[rng.random(n) < 0.01] = 0.0
    mag[rng.random(n) < 0.01] = 0.0
    # A few fast rows and a few near-zero rates exercise both branches of the exponential map.
    gyr[rng.random(n) < 0.02] *= 20.0
    gyr[rng.random(n) < 0.02] = 1e-11
    return gyr, acc, mag, dt


def kernel_step(q, p, g, a, m, dt, noises, use_mag):
    state = np.zeros(layout.STATE_SIZE)
    state[layout.Q] = q
    state[layout.COV] = p.ravel()
    ekf_update(state, g[0], g[1], g[2], a[0], a[1], a[2], m[0], m[1], m[2], dt, *noises, use_mag)
    return state[layout.Q].copy(), state[layout.COV].reshape(3, 3).copy(), state


def assert_spd(p):
    np.testing.assert_array_equal(p, p.T)
    assert np.linalg.eigvalsh(p).min() > 0.0


CASES = [
    # (noises gyr, acc, mag), use_mag, initial_std, seed
    ((0.05, 0.15, 0.3), True, 0.1, 0),
    ((0.05, 0.15, 0.3), False, 0.1, 1),
    ((0.01, 0.05, 0.1), True, 1.0, 2),
    ((0.5, 1.0, 2.0), True, 0.01, 3),
]


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("noises,use_mag,initial_std,seed", CASES)
def test_one_step_matches_the_matrix_form_from_the_reference_state(noises, use_mag, initial_std, seed):
    """Each sample: the kernel started from the reference's state lands on the reference's next state."""
    n = 3000
    gyr, acc, mag, dt = random_rows(n, seed)
    q = qt.from_rotvec(np.random.default_rng(seed + 100).normal(0, 1.5, 3))
    p = initial_std**2 * np.eye(3)
    for k in range(n):
        q_new, p_new = reference_step(q, p, gyr[k], acc[k], mag[k], dt[k], *noises, use_mag)
        q_k, p_k, state = kernel_step(q, p, gyr[k], acc[k], mag[k], dt[k], noises, use_mag)
        np.testing.assert_allclose(q_k, q_new, rtol=0, atol=TOL, err_msg=f"q at sample {k}")
        np.testing.assert_allclose(p_k, p_new, rtol=TOL, atol=TOL * np.abs(p_new).max(), err_msg=f"P at sample {k}")
        assert np.all(state[layout.BIAS] == 0.0), "the EKF must not touch the bias slot"
        assert_spd(p_k)
        q, p = q_new, p_new


@pytest.mark.parametrize("noises,use_mag,initial_std,seed", CASES)
def test_batch_run_tracks_the_reference_trajectory(noises, use_mag, initial_std, seed):
    """Free running over thousands of samples (EKF.run, the compiled batch loop) stays on the reference."""
    n = 3000
    gyr, acc, mag, dt = random_rows(n, seed + 10)
    q0 = qt.from_rotvec(np.random.default_rng(seed + 200).normal(0, 1.5, 3))
    f = EKF(*noises, initial_std=initial_std, use_mag=use_mag, q0=q0)
    out = f.run(gyr, acc, mag, dt=dt)
    assert out.updated.all()
    q, p = q0, initial_std**2 * np.eye(3)
    for k in range(n):
        q, p = reference_step(q, p, gyr[k], acc[k], mag[k], dt[k], *noises, use_mag)
        np.testing.assert_allclose(out.q[k], q, rtol=0, atol=TOL, err_msg=f"q at sample {k}")
    np.testing.assert_allclose(f.covariance, p, rtol=TOL, atol=TOL * np.abs(p).max())
    assert_spd(f.covariance)
    np.testing.assert_allclose(np.linalg.norm(out.q, axis=1), 1.0, atol=1e-14)


def test_imu_variant_equals_marg_with_every_mag_row_missing():
    gyr, acc, mag, dt = random_rows(500, 7)
    q0 = qt.from_rotvec([0.4, -0.2, 1.0])
    imu = EKF(use_mag=False, q0=q0).run(gyr, acc, mag, dt=dt).q
    no_mag = EKF(q0=q0).run(gyr, acc, np.full_like(mag, np.nan), dt=dt).q
    np.testing.assert_array_equal(imu, no_mag)


def test_missing_acc_row_is_a_pure_prediction_and_skips_the_magnetometer():
    q0 = qt.from_rotvec([0.3, 0.1, -0.7])
    p0 = np.diag([1e-3, 2e-3, 3e-3])
    g, dt = np.array([0.4, -1.0, 0.2]), 0.01
    q, p, _ = kernel_step(q0, p0, g, np.full(3, np.nan), np.array([0.0, 20.0, -40.0]), dt, (0.05, 0.15, 0.3), True)
    delta = qt.from_rotvec(g * dt)
    np.testing.assert_allclose(q, qt.multiply(q0, delta), atol=1e-15)
    f = qt.to_matrix(delta).T
    np.testing.assert_allclose(p, f @ p0 @ f.T + (0.05 * dt) ** 2 * np.eye(3), atol=1e-18)


def finite_floats(**kw):
    return st.floats(allow_nan=False, allow_infinity=False, **kw)


@st.composite
def states(draw):
    """A unit q and an SPD P with eigenvalues from 1e-12 to 1e2 rad² along a random basis."""
    q = np.array(draw(st.lists(finite_floats(min_value=-1, max_value=1), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    basis = qt.to_matrix(qt.from_rotvec(draw(st.lists(finite_floats(min_value=-4, max_value=4), min_size=3, max_size=3))))
    eig = 10.0 ** np.array(draw(st.lists(finite_floats(min_value=-12, max_value=2), min_size=3, max_size=3)))
    p = basis @ np.diag(eig) @ basis.T
    return q / np.linalg.norm(q), (p + p.T) / 2


vec3 = st.lists(finite_floats(), min_size=3, max_size=3).map(np.array)
small_vec3 = st.lists(finite_floats(min_value=-1e3, max_value=1e3), min_size=3, max_size=3).map(np.array)
noise = finite_floats(min_value=1e-4, max_value=1e2)


@settings(max_examples=300, deadline=None)
@given(
    state=states(),
    gyr=st.one_of(vec3, small_vec3),
    acc=st.one_of(vec3, small_vec3),
    mag=st.one_of(vec3, small_vec3),
    dt=finite_floats(min_value=0.0, max_value=0.1, exclude_min=True),
    noises=st.tuples(noise, noise, noise),
    use_mag=st.booleans(),
)
def test_finite_inputs_never_give_a_non_finite_state(state, gyr, acc, mag, dt, noises, use_mag):
    """Any finite sample (however absurd) leaves q finite and unit, P finite, symmetric, not indefinite."""
    q0, p0 = state
    q, p, _ = kernel_step(q0, p0, gyr, acc, mag, dt, noises, use_mag)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(p))
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_array_equal(p, p.T)
    eig = np.linalg.eigvalsh(p)
    assert eig.min() >= -1e-12 * max(eig.max(), 1e-300)


def test_noise_variance_underflowing_to_zero_skips_the_update_instead_of_raising():
    """σ² = 0 in floating point with P = 0 makes S singular: nothing to fuse, q is the gyro integral."""
    gyr, acc, mag, dt = random_rows(200, 5)
    q0 = qt.from_rotvec([0.2, 0.5, -0.3])
    f = EKF(1e-200, 1e-200, 1e-200, initial_std=1e-200, q0=q0)
    out = f.run(gyr, acc, mag, dt=dt).q
    expected = q0
    for k in range(len(gyr)):
        expected = qt.multiply(expected, qt.from_rotvec(gyr[k] * dt[k]))
        np.testing.assert_allclose(out[k], expected, atol=1e-13)
    np.testing.assert_array_equal(f.covariance, np.zeros((3, 3)))
