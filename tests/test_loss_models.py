"""Loss models: exact placement, statistics over long runs, reproducibility, trace replay."""

import math

import numpy as np
import pytest
from scipy.stats import norm

from wsnmocap.loss import (
    BernoulliLoss,
    BurstLoss,
    GilbertElliottLoss,
    LognormalLoss,
    NoLoss,
    TraceLoss,
    inject,
    loss_statistics,
    read_trace,
    write_trace,
)
from wsnmocap.loss._validate import false_runs

N_LONG = 200_000
SIGMAS = 5.0


def _runs(received, lost: bool):
    """Lengths of the interior runs of lost (or received) packets; edge runs are censored."""
    mask = np.asarray(received) if lost else ~np.asarray(received)
    starts, lengths = false_runs(mask)
    interior = (starts > 0) & (starts + lengths < mask.size)
    return lengths[interior]


# --- deterministic models --------------------------------------------------------------------


@pytest.mark.parametrize(
    "at, packets, spp, lost_samples",
    [
        (80, 4, 6, range(84, 108)),  # the paper's experiment: first packet starting >= 80
        (84, 4, 6, range(84, 108)),  # at on a packet boundary: gap starts exactly at `at`
        (79, 4, 6, range(84, 108)),
        (85, 4, 6, range(90, 114)),
        (0, 2, 6, range(0, 12)),
        (80, 4, 1, range(80, 84)),
        (80, 1, 10, range(80, 90)),
    ],
)
def test_burst_placement_exact(at, packets, spp, lost_samples):
    real = inject(300, BurstLoss(at, packets), seed=0, samples_per_packet=spp)
    expected = np.ones(300, dtype=bool)
    expected[list(lost_samples)] = False
    np.testing.assert_array_equal(real.sample_received, expected)
    assert real.sample_received[:at].all()
    assert BurstLoss(at, packets).first_lost_packets(spp) == (math.ceil(at / spp),)


def test_several_bursts_overlap_and_clipping():
    model = BurstLoss((80, 400), (4, 2))
    rec = model.sample(100, 0)
    assert np.flatnonzero(~rec).tolist() == [14, 15, 16, 17, 67, 68]
    shared = BurstLoss([80, 400], 3).sample(100, 0)
    assert np.flatnonzero(~shared).tolist() == [14, 15, 16, 67, 68, 69]
    assert BurstLoss([80, 400], 3).packets == (3, 3)
    overlap = BurstLoss((0, 6), (3, 3)).sample(10, 0)  # packets 0..2 and 1..3 merge
    assert np.flatnonzero(~overlap).tolist() == [0, 1, 2, 3]
    past_end = BurstLoss(80, 100).sample(20, 0)
    assert np.flatnonzero(~past_end).tolist() == [14, 15, 16, 17, 18, 19]
    assert BurstLoss(10_000, 2).sample(20, 0).all()


def test_no_loss():
    assert NoLoss().sample(1000, 0).all()
    assert NoLoss().sample(0, 0).shape == (0,)


# --- statistics over long runs ---------------------------------------------------------------


def test_bernoulli_rate_and_bursts_within_bounds():
    p = 0.1
    rec = BernoulliLoss(p).sample(N_LONG, 11)
    s = loss_statistics(rec)
    assert abs(s.loss_rate - p) < SIGMAS * math.sqrt(p * (1 - p) / N_LONG)
    # Bursts of i.i.d. losses are geometric on {1, 2, ...} with mean 1/(1-p).
    q = 1 - p
    assert abs(s.mean_burst_length - 1 / q) < SIGMAS * math.sqrt(p / q**2 / s.n_bursts)


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_bernoulli_extremes(p):
    assert (BernoulliLoss(p).sample(1000, 0) == (p == 0.0)).all()


def _ge_rate_sigma(m: GilbertElliottLoss, n: int) -> float:
    """Standard deviation of the loss rate over n packets of a stationary GE channel.

    Losses Y_k given the states are independent with P(Y=1 | S) = loss_S, so
    Cov(Y_0, Y_j) = (loss_bad - loss_good)² π_b π_g λ^j with λ = 1 - p - r.
    """
    pb = m.stationary_bad
    rho = m.stationary_loss_rate
    lam = 1.0 - m.p - m.r
    var = rho * (1 - rho) + 2 * (m.loss_bad - m.loss_good) ** 2 * pb * (1 - pb) * lam / (1 - lam)
    return math.sqrt(var / n)


def test_gilbert_elliott_rate_and_mean_burst_within_bounds():
    m = GilbertElliottLoss(p=0.028, r=0.25)
    assert m.stationary_loss_rate == pytest.approx(0.028 / 0.278)
    assert m.mean_bad_sojourn == pytest.approx(4.0)
    s = loss_statistics(m.sample(N_LONG, 2024))
    assert abs(s.loss_rate - m.stationary_loss_rate) < SIGMAS * _ge_rate_sigma(m, N_LONG)
    # Loss bursts = bad sojourns, geometric with mean 1/r: bound from the burst count.
    r = m.r
    assert abs(s.mean_burst_length - 1 / r) < SIGMAS * math.sqrt((1 - r) / r**2 / s.n_bursts)
    # Burst-length histogram follows the geometric law too.
    for k in (1, 2, 5):
        expected = (1 - r) ** (k - 1) * r
        got = s.bursts.get(k, 0) / s.n_bursts
        assert abs(got - expected) < SIGMAS * math.sqrt(expected * (1 - expected) / s.n_bursts)


