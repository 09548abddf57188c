"""The loss-tolerant estimator on the VQF backend (hybrid/vqf_loop.py): strategies, batch = streaming."""

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.estimators import estimate
from wsnmocap.filters.vqf import VQFFilter, vqf_inputs
from wsnmocap.hybrid import LossTolerantEstimator, RecoverySettings, mu_lambda
from wsnmocap.hybrid.vqf_loop import missed_velocity

from test_filters_vqf import DT, moving_sensor

vqf = pytest.importorskip("vqf")

SUPPORTED = ["hold", "slerp", "slerp-output", "interp", "dt-stretch", "interp+slerp", "dt-stretch+slerp-output"]
SPP = 6


def lossy_mask(n, seed=3, spp=SPP):
    """Packets of ``spp`` samples lost in bursts of 1-5 packets, about one in four."""
    rng = np.random.default_rng(seed)
    pk = np.ones(-(-n // spp), bool)
    k = 3
    while k < pk.size:
        burst = rng.integers(1, 6)
        pk[k:k + burst] = False
        k += burst + rng.integers(3, 15)
    return np.repeat(pk, spp)[:n]


@pytest.mark.parametrize("strategy", SUPPORTED)
def test_lossless_equals_vqf_directly(strategy):
    _, g, a, m = moving_sensor(n=500)
    ref = vqf.VQF(DT).updateBatch(g, a, m)["quat9D"]
    r = LossTolerantEstimator("vqf", strategy).run(g, a, m, dt=DT)
    np.testing.assert_allclose(r.q, ref, rtol=0, atol=1e-12)
    assert not r.in_gap.any() and not r.lam.any() and np.all(r.mu == 1.0)


@pytest.mark.parametrize("strategy", SUPPORTED)
@pytest.mark.parametrize("gap_output", ["hold", "predict"])
def test_batch_equals_packet_by_packet_and_chunks(strategy, gap_output):
    _, g, a, m = moving_sensor(n=600, seed=1)
    rec = lossy_mask(600)
    s = RecoverySettings(gap_output=gap_output, interp_accmag=strategy == "interp")
    whole = LossTolerantEstimator("vqf", strategy, settings=s).run(g, a, m, dt=DT, received=rec)
    assert whole.in_gap.any()
    est = LossTolerantEstimator("vqf", strategy, settings=s)
    parts, lost = [], 0
    for i in range(0, 600, SPP):
        if not rec[i]:
            lost += SPP
            continue
        parts.append(est.push_packet(g[i:i + SPP], a[i:i + SPP], m[i:i + SPP], dt=DT, lost_before=lost))
        lost = 0
    streamed = type(whole).concatenate(parts)
    k = streamed.q.shape[0]
    for name in ("q", "in_gap", "lam", "mu"):
        np.testing.assert_array_equal(getattr(streamed, name), getattr(whole, name)[:k], err_msg=name)
    est = LossTolerantEstimator("vqf", strategy, settings=s)
    cuts = [0, 5, 31, 32, 200, 413, 600]  # cuts inside gaps and inside received runs
    chunked = type(whole).concatenate([est.run(g[i:j], a[i:j], m[i:j], dt=DT, received=rec[i:j])
                                       for i, j in zip(cuts, cuts[1:])])
    for name in ("q", "in_gap", "lam", "mu"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name), err_msg=name)


def test_hold_is_vqf_on_the_received_samples_holding_through_gaps():
    _, g, a, m = moving_sensor(n=600, seed=2)
    rec = lossy_mask(600)
    r = LossTolerantEstimator("vqf", "hold").run(g, a, m, dt=DT, received=rec)
    ref = vqf.VQF(DT).updateBatch(g[rec], a[rec], m[rec])["quat9D"]
    np.testing.assert_allclose(r.q[rec], ref, rtol=0, atol=1e-12)
    last = np.maximum.accumulate(np.where(rec, np.arange(600), 0))
    np.testing.assert_array_equal(r.q[~rec], r.q[last[~rec]])
    starts = np.flatnonzero(rec[1:] & ~rec[:-1]) + 1
    np.testing.assert_array_equal(np.flatnonzero(r.lam), starts)
    lengths = [next(j for j in range(1, st + 1) if rec[st - j]) - 1 for st in starts]
    np.testing.assert_array_equal(r.lam[starts], lengths)


def test_interp_feeds_vqf_the_interpolated_gyro_with_acc_and_mag_skipped():
    _, g, a, m = moving_sensor(n=600, seed=4)
    rec = lossy_mask(600)
    r = LossTolerantEstimator("vqf", "interp").run(g, a, m, dt=DT, received=rec)
    # Independent rebuild: gaps' gyro linearly interpolated between their neighbours, acc/mag "absent" (zeros).
    gi, ai, mi = g.copy(), a.copy(), m.copy()
    idx = np.arange(600)
    for c in range(3):
        gi[~rec, c] = np.interp(idx[~rec], idx[rec], g[rec, c])
    ai[~rec] = 0.0
    mi[~rec] = 0.0
    first = np.flatnonzero(rec)[0]
    ref = vqf.VQF(DT).updateBatch(gi[first:], ai[first:], mi[first:])["quat9D"]
    np.testing.assert_allclose(r.q[rec], ref[rec[first:]], rtol=0, atol=1e-9)


def test_dt_stretch_bridges_a_constant_rotation():
    """Turning about the vertical at a constant rate with no magnetometer: dt-stretch loses nothing, hold loses λ·Δt·ω."""
    n = 900
    w = np.array([0.0, 0.0, 0.9])
    q = qt.multiply(qt.from_rotvec(np.array([0.0, 0.0, 0.3])), qt.from_rotvec(np.arange(n)[:, None] * DT * w))
    acc = qt.rotate(qt.conjugate(q), np.broadcast_to([0, 0, 9.81], (n, 3)))
    gyr = np.tile(w, (n, 1))  # body rate of q0 ⊗ exp(w·t)
    rec = np.ones(n, bool)
    rec[600:630] = False
    opts = {"use_mag": False, "motion_bias_est_enabled": False, "rest_bias_est_enabled": False}
    full = LossTolerantEstimator("vqf", "hold", filter_options=opts).run(gyr, acc, None, dt=DT).q
    kw = dict(dt=DT, received=rec)
    stretch = LossTolerantEstimator("vqf", "dt-stretch", filter_options=opts).run(gyr, acc, None, **kw).q
    hold = LossTolerantEstimator("vqf", "hold", filter_options=opts).run(gyr, acc, None, **kw).q
    assert np.degrees(qt.angle_between(stretch[630:], full[630:])).max() < 1e-6
    assert np.degrees(qt.angle_between(hold[-1], full[-1])) == pytest.approx(np.degrees(30 * DT * 0.9), rel=1e-3)


@pytest.mark.parametrize("strategy", ["slerp", "slerp-output"])
def test_slerp_blends_the_first_sample_after_a_gap(strategy):
    _, g, a, m = moving_sensor(n=300, seed=5)
    rec = np.ones(300, bool)
    rec[100:124] = False
    est = LossTolerantEstimator("vqf", strategy)
    r0 = est.run(g[:125], a[:125], m[:125], dt=DT, received=rec[:125])
    plain = LossTolerantEstimator("vqf", "hold").run(g[:125], a[:125], m[:125], dt=DT, received=rec[:125]).q
    mu = mu_lambda(24, 4, 1)
    q_s = estimate(a[124:125], m[124:125], method="triad")[0]
    np.testing.assert_allclose(r0.q[124], qt.slerp(q_s, plain[124], mu), atol=1e-12)
    assert r0.mu[124] == mu and r0.lam[124] == 24
    if strategy == "slerp":
        np.testing.assert_allclose(est.filter.q, r0.q[124], atol=1e-12)
    else:
        np.testing.assert_allclose(est.filter.q, plain[124], atol=1e-12)


def test_predict_turns_the_held_output_by_the_last_rate():
    _, g, a, m = moving_sensor(n=200, seed=6)
    rec = np.ones(200, bool)
    rec[80:92] = False
    r = LossTolerantEstimator("vqf", "hold", settings=RecoverySettings(gap_output="predict")).run(g, a, m, dt=DT, received=rec)
    steps = np.arange(1, 13)[:, None] * DT
    np.testing.assert_allclose(r.q[80:92], qt.multiply(r.q[79], qt.from_rotvec(steps * g[79])), atol=1e-12)


def test_bias_and_rest_state_survive_a_gap():
    _, g, a, m = moving_sensor(n=300, seed=7)
    est = LossTolerantEstimator("vqf", "slerp")
    est.run(g[:150], a[:150], m[:150], dt=DT)
    before = est.filter.vqf_state
    est.push_packet(g[174:175], a[174:175], m[174:175], dt=DT, lost_before=24)
    direct = vqf.VQF(DT)
    direct.state = before
    direct.updateBatch(g[174:175], a[174:175], m[174:175])
    after = est.filter.vqf_state
    for key in ("bias", "biasP", "restT", "restDetected", "restLastGyrLp", "magRefNorm", "magRefDip", "delta", "accQuat"):
        np.testing.assert_array_equal(np.asarray(after[key]), np.asarray(direct.state[key]), err_msg=key)


@pytest.mark.parametrize("strategy", ["gated", "interp+gated", "adaptive-gain", "ekf", "ekf+slerp", "interp+window"])
def test_strategies_vqf_cannot_run_are_refused_by_name(strategy):
    with pytest.raises(ValueError, match="VQF backend"):
        LossTolerantEstimator("vqf", strategy)


def test_wrong_rate_is_refused_naming_dt():
    _, g, a, m = moving_sensor(n=20)
    est = LossTolerantEstimator("vqf", "hold", filter_options={"ts": 0.01})
    with pytest.raises(ValueError, match="dt"):
        est.run(g, a, m, dt=DT)


def test_vqf_inputs_marks_missing_rows_as_zero():
    a = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 1.0]])
    a0, m0 = vqf_inputs(a, None)
    assert m0 is None and np.array_equal(a0, [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])


