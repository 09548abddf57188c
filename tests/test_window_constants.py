"""Each ``window`` noise constant enters the estimate as :mod:`wsnmocap.hybrid.window` says (issue 12).

``window_noise``, ``window_spread``, ``window_tau``, ``window_acc`` and
``window_mag`` set the noise R of the two mean directions; R weighs them against
the prior P in the MAP correction δ. The first test states R and the MAP problem
in plain NumPy/SciPy, independently of the kernel, and checks the kernel's δ and
its posterior variances against them (Gauss–Newton's steps, and the minimum), at the defaults and with each constant
doubled and halved (a constant the kernel ignored, or read at the wrong place,
fails it). The scenario tests show what each term is for, on samples where it
is the only one that can tell. Quaternions: scalar first, sensor→ENU.
"""

import numpy as np
import pytest
from scipy.optimize import minimize

from wsnmocap import frames
from wsnmocap import quaternion as qt
from wsnmocap.hybrid import RecoverySettings
from wsnmocap.hybrid import window as W
from wsnmocap.metrics import orientation_error

from rotation_scenes import smooth_turn  # tests/rotation_scenes.py, one home for the turn

DT = 0.02
G = 9.81
M = 48.0
DIP = np.radians(65.0)
UP = frames.gravity_reference(g=G)
NORTH = frames.magnetic_reference(DIP, magnitude=M)
CONSTANTS = ("window_noise", "window_spread", "window_tau", "window_acc", "window_mag")


def rotating(n, push=0.0, mag_scale=1.0, mag_tilt=0.0, seed=0):
    """A turning sensor; ``push`` m/s² of 2 Hz body acceleration, the field scaled by ``mag_scale`` and turned
    ``mag_tilt`` rad about east (a disturbed |mag| and dip). Exact gyro (rad/s), truth (N, 4)."""
    q, gyr = smooth_turn(n, DT)
    t = np.arange(1, n + 1) * DT  # the samples' times
    rng = np.random.default_rng(seed)
    body = push * np.sin(2 * np.pi * 2.0 * t[:, None] + rng.uniform(0, 2 * np.pi, 3)) * rng.uniform(0.5, 1.0, 3)
    acc = qt.rotate(qt.conjugate(q), UP + body)
    field = mag_scale * qt.rotate(qt.from_axis_angle([1.0, 0.0, 0.0], mag_tilt), NORTH)
    return q, gyr, acc, qt.rotate(qt.conjugate(q), np.tile(field, (n, 1)))


def run_window(q_start, gyr, acc, mag, p_tilt, p_head, wp, steps):
    """A window opened with prediction ``q_start`` and prior P (rad²), fed ``steps`` samples; (outputs, carry)."""
    wc = np.zeros(W.W_SIZE)
    W.window_start(wc, q_start, p_tilt, p_head)
    out = np.empty((steps, 4))
    for k in range(steps):
        W.window_update(wc, gyr[k], acc[k], mag[k], DT, wp, G, M, DIP, k == 0, out[k])
    return out, wc


def reference_noise(q_start, gyr, acc, mag, steps, s: RecoverySettings):
    """R_a, R_m (rad²) and the mean unit up/north directions in q_base's frame, from the module docstring's formulas."""
    qb = q_start.copy()
    sa, saa, deva, sm, devm = np.zeros(3), 0.0, 0.0, np.zeros(3), 0.0
    for k in range(steps):
        if k > 0:
            qb = qt.normalize(qt.multiply(qb, qt.from_rotvec(gyr[k] * DT)))
        a, m = acc[k], mag[k]
        sa += qt.rotate(qb, a)
        saa += a @ a
        deva += abs(np.linalg.norm(a) / G - 1.0)
        sm += qt.rotate(qb, m / np.linalg.norm(m))
        devm += abs(np.linalg.norm(m) / M - 1.0)
    n = steps
    big_t = (steps - 1) * DT
    ev = (1.0 + big_t / s.window_tau) ** 2
    mean_a = sa / n
    rel_var = (saa / n - mean_a @ mean_a) / (mean_a @ mean_a)
    r_a = (s.window_noise**2 + s.window_spread**2 * rel_var + (s.window_acc * deva / n) ** 2) / ev
    ua, um = sa / np.linalg.norm(sa), sm / np.linalg.norm(sm)
    dip_means = np.arcsin(-ua @ um)
    dip_dev = max(0.0, abs(dip_means - DIP) - 2.0 * np.sqrt(r_a))
    spread_m = 2.0 * (1.0 - np.linalg.norm(sm) / n)
    r_m = (s.window_noise**2 + s.window_spread**2 * spread_m + (s.window_mag * (devm / n + dip_dev)) ** 2) / ev
    return r_a, r_m, ua, um, qb