def test_gilbert_elliott_with_state_loss_probabilities():
    m = GilbertElliottLoss(p=0.05, r=0.2, loss_good=0.02, loss_bad=0.7)
    assert m.stationary_loss_rate == pytest.approx(0.2 * 0.7 + 0.8 * 0.02)
    s = loss_statistics(m.sample(N_LONG, 5))
    assert abs(s.loss_rate - m.stationary_loss_rate) < SIGMAS * _ge_rate_sigma(m, N_LONG)


def test_gilbert_elliott_starts_stationary():
    m = GilbertElliottLoss(p=0.1, r=0.3)
    n = 4000
    first_lost = np.array([not m.sample(1, seed)[0] for seed in range(n)])
    pb = m.stationary_bad
    assert abs(first_lost.mean() - pb) < SIGMAS * math.sqrt(pb * (1 - pb) / n)


def test_gilbert_elliott_degenerate_chains():
    assert GilbertElliottLoss(p=0.0, r=0.5).sample(1000, 1).all()
    alternating = GilbertElliottLoss(p=1.0, r=1.0).sample(10, 1)
    assert np.all(alternating[1:] != alternating[:-1])


def _expected_log_ceil(mu, sigma, kmax=100_000):
    """E[ln ceil X] and E[ceil X] for ln X ~ N(mu, sigma²), from P(ceil X <= k) = Φ((ln k - mu)/σ)."""
    k = np.arange(1, kmax + 1, dtype=float)
    cdf = norm.cdf((np.log(k) - mu) / sigma)
    pmf = np.diff(np.concatenate(([0.0], cdf)))
    return float(np.sum(pmf * np.log(k))), float(np.sum(1 - np.concatenate(([0.0], cdf[:-1]))))


def test_lognormal_durations_match_configured_law():
    m = LognormalLoss(mu_on=3.5, sigma_on=0.8, mu_off=2.0, sigma_off=0.6)
    rec = m.sample(N_LONG, 99)
    for lost, mu, sigma in ((True, m.mu_off, m.sigma_off), (False, m.mu_on, m.sigma_on)):
        d = _runs(rec, lost)
        assert d.size > 1000 and d.min() >= 1
        log_d = np.log(d)
        expected, _ = _expected_log_ceil(mu, sigma)
        # Rounding up to whole packets lifts the log-mean a little above mu.
        assert expected > mu and expected - mu < 0.1
        assert abs(log_d.mean() - expected) < SIGMAS * log_d.std(ddof=1) / math.sqrt(d.size)
        assert abs(log_d.std(ddof=1) - sigma) < 0.1 * sigma
        # P(duration <= k) is exactly the lognormal CDF at integer k.
        for k in (np.exp(mu) / 2, np.exp(mu), 2 * np.exp(mu)):
            k = math.floor(k)
            cdf = norm.cdf((math.log(k) - mu) / sigma)
            assert abs(np.mean(d <= k) - cdf) < SIGMAS * math.sqrt(cdf * (1 - cdf) / d.size)


def test_lognormal_starts_close_to_stationary():
    # Widely spread on periods: an unbiased (not length-biased) start would put packet 0
    # in an outage about half the time instead of a quarter.
    m = LognormalLoss(mu_on=2.0, sigma_on=1.5, mu_off=2.0, sigma_off=0.1)
    _, mean_on = _expected_log_ceil(m.mu_on, m.sigma_on)
    _, mean_off = _expected_log_ceil(m.mu_off, m.sigma_off)
    rate = mean_off / (mean_on + mean_off)
    assert 0.24 < rate < 0.27
    long_run = loss_statistics(m.sample(N_LONG, 3)).loss_rate
    assert abs(long_run - rate) < 0.015
    n = 4000
    first_lost = np.array([not m.sample(1, seed)[0] for seed in range(n)])
    # Length-biased resampling of 256 cycles is a close, not exact, stationary start.
    assert abs(first_lost.mean() - rate) < SIGMAS * math.sqrt(rate * (1 - rate) / n) + 0.01


def test_lognormal_from_seconds_shifts_mu():
    m = LognormalLoss.from_seconds(math.log(1.2), 0.5, math.log(0.24), 0.3)
    assert m.mu_on == pytest.approx(math.log(10))
    assert m.mu_off == pytest.approx(math.log(2))
    assert (m.sigma_on, m.sigma_off) == (0.5, 0.3)


def test_lognormal_zero_sigma_gives_fixed_durations():
    m = LognormalLoss(mu_on=math.log(7.5), sigma_on=0.0, mu_off=math.log(2.2), sigma_off=0.0)
    rec = m.sample(10_000, 0)
    assert set(_runs(rec, True).tolist()) == {3}
    assert set(_runs(rec, False).tolist()) == {8}


