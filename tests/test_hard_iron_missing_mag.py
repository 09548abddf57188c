"""A received sample without a usable magnetometer still turns the hard-iron tracker's gyro-only orientation.

The tracker's normal equations do not see a constant rotation of its frame, but they do see a gyro step left out
in the middle of a run: every later sample would then be rotated by a different amount than the earlier ones.
The window's own q_base follows the gyro at every received row (tests/test_window_shared_frame.py); the
standalone tracker (`iron_add`, used by `iron_track` and the offline smoother) must do the same.
"""

import numpy as np

from hard_iron_scene import B, learn, turning  # tests/hard_iron_scene.py


def test_samples_without_mag_leave_the_learned_field_where_the_full_run_puts_it():
    q, gyr, north, _ = turning()
    mag = north + B
    received = np.ones(len(gyr), bool)
    full = learn(gyr, mag, received)
    holed_mag = mag.copy()
    holed_mag[300:1200:7] = np.nan  # 129 received samples whose mag is missing
    holed = learn(gyr, holed_mag, received)
    # Missing mag only removes evidence (0.9 µT from B either way, from the prior and the fade); skipping the
    # gyro step at those samples instead moved the final field by 2.9 µT, to 2.0 µT from B.
    assert np.abs(full[-1] - B).max() < 0.95
    assert np.abs(holed[-1] - full[-1]).max() < 0.05
    assert np.abs(holed[-300:] - full[-300:]).max() < 0.1


def test_a_row_without_mag_turns_g_and_adds_nothing():
    """Exactly: after a row with NaN mag the state equals that of the same row with its mag's sums taken back out,
    i.e. its G is the one a full row gives and its sums are those before the row, faded by nothing."""
    from wsnmocap.hybrid import hard_iron as H

    q, gyr, field, _ = turning(50)
    mag = field + B
    with_mag, without = np.zeros(H.I_SIZE), np.zeros(H.I_SIZE)
    for k in range(49):
        H.iron_add(with_mag, 0, *gyr[k], *mag[k], 0.02, 10.0)
        H.iron_add(without, 0, *gyr[k], *mag[k], 0.02, 10.0)
    before = without.copy()
    H.iron_add(with_mag, 0, *gyr[49], *mag[49], 0.02, 10.0)
    H.iron_add(without, 0, *gyr[49], np.nan, np.nan, np.nan, 0.02, 10.0)
    q_slice = slice(H.I_Q, H.I_Q + 4)
    np.testing.assert_array_equal(without[q_slice], with_mag[q_slice])
    moved = np.flatnonzero(without != before)
    assert set(moved) <= set(range(H.I_Q, H.I_Q + 4)), moved

