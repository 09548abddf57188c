"""Mutation review (session 11) of the hard-iron tracker (hybrid/hard_iron.py): gaps, fading and partial mag rows.

* Everything learned fades with ``tau`` (the magnet may be moved or taken off), the ended runs' normal equations
  as much as the current run's sums: the existing fade test has no gap, so no run ever ended in it; a fade left
  out of the ended runs was noticed only through the window's heading (test_hybrid_hard_iron's magnet scene).
  Here it is asserted directly: the magnet comes off halfway through a turn with a gap every 4 s, and a short
  ``tau`` must forget it as it does without gaps.
* A row whose mag is not finite in any one component adds nothing (it still turns G): the existing test makes
  all three NaN, so checking only x and y kept the suite green (a NaN z then went into every sum).
"""

import numpy as np
import pytest

from wsnmocap.hybrid import hard_iron as H

from hard_iron_scene import B, DT, learn, turning  # tests/hard_iron_scene.py


def test_runs_ended_by_gaps_fade_with_tau_too():
    q, gyr, field, _ = turning(2000)
    rec = np.ones(2000, bool)
    for a in range(150, 2000, 200):
        rec[a:a + 24] = False  # a gap every 4 s: all but the current run are ended runs
    mag = field.copy()
    mag[:1000] += B  # the magnet is taken off after 20 s
    fast = learn(gyr, mag, rec, tau=2.0, prior=1e-3)
    slow = learn(gyr, mag, rec, tau=40.0, prior=1e-3)
    on, off = np.flatnonzero(rec[:1000])[-1], np.flatnonzero(rec)[-1]
    assert np.linalg.norm(fast[on] - B) < 0.1
    # 20 s (10 tau) after the magnet came off, what was learned with it weighs exp(-10) of what was learned since
    # (0.015 µT is left of the 40.5 µT; without the ended runs' fade, 19.9 µT).
    assert np.linalg.norm(fast[off]) < 0.05, fast[off]
    assert np.linalg.norm(slow[off]) > 10.0


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_row_with_one_mag_component_not_finite_turns_g_and_adds_nothing(axis):
    q, gyr, field, _ = turning(50)
    mag = field + B
    full, partial = np.zeros(H.I_SIZE), np.zeros(H.I_SIZE)
    for k in range(49):
        H.iron_add(full, 0, *gyr[k], *mag[k], DT, 10.0)
        H.iron_add(partial, 0, *gyr[k], *mag[k], DT, 10.0)
    before = partial.copy()
    H.iron_add(full, 0, *gyr[49], *mag[49], DT, 10.0)
    bad = mag[49].copy()
    bad[axis] = np.nan
    H.iron_add(partial, 0, *gyr[49], *bad, DT, 10.0)
    q_slice = slice(H.I_Q, H.I_Q + 4)
    np.testing.assert_array_equal(partial[q_slice], full[q_slice])
    moved = np.flatnonzero(partial != before)
    assert np.isfinite(partial).all() and set(moved) <= set(range(H.I_Q, H.I_Q + 4)), moved
