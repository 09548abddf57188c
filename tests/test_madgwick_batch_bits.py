"""Madgwick's batch loop (step inlined, quaternion in registers) gives the bits of its one-step form.

``filters.batch.run_madgwick`` inlines ``madgwick_kernel.madgwick_step`` and pins its inputs so that LLVM fuses
the same products as in ``madgwick_update``, the compiled step that ``Madgwick.step`` and the loss-recovery loop
call. Quaternions: scalar first, sensor→ENU.
"""

import numpy as np
import pytest

from wsnmocap.filters import Madgwick
from wsnmocap.filters.madgwick_kernel import _FLOAT_REG


def _rows(n, seed):
    """Gyro (rad/s), acc and mag rows with every branch of the step: zero and NaN acc, zero and NaN mag, a huge rate."""
    rng = np.random.default_rng(seed)
    gyr = rng.normal(0, 1.5, (n, 3))
    acc = rng.normal(0, 2, (n, 3)) + [0, 0, 9.8]
    mag = rng.normal(0, 8, (n, 3)) + [10, 20, -40]
    acc[rng.choice(n, 20, replace=False)] = 0.0
    acc[rng.choice(n, 20, replace=False)] = np.nan
    mag[rng.choice(n, 20, replace=False)] = 0.0
    mag[rng.choice(n, 20, replace=False)] = np.nan
    gyr[rng.choice(n, 3, replace=False)] = 1e200
    return gyr, acc, mag


@pytest.mark.parametrize("use_mag", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_batch_equals_one_step_at_a_time_bit_for_bit(use_mag, seed):
    n = 3000
    gyr, acc, mag = _rows(n, seed)
    dt = np.random.default_rng(seed + 10).uniform(0.002, 0.05, n)
    q0 = np.array([0.6, -0.2, 0.3, 0.714142842854285])
    q0 /= np.linalg.norm(q0)
    batch = Madgwick(0.3, use_mag=use_mag, q0=q0).run(gyr, acc, mag, dt=dt).q
    f = Madgwick(0.3, use_mag=use_mag, q0=q0)
    stepped = np.array([f.step(gyr[k], acc[k], mag[k], dt[k]) for k in range(n)])
    if _FLOAT_REG is None:  # no pin on this target: the same step, fused differently in the last bits
        np.testing.assert_allclose(batch, stepped, rtol=0, atol=1e-13)
    else:
        np.testing.assert_array_equal(batch, stepped)
