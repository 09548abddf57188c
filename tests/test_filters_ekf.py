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


def rotation_step(gyr, dt):
    """``exp(ω·dt/2)`` with numpy's sin and cos."""
    rotvec = gyr * dt
    angle = np.linalg.norm(rotvec)
    if angle > 1e-12:
        return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * rotvec / angle])
    return np.concatenate([[1.0], rotvec / 2])


def kalman_update(q, p, z, big_h, r):
    """Earth-frame error update, Joseph form: returns ``(normalise([1, δθ/2] ⊗ q), P)``; ``r`` is the noise covariance."""
    s = big_h @ p @ big_h.T + r
    k = p @ big_h.T @ np.linalg.inv(s)
    q = qt.multiply(np.concatenate([[1.0], k @ z / 2]), q)
    a = np.eye(3) - k @ big_h
    return q / np.linalg.norm(q), a @ p @ a.T + k @ r @ k.T


TILT_H = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
HEADING_H = np.array([[0.0, 0.0, 1.0]])


def reference_step(q, p, gyr, acc, mag, dt, gyr_noise, acc_noise, mag_noise, use_mag):
    """One step of the kernel's model in matrix form, the corrections applied one after the other: the new (q, P)."""
    q = qt.multiply(q, rotation_step(gyr, dt))
    p = p + (gyr_noise * dt) ** 2 * np.eye(3)
    a = unit_or_none(acc)
    if a is not None:
        z = (qt.to_matrix(q) @ a)[:2]
        q, p = kalman_update(q, p, z, TILT_H, acc_noise**2 * np.eye(2))
        m = unit_or_none(mag)
        if use_mag and m is not None:
            e = qt.to_matrix(q) @ m
            eh2 = e[0] ** 2 + e[1] ** 2
            q, p = kalman_update(q, p, np.array([np.arctan2(e[0], e[1])]), HEADING_H, np.array([[mag_noise**2 / eh2]]))
    return q, (p + p.T) / 2


def body_frame_imu_step(q, p, gyr, acc, dt, gyr_noise, acc_noise):
    """The body-frame form (``q_true = q ⊗ [1, δθ/2]``, ``F = R(ω·dt)ᵀ``, 3-D update with ``H = [h×]``), IMU only."""
    delta = rotation_step(gyr, dt)
    q = qt.multiply(q, delta)
    f = qt.to_matrix(delta).T
    p = f @ p @ f.T + (gyr_noise * dt) ** 2 * np.eye(3)
    a = unit_or_none(acc)
    if a is not None:
        h = qt.to_matrix(q).T @ UP
        big_h = skew(h)
        s = big_h @ p @ big_h.T + acc_noise**2 * np.eye(3)
        k = p @ big_h.T @ np.linalg.inv(s)
        q = qt.multiply(q, np.concatenate([[1.0], k @ (a - h) / 2]))
        q = q / np.linalg.norm(q)
        a_ = np.eye(3) - k @ big_h
        p = a_ @ p @ a_.T + acc_noise**2 * k @ k.T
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
    np.testing.assert_allclose(q, qt.multiply(q0, qt.from_rotvec(g * dt)), atol=1e-15)
    # Earth-frame error: the prediction only adds the gyro's noise (F = I).
    np.testing.assert_array_equal(p, p0 + (0.05 * dt) ** 2 * np.eye(3))


def test_prediction_is_the_exact_rotation_on_both_sides_of_the_series_threshold():
    """The kernel's ``exp`` (Taylor series below |ω·dt/2|² = 0.01, sin/cos above) is numpy's to a few ulps."""
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    # Half-angles from 1e-9 to 0.5 rad, many of them just below and above the threshold at 0.1 rad.
    half = np.concatenate([10.0 ** rng.uniform(-9, -0.3, 200), 0.1 * (1 + rng.uniform(-1e-3, 1e-3, 200))])
    dt = 0.01
    for axis, h in zip(axes, half):
        gyr = axis * (2 * h / dt)
        q, _, _ = kernel_step(np.array([1.0, 0, 0, 0]), np.eye(3), gyr, np.full(3, np.nan), np.zeros(3), dt,
                              (0.05, 0.15, 0.3), True)
        np.testing.assert_allclose(q, np.concatenate([[np.cos(h)], np.sin(h) * axis]), rtol=0, atol=4.5e-16)


