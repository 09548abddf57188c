"""Single-frame accelerometer + magnetometer orientation estimators (wsnmocap.estimators).

Conventions under test: quaternions Hamilton, scalar first, unit, ``w >= 0``,
rotating sensor vectors into the earth frame; an accelerometer at rest measures
the specific force (+g up), so noise-free data for an orientation ``q`` are
``acc = rotate(q*, g_ref)`` and ``mag = rotate(q*, m_ref)``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from ahrs.filters import FQA, QUEST, TRIAD, Davenport
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from wsnmocap import estimators as est
from wsnmocap import frames
from wsnmocap import quaternion as qt

G = 9.81
FIELD = 50.0
FRAMES = frames.FRAMES
METHODS = est.METHODS
WAHBA = ("quest", "svd", "davenport")
EXACT_GRAVITY = ("triad", "fqa")

HALF = np.sqrt(0.5)
# Orientations where some method has a branch or a singularity: identity, half
# turns about every axis (QUEST's 180° singularity, TRIAD's "acc points down"),
# ±90° pitch (FQA's gimbal lock), and 90° turns.
SPECIAL_QUATS = [
    (1, 0, 0, 0),
    (0, 1, 0, 0),
    (0, 0, 1, 0),
    (0, 0, 0, 1),
    (0, HALF, HALF, 0),
    (0, HALF, 0, HALF),
    (0, 0, HALF, HALF),
    (HALF, 0, HALF, 0),
    (HALF, 0, -HALF, 0),
    (HALF, HALF, 0, 0),
    (HALF, 0, 0, HALF),
    (0.5, 0.5, 0.5, 0.5),
    (0.5, -0.5, 0.5, -0.5),
    (1e-9, 1, 0, 0),
    (1e-9, 0, 0.6, 0.8),
]

deg = np.deg2rad


def synthesize(q, dip, frame="ENU", acc_scale=G, mag_scale=FIELD):
    """Noise-free sensor readings of orientation(s) ``q`` (sensor to ``frame``); ``dip`` may be per row."""
    q = np.asarray(q, dtype=float)
    dip = np.asarray(dip, dtype=float)
    g_ref = frames.gravity_reference(frame) * acc_scale
    if dip.ndim == 0:
        m_ref = frames.magnetic_reference(float(dip), frame) * mag_scale
    else:
        m_ref = np.array([frames.magnetic_reference(d, frame) for d in dip]) * mag_scale
    qc = qt.conjugate(q)
    return qt.rotate(qc, g_ref), qt.rotate(qc, m_ref)


def noisy_case(n, seed, frame="ENU", dip=deg(60.0), noise=0.01):
    """Random orientations with white noise of ``noise`` × magnitude on every axis."""
    rng = np.random.default_rng(seed)
    q = qt.canonical(Rotation.random(n, random_state=seed).as_quat(scalar_first=True))
    acc, mag = synthesize(q, dip, frame)
    acc = acc + noise * G * rng.standard_normal(acc.shape)
    mag = mag + noise * FIELD * rng.standard_normal(mag.shape)
    return q, acc, mag


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def assert_unit_canonical(q):
    assert np.all(np.abs(np.linalg.norm(q, axis=-1) - 1.0) < 1e-12)
    assert np.all(q[..., 0] >= 0.0)


# ---------------------------------------------------------------- strategies
def _quat_from_floats(c):
    v = np.array(c, dtype=float)
    return v / np.linalg.norm(v)


quats = st.one_of(
    st.sampled_from(SPECIAL_QUATS).map(_quat_from_floats),
    st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4)
    .filter(lambda c: np.linalg.norm(c) > 1e-3)
    .map(_quat_from_floats),
)
dips = st.floats(-deg(80.0), deg(80.0), exclude_min=True, exclude_max=True)
scales = st.floats(1e-6, 1e6)


# ------------------------------------------------------------ noise-free recovery
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(q=quats, dip=dips, frame=st.sampled_from(FRAMES), acc_scale=scales, mag_scale=scales)
def test_every_method_recovers_the_orientation_from_noise_free_data(q, dip, frame, acc_scale, mag_scale):
    """Each method returns q to 1e-8 rad, any frame, any scale, with the sample's own or the true dip."""
    acc, mag = synthesize(q, dip, frame, acc_scale, mag_scale)
    for method in METHODS:
        for d in (None, dip):
            got = est.estimate(acc, mag, method=method, frame=frame, dip=d)
            assert got.shape == (4,)
            assert_unit_canonical(got)
            err = qt.angle_between(got, q)
            assert err < 1e-8, (method, d, err)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frame=st.sampled_from(FRAMES))