def test_body_file_with_filter_vqf_streams_as_vqf_directly():
    from wsnmocap.streaming.body import parse_body

    body = parse_body('rate = 50.0\n[estimator]\nfilter = "vqf"\nstrategy = "slerp"\n'
                      '[estimator.filter_options]\ntau_acc = 2.0\n[[nodes]]\nid = 1\nsegment = "humerus"\n')
    est = body.nodes[0].estimator.build()
    _, g, a, m = moving_sensor(n=60)
    q = np.vstack([est.push_packet(g[i:i + SPP], a[i:i + SPP], m[i:i + SPP], dt=body.dt).q for i in range(0, 60, SPP)])
    np.testing.assert_allclose(q, vqf.VQF(body.dt, tauAcc=2.0).updateBatch(g, a, m)["quat9D"], rtol=0, atol=1e-12)


def test_demo_runs_slerp_on_vqf_and_refuses_what_vqf_cannot_run():
    from wsnmocap.experiments import DEFAULT_STRATEGIES, method_specs
    from wsnmocap.experiments.arm_extension import run_method

    assert "slerp@vqf" in DEFAULT_STRATEGIES
    spec = {s.key: s for s in method_specs("slerp,slerp@vqf")}["slerp@vqf"]
    assert (spec.filter, spec.strategy, spec.label) == ("vqf", "slerp", "VQF + slerp")
    _, g, a, m = moving_sensor(n=120)
    rec = lossy_mask(120)
    q = run_method(spec, g, a, m, DT, rec)
    np.testing.assert_array_equal(q, LossTolerantEstimator("vqf", "slerp").run(g, a, m, dt=DT, received=rec).q)
    for bad in ("gated@vqf", "slerp@mahony"):
        with pytest.raises(ValueError, match="vqf|VQF"):
            method_specs(bad)


