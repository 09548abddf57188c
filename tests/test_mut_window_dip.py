"""Mutation review (session 11) of the window's dip deviation (hybrid/window.py, ``_dip_deviation``).

Near the reference the deviation |asin(sd) − dip_ref| is taken from the difference's sine by a series, and
only where the difference's cosine is positive: a dip nearly opposite a near-vertical reference (a field
measured pointing up where the reference points down) has a small sine too, and the series would give
π minus the deviation. The existing check draws references within ±1.5 rad and dips near them, so removing the
cosine test kept the suite green (session 10 found the same gap in gated's ``_dip_offset``).
"""

import numpy as np

from wsnmocap.hybrid import window as W


def test_a_dip_opposite_a_near_vertical_reference_deviates_by_nearly_pi():
    rng = np.random.default_rng(17)
    for _ in range(200):
        ref = rng.choice([-1.0, 1.0]) * rng.uniform(1.54, np.pi / 2)
        dip = -np.sign(ref) * rng.uniform(1.54, np.pi / 2)
        sd, cd = np.sin(dip), np.cos(dip)
        want = abs(np.arcsin(sd) - ref)
        assert want > np.pi - 0.07 and abs(np.sin(want)) < 0.0625  # the case: a sine the series would take
        got = W._dip_deviation(sd, cd, ref, np.cos(ref), np.sin(ref))
        assert abs(got - want) <= 1e-12, (dip, ref, got, want)