def test_batches_with_a_different_dip_per_row_are_recovered_with_dip_none(seed, frame):
    """Vectorised path: 300 random orientations, each row with its own dip, ``dip=None``."""
    rng = np.random.default_rng(seed)
    n = 300
    q = qt.canonical(Rotation.random(n, random_state=rng).as_quat(scalar_first=True))
    dip_rows = rng.uniform(-deg(80.0), deg(80.0), n)
    acc, mag = synthesize(q, dip_rows, frame)
    acc *= rng.uniform(0.1, 10.0, (n, 1))
    mag *= rng.uniform(0.1, 10.0, (n, 1))
    for method in METHODS:
        got = est.estimate(acc, mag, method=method, frame=frame)
        assert got.shape == (n, 4)
        assert_unit_canonical(got)
        assert np.max(qt.angle_between(got, q)) < 1e-8, method


@pytest.mark.parametrize("method", METHODS)
def test_known_answers(method):
    """Hand-built readings: level sensor, sensor x pointing north, upside down, NED identity."""
    f = getattr(est, method)

    def check(got, expected):
        # angle_between: a half turn has w = 0, where q and -q are both canonical.
        assert qt.angle_between(got, np.asarray(expected, dtype=float)) < 1e-12

    # Level, axes aligned with ENU; field 30 µT north, 40 µT down.
    check(f([0.0, 0.0, G], [0.0, 30.0, -40.0]), [1, 0, 0, 0])
    # Sensor x along north, y west, z up: a +90° turn about up in ENU.
    check(f([0.0, 0.0, G], [30.0, 0.0, -40.0]), [HALF, 0, 0, HALF])
    # Upside down by a half turn about east (sensor x): sensor z points down, y south.
    check(f([0.0, 0.0, -G], [0.0, -30.0, 40.0]), [0, 1, 0, 0])
    # Sensor aligned with NED: specific force -z, field north and down.
    acc_ned, mag_ned = [0.0, 0.0, -G], [30.0, 0.0, 40.0]
    check(f(acc_ned, mag_ned, frame="NED"), [1, 0, 0, 0])
    check(f(acc_ned, mag_ned), frames.frame_rotation("NED", "ENU"))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("frame", ["NED", "NWU"])
def test_frames_agree_with_frames_convert(method, frame):
    """The estimate in NED/NWU is the ENU estimate re-expressed by frames.convert (noisy data)."""
    _, acc, mag = noisy_case(200, seed=7)
    for dip in (None, deg(60.0)):
        enu = est.estimate(acc, mag, method, frame="ENU", dip=dip)
        other = est.estimate(acc, mag, method, frame=frame, dip=dip)
        assert np.max(qt.angle_between(other, frames.convert(enu, "ENU", frame))) < 1e-10


def test_method_names_and_per_method_functions():
    assert set(METHODS) == {"triad", "quest", "svd", "fqa", "davenport"}
    _, acc, mag = noisy_case(50, seed=3)
    for method in METHODS:
        a = est.estimate(acc, mag, method=method.upper(), dip=deg(60.0), weights=(2.0, 1.0))
        kw = {"weights": (2.0, 1.0)} if method in WAHBA else {}
        b = getattr(est, method)(acc, mag, dip=deg(60.0), **kw)
        np.testing.assert_array_equal(a, b)