def test_samples_lost_before_the_first_one_are_nan_and_no_gap():
    _, g, a, m = moving_sensor(n=60)
    rec = np.ones(60, bool)
    rec[:10] = False
    g[12] = np.nan  # a received but unusable sample is a one-sample gap
    r = LossTolerantEstimator("vqf", "slerp").run(g, a, m, dt=DT, received=rec)
    assert np.isnan(r.q[:10]).all() and np.isnan(r.mu[:10]).all() and r.in_gap[:10].all()
    assert r.lam[10] == 0 and r.mu[10] == 1.0 and np.isfinite(r.q[10:]).all()
    assert r.in_gap[12] and r.lam[13] == 1 and np.isnan(r.mu[12])
    np.testing.assert_array_equal(r.q[12], r.q[11])


def _lowpass_add_pulse(v, dv_6d, lost, after):
    """Hand replay of a missed velocity: VQF's own filterStep fed dv/(lost·ts) in frame I, then zeros, added to its low-pass."""
    st = v.state
    x = qt.rotate(qt.conjugate(np.asarray(st["accQuat"])), dv_6d) / (lost * DT)
    co = v.coeffs
    lp, last = np.asarray(st["accLpState"]).copy(), np.asarray(st["lastAccLp"]).copy()
    for i in range(3):
        s = np.zeros(2)
        for k in range(lost + after):
            y = vqf.VQF.filterStep(x[i] if k < lost else 0.0, np.asarray(co["accLpB"]), np.asarray(co["accLpA"]), s)
        lp[2 * i:2 * i + 2] += s
        last[i] += y
    st["accLpState"], st["lastAccLp"] = lp, last
    v.state = st


