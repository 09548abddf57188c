"""Mutation review (session 6) of the offline carried-magnet removal (offline/magnet.py, hard_iron.iron_track).

test_offline_magnet.py checks iron_track against a sample-by-sample learner on a scene sampled at one rate, and the
removal on recordings whose unusable samples hold the true field: a step read from the first row's dt, or unusable
rows' garbage entering the noise estimate, left it green. Quaternions Hamilton, scalar first, sensor→ENU; µT, s.
"""

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.hybrid.hard_iron import iron_track
from wsnmocap.offline import without_carried_magnet

from hard_iron_scene import B, NORTH, turning


def _uneven_turning(n=1500, seed=0):
    """The shared scene's motion sampled at jittered times (dt 10–30 ms): exact gyro per step, mag with magnet B."""
    dt = np.random.default_rng(seed).uniform(0.01, 0.03, n)
    t = np.concatenate([[0.0], np.cumsum(dt)]) * 3.0
    rv = np.stack([0.9 * np.sin(0.6 * t), 0.7 * np.sin(0.9 * t + 1.0), 1.5 * np.sin(0.25 * t + 2.0)], axis=1)
    q = qt.from_rotvec(rv)
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / dt[:, None]  # the step into sample k: dt[k]
    q = q[1:]
    field = qt.rotate(qt.conjugate(q), np.tile(NORTH, (n, 1)))
    return gyr, field, dt


def test_iron_track_integrates_each_row_with_its_own_step():
    """At uneven sample times the learned magnet is B up to the ridge's small shrink, from both ends of a gap.
    Mutation killed: every row integrated with the first row's dt (the gyro chain, and so b, goes wrong)."""
    gyr, field, dt = _uneven_turning()
    usable = np.ones(len(gyr), bool)
    usable[700:720] = False
    out = np.empty((len(gyr), 3))
    iron_track(gyr, field + B, dt, usable, 5.0, 0.01, out)
    assert np.isnan(out[700:720]).all() and np.isfinite(out[usable]).all()
    assert np.linalg.norm(out[690] - B) < 1.0 and np.linalg.norm(out[-1] - B) < 1.0


def test_what_unusable_samples_hold_does_not_change_the_usable_ones():
    """A magnet from sample 400 on and a third of the recording unusable (lost: their mag rows hold zeros). The
    samples changed and their values are those of the same recording with the true field in the unusable rows:
    neither the earth-field reference nor the noise of |mag| may read rows the passes do not use.
    Mutation killed: unusable rows counted in the noise estimate (their |mag| deviation of 48 µT dominates it)."""
    _, gyr, field, _ = turning(1200)
    mag = field.copy()
    mag[400:] += B
    usable = np.ones(len(gyr), bool)
    for s in range(100, 1200, 150):
        usable[s:s + 50] = False
    dt = np.full(len(gyr), 0.02)
    clean, changed_clean = without_carried_magnet(gyr, mag, dt, usable, 5.0, 0.1)
    garbage = mag.copy()
    garbage[~usable] = 0.0
    out, changed = without_carried_magnet(gyr, garbage, dt, usable, 5.0, 0.1)
    assert changed_clean[400:][usable[400:]].mean() > 0.5  # the magnet is taken off (the case is not trivial)
    np.testing.assert_array_equal(changed[usable], changed_clean[usable])
    np.testing.assert_array_equal(out[usable], clean[usable])
    assert not changed[~usable].any()