# -------------------------------------------------------------- degenerate rows
def _with_bad_rows(acc, mag):
    """Insert degenerate rows; returns new arrays and the bad-row indices."""
    a0, m0 = acc[0].copy(), mag[0].copy()
    perp = unit(np.cross(a0, [0.3, -0.5, 0.8]))
    bad = [
        (np.zeros(3), m0),  # zero acc
        (a0, np.zeros(3)),  # zero mag
        (a0, 3.0 * a0),  # parallel
        (a0, -2.0 * a0),  # antiparallel
        (a0, unit(a0) + 1e-7 * perp),  # parallel within 1e-7 rad, below PARALLEL_SIN_TOL
        (np.array([np.nan, 0.0, 1.0]), m0),
        (a0, np.array([0.0, np.inf, 1.0])),
        (np.array([-np.inf, 0.0, 1.0]), m0),
        (a0, np.array([np.nan, np.nan, np.nan])),
    ]
    n = len(acc) + len(bad)
    idx = np.linspace(0, n - 1, len(bad)).astype(int)
    keep = np.setdiff1d(np.arange(n), idx)
    acc2 = np.empty((n, 3))
    mag2 = np.empty((n, 3))
    acc2[keep], mag2[keep] = acc, mag
    for k, (a, m) in zip(idx, bad):
        acc2[k], mag2[k] = a, m
    return acc2, mag2, idx, keep


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dip", [None, deg(60.0)])
def test_degenerate_rows_are_nan_and_leave_other_rows_untouched(method, dip):
    _, acc, mag = noisy_case(40, seed=11)
    acc2, mag2, bad, keep = _with_bad_rows(acc, mag)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # neither numpy nor the kernels may complain
        got = est.estimate(acc2, mag2, method=method, dip=dip)
        clean = est.estimate(acc, mag, method=method, dip=dip)
    assert np.all(np.isnan(got[bad]))
    mask = est.valid_mask(got)
    assert mask.dtype == bool and mask.shape == (len(acc2),)
    np.testing.assert_array_equal(np.flatnonzero(~mask), bad)
    np.testing.assert_array_equal(got[keep], clean)


@pytest.mark.parametrize("method", METHODS)
def test_single_degenerate_row_and_extreme_scales(method):
    q = est.estimate([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], method=method)
    assert q.shape == (4,) and np.all(np.isnan(q)) and not est.valid_mask(q)
    empty = est.estimate(np.zeros((0, 3)), np.zeros((0, 3)), method=method)
    assert empty.shape == (0, 4) and est.valid_mask(empty).shape == (0,)
    # Only directions count: scales near the float limits neither under- nor overflow.
    _, acc, mag = noisy_case(20, seed=5)
    ref = est.estimate(acc, mag, method=method, dip=deg(60.0))
    for sa, sm in [(1e-300, 1e300), (1e300, 1e-300), (1e-8, 1e8)]:
        got = est.estimate(acc * sa, mag * sm, method=method, dip=deg(60.0))
        assert np.max(qt.angle_between(got, ref)) < 1e-12
    # Just above the parallel tolerance the row is still valid and right.
    a = np.array([0.0, 0.0, 1.0])
    s = 3.0 * est.PARALLEL_SIN_TOL
    m = np.array([0.0, s, np.sqrt(1.0 - s * s)])
    assert est.valid_mask(est.estimate(a, m, method=method))


def test_valid_mask_rule():
    q = np.array([[1.0, 0, 0, 0], [np.nan, 0, 0, 0], [0, 0, np.inf, 0], [0.5, 0.5, 0.5, 0.5]])
    np.testing.assert_array_equal(est.valid_mask(q), [True, False, False, True])
    assert est.valid_mask(q[0]) and not est.valid_mask(q[1])
    with pytest.raises(ValueError, match="q"):
        est.valid_mask(np.zeros((3, 3)))