def test_bridge_on_vqf_puts_the_node_increment_into_gyrquat():
    """run_bridged sets q at the gap's end; on VQF that is gyrQuat ⊗ increment, all else as before the gap.

    Then, after gap_velocity_window (here 0.5 s: 25 samples) fused after the gap, the acc low-pass is given the
    gap's velocity change, estimated from the 25 samples on each side (replayed here with VQF's own filter).
    """
    from wsnmocap.hybrid import NodePackets, run_bridged
    from wsnmocap.hybrid.bridge import packet_increment
    from wsnmocap.hybrid.vqf_loop import missed_velocity

    n = 60 * SPP
    q_true, g, a, m = moving_sensor(n=n, seed=8)
    node = qt.multiply(np.tile(qt.conjugate(q_true[0]), (60, 1)), q_true[SPP - 1::SPP])  # node frame = start pose
    rec = np.ones(60, bool)
    rec[30:34] = False
    pk = NodePackets(rec, node, np.full((60, 5, 3), np.nan), np.full(60, 1e-6))
    # The bridge strategy builds; the driver runs it as hold. A 0.5 s window: 25 samples.
    est = LossTolerantEstimator("vqf", "bridge", filter_options={"gap_velocity_window": 0.5})
    res, counts = run_bridged(est, g, a, m, DT, pk, SPP)
    assert counts.bridged == 1
    # Replay by hand: VQF on the samples before the gap, gyrQuat turned by the node's increment, then the rest.
    direct = vqf.VQF(DT)
    pre = direct.updateBatch(g[:30 * SPP], a[:30 * SPP], m[:30 * SPP])["quat6D"][-25:]
    st = direct.state
    # The node's orientation at the sample before the first packet after the gap, as the driver derives it.
    node_last = qt.multiply(node[34], qt.conjugate(packet_increment(g[34 * SPP:35 * SPP], DT)))
    inc = qt.multiply(qt.conjugate(node[29]), node_last)
    st["gyrQuat"] = qt.normalize(qt.multiply(np.asarray(st["gyrQuat"]), inc))
    direct.state = st
    k = 34 * SPP
    post = direct.updateBatch(g[k:k + 25], a[k:k + 25], m[k:k + 25])
    np.testing.assert_allclose(res.q[k:k + 25], post["quat9D"], rtol=0, atol=1e-9)
    dv = missed_velocity(qt.rotate(pre, a[30 * SPP - 25:30 * SPP]), qt.rotate(post["quat6D"], a[k:k + 25]), DT)
    _lowpass_add_pulse(direct, dv, 4 * SPP, 25)
    tail = direct.updateBatch(g[k + 25:], a[k + 25:], m[k + 25:])["quat9D"]
    np.testing.assert_allclose(res.q[k + 25:], tail, rtol=0, atol=1e-9)
    lossless = vqf.VQF(DT).updateBatch(g, a, m)["quat9D"]
    assert np.degrees(qt.angle_between(res.q[k:], lossless[k:])).max() < 1.0


