"""Madgwick's batch loop and its one-step form give the bits the step gave before its multiply-adds were explicit.

``madgwick_kernel`` writes every fused multiply-add of the step as ``fma`` (``llvm.fma``) and is compiled
without fastmath, so ``filters.batch.run_madgwick`` (the step inlined, its state-independent terms computed
per block of rows) and ``madgwick_update`` (``Madgwick.step``, the loss-recovery loop) cannot fuse differently.
The digests are of ``Madgwick.run``'s output at commit ccb89a2, where LLVM chose the fusions
(``fastmath={"contract"}``): the explicit form reproduces them bit for bit; any change to the step's order or
fusion changes them. Quaternions: scalar first, sensor→ENU.
"""

import hashlib

import numpy as np
import pytest

from wsnmocap.filters import Madgwick

# sha256 of Madgwick(0.3, use_mag, q0).run(...).q's bytes for _rows(3000, seed), recorded at ccb89a2.
DIGESTS = {
    (True, 0): "817aaff6c9563f49e4bb6530e56e077b6b19a8f40613e6766cdf420a37442645",
    (True, 1): "016f7eec35b118ab7bac6c4901b6e0dcbcc2a9d94fe9d9796375c49b3dbdfe3f",
    (False, 0): "b94b596a10615a1597a36ac8fa8e44c03a98058c58a0da573f2a4baa6a46a097",
    (False, 1): "31f4bcb1f01adc35c40c03f3ce7d94fbbfb360e0f81745c472f7b77fef5e7e0c",
}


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
def test_batch_equals_one_step_at_a_time_and_the_recorded_bits(use_mag, seed):
    n = 3000  # several of run_madgwick's blocks of rows, the last one partial
    gyr, acc, mag = _rows(n, seed)
    dt = np.random.default_rng(seed + 10).uniform(0.002, 0.05, n)
    q0 = np.array([0.6, -0.2, 0.3, 0.714142842854285])
    q0 /= np.linalg.norm(q0)
    batch = Madgwick(0.3, use_mag=use_mag, q0=q0).run(gyr, acc, mag, dt=dt).q
    f = Madgwick(0.3, use_mag=use_mag, q0=q0)
    stepped = np.array([f.step(gyr[k], acc[k], mag[k], dt[k]) for k in range(n)])
    np.testing.assert_array_equal(batch, stepped)
    assert hashlib.sha256(np.ascontiguousarray(batch).tobytes()).hexdigest() == DIGESTS[(use_mag, seed)]