# ------------------------------------------------------------------- bad input
GOOD_ACC = np.array([[0.0, 0.0, G], [0.0, 1.0, G]])
GOOD_MAG = np.array([[0.0, 30.0, -40.0], [0.0, 30.0, -40.0]])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"acc": np.zeros((2, 2))}, "acc"),
        ({"acc": np.zeros((2, 3, 1))}, "acc"),
        ({"mag": np.zeros((2, 4))}, "mag"),
        ({"mag": GOOD_MAG[:1]}, "acc and mag"),
        ({"acc": GOOD_ACC[0]}, "acc and mag"),
        ({"acc": [["a", "b", "c"]] * 2}, "acc"),
        ({"method": "madgwick"}, "triad, quest, svd, fqa, davenport"),
        ({"method": None}, "triad, quest, svd, fqa, davenport"),
        ({"frame": "XYZ"}, "frame"),
        ({"dip": np.pi / 2}, "dip"),
        ({"dip": np.nan}, "dip"),
        ({"dip": "steep"}, "dip"),
        ({"weights": (1.0, 0.0)}, "weights"),
        ({"weights": (1.0, -1.0)}, "weights"),
        ({"weights": (1.0, np.nan)}, "weights"),
        ({"weights": (1.0, 2.0, 3.0)}, "weights"),
    ],
)
@pytest.mark.parametrize("method", METHODS)
def test_bad_arguments_raise_value_error_naming_them(kwargs, match, method):
    args = {"acc": GOOD_ACC, "mag": GOOD_MAG, "method": method}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        est.estimate(**args)


# -------------------------------------------------------- cross-checks with ahrs
def test_triad_matches_ahrs_triad():
    """ahrs.filters.TRIAD with explicit ENU references equals ours (noisy data, fixed dip).

    ahrs' TRIAD returns the *earth-to-sensor* matrix ``A`` (``w = A v``) and its
    quaternion, so ours is ``Aᵀ`` / the conjugate. Deviations found in ahrs
    0.4.0: its default first reference is gravity *down* (``[0, 0, -1]`` in ENU,
    ``[0, 0, 1]`` in NED), i.e. it expects the accelerometer to read gravity,
    not the specific force — with real accelerometer data the defaults give an
    upside-down answer, hence explicit ``v1``/``v2`` here; and a float dip for
    ``v2``, documented, is refused by its own argument check.
    """
    dip = deg(60.0)
    _, acc, mag = noisy_case(200, seed=21)
    v1, v2 = frames.gravity_reference("ENU"), frames.magnetic_reference(dip, "ENU")
    ours = est.triad(acc, mag, dip=dip)
    a_mat = TRIAD(w1=acc, w2=mag, v1=v1, v2=v2, frame="ENU").A
    np.testing.assert_allclose(qt.to_matrix(ours), np.transpose(a_mat, (0, 2, 1)), atol=1e-12)
    a_q = TRIAD(w1=acc, w2=mag, v1=v1, v2=v2, frame="ENU", representation="quaternion").A
    assert np.max(qt.angle_between(qt.conjugate(a_q), ours)) < 1e-9


def test_quest_matches_ahrs_quest():
    """ahrs.filters.QUEST, given our ENU field reference, equals ours (noisy data, fixed dip).

    ahrs' QUEST has its gravity reference fixed at ``[0, 0, 1]`` (up in ENU) and
    returns the sensor-to-earth quaternion, scalar first — no conjugation
    needed. Deviations found in ahrs 0.4.0: it forms ``adj(S)`` as
    ``det(S)·inv(S)`` and so raises ``LinAlgError`` whenever ``S = B + Bᵀ`` is
    singular — for noise-free data at the identity orientation and at half
    turns about the axes, which ours handles (see the known-answer and special
    orientation tests); it has no sequential rotations for ~180°, so rows within
    1° of a half turn are left out; its Newton start is Σw, so weights are
    passed summing to 1 as ours are internally.
    """
    dip = deg(60.0)
    q, acc, mag = noisy_case(200, seed=22)
    ref = frames.magnetic_reference(dip, "ENU")
    w = (0.7, 0.3)
    ours = est.quest(acc, mag, dip=dip, weights=w)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        theirs = QUEST(acc, mag, weights=np.array(w), magnetic_dip=ref).Q
    away = qt.as_axis_angle(ours)[1] < np.pi - deg(1.0)
    assert away.sum() > 150
    assert np.max(qt.angle_between(theirs[away], ours[away])) < 1e-9