def test_missed_velocity_of_a_known_oscillation():
    """Horizontal velocity v(t) = V·sin(ωt + φ) (zero mean over whole periods), one period each side of a gap."""
    dt, om = 0.01, 2 * np.pi
    t = np.arange(300) * dt
    vel = np.c_[0.8 * np.sin(om * t + 0.4), -0.5 * np.sin(om * t + 1.9)]
    acc = np.gradient(vel, dt, axis=0)
    sf = np.c_[acc, np.full(300, 9.81)]  # specific force: gravity's part is vertical
    before, after = sf[:100], sf[150:250]  # samples 100..149 lost
    dv = missed_velocity(before, after, dt)
    np.testing.assert_allclose(dv[:2], vel[150] - vel[99], atol=0.03)
    assert dv[2] == 0.0


def test_basicvqf_backend_lossless_and_streaming():
    _, g, a, m = moving_sensor(n=300, seed=9)
    ref = vqf.BasicVQF(DT).updateBatch(g, a, m)["quat9D"]
    np.testing.assert_allclose(LossTolerantEstimator("basicvqf", "interp+slerp").run(g, a, m, dt=DT).q, ref, rtol=0, atol=1e-12)
    rec = lossy_mask(300)
    whole = LossTolerantEstimator("basicvqf", "dt-stretch").run(g, a, m, dt=DT, received=rec)
    est = LossTolerantEstimator("basicvqf", "dt-stretch")
    parts = [est.run(g[i:j], a[i:j], m[i:j], dt=DT, received=rec[i:j]) for i, j in ((0, 40), (40, 41), (41, 300))]
    np.testing.assert_array_equal(type(whole).concatenate(parts).q, whole.q)


def test_true_reseed_bound_on_vqf():
    """bound:true-reseed on VQF: truth at each gap's first sample (through gyrQuat), VQF's own steps elsewhere."""
    from types import SimpleNamespace

    from wsnmocap.evaluation.bounds import true_reseed

    q_true, g, a, m = moving_sensor(n=300, seed=10)
    rec = np.ones(300, bool)
    rec[100:130] = False
    trial = SimpleNamespace(gyr=g, acc=a, mag=m, quat_ref=q_true, rate=1.0 / DT)
    out = true_reseed(LossTolerantEstimator("vqf", "hold"), trial, rec)
    direct = VQFFilter()
    ref = direct.run(g[:100], a[:100], m[:100], dt=DT).q
    np.testing.assert_allclose(out[:100], ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[100:130], np.tile(out[99], (30, 1)))
    np.testing.assert_allclose(out[130], q_true[130], rtol=0, atol=1e-12)
    direct.q = q_true[130]
    np.testing.assert_allclose(out[131:], direct.run(g[131:], a[131:], m[131:], dt=DT).q, rtol=0, atol=1e-12)


