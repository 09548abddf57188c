"""``gated``'s virtual-gap learning (``gated_kernel.learn``) against a plain statement of the same sums.

The kernel keeps a ring of rates and running gyro sums and updates its statistics every
``LEARN_STRIDE``-th received sample of a run. ``reference_stats`` below keeps the whole run as a
list and sums each window afresh. From a random gyro sequence with gaps (where the loop sets the
run to 0) both must give the same running means to 1e-12. Rates rad/s, steps s.
"""

import numpy as np

from wsnmocap.hybrid import carry as C
from wsnmocap.hybrid.gated_kernel import learn

TAU = 2.0


def reference_stats(samples):
    """Running means (n, uu, uy, yy) per virtual gap length from ``samples``: (g (3,), dt) or None for a lost one."""
    stats = np.zeros((C.N_VG, 4))
    run = []
    updates = 0
    for sample in samples:
        if sample is None:
            run = []
            continue
        run.append(sample)
        n = len(run)
        if (n - 2) % C.LEARN_STRIDE != 0:
            continue
        g_end, dt = run[-1]
        beta = min(1.0, C.LEARN_STRIDE * dt / TAU)
        for j, lv in enumerate(C.VGAPS):
            lv = int(lv)
            if n < lv + 2:
                break
            g_start = run[-lv - 2][0]
            y = sum(g * h for g, h in run[-lv - 1:-1])  # what the gyro turned over the L samples between the ends
            u = 0.5 * lv * (g_start + g_end) * dt  # what interpolating the end rates would turn
            x = np.array([1.0, u @ u, u @ y, y @ y])
            stats[j] += beta * (x - stats[j])
            updates += 1
    return stats, updates


def kernel_stats(samples):
    carry = np.zeros(C.CARRY_SIZE)
    for sample in samples:
        if sample is None:
            carry[C.C_RUN] = 0.0  # what the recovery loop does at a lost sample
            continue
        g, dt = sample
        learn(carry, g[0], g[1], g[2], dt, TAU)
    return np.stack([carry[[C.C_VN + j, C.C_VUU + j, C.C_VUY + j, C.C_VYY + j]] for j in range(C.N_VG)])


def random_samples(rng, n=1500):
    """Smoothly varying rates with noise and a varying step, with lost bursts of 1-60 samples."""
    t = np.cumsum(rng.uniform(0.015, 0.025, n))
    g = np.stack([np.sin(1.3 * t), 0.7 * np.cos(2.1 * t), 1.5 * np.sin(0.4 * t + 1)], axis=1) + rng.normal(0, 0.3, (n, 3))
    dt = np.diff(t, prepend=t[0] - 0.02)
    lost = np.zeros(n, bool)
    for start in rng.integers(0, n, 25):
        lost[start:start + rng.integers(1, 60)] = True
    return [None if lost[i] else (g[i], float(dt[i])) for i in range(n)]


def test_learned_statistics_match_the_plain_sums():
    rng = np.random.default_rng(7)
    for _ in range(3):
        samples = random_samples(rng)
        want, updates = reference_stats(samples)
        got = kernel_stats(samples)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        # Every window length was measured, the longest (48 samples) too.
        assert updates > 100 and np.all(want[:, 0] > 0.0)


def test_a_run_too_short_for_a_window_teaches_nothing():
    """Seven samples after a gap fit no window (the shortest, 6, needs its two ends): no statistic moves."""
    g = (np.array([0.3, -0.2, 0.5]), 0.02)
    assert np.all(kernel_stats([None] + [g] * 7) == 0.0)
    assert np.all(kernel_stats([None] + [g] * 8)[0] > 0.0)