def test_davenport_matches_ahrs_davenport_in_nwu():
    """ahrs.filters.Davenport equals ours in NWU (noisy data, fixed dip).

    ahrs' Davenport uses ``g_ref = [0, 0, +g]`` (up) and
    ``m_ref = [cos d, 0, sin d]``; with ``d = -dip`` that is exactly our NWU
    reference pair (x north, z up, field dipping below the horizon). It returns
    sensor-to-earth quaternions, scalar first, of arbitrary sign (compared as
    rotations). Deviation: ahrs does not normalise acc and mag, so its
    effective weights are ``w·|acc|·g`` and ``w·|mag|``; we pass unit vectors
    and ``gravity=1`` to pose the same problem.
    """
    dip = deg(60.0)
    _, acc, mag = noisy_case(200, seed=23, frame="NWU")
    w = (0.6, 0.4)
    ours = est.davenport(acc, mag, frame="NWU", dip=dip, weights=w)
    theirs = Davenport(unit(acc), unit(mag), weights=np.array(w), magnetic_dip=-np.rad2deg(dip), gravity=1.0).Q
    assert np.max(qt.angle_between(np.real(theirs), ours)) < 1e-9


def test_fqa_matches_ahrs_fqa_in_ned():
    """ahrs.filters.FQA equals ours in NED (noisy data).

    ahrs' FQA, like the paper, is NED with the accelerometer reading
    ``[0, 0, -1]`` when level (specific force up) and returns sensor-to-earth
    quaternions, scalar first. Deviations found in ahrs 0.4.0: a zero
    accelerometer returns the identity instead of an invalid marker, and its
    ``sign(sin)·sqrt((1 − cos)/2)`` half angles yield a zero quaternion (and a
    ``ValueError``) at exactly 180° azimuth, e.g. acc ``[0, 0, -1]``, mag
    ``[-1, 0, 0]``; ours returns ``[0, 0, 0, 1]`` there (checked below).
    """
    dip = deg(60.0)
    _, acc, mag = noisy_case(200, seed=24, frame="NED")
    ours = est.fqa(acc, mag, frame="NED", dip=dip)
    theirs = FQA(acc, mag, mag_ref=frames.magnetic_reference(dip, "NED")).Q
    assert np.max(qt.angle_between(theirs, ours)) < 1e-9
    np.testing.assert_allclose(est.fqa([0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], frame="NED"), [0, 0, 0, 1], atol=1e-15)


def test_svd_matches_scipy_align_vectors():
    """ahrs has no SVD (Markley 1988) method, so scipy's Wahba solver is the oracle.

    ``Rotation.align_vectors(a, b, weights)`` minimises ``Σ w |a − R b|²``; with
    ``a`` the earth references and ``b`` the unit measurements, ``R`` is the
    sensor-to-earth rotation.
    """
    dip = deg(60.0)
    _, acc, mag = noisy_case(100, seed=25)
    w = (0.8, 0.2)
    ours = est.svd(acc, mag, dip=dip, weights=w)
    refs = np.array([frames.gravity_reference("ENU"), frames.magnetic_reference(dip, "ENU")])
    for i in range(len(acc)):
        rot, _ = Rotation.align_vectors(refs, np.array([unit(acc[i]), unit(mag[i])]), weights=w)
        assert qt.angle_between(rot.as_quat(scalar_first=True), ours[i]) < 1e-9


