"""Tests for wsnmocap.resample: gyro integration exactness, anti-aliasing, SLERP truth, NaN and mask rules."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wsnmocap import quaternion as qt
from wsnmocap.io import BroadTrial, ImuRecording, broad_data_dir, load_broad_trial
from wsnmocap.resample import lowpass_interp, new_sample_times, resample_gyro, resample_trial, slerp_at

BROAD_RATE = 2000.0 / 7.0


def _integrate(q0, gyr, period):
    """Exact integration of piecewise-constant body rates: q <- q ⊗ exp(ω T / 2)."""
    out = np.empty((len(gyr), 4))
    q = np.asarray(q0, dtype=float)
    for k, w in enumerate(gyr):
        q = qt.multiply(q, qt.from_rotvec(w * period))
        out[k] = q
    return out


def _trial(n, rate, gyr, acc=None, mag=None, quat=None, movement=None):
    z = np.zeros((n, 3))
    return BroadTrial(
        name="synthetic",
        gyr=gyr,
        acc=z + [0, 0, 9.81] if acc is None else acc,
        mag=z + [0, 20, -40] if mag is None else mag,
        quat_ref=qt.identity(n) if quat is None else quat,
        pos=z,
        movement=np.ones(n, bool) if movement is None else movement,
        rate=rate,
    )


# ------------------------------------------------------------------ gyroscope
def test_constant_rate_rotation_is_kept_within_1e6_rad():
    n, w = 6000, np.array([0.3, -0.5, 0.8])
    t = np.arange(n) / BROAD_RATE
    q0 = qt.from_rotvec([0.2, 0.1, -0.3])
    truth = qt.multiply(q0, qt.from_rotvec(w[None] * t[:, None]))
    r = resample_trial(_trial(n, BROAD_RATE, np.tile(w, (n, 1)), quat=truth), 50.0)
    t_new = new_sample_times(t, 50.0)
    assert len(r) == len(t_new) and r.rate == 50.0
    np.testing.assert_allclose(r.gyr, np.tile(w, (len(r), 1)), atol=1e-12)
    expect = qt.multiply(q0, qt.from_rotvec(w[None] * t_new[:, None]))
    start = qt.multiply(q0, qt.from_rotvec(w * (t_new[0] - 0.02)))
    q_int = _integrate(start, r.gyr, 0.02)
    assert qt.angle_between(q_int, expect).max() < 1e-6
    # The SLERPed truth lies on the same constant-rate path.
    assert qt.angle_between(r.quat_ref, expect).max() < 1e-6


def test_linearly_varying_rate_keeps_the_integrated_rotation():
    n, rate, axis = 4000, BROAD_RATE, np.array([1.0, 2.0, -2.0]) / 3.0
    t = np.arange(n) / rate
    angle = lambda x: 0.4 * x + 0.15 * x**2  # rate 0.4 + 0.3 t rad/s  # noqa: E731
    edges = np.concatenate([[t[0] - 1 / rate], t])
    # Each original sample is the mean rate over its interval, as an integrating gyro gives it.
    gyr = ((angle(edges[1:]) - angle(edges[:-1])) * rate)[:, None] * axis
    t_new = new_sample_times(t, 50.0)
    g_new = resample_gyro(t, gyr, t_new, 50.0)
    # Integrated rotation at the new times: exact up to the original samples' own
    # resolution, which does not accumulate (at most 0.3 rad/s² * dt² / 8 = 5e-7 rad).
    q_int = _integrate(qt.from_rotvec(axis * angle(t_new[0] - 0.02)), g_new, 0.02)
    truth = qt.from_rotvec(angle(t_new)[:, None] * axis)
    assert qt.angle_between(q_int, truth).max() < 1e-6
    # Hence each new sample is the interval mean up to that resolution divided by T.
    mean = (angle(t_new) - angle(t_new - 0.02)) / 0.02
    np.testing.assert_allclose(g_new, mean[:, None] * axis, atol=5e-5)


def test_coning_motion_is_integrated_exactly():
    """Non-commuting rotations: the equivalent rate reproduces the orientation at every new time."""
    rate = 200.0
    n = 2000
    t = np.arange(n) / rate

    def truth(x):
        # A tilted axis precessing at 2 Hz: classic coning.
        return qt.multiply(qt.from_rotvec(np.c_[np.zeros_like(x), np.zeros_like(x), 2 * np.pi * 2 * x]),
                           qt.multiply(qt.from_rotvec([0.5, 0.0, 0.0]),
                                       qt.from_rotvec(np.c_[np.zeros_like(x), np.zeros_like(x), -2 * np.pi * 2 * x])))

    edges = np.concatenate([[t[0] - 1 / rate], t])
    q_e = truth(edges)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q_e[:-1]), q_e[1:])) * rate
    for new_rate in (40.0, 30.0):  # ratios 5 and 6.67
        t_new = new_sample_times(t, new_rate)
        g_new = resample_gyro(t, gyr, t_new, new_rate)
        q_int = _integrate(truth(np.array([t_new[0] - 1 / new_rate]))[0], g_new, 1 / new_rate)
        err = qt.angle_between(q_int, truth(t_new))
        # Exact wherever a new time is an original sample time; between those, off by at most the
        # original samples' own resolution (they hold one rate per interval), and that does not accumulate.
        on_grid = np.isclose((t_new * rate) % 1.0, 0.0, atol=1e-6) | np.isclose((t_new * rate) % 1.0, 1.0, atol=1e-6)
        assert on_grid.sum() >= len(t_new) // 3
        assert err[on_grid].max() < 1e-9
        assert err.max() < 5e-4
        assert err[-50:].max() < 1.5 * err[:50].max() + 1e-12


@settings(max_examples=20, deadline=None)
@given(
    old_rate=st.floats(20.0, 400.0),
    new_rate=st.floats(5.0, 600.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_integrating_new_samples_matches_the_original_integration(old_rate, new_rate, seed):
    rng = np.random.default_rng(seed)
    n = 200
    t = np.arange(n) / old_rate
    gyr = rng.normal(scale=2.0, size=(n, 3))
    try:
        t_new = new_sample_times(t, new_rate)
    except ValueError:
        return  # recording shorter than one new period
    g_new = resample_gyro(t, gyr, t_new, new_rate)
    # Independent evaluation of the original integration at any time s:
    # q(s) = q(t_{i-1}) ⊗ exp(ω_i (s - t_{i-1})) inside sample i's interval.
    edges = np.concatenate([[t[0] - 1 / old_rate], t])
    q_edges = np.vstack([qt.identity()[None], _integrate(qt.identity(), gyr, 1 / old_rate)])

    def q_at(s):
        i = np.clip(np.searchsorted(edges, s, side="left") - 1, 0, n - 1)
        return qt.multiply(q_edges[i], qt.from_rotvec(gyr[i] * (s - edges[i])[:, None]))

    start = q_at(np.array([t_new[0] - 1 / new_rate]))[0]
    q_int = _integrate(start, g_new, 1 / new_rate)
    assert qt.angle_between(q_int, q_at(t_new)).max() < 1e-8


def test_nan_gyro_spoils_only_the_overlapping_new_samples():
    n = 400
    t = np.arange(n) / 200.0
    gyr = np.ones((n, 3))
    gyr[101] = np.nan
    t_new = new_sample_times(t, 50.0)
    g = resample_gyro(t, gyr, t_new, 50.0)
    bad = np.flatnonzero(np.isnan(g).any(axis=1))
    # Sample 101 covers (t_100, t_101]; with new samples at t_{4k} it falls in (t_100, t_104].
    np.testing.assert_array_equal(t_new[bad], [t[104]])
    assert np.isfinite(np.delete(g, bad, axis=0)).all()


# ------------------------------------------------------------------ accelerometer / magnetometer
def test_tones_above_the_new_nyquist_are_attenuated():
    n = int(40 * BROAD_RATE)
    t = np.arange(n) / BROAD_RATE
    acc = np.c_[np.sin(2 * np.pi * 3.0 * t), np.sin(2 * np.pi * 40.0 * t), np.sin(2 * np.pi * 60.0 * t)]
    mag = np.c_[np.sin(2 * np.pi * 30.0 * t), np.sin(2 * np.pi * 100.0 * t), np.cos(2 * np.pi * 1.0 * t)]
    r = resample_trial(_trial(n, BROAD_RATE, np.zeros((n, 3)), acc=acc, mag=mag), 50.0)
    inner = slice(100, -100)  # away from the filter's edge transients
    amp = lambda x: np.max(np.abs(x[inner]))  # noqa: E731
    assert amp(r.acc[:, 0]) == pytest.approx(1.0, abs=0.01)  # pass band: kept
    assert amp(r.mag[:, 2]) == pytest.approx(1.0, abs=0.01)
    assert amp(r.acc[:, 1]) < 0.01  # 40 Hz would alias to 10 Hz
    assert amp(r.acc[:, 2]) < 0.01
    assert amp(r.mag[:, 1]) < 0.01
    assert amp(r.mag[:, 0]) < 0.06  # 30 Hz, just above the 25 Hz Nyquist: -25 dB


def test_lowpass_interp_bridges_nan_rows_only_where_they_contribute():
    t = np.arange(1000) / 200.0
    x = np.c_[np.sin(t), np.cos(t)]
    x[502] = np.nan
    y = lowpass_interp(t, x, t[2:-2:4] + 0.001, 200.0, 20.0)
    bad = np.flatnonzero(np.isnan(y).any(axis=1))
    np.testing.assert_array_equal(bad, [125])  # the one new sample between samples 502 and 503
    assert np.isfinite(np.delete(y, bad, axis=0)).all()
    np.testing.assert_allclose(np.delete(y, bad, axis=0)[5:-5, 0], np.sin(np.delete(t[2:-2:4] + 0.001, bad))[5:-5], atol=1e-3)


# ------------------------------------------------------------------ ground truth and mask
def test_truth_nan_rows_propagate_to_the_neighbours_that_use_them():
    n = 401
    t = np.arange(n) / 200.0
    q = qt.from_rotvec(np.c_[0.5 * t, np.zeros(n), np.zeros(n)])
    q[[101, 203]] = np.nan
    q_new = slerp_at(t, q, t[::4])  # coincides with samples 0, 4, ...: weight only on the sample itself
    assert np.isfinite(q_new).all()
    q_mid = slerp_at(t, q, t[:-1] + 0.001)  # weight on samples i and i+1
    bad = np.flatnonzero(np.isnan(q_mid).any(axis=1))
    np.testing.assert_array_equal(bad, [100, 101, 202, 203])
    # Elsewhere: on the path, unit norm.
    good = np.delete(np.arange(n - 1), bad)
    np.testing.assert_allclose(np.linalg.norm(q_mid[good], axis=1), 1.0, atol=1e-12)
    expect = qt.from_rotvec(np.c_[0.5 * (t[good] + 0.001), np.zeros(len(good)), np.zeros(len(good))])
    assert qt.angle_between(q_mid[good], expect).max() < 1e-9


def test_shortest_arc_across_a_sign_flip():
    t = np.array([0.0, 1.0])
    q = np.array([[1.0, 0, 0, 0], [-np.cos(0.05), -np.sin(0.05), 0, 0]])  # the same 0.1 rad rotation, negated
    mid = slerp_at(t, q, [0.5])
    assert qt.angle_between(mid, qt.from_rotvec([0.05, 0, 0]))[0] < 1e-12


def test_movement_mask_counts_only_where_all_contributing_samples_count():
    n = 800
    rate = 200.0
    mv = np.ones(n, bool)
    mv[300:340] = False
    r = resample_trial(_trial(n, rate, np.zeros((n, 3)), movement=mv), 30.0)
    t = np.arange(n) / rate
    t_new = t[0] + np.arange(1, len(r) + 1) / 30.0
    inside = (t_new > t[299]) & (t_new < t[340])
    np.testing.assert_array_equal(r.movement, ~inside)


def test_shapes_types_and_non_integer_ratio():
    n = 2857  # 10 s at 285.714 Hz
    tr = _trial(n, BROAD_RATE, np.zeros((n, 3)))
    r = resample_trial(tr, 50.0)
    assert type(r) is BroadTrial and r.rate == 50.0 and r.name == tr.name
    m = len(r)
    assert m == int(np.floor((n - 1) / BROAD_RATE * 50.0))  # 499: first new sample one period in
    for arr, w in ((r.gyr, 3), (r.acc, 3), (r.mag, 3), (r.quat_ref, 4), (r.pos, 3)):
        assert arr.shape == (m, w) and arr.dtype == np.float64
    assert r.movement.shape == (m,) and r.movement.dtype == bool
    np.testing.assert_allclose(r.acc, np.tile([0, 0, 9.81], (m, 1)), atol=1e-9)

    rec = ImuRecording.from_trial(tr)
    r2 = resample_trial(rec, 50.0)
    assert type(r2) is ImuRecording and len(r2) == m
    np.testing.assert_allclose(np.diff(r2.t), 0.02, atol=1e-12)
    assert r2.t[0] == pytest.approx(0.02)
    np.testing.assert_array_equal(r2.gyr, r.gyr)

    # Missing optional fields stay None.
    bare = ImuRecording("bare", rec.t, rec.gyr, rec.acc)
    r3 = resample_trial(bare, 100.0)
    assert r3.mag is None and r3.quat_ref is None and r3.movement is None


def test_integer_ratio_new_times_coincide_with_old_samples():
    t = np.arange(1000) / 200.0
    t_new = new_sample_times(t, 50.0)
    np.testing.assert_allclose(t_new, t[4::4][: len(t_new)], atol=1e-12)
    assert len(t_new) == 249


def test_upsampling_keeps_a_constant_rate_and_skips_the_filter():
    n = 100
    r = resample_trial(_trial(n, 50.0, np.tile([0.1, 0.2, 0.3], (n, 1))), 200.0)
    np.testing.assert_allclose(r.gyr, np.tile([0.1, 0.2, 0.3], (len(r), 1)), atol=1e-12)
    assert len(r) == 4 * (n - 1) + 1  # from t[0] to t[-1]


def test_bad_arguments():
    tr = _trial(50, 100.0, np.zeros((50, 3)))
    with pytest.raises(ValueError, match="rate must be a positive"):
        resample_trial(tr, 0)
    with pytest.raises(ValueError, match="cutoff"):
        resample_trial(tr, 10.0, cutoff=0.7)
    with pytest.raises(ValueError, match="order"):
        resample_trial(tr, 10.0, order=0)
    with pytest.raises(ValueError, match="dataclass"):
        resample_trial({"gyr": 1}, 10.0)
    with pytest.raises(ValueError, match="shorter than one period"):
        resample_trial(tr, 0.5)


# ------------------------------------------------------------------ real data
@pytest.mark.broad
@pytest.mark.skipif(broad_data_dir() is None, reason="BROAD trials not found: set WSNMOCAP_BROAD or place them in ../shared/data/broad")
def test_broad_trial_02_at_50_hz_still_tracks():
    from wsnmocap.filters import Madgwick
    from wsnmocap.metrics import orientation_error, rmse_deg

    tr = load_broad_trial("02_undisturbed_slow_rotation_B")
    r = resample_trial(tr, 50.0)
    assert abs(len(r) - len(tr) * 50.0 / tr.rate) <= 1.5
    assert r.movement.sum() > 0.5 * len(r)
    q = Madgwick(0.12).run(r.gyr, r.acc, r.mag, dt=r.dt).q
    rmse = rmse_deg(orientation_error(q, r.quat_ref).total, r.movement)
    assert rmse < 2.5  # 1.93 deg measured (native rate: 1.67 deg)


# ------------------------------------------------------------------ the end of the grid (issue 9, item 7)
def _grid_is_inside_and_complete(t, t_new, rate):
    period = 1.0 / rate
    assert t_new[0] >= t[0] and t_new[-1] <= t[-1]
    assert np.all(np.diff(t_new) > 0)
    # Every new time is t[0] + k / rate (to rounding), and no further one would fit.
    k = (t_new - t[0]) * rate
    np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-6)
    assert t_new[-1] + period > t[-1] * (1 + 1e-12)


def test_the_reported_recording_resamples_to_the_end_of_its_grid():
    # 56,121 samples at 1 / 0.0035 Hz to 50 Hz: the last new time used to land a few ulp past t[-1].
    n, rate = 56_121, 1 / 0.0035
    z = np.zeros((n, 3))
    trial = _trial(n, rate, z)
    t = trial.time
    r = resample_trial(trial, 50.0)
    t_new = new_sample_times(t, 50.0)
    _grid_is_inside_and_complete(t, t_new, 50.0)
    assert len(r) == len(t_new) == int(np.floor((t[-1] - t[0]) * 50.0 + 1e-9))


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(50, 60_000),
    old_rate=st.sampled_from([1 / 0.0035, 100.0, 120.0, 200.0, 1000.0 / 3]) | st.floats(20.0, 2000.0),
    new_rate=st.sampled_from([50.0, 100.0, 60.0, 25.0]) | st.floats(5.0, 400.0),
    t0=st.sampled_from([0.0, 12.345]),
)
def test_new_sample_times_stay_inside_any_recording(n, old_rate, new_rate, t0):
    t = t0 + np.arange(n) / old_rate
    try:
        t_new = new_sample_times(t, new_rate)
    except ValueError as e:
        # Refused only when no grid time fits: downsampling, the first one after t[0] is t[0] + 1/new_rate, so the
        # samples span less than one new period from t[0] (hypothesis found n=200 at 996 Hz to 5 Hz: 0.1998 s).
        assert (t[-1] - t[0]) * new_rate < 1 + 1e-9 and "shorter than one period" in str(e)
        return
    _grid_is_inside_and_complete(t, t_new, new_rate)
    # The steps that need the times inside the recording accept them.
    q = qt.identity(n)
    slerp_at(t, q, t_new)
    resample_gyro(t, np.zeros((n, 3)), t_new, new_rate)


@pytest.mark.parametrize("old_rate", [1 / 0.0035, 100.0, 120.0])
def test_every_length_of_the_reported_scan_keeps_its_grid_inside(old_rate):
    # The scan: lengths 50,000..50,400 to 50 Hz failed within the first 4..42 lengths at each rate.
    for n in range(50_000, 50_401):
        t = np.arange(n) / old_rate
        _grid_is_inside_and_complete(t, new_sample_times(t, 50.0), 50.0)


def test_a_recording_one_sample_short_of_a_new_period_is_refused_by_what_it_spans():
    """n=200 at 996 Hz spans 0.19980 s (199/996) from its first sample (0.2008 s with the first sample's own interval): at
    5 Hz no t[0] + k/5 fits, and the error says the span that decides it (hypothesis found it, session 12)."""
    t = np.arange(200) / 996.0
    with pytest.raises(ValueError, match=r"span 0\.1997\d* s from the first, shorter than one period \(0\.2 s\)"):
        new_sample_times(t, 5.0)
    t_new = new_sample_times(np.arange(201) / 996.0 + 12.345, 5.0)  # one sample more: 0.2008 s, t[0] + 0.2 fits
    assert t_new.shape == (1,) and t_new[0] == pytest.approx(12.545, abs=1e-12)