def gauss_newton(p_t, p_h, r_a, r_m, ua, um, d, iterations=2):
    """Gauss–Newton on the MAP cost from δ = ``d``: (δ, posterior tilt and heading variances of the last step)."""
    north = NORTH / M
    p_inv = np.diag([1 / p_t, 1 / p_t, 1 / p_h])
    for _ in range(iterations):
        u, v = qt.rotate(qt.from_rotvec(d), ua), qt.rotate(qt.from_rotvec(d), um)
        a = p_inv + (np.eye(3) - np.outer(u, u)) / r_a + (np.eye(3) - np.outer(v, v)) / r_m
        b = -p_inv @ d + np.cross(u, [0.0, 0.0, 1.0]) / r_a + np.cross(v, north) / r_m
        inv = np.linalg.inv(a)
        d = d + inv @ b
    return d, 0.5 * (inv[0, 0] + inv[1, 1]), inv[2, 2]


def map_correction(p_t, p_h, r_a, r_m, ua, um, start):
    """argmin |δ|²_P⁻¹ + |exp(δ)·u_a − up|²/R_a + |exp(δ)·u_m − north|²/R_m, by SciPy."""
    north = NORTH / M

    def cost(d):
        return ((d[0] ** 2 + d[1] ** 2) / p_t + d[2] ** 2 / p_h + np.sum((qt.rotate(qt.from_rotvec(d), ua) - [0, 0, 1]) ** 2) / r_a
                + np.sum((qt.rotate(qt.from_rotvec(d), um) - north) ** 2) / r_m)

    return minimize(cost, start, method="BFGS", options={"gtol": 1e-12}).x


def disturbed_case():
    """Shaken (3 m/s²), the field 8 % strong and its dip 4° off, a prediction 20° off: every term of R is non-zero."""
    q, gyr, acc, mag = rotating(60, push=3.0, mag_scale=1.08, mag_tilt=np.radians(4.0))
    start = qt.multiply(qt.from_rotvec(np.radians(20.0) * np.array([0.6, -0.64, 0.48])), q[0])
    return q, gyr, acc, mag, start


@pytest.mark.parametrize("change", [None] + [(c, f) for c in CONSTANTS for f in (0.5, 2.0)],
                         ids=["defaults"] + [f"{c}x{f}" for c in CONSTANTS for f in (0.5, 2.0)])
def test_the_correction_is_the_map_estimate_of_the_documented_noise_model(change):
    """After 40 samples the kernel's δ and posterior variances are those of Gauss–Newton on the MAP cost with R
    from the formulas (and δ within 0.1° of the cost's minimum, by SciPy); each constant halved or doubled moves
    the variances by over 1 % here (the scenario sees every term)."""
    q, gyr, acc, mag, start = disturbed_case()
    s = RecoverySettings(window_smooth=0.0, **({} if change is None else {change[0]: getattr(RecoverySettings(), change[0]) * change[1]}))
    steps = 40
    p_t, p_h = 0.05, 0.08
    _, wc = run_window(start, gyr, acc, mag, p_t, p_h, s.window_params(), steps)
    _, wc_prev = run_window(start, gyr, acc, mag, p_t, p_h, s.window_params(), steps - 1)
    r_a, r_m, ua, um, qb = reference_noise(start, gyr, acc, mag, steps, s)
    np.testing.assert_allclose(wc[W.W_QB:W.W_QB + 4], qb, atol=1e-12)
    # The last sample's two Gauss–Newton steps from the previous δ, on the documented normal equations.
    d, post_t, post_h = gauss_newton(p_t, p_h, r_a, r_m, ua, um, wc_prev[W.W_D:W.W_D + 3])
    np.testing.assert_allclose(wc[W.W_D:W.W_D + 3], d, atol=1e-10)
    np.testing.assert_allclose([wc[W.W_POST_T], wc[W.W_POST_H]], [post_t, post_h], rtol=1e-9)
    # Gauss–Newton follows the MAP correction, sample after sample, to well under a degree.
    assert np.linalg.norm(d - map_correction(p_t, p_h, r_a, r_m, ua, um, d)) < 2e-3
    if change is not None:
        base = RecoverySettings(window_smooth=0.0)
        _, wc0 = run_window(start, gyr, acc, mag, p_t, p_h, base.window_params(), steps)
        assert abs(wc[W.W_POST_T] / wc0[W.W_POST_T] - 1.0) + abs(wc[W.W_POST_H] / wc0[W.W_POST_H] - 1.0) > 0.01


def first_error(gyr, acc, mag, q, start, p, steps, **kw):
    out, _ = run_window(start, gyr, acc, mag, p, p, RecoverySettings(window_smooth=0.0, **kw).window_params(), steps)
    return np.degrees(orientation_error(out, q[:steps]).total)