# --------------------------------------------------------------- noisy behaviour
def test_noisy_data_families_agree_and_differ_as_they_should():
    """With a fixed dip: Wahba solvers coincide, TRIAD = FQA, the two families differ a little."""
    dip = deg(60.0)
    q, acc, mag = noisy_case(500, seed=31, noise=0.01)
    res = {m: est.estimate(acc, mag, m, dip=dip) for m in METHODS}
    for m in METHODS:
        # Each is a plausible estimate of the truth (1 % noise → well under 0.1 rad).
        assert np.max(qt.angle_between(res[m], q)) < 0.1, m
    for m in WAHBA[1:]:
        assert np.max(qt.angle_between(res[m], res["quest"])) < 1e-9, m
    assert np.max(qt.angle_between(res["fqa"], res["triad"])) < 1e-10
    diff = qt.angle_between(res["triad"], res["quest"])
    assert np.max(diff) < 0.05
    assert np.median(diff) > 1e-4  # TRIAD is not QUEST

    # TRIAD (and FQA) trust the accelerometer: the estimated gravity is the measured one.
    up = frames.gravity_reference("ENU")
    for m in EXACT_GRAVITY:
        assert np.max(np.linalg.norm(qt.rotate(res[m], unit(acc)) - up, axis=1)) < 1e-12
    # QUEST spreads the misfit over both vectors.
    assert np.median(np.linalg.norm(qt.rotate(res["quest"], unit(acc)) - up, axis=1)) > 1e-4


def test_weights_move_the_wahba_solution_between_the_sensors():
    dip = deg(60.0)
    _, acc, mag = noisy_case(200, seed=32, noise=0.01)
    up = frames.gravity_reference("ENU")
    m_ref = frames.magnetic_reference(dip, "ENU")
    triad = est.triad(acc, mag)
    for m in WAHBA:
        trust_acc = est.estimate(acc, mag, m, dip=dip, weights=(1.0, 1e-6))
        assert np.max(qt.angle_between(trust_acc, triad)) < 1e-6, m
        trust_mag = est.estimate(acc, mag, m, dip=dip, weights=(1e-6, 1.0))
        assert np.max(np.linalg.norm(qt.rotate(trust_mag, unit(mag)) - m_ref, axis=1)) < 1e-6, m
        # Only the ratio of the weights matters.
        np.testing.assert_allclose(
            est.estimate(acc, mag, m, dip=dip, weights=(3.0, 1.0)),
            est.estimate(acc, mag, m, dip=dip, weights=(0.75, 0.25)),
            atol=1e-14,
        )


def test_wahba_solution_has_the_lowest_loss():
    """QUEST's estimate beats TRIAD's and every small perturbation of itself on Wahba's loss."""
    dip = deg(60.0)
    w = np.array([0.5, 0.5])
    _, acc, mag = noisy_case(100, seed=33, noise=0.02)
    refs = np.array([frames.gravity_reference("ENU"), frames.magnetic_reference(dip, "ENU")])

    def loss(q):
        return w[0] * np.sum((refs[0] - qt.rotate(q, unit(acc))) ** 2, axis=-1) + w[1] * np.sum(
            (refs[1] - qt.rotate(q, unit(mag))) ** 2, axis=-1
        )

    best = est.quest(acc, mag, dip=dip, weights=w)
    assert np.all(loss(best) <= loss(est.triad(acc, mag)) + 1e-15)
    rng = np.random.default_rng(0)
    for _ in range(10):
        nudge = qt.from_rotvec(1e-4 * rng.standard_normal((len(acc), 3)))
        assert np.all(loss(best) <= loss(qt.multiply(nudge, best)) + 1e-15)


def test_own_dip_makes_all_methods_coincide_even_with_noise():
    """``dip=None`` poses a consistent problem: every method maps both measured directions exactly."""
    _, acc, mag = noisy_case(300, seed=34, noise=0.02)
    res = {m: est.estimate(acc, mag, m) for m in METHODS}
    for m in METHODS:
        assert np.max(qt.angle_between(res[m], res["triad"])) < 1e-9, m