def translating_sensor(n, seed=0, amplitude=(0.25, 0.15)):
    """A slowly turning sensor moved back and forth horizontally (0.8 Hz, ``amplitude`` m): (q, gyr, acc, mag)."""
    from test_filters_vqf import FIELD, UP

    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    w = np.c_[0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), np.full(n, 0.25)]
    q = np.empty((n, 4))
    q[0] = qt.from_rotvec(np.array([0.2, -0.1, 0.5]))
    for k in range(1, n):
        q[k] = qt.normalize(qt.multiply(q[k - 1], qt.from_rotvec(w[k] * DT)))
    om = 2 * np.pi * 0.8
    lin = np.c_[-amplitude[0] * om ** 2 * np.sin(om * t), -amplitude[1] * om ** 2 * np.sin(1.3 * om * t + 1.0), np.zeros(n)]
    qc = qt.conjugate(q)
    acc = qt.rotate(qc, lin + UP) + rng.normal(0, 0.05, (n, 3))
    mag = qt.rotate(qc, np.broadcast_to(FIELD, (n, 3))) + rng.normal(0, 0.3, (n, 3))
    return q, w + rng.normal(0, 0.005, (n, 3)), acc, mag


def _bridged_translation(amplitude, window):
    """RMSE (°, received samples after 20 s) of VQF bridged across 4-packet gaps with the node's exact values."""
    from wsnmocap.hybrid import NodePackets, run_bridged

    n = 4200
    q, g, a, m = translating_sensor(n, amplitude=amplitude)
    packets = n // SPP
    rng = np.random.default_rng(5)
    rec_pk = np.ones(packets, bool)
    k = 40
    while k < packets:
        rec_pk[k:k + 4] = False
        k += 4 + rng.integers(20, 40)
    node = qt.multiply(np.tile(qt.conjugate(q[0]), (packets, 1)), q[SPP - 1::SPP])
    pk = NodePackets(rec_pk, node, np.full((packets, 5, 3), np.nan), np.full((packets, 5), 1e-6))
    rec = np.repeat(rec_pk, SPP)
    sel = rec & (np.arange(n) >= 1000)

    def rmse(qe):
        return float(np.sqrt(np.mean(np.degrees(qt.angle_between(qe[sel], q[sel])) ** 2)))
    lossless = LossTolerantEstimator("vqf", "hold").run(g, a, m, dt=DT).q
    est = LossTolerantEstimator("vqf", "hold", filter_options={"gap_velocity_window": window})
    return rmse(run_bridged(est, g, a, m, DT, pk, SPP)[0].q), rmse(lossless)


def test_a_bridged_gap_gets_the_velocity_change_the_acc_lowpass_missed():
    """Moving back and forth, VQF skipping the gaps' acc tilts for seconds; the missed velocity takes most of it back."""
    off, lossless = _bridged_translation((0.25, 0.15), 0.0)
    on, _ = _bridged_translation((0.25, 0.15), 0.5)
    assert off > 3.0 * lossless  # the disturbance: the lost part of each oscillation
    assert on < 0.6 * off
    # Without translation the estimate finds only noise: the error (about 0.2°) moves by under 0.03°.
    still_off, _ = _bridged_translation((0.0, 0.0), 0.0)
    still_on, _ = _bridged_translation((0.0, 0.0), 0.5)
    assert abs(still_on - still_off) < 0.03