# --- reproducibility -------------------------------------------------------------------------

RANDOM_MODELS = [
    BernoulliLoss(0.2),
    GilbertElliottLoss(0.05, 0.3),
    GilbertElliottLoss(0.05, 0.3, loss_good=0.1, loss_bad=0.9),
    LognormalLoss(2.0, 1.0, 1.0, 0.5),
]


@pytest.mark.parametrize("model", RANDOM_MODELS, ids=str)
def test_seeded_reproducibility(model):
    a = model.sample(5000, 42)
    np.testing.assert_array_equal(a, model.sample(5000, 42))
    assert not np.array_equal(a, model.sample(5000, 43))
    g1, g2 = np.random.default_rng(42), np.random.default_rng(42)
    np.testing.assert_array_equal(model.sample(5000, g1), model.sample(5000, g2))
    ss = np.random.SeedSequence(7)
    np.testing.assert_array_equal(model.sample(100, ss), model.sample(100, np.random.SeedSequence(7)))
    r1, r2 = inject(3000, model, 9), inject(3000, model, 9)
    np.testing.assert_array_equal(r1.sample_received, r2.sample_received)
    assert r1.events == r2.events


@pytest.mark.parametrize("model", RANDOM_MODELS, ids=str)
def test_prefix_lengths_and_shapes(model):
    for n in (0, 1, 2, 7, 1000):
        out = model.sample(n, 1)
        assert out.shape == (n,) and out.dtype == bool


# --- trace replay ----------------------------------------------------------------------------


def test_trace_flags_one_per_line(tmp_path):
    f = tmp_path / "flags.txt"
    f.write_text("# recorded on node 3\n1\n1\n0\n1\n0\n0\n1\n")
    m = TraceLoss(str(f))
    expected = np.array([1, 1, 0, 1, 0, 0, 1], dtype=bool)
    np.testing.assert_array_equal(m.sample(7, 0), expected)
    np.testing.assert_array_equal(m.sample(4, 123), expected[:4])
    assert m.n_trace_packets == 7


def test_trace_flags_as_characters(tmp_path):
    f = tmp_path / "chars.txt"
    f.write_text("1110111\n0011111  # second line\n")
    expected = np.array([int(c) for c in "11101110011111"], dtype=bool)
    np.testing.assert_array_equal(read_trace(f), expected)
    np.testing.assert_array_equal(TraceLoss(f, kind="flags").sample(14, 0), expected)


def test_trace_sequence_numbers(tmp_path):
    f = tmp_path / "seq.txt"
    f.write_text("0 1 2\n5, 6\n9\n")
    expected = np.zeros(10, dtype=bool)
    expected[[0, 1, 2, 5, 6, 9]] = True
    np.testing.assert_array_equal(TraceLoss(str(f)).sample(10, 0), expected)
    longer = TraceLoss(str(f), kind="seq", length=12)
    np.testing.assert_array_equal(longer.sample(12, 0), np.concatenate([expected, [False, False]]))


def test_trace_sequence_numbers_that_look_binary(tmp_path):
    f = tmp_path / "seq01.txt"
    f.write_text("0\n1\n10\n11\n100\n")  # strictly increasing -> sequence numbers
    flags = read_trace(f)
    assert flags.size == 101 and np.flatnonzero(flags).tolist() == [0, 1, 10, 11, 100]


def test_trace_wrapping_sequence_counter(tmp_path):
    f = tmp_path / "wrap.txt"
    f.write_text("6 7 1 2 4 0\n")  # 3-bit counter: 6 7 | 9 10 12 | 16
    flags = read_trace(f, "seq", modulus=8)
    assert np.flatnonzero(flags).tolist() == [6, 7, 9, 10, 12, 16]


@pytest.mark.parametrize("kind", ["flags", "seq"])
def test_trace_write_read_round_trip_exact(tmp_path, kind):
    rec = GilbertElliottLoss(0.1, 0.3).sample(3000, 8)
    rec[-5:] = False  # trailing loss must survive the seq format too
    f = tmp_path / f"trace_{kind}.txt"
    write_trace(f, rec, kind=kind)
    model = TraceLoss(str(f), kind=kind)
    np.testing.assert_array_equal(model.sample(3000, 0), rec)
    np.testing.assert_array_equal(TraceLoss(str(f)).sample(3000, 1), rec)  # auto-detected
    real = inject(3000 * 6, model, seed=0)
    np.testing.assert_array_equal(real.packet_received, rec)


def test_trace_too_short_errors_or_wraps(tmp_path):
    f = tmp_path / "short.txt"
    f.write_text("1\n0\n1\n")
    with pytest.raises(ValueError, match=r"n_packets=5 exceeds the 3 packets") as exc:
        TraceLoss(str(f)).sample(5, 0)
    assert "wrap" in str(exc.value)
    wrapped = TraceLoss(str(f), wrap=True).sample(8, 0)
    np.testing.assert_array_equal(wrapped, [1, 0, 1, 1, 0, 1, 1, 0])