@pytest.mark.parametrize("seed", [0, 1])
def test_imu_step_is_the_body_frame_step_in_other_coordinates(seed):
    """Without the magnetometer one step of the earth-frame filter is one of the body-frame filter.

    Same q, and ``P_earth = R P_body Rᵀ`` with R of the predicted q (the point where
    both linearise; afterwards each keeps its P in its own frame, so free runs part at
    second order). Independent of the kernel's model statement: the body-frame
    reference propagates P with ``F = R(ω·dt)ᵀ`` and runs the 3-D update with ``H = [h×]``.
    """
    n, noises = 2000, (0.05, 0.15, 0.3)
    gyr, acc, mag, dt = random_rows(n, seed + 30)
    rng = np.random.default_rng(seed)
    q = qt.from_rotvec(rng.normal(0, 1.5, 3))
    basis = qt.to_matrix(qt.from_rotvec(rng.normal(0, 1, 3)))
    p_body = basis @ np.diag([1e-2, 3e-3, 5e-4]) @ basis.T
    for k in range(n):
        r = qt.to_matrix(q)
        q_k, p_k, _ = kernel_step(q, r @ p_body @ r.T, gyr[k], acc[k], mag[k], dt[k], noises, False)
        r_pred = qt.to_matrix(qt.multiply(q, rotation_step(gyr[k], dt[k])))
        q, p_body = body_frame_imu_step(q, p_body, gyr[k], acc[k], dt[k], noises[0], noises[1])
        np.testing.assert_allclose(q_k, q, rtol=0, atol=TOL, err_msg=f"q at sample {k}")
        p_earth = r_pred @ p_body @ r_pred.T
        np.testing.assert_allclose(p_k, p_earth, rtol=0, atol=TOL * np.abs(p_earth).max(), err_msg=f"P at sample {k}")


def up_in_body(q):
    """The earth vertical seen in the sensor frame: the estimate's inclination (``Rᵀ·up``)."""
    return np.einsum("nji,j->ni", qt.to_matrix(q), UP)


def test_magnetometer_never_tilts_the_estimate():
    """Heading-only update: with an isotropic P0, the inclination is the IMU variant's whatever the field says.

    The field here is disturbed at random (direction and strength change every sample).
    """
    gyr, acc, mag, dt = random_rows(3000, 11)
    mag = np.random.default_rng(12).normal(0.0, 40.0, mag.shape)
    q0 = qt.from_rotvec([0.5, -0.8, 2.0])
    marg = EKF(q0=q0).run(gyr, acc, mag, dt=dt).q
    imu = EKF(use_mag=False, q0=q0).run(gyr, acc, mag, dt=dt).q
    np.testing.assert_allclose(up_in_body(marg), up_in_body(imu), rtol=0, atol=1e-12)
    # ... while the heading is not the IMU variant's (the update does act).
    assert np.max(np.abs(marg - imu)) > 0.1


def test_heading_update_known_answer():
    """Level, at rest, yawed by α from the truth: the heading update turns by ``2·atan(g·ψ/2)`` about the vertical.

    ``ψ = −α`` (the field's heading in the estimate's earth frame), ``g = c / (c + σ_m²/cos² dip)``
    the scalar gain, and ``[1, δθ/2]`` (normalised) turns by ``2·atan(|δθ|/2)``.
    """
    alpha, dip, dt, noises = 0.7, np.radians(60.0), 0.01, (0.05, 0.15, 0.3)
    q0 = qt.from_rotvec([0.0, 0.0, alpha])
    p0 = np.diag([1e-3, 1e-3, 4e-2])
    field = 45.0 * np.array([0.0, np.cos(dip), -np.sin(dip)])
    q, p, _ = kernel_step(q0, p0, np.zeros(3), 9.81 * UP, field, dt, noises, True)
    c = 4e-2 + (noises[0] * dt) ** 2
    g = c / (c + noises[2] ** 2 / np.cos(dip) ** 2)
    np.testing.assert_allclose(q, qt.from_rotvec([0.0, 0.0, alpha - 2 * np.arctan(g * alpha / 2)]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(p[2, 2], c * (1 - g), rtol=1e-14)
    # The level reading moves nothing, but it still informs: the tilt variance drops to pt·r/(pt + r).
    pt, ra = 1e-3 + (noises[0] * dt) ** 2, noises[1] ** 2
    np.testing.assert_allclose(p[:2, :2], pt * ra / (pt + ra) * np.eye(2), rtol=1e-14, atol=0)
    np.testing.assert_array_equal(p[:2, 2], 0.0)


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
