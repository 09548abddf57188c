"""The offline smoother takes a magnet carried with the sensor off the magnetometer (wsnmocap.offline.magnet)."""

import numpy as np
import pytest

from wsnmocap.filters import make_filter
from wsnmocap.metrics import orientation_error
from wsnmocap.offline import OfflineSettings, carried_field, reverse_inputs, smooth, without_carried_magnet

from hard_iron_scene import B, DT, learn, turning  # tests/hard_iron_scene.py, shared with test_hybrid_hard_iron


def test_the_field_is_learned_before_and_after_each_sample():
    """Forward: the causal learner's estimate, sample by sample; backward: the same on the reversed recording, so it
    knows the magnet at the start, where the forward estimate has not learned it yet."""
    _, gyr, field, _ = turning(1000)
    usable = np.ones(len(gyr), bool)
    usable[300:324] = False
    usable[600:612] = False
    dt = np.full(len(gyr), DT)
    fwd, bwd = carried_field(gyr, field + B, dt, usable, 5.0, 0.1)
    np.testing.assert_allclose(fwd, learn(gyr, field + B, usable, 5.0, 0.1), rtol=1e-9, atol=1e-9)
    g_r, _, m_r, _, u_r = reverse_inputs(gyr, gyr, field + B, dt, usable)
    np.testing.assert_allclose(bwd[::-1], learn(g_r, m_r, u_r, 5.0, 0.1), rtol=1e-9, atol=1e-9)
    # Reversed, sample 299 steps across the lost sample 300.
    assert np.isnan(fwd[300:324]).all() and np.isnan(bwd[299:324]).all() and np.isfinite(bwd[324]).all()
    assert np.linalg.norm(fwd[5] - B) > 30.0 and np.linalg.norm(bwd[5] - B) < 2.0
    assert np.linalg.norm(fwd[-5] - B) < 2.0 and np.linalg.norm(bwd[-5] - B) > 30.0


def test_a_magnet_put_on_midway_is_taken_off_on_both_sides_of_the_step():
    """The magnet (40 µT) goes on at sample 400: before it the samples stay as they are; from it on the backward
    estimate has learned the magnet from the samples that follow, so the field is found at once. What is left is the
    ridge's shrink (prior 0.1 s: about 2 µT), and the few samples whose |mag| the magnet leaves near the earth's."""
    _, gyr, field, _ = turning(1000)
    mag = field.copy()
    mag[400:] += B
    usable = np.ones(len(gyr), bool)
    out, changed = without_carried_magnet(gyr, mag, np.full(len(gyr), DT), usable, 5.0, 0.1)
    assert not changed[:400].any() and changed[400:].mean() > 0.95
    np.testing.assert_array_equal(out[:400], mag[:400])
    err = np.linalg.norm(out - field, axis=1)
    assert np.all(np.linalg.norm(mag[400:] - field[400:], axis=1) > 35.0)
    # The estimate chosen is the magnet up to the ridge's shrink (median); at some samples a half-learned forward
    # estimate happens to bring |mag| nearer and is taken (the tail).
    assert np.median(err[400:]) < 3.0 and np.percentile(err[400:], 95) < 8.0
    assert np.abs(np.linalg.norm(out[~changed], axis=1) - 48.0).max() < 6.0


def test_without_a_magnet_the_noisy_samples_are_left_alone():
    """No magnet, 0.5 µT noise: the learned field is noise, and a sample only changes when that brings |mag| nearer
    the earth's field by more than the recording's own |mag| noise, which a few tenths of a µT seldom do."""
    _, gyr, field, _ = turning(1000)
    mag = field + np.random.default_rng(1).normal(0.0, 0.5, field.shape)
    usable = np.ones(len(gyr), bool)
    out, changed = without_carried_magnet(gyr, mag, np.full(len(gyr), DT), usable, 5.0, 0.1)
    assert changed.mean() < 0.05
    np.testing.assert_array_equal(out[~changed], mag[~changed])
    np.testing.assert_allclose(out[changed], mag[changed], atol=1.5)


def test_the_smoother_takes_its_heading_from_the_field_without_the_magnet():
    """A magnet on the sensor from 5 s on, two gaps: with the field learned and taken off (the defaults) the
    smoother's heading is within a few degrees of the recording's without the magnet; with a prior that keeps the
    field at 0 it is not."""
    q, gyr, field, acc = turning(1000)
    mag = field.copy()
    mag[250:] += B
    rec = np.ones(len(gyr), bool)
    rec[400:450] = False
    rec[700:750] = False
    f = make_filter("madgwick", beta=0.1)

    def heading_err(m, settings):
        res = smooth(f, gyr, acc, m, DT, rec, settings)
        return np.degrees(orientation_error(res.q, q).heading), res

    clean, _ = heading_err(field, OfflineSettings())
    fixed, res = heading_err(mag, OfflineSettings())
    kept, res_kept = heading_err(mag, OfflineSettings(iron_prior=1e6))
    assert not res_kept.magnet_removed.any()
    # Most samples with the magnet are taken without it (the gaps' neighbours less: fewer samples to learn from).
    assert res.magnet_removed[250:].mean() > 0.75 and res.magnet_removed[:200].mean() < 0.2
    rms = lambda e: np.sqrt(np.mean(e[250:] ** 2))  # noqa: E731
    # Without the removal the magnet turns the heading by up to 20°; with it, what is left is the ridge's shrink of
    # the learned field (about 2 µT of 40).
    assert rms(clean) < 0.3 and rms(kept) > 8.0 and rms(fixed) < min(3.0, 0.25 * rms(kept))


def test_bad_magnet_settings_name_the_parameter():
    for name in ("iron_tau", "iron_prior"):
        with pytest.raises(ValueError, match=name):
            OfflineSettings(**{name: 0.0})
