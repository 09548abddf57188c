"""Mutation review (session 9) of the v2 packet's values (wsnmocap.node.history): edges the suite left open.

* The cumulative value in Q14: tests/test_wire_v2.py checks the round trip's norm to 2.5e-4 and its angle to
  0.01°, so reading the counts back over 16383 instead of 16384 (a scale error of 6e-5) left the suite green.
  One count is 1/16384 exactly: a component reads back within half a count of what was sent.
* The history's exponents: with 2 offset bits an entry may sit 3 exponents below the largest; a range of 2
  (base one higher) left the suite green, because the round-trip tests measure each entry against the step
  the word reports. Here the steps are known answers.
* A mantissa never takes the "unknown" value −2**(m−1): an entry clipped at the largest exponent (over 15 rad
  of rotation) must read back as the largest magnitude, not as unknown; letting the clip reach −8 left the
  suite green.
"""

import numpy as np

from wsnmocap import quaternion as qt
from wsnmocap.node.history import Q14, decode_history, encode_history, quat_to_q14, q14_to_quat

K, EXP_BITS = 5, 2  # the default layout: 4-bit mantissas, steps up to 7 counts


def test_each_component_reads_back_within_half_a_count():
    rng = np.random.default_rng(11)
    q = qt.normalize(rng.normal(size=(2000, 4)))
    q = np.where(q[:, :1] < 0, -q, q)  # the wire sends w >= 0
    back = q14_to_quat(quat_to_q14(q))
    assert np.abs(back - q).max() <= 0.5 / Q14 * (1 + 1e-12)
    # Known answers: one count is 2**-14; w = 1 and a component of -1 are sent exactly.
    assert q14_to_quat(np.array([16384, 1, -1, -16384], dtype=np.int16)).tolist() == [1.0, 2.0**-14, -(2.0**-14), -1.0]


def test_entries_three_exponents_apart_each_get_their_own_step():
    """Entries of 7 steps at exponents 0, 1, 2, 3 (and 0 again): the base is 0 and the offsets 0 … 3, so every
    entry is sent exactly, each with its own step."""
    e = np.array([0, 1, 2, 3, 0])
    h = np.zeros((K, 3))
    h[:, 0] = 7.0 * 2.0 ** (e - 14)
    h[:, 1] = -3.0 * 2.0 ** (e - 14)
    values, known, steps = decode_history(encode_history(h, K, EXP_BITS), K, EXP_BITS)
    assert known.all() and steps.tolist() == (2.0 ** (e - 14)).tolist()
    assert np.array_equal(values, h)


def test_an_entry_beyond_the_largest_exponent_clips_to_the_largest_magnitude_not_to_unknown():
    """−20 rad (and +20) about x: exponent 15, step 2 rad, clipped to ∓7 steps = ∓14 rad; still known."""
    h = np.zeros((K, 3))
    h[0, 0], h[1, 0], h[2] = -20.0, 20.0, [0.1, -0.2, 0.3]
    values, known, steps = decode_history(encode_history(h, K, EXP_BITS), K, EXP_BITS)
    assert known.all()
    assert steps[0] == steps[1] == 2.0 and values[0, 0] == -14.0 and values[1, 0] == 14.0
