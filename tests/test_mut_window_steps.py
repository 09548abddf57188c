"""Mutation review (session 10) of the window's cheaper steps (session 9): the Newton renormalisation's range.

tests/test_window_cheaper_steps.py checks ``renormalize_s`` beyond its range at 1 + 2·RENORM_EPS, a point that
moves with the constant: with RENORM_EPS raised from 1e-8 to 1e-2 the one Newton step (error 3e²/8 for
|n² − 1| = e) was taken for quaternions far from unit and the suite stayed green. Whatever the cut, the result
must be unit to rounding: this pins it where one step is exact to rounding.
"""

import numpy as np
import pytest

from wsnmocap.quaternion.kernels import normalize_s, renormalize_s


@pytest.mark.parametrize("e", [1e-12, 1e-9, 3e-9, 1e-7, 1e-6, 1e-4, 1e-3, 5e-3, -1e-7, -1e-4, -5e-3])
def test_renormalize_s_gives_a_unit_quaternion_to_rounding_for_any_norm_near_one(e):
    """|n² − 1| = e: one Newton step leaves (3/8)e² (under 1e-16 only for |e| < 1e-8), so beyond that the
    exact normalisation must be taken; either way the result is unit to a few units in the last place and is
    the direction of q."""
    rng = np.random.default_rng(int(abs(np.log10(abs(e))) * 10))
    for _ in range(200):
        q = rng.normal(size=4)
        q *= np.sqrt(1.0 + e) / np.linalg.norm(q)
        got = np.array(renormalize_s(*q))
        assert abs(np.dot(got, got) - 1.0) <= 8.9e-16, (e, q)
        np.testing.assert_allclose(got, np.array(normalize_s(*q)), rtol=0, atol=4.5e-16)
