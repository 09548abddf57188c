"""Mutation review (session 10) of ``gated``'s cheaper steps (hybrid/gated_kernel.py, session 9): what was left open.

tests/test_gated_cheaper_steps.py draws dip references within ±1.5 rad; a mutation that dropped the cosine
test of :func:`_dip_offset`'s series branch (the series of the difference's sine is the difference only when that
difference's cosine is positive) kept it green: with both dips within 0.07 rad of the vertical the difference can
be near π with a small sine, and the series then gave its supplement's offset (~0.03 rad for ~3.11 rad).
"""

import pytest

from test_gated_cheaper_steps import dip_offset_and_arcsine_difference


@pytest.mark.parametrize("ref,dip", [(-1.55, 1.56), (1.56, -1.55), (-1.5707, 1.5707), (1.57, -1.5)])
def test_a_dip_opposite_a_near_vertical_reference_is_offset_by_nearly_pi(ref, dip):
    """Field flipped (a dip of +89° against a reference of −89°): the offset is the whole difference, not the
    small angle whose sine it shares."""
    got, want, _, _ = dip_offset_and_arcsine_difference(ref, dip)
    assert abs(want) > 3.0
    assert abs(got - want) <= 1e-12, (got, want)
