"""VQF backend pieces that mutation testing showed no test pins down (hybrid/vqf_loop.py).

Each test fails on the mutation its docstring names; the expected values are computed independently here.
Quaternions: Hamilton, scalar first, sensor→ENU.
"""

import numpy as np
import pytest

from test_filters_vqf import DT, moving_sensor
from wsnmocap.filters import layout
from wsnmocap.hybrid import LossTolerantEstimator
from wsnmocap.hybrid.vqf_loop import missed_velocity

pytest.importorskip("vqf")


def _window(rng, k):
    """Random velocities v_0..v_k (m/s, x and y) with a trend, so the window's two ends differ."""
    v = rng.normal(0.0, 0.5, (k + 1, 2))
    v += np.linspace(0.0, 1.3, k + 1)[:, None]  # a trend: the velocity at the window's end is not its start's
    return v


def test_missed_velocity_is_exact_for_velocities_that_average_to_zero_on_each_side():
    """Before the gap the velocity v averages to zero over the K samples' start times, after it u averages to
    zero over the K' samples' end times; then the change is exactly ``u_0 − v_K`` (velocity at the gap's end
    minus at its start). Mutations: the weights before the gap ``1..K`` became ``0..K−1``; the sign of the
    window after the gap flipped."""
    rng = np.random.default_rng(5)
    dt = 0.01
    v = _window(rng, 40)
    v -= v[:40].mean(axis=0)
    u = _window(rng, 30)
    u -= u[1:].mean(axis=0)
    before = np.c_[np.diff(v, axis=0) / dt, np.full(40, 9.81)]
    after = np.c_[np.diff(u, axis=0) / dt, np.full(30, 9.81)]
    dv = missed_velocity(before, after, dt)
    np.testing.assert_allclose(dv[:2], u[0] - v[40], rtol=0, atol=1e-12)
    assert dv[2] == 0.0


def test_one_sample_period_off_the_rate_is_refused_naming_dt():
    """Every dt must be VQF's sample time; a run whose smallest dt is right but one other is 40 % off is refused.
    Mutation: the one-rate shortcut compared only the smallest dt with ``ts``."""
    _, g, a, m = moving_sensor(n=60)
    d = np.full(60, DT)
    d[30] = 1.4 * DT
    with pytest.raises(ValueError, match="dt must equal VQF's fixed sample time"):
        LossTolerantEstimator("vqf", "hold").run(g, a, m, dt=d)


def test_a_step_longer_than_max_dt_is_a_lost_sample_not_an_error():
    """A dt beyond ``MAX_DT`` makes its row unusable, like a lost one (a pause), and is not checked against ``ts``.
    Mutation: the one-rate shortcut dropped its ``MAX_DT`` test (the long step then reached ``check_dt``)."""
    _, g, a, m = moving_sensor(n=60)
    d = np.full(60, DT)
    d[30] = 2.0 * layout.MAX_DT
    received = np.ones(60, dtype=bool)
    received[30] = False
    got = LossTolerantEstimator("vqf", "hold").run(g, a, m, dt=d)
    ref = LossTolerantEstimator("vqf", "hold").run(g, a, m, dt=DT, received=received)
    assert got.in_gap[30] and got.in_gap.sum() == 1
    np.testing.assert_array_equal(got.q, ref.q)
