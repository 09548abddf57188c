"""Mutation review (session 7) of VQFFilter.give_missed_specific_force (filters/vqf.py, filters/vqf_lowpass.py; aeb2fcc).

test_filters_vqf.py checks the closed-form low-pass steps against VQF's own updateAcc for a 14-sample gap. Accepting
``lost = 0`` (the refusal's ``lost < 1`` loosened to ``lost < 0``) left it green: zero steps divide the integral by
zero and step the low-pass by the inverse of its matrix, so the filter's state became non-finite. A gap of no
samples must change nothing and say so.
"""

import numpy as np
import pytest

from test_filters_vqf import DT, moving_sensor

from wsnmocap.filters import VQFFilter

pytest.importorskip("vqf")


def _running_filter():
    _, g, a, m = moving_sensor(n=400, seed=6)
    f = VQFFilter(ts=DT)
    f.run(g, a, m, dt=DT)
    return f, g, a, m


@pytest.mark.parametrize("lost", [0, -3])
def test_a_gap_of_no_samples_changes_nothing(lost):
    f, g, a, m = _running_filter()
    before = f.vqf_state
    f.orientation_given = True
    assert not f.give_missed_specific_force([0.1, -0.2, 9.81 * 0.3], lost)
    after = f.vqf_state
    for key in before:
        np.testing.assert_array_equal(np.asarray(after[key]), np.asarray(before[key]), err_msg=key)
    assert f.orientation_given  # untouched: nothing was given
    r = f.run(g[:50], a[:50], m[:50], dt=DT)
    assert np.all(np.isfinite(r.q))
