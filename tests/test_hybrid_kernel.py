"""The compiled recovery loop called directly: its settings record and the paper's weight μ_λ.

Quaternions: scalar first, sensor→ENU.
"""

from dataclasses import fields

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.estimators import estimate
from wsnmocap.filters import Madgwick
from wsnmocap.hybrid import RecoverySettings, mu_lambda, parse_strategy
from wsnmocap.hybrid import strategy as S
from wsnmocap.hybrid.kernel import CARRY_SIZE, run_recovery
from wsnmocap.hybrid.strategy import mu_weight

DT = 0.02


def test_settings_vector_puts_every_field_at_its_named_index():
    """Each RecoverySettings field lands at ``S_<FIELD>``: distinct values make a swap visible."""
    names = [f.name for f in fields(RecoverySettings)]
    assert S.SETTINGS_SIZE == len(names)
    values = {f.name: f.default for f in fields(RecoverySettings)}
    floats = [n for n in names if isinstance(values[n], float)]
    for i, n in enumerate(floats):
        values[n] = 0.5 + 0.01 * i  # distinct, valid for every float field
    values.update(rho=7, tau=3, gap_output="predict", interp_accmag=True)
    vec = RecoverySettings(**values).as_vector()
    assert vec.dtype == np.float64 and vec.shape == (S.SETTINGS_SIZE,)
    for n in names:
        want = 1.0 if n in ("gap_output", "interp_accmag") else float(values[n])
        index = S.S_PREDICT if n == "gap_output" else getattr(S, "S_" + n.upper())
        assert vec[index] == want, n
    assert RecoverySettings(gap_output="hold").as_vector()[S.S_PREDICT] == 0.0


def test_mu_lambda_and_the_kernel_share_one_formula():
    lam = np.array([0.0, 1.0, 3.0, 10.0, 250.0])
    for rho, tau in [(1, 1), (4, 1), (1, 3), (5, 2)]:
        assert np.array_equal(mu_lambda(lam, rho=rho, tau=tau), [mu_weight(x, float(rho), float(tau)) for x in lam])
    # eq. 3 with τ ≠ 1: λ/τ, not λ·τ
    assert mu_lambda(6, rho=1, tau=3) == pytest.approx(1 / 3)
    assert mu_weight(6.0, 1.0, 3.0) == pytest.approx(1 / 3)


def rotating_node(n):
    t = np.arange(n + 1) * DT
    rv = np.stack([0.9 * np.sin(0.5 * t), 0.6 * np.sin(0.8 * t + 1), 1.5 * np.sin(0.25 * t + 2)], axis=1)
    q = qt.from_rotvec(rv)
    # A gyro bias the filter's small gain only partly corrects: it drifts off the single-frame estimate.
    gyr = qt.as_rotvec(qt.multiply(qt.conjugate(q[:-1]), q[1:])) / DT + [0.0, 0.0, 0.3]
    q_inv = qt.conjugate(q[1:])
    acc = qt.rotate(q_inv, np.tile([0.0, 0.0, 9.81], (n, 1)))
    mag = qt.rotate(q_inv, np.tile([0.0, 24.0, -41.6], (n, 1)))
    return gyr, acc, mag


def run_kernel(strategy, settings, gyr, acc, mag, received):
    f = Madgwick(0.01)
    f.run(gyr[:1], acc[:1], mag[:1], dt=DT)  # started on the first sample, as the estimator does
    n = gyr.shape[0] - 1
    carry = np.zeros(CARRY_SIZE)
    carry[0:3], carry[3:6], carry[6:9], carry[9] = gyr[0], acc[0], mag[0], 1.0
    carry[-4:] = f._state[0:4]
    out = np.full((n, 4), np.nan), np.zeros(n, bool), np.zeros(n, np.int64), np.full(n, np.nan)
    q_s = np.ascontiguousarray(estimate(acc[1:], mag[1:]))
    run_recovery(f.kind, parse_strategy(strategy), f._state, f._params, settings.as_vector(), carry,
                 gyr[1:], acc[1:], mag[1:], np.full(n, DT), received[1:], q_s, *out)
    return out, q_s


@pytest.mark.parametrize("rho, tau, lam", [(1, 3, 6), (2, 4, 12), (1, 2, 1)])
def test_kernel_blends_with_mu_of_lambda_over_tau(rho, tau, lam):
    """At the first sample after λ lost ones the kernel applies μ = ρ/(λ/τ + ρ) to SLERP(q_s, q_filter, μ).

    A kernel computing λ·τ (or dropping τ) reports and applies another weight.
    """
    n = 80
    gyr, acc, mag = rotating_node(n + 1)
    received = np.ones(n + 1, bool)
    gap = slice(40, 40 + lam)
    received[gap] = False
    settings = RecoverySettings(rho=rho, tau=tau)
    (q, in_gap, lam_out, mu), q_s = run_kernel("slerp-output", settings, gyr, acc, mag, received)
    (q_hold, *_), _ = run_kernel("hold", settings, gyr, acc, mag, received)
    k = gap.stop - 1  # output index of the first received sample (outputs start at input 1)
    assert lam_out[k] == lam and not in_gap[k]
    want = rho / (lam / tau + rho)
    assert mu[k] == pytest.approx(want, rel=1e-15)
    # slerp-output leaves the filter alone, so the hold run's output is the filter's q_d there.
    blended = qt.slerp(q_s[k], q_hold[k], want)
    assert qt.angle_between(q[k], blended) < 1e-9
    assert qt.angle_between(q_s[k], q_hold[k]) > np.radians(1)  # a wrong μ would move the output by >> 1e-9 rad
    assert np.all(np.isnan(mu[gap.start - 1:k])) and np.array_equal(np.delete(mu, np.r_[gap.start - 1:k + 1]), np.ones(n - lam - 1))


@pytest.mark.parametrize("strategy", ["slerp", "slerp-output", "interp+slerp"])
def test_kernel_without_single_frame_rows_computes_triad_where_it_blends(strategy):
    """``q_single`` without rows makes the kernel compute TRIAD at the gap ends itself: bit for bit the
    run with every row's TRIAD precomputed, and not the run without blending (so the blend did happen)."""
    n = 120
    gyr, acc, mag = rotating_node(n + 1)
    received = np.ones(n + 1, bool)
    for start, length in [(10, 3), (40, 9), (90, 1)]:
        received[start:start + length] = False
    settings = RecoverySettings(rho=1, tau=2)
    (q_pre, _, _, mu_pre), _ = run_kernel(strategy, settings, gyr, acc, mag, received)

    f = Madgwick(0.01)
    f.run(gyr[:1], acc[:1], mag[:1], dt=DT)
    carry = np.zeros(CARRY_SIZE)
    carry[0:3], carry[3:6], carry[6:9], carry[9] = gyr[0], acc[0], mag[0], 1.0
    carry[-4:] = f._state[0:4]
    out = np.full((n, 4), np.nan), np.zeros(n, bool), np.zeros(n, np.int64), np.full(n, np.nan)
    run_recovery(f.kind, parse_strategy(strategy), f._state, f._params, settings.as_vector(), carry,
                 gyr[1:], acc[1:], mag[1:], np.full(n, DT), received[1:], np.empty((0, 4)), *out)
    assert np.array_equal(out[0], q_pre) and np.array_equal(out[3], mu_pre, equal_nan=True)
    assert np.sum(mu_pre < 1.0) == 3
    (q_hold, *_), _ = run_kernel("hold", settings, gyr, acc, mag, received)
    assert not np.array_equal(out[0], q_hold)
