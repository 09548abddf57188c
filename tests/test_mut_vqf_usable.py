"""Mutation review (session 6) of the VQF loop's one-rate shortcut (hybrid/vqf_loop.usable_checked).

tests/test_vqf_loop_inputs.py puts its zero dt next to a NaN one (which sends every row down the row-wise path) and
tests "nothing received" with dts off the rate: a shortcut that takes dt = 0 as in range, or that sets VQF's sample
time from a row that is not usable, left it green. The rule (its docstring): a sample is fused when it was
received, its gyro is finite and its dt lies in (0, MAX_DT]; the first usable sample sets ``ts``.
"""

import numpy as np
import pytest

pytest.importorskip("vqf")

from wsnmocap.filters.vqf import VQFFilter  # noqa: E402
from wsnmocap.hybrid.vqf_loop import usable_checked  # noqa: E402

DT = 0.02


def test_a_zero_step_in_a_one_rate_run_is_a_lost_sample_not_an_error():
    """Mutation killed: the shortcut's ``lo > 0`` as ``lo >= 0`` (the zero row then reaches check_dt and is refused)."""
    g = np.random.default_rng(0).normal(0, 0.3, (8, 3))
    d = np.full(8, DT)
    d[4] = 0.0
    usable = usable_checked(VQFFilter(ts=DT), np.ones(8, bool), g, d)
    np.testing.assert_array_equal(usable, [1, 1, 1, 1, 0, 1, 1, 1])


def test_nothing_received_sets_no_sample_time():
    """Every dt at one rate but no sample received: none is usable, so none may set VQF's ``ts``.
    Mutation killed: the first row's dt checked whether or not it is usable."""
    g = np.zeros((6, 3))
    f = VQFFilter()
    assert not usable_checked(f, np.zeros(6, bool), g, np.full(6, 0.01)).any()
    assert f.ts is None