def test_window_tau_and_noise_set_how_fast_the_means_overrule_a_confident_prior():
    """Clean samples and a prior of 1° against a prediction 10° off about the vertical: R = noise²/(1 + T/tau)²
    for both means, and the linearised MAP step (heading coupled to the tilt about north through the field's
    dip) gives the error at every T. Checked at the defaults and with tau or noise doubled (which slows it)."""
    q, gyr, acc, mag = rotating(150)
    start = qt.multiply(qt.from_axis_angle([0.0, 0.0, 1.0], np.radians(10.0)), q[0])
    p = np.radians(1.0) ** 2
    c, s_ = np.cos(DIP), np.sin(DIP)
    d = RecoverySettings()
    halves = []
    for kw in ({}, {"window_tau": 2 * d.window_tau}, {"window_noise": 2 * d.window_noise}):
        tau, noise = kw.get("window_tau", d.window_tau), kw.get("window_noise", d.window_noise)
        r = noise**2 / (1.0 + np.arange(150) * DT / tau) ** 2
        want = []
        for rk in r:  # tilt about north (y) and heading (z); acc sees the first, mag both
            f = np.linalg.solve([[1 / p + 1 / rk + s_**2 / rk, c * s_ / rk], [c * s_ / rk, 1 / p + c**2 / rk]],
                                [s_ * c / rk, c**2 / rk])
            want.append(10.0 * np.hypot(1.0 - f[1], f[0]))
        err = first_error(gyr, acc, mag, q, start, p, 150, **kw)
        np.testing.assert_allclose(err, want, atol=0.15, err_msg=str(kw))
        halves.append(np.argmax(err < 5.0))
    assert halves[1] > 1.6 * halves[0] and halves[2] > 1.6 * halves[0]


def test_window_acc_keeps_taps_from_tilting_the_estimate():
    """A resting sensor tapped hard (every fourth sample 2.5 g along one axis) right after a gap: the taps'
    mean is not gravity, only |acc| shows it, and window_acc lets the prior hold the tilt; without it the
    estimate tilts toward the taps."""
    n = 60
    q = np.tile(qt.from_axis_angle([1.0, 0.0, 0.0], np.radians(10.0)), (n, 1))
    body = np.zeros((n, 3))
    body[::4, 0] = 2.5 * G
    acc = qt.rotate(qt.conjugate(q), UP + body)
    mag = qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1)))
    gyr = np.zeros((n, 3))
    start = qt.multiply(qt.from_axis_angle([1.0, 0.0, 0.0], np.radians(3.0)), q[0])
    with_acc = first_error(gyr, acc, mag, q, start, np.radians(5.0) ** 2, n)
    without = first_error(gyr, acc, mag, q, start, np.radians(5.0) ** 2, n, window_acc=0.0)
    assert without[-1] > 10.0 and with_acc[-1] < 0.5 * without[-1]


def test_window_mag_keeps_a_disturbed_field_from_turning_the_heading():
    """The field 30 % strong and turned 15° about north (its dip 4° off, its heading 29°) after a gap whose
    prediction is right: only |mag| and the dip show the disturbance. window_mag keeps the heading near the
    prediction for the first fraction of a second; without it the estimate turns at once. (The term falls with
    the evidence like the rest, so a disturbance that lasts wins after seconds.)"""
    q, gyr, acc, _ = rotating(100)
    field = 1.3 * qt.rotate(qt.from_axis_angle([0.0, 1.0, 0.0], np.radians(15.0)), NORTH)
    mag = qt.rotate(qt.conjugate(q), np.tile(field, (100, 1)))
    p = np.radians(5.0) ** 2
    with_mag = first_error(gyr, acc, mag, q, q[0], p, 100)
    without = first_error(gyr, acc, mag, q, q[0], p, 100, window_mag=0.0)
    assert without[10] > 15.0 and with_mag[10] < 0.3 * without[10]
    assert with_mag[99] > 20.0


def test_window_spread_distrusts_a_shaken_mean_early_on():
    """Strong shaking (6 m/s²) after a gap with a good prediction (1° off, prior 3°): the spread of the rotated
    acc vectors shows the mean is not yet gravity, so the first 0.3 s stay near the prediction; without the
    spread term the early means (up to tens of degrees off) pull the estimate off."""
    q, gyr, acc, mag = rotating(40, push=6.0, seed=3)
    start = qt.multiply(qt.from_axis_angle([1.0, 0.0, 0.0], np.radians(1.0)), q[0])
    p = np.radians(3.0) ** 2
    with_spread = first_error(gyr, acc, mag, q, start, p, 15)
    without = first_error(gyr, acc, mag, q, start, p, 15, window_spread=0.0, window_acc=0.0)
    only_acc_off = first_error(gyr, acc, mag, q, start, p, 15, window_acc=0.0)
    assert without.max() > 3.0 and only_acc_off.max() < 0.6 * without.max()
    assert with_spread.max() < 0.6 * without.max()