def test_bridged_gaps_batch_equals_packet_by_packet_with_the_velocity_windows():
    """The live receiver's call order (lost rows, then the bridge, then the packet) gives the batch driver's output."""
    from wsnmocap.hybrid import NodePackets, run_bridged
    from wsnmocap.hybrid.bridge import bridge_orientation, packet_increment

    n = 130 * SPP
    q, g, a, m = translating_sensor(n, seed=2)
    packets = n // SPP
    rec_pk = np.ones(packets, bool)
    for s0, ln in ((40, 3), (46, 2), (52, 1), (90, 5), (96, 1)):  # gaps closer than the window, and one farther
        rec_pk[s0:s0 + ln] = False
    node = qt.multiply(np.tile(qt.conjugate(q[0]), (packets, 1)), q[SPP - 1::SPP])
    pk = NodePackets(rec_pk, node, np.full((packets, 5, 3), np.nan), np.full((packets, 5), 1e-6))
    whole, counts = run_bridged(LossTolerantEstimator("vqf", "hold"), g, a, m, DT, pk, SPP)
    assert counts.bridged == 5
    est = LossTolerantEstimator("vqf", "hold")
    parts, lost, last = [], 0, None
    for u in range(packets):
        sl = slice(u * SPP, (u + 1) * SPP)
        if not rec_pk[u]:
            lost += SPP
            continue
        if lost:
            parts.append(est.run(np.full((lost, 3), np.nan), np.full((lost, 3), np.nan), np.full((lost, 3), np.nan),
                                 dt=DT, received=np.zeros(lost, bool)))
            node_last = qt.multiply(node[u], qt.conjugate(packet_increment(g[sl], DT)))
            est.filter.q = bridge_orientation(parts[-2].q[-1], node[last], node_last)
        parts.append(est.push_packet(g[sl], a[sl], m[sl], dt=DT, lost_before=0))
        lost, last = 0, u
    streamed = type(whole).concatenate(parts)
    np.testing.assert_array_equal(streamed.q, whole.q)
    # And the windows did act: without them the output differs after the first gap.
    plain = run_bridged(LossTolerantEstimator("vqf", "hold", filter_options={"gap_velocity_window": 0.0}),
                        g, a, m, DT, pk, SPP)[0]
    assert not np.array_equal(plain.q[43 * SPP:], whole.q[43 * SPP:])


def test_a_gap_before_the_window_is_full_gets_its_velocity_from_the_samples_it_has():
    """Gap, 10 samples, gap: the first gap's velocity comes at the second gap (after 10), whose window before is those 10."""
    q, g, a, m = translating_sensor(300, seed=3)
    nan = np.full((12, 3), np.nan)
    est = LossTolerantEstimator("vqf", "hold", filter_options={"gap_velocity_window": 0.5})  # 25 samples
    est.run(g[:200], a[:200], m[:200], dt=DT)
    est.run(nan, nan, nan, dt=DT, received=np.zeros(12, bool))
    est.filter.q = q[211]
    first = est.run(g[212:222], a[212:222], m[212:222], dt=DT).q
    est.run(nan[:6], nan[:6], nan[:6], dt=DT, received=np.zeros(6, bool))
    est.filter.q = q[227]
    second = est.run(g[228:], a[228:], m[228:], dt=DT).q
    # By hand: VQF itself, the orientation set through gyrQuat (VQFFilter.q), the pulses through VQF's filterStep.
    direct = VQFFilter(ts=DT)
    direct.check_dt(np.array([DT]))  # makes the vqf.VQF object
    pre = direct.vqf.updateBatch(g[:200], a[:200], m[:200])["quat6D"][-25:]
    direct.q = q[211]
    got = direct.vqf.updateBatch(g[212:222], a[212:222], m[212:222])
    np.testing.assert_allclose(first, got["quat9D"], rtol=0, atol=1e-12)
    dv = missed_velocity(qt.rotate(pre, a[175:200]), qt.rotate(got["quat6D"], a[212:222]), DT)
    _lowpass_add_pulse(direct.vqf, dv, 12, 10)
    direct.q = q[227]
    post = direct.vqf.updateBatch(g[228:253], a[228:253], m[228:253])
    dv = missed_velocity(qt.rotate(got["quat6D"], a[212:222]), qt.rotate(post["quat6D"], a[228:253]), DT)
    _lowpass_add_pulse(direct.vqf, dv, 6, 25)
    rest = direct.vqf.updateBatch(g[253:], a[253:], m[253:])["quat9D"]
    np.testing.assert_allclose(second, np.vstack([post["quat9D"], rest]), rtol=0, atol=1e-9)
