"""Emulator: sources, loss options, the send plan, drift-free pacing, and agreement with the receiver's counts."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from wsnmocap.io import broad_data_dir, list_broad_trials, load_broad_trial
from wsnmocap.loss import BernoulliLoss, GilbertElliottLoss, NoLoss, parse_profile
from wsnmocap.resample import resample_trial
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    NodeConfig,
    Receiver,
    ReceiverSettings,
    SensorConfig,
    UpdateCollector,
    VirtualClock,
    arm_body,
    decode_packet,
)
from wsnmocap.streaming.emulator import Emulator, NodeSignal, load_source, parse_loss_options
from wsnmocap.streaming.recorder import Recorder

P, RATE = 6, 50.0
PERIOD = P / RATE


class FakeTime:
    """A clock that only moves when slept on, plus a fixed cost per send (a slow radio)."""

    def __init__(self, t0=1000.0, send_cost=0.0):
        self.now = t0
        self.send_cost = send_cost
        self.sent = []  # (time, bytes)

    def clock(self):
        return self.now

    def sleep(self, s):
        self.now += max(s, 0.0)

    def send(self, data):
        self.sent.append((self.now, data))
        self.now += self.send_cost


@pytest.fixture(scope="module")
def sim_signals():
    return load_source("sim", arm_body(), duration=12.0, seed=3)


def test_sim_source_sends_the_simulators_counts(sim_signals):
    rec = simulate_arm(RandomMotion(seed=3, length=12.0), duration=12.0, seed=3)
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        sig = sim_signals[nid]
        n = rec[seg]
        assert sig.segment == seg and sig.counts.dtype == np.int16 and sig.present.all()
        assert np.array_equal(sig.counts, np.hstack([n.gyr_counts, n.acc_counts, n.mag_counts]))


def test_nodes_on_other_segments_take_the_sources_signals_in_turn():
    base = arm_body()
    body = type(base)(nodes=base.nodes + (NodeConfig(3, "hand"), NodeConfig(4, "head")), joints=base.joints)
    sig = load_source("sim:extension", body, duration=2.0)
    assert np.array_equal(sig[3].counts, sig[1].counts) and np.array_equal(sig[4].counts, sig[2].counts)
    assert not np.array_equal(sig[1].counts, sig[2].counts)


def test_a_node_with_other_scaling_gets_its_own_counts():
    base = arm_body()
    coarse = SensorConfig(gyr_lsb=2e-3, acc_lsb=0.05, mag_lsb=1.0)
    body = type(base)(nodes=(NodeConfig(1, "humerus", coarse), base.nodes[1]), joints=base.joints)
    sig = load_source("sim", body, duration=2.0, seed=1)
    rec = simulate_arm(RandomMotion(seed=1, length=2.0), duration=2.0, seed=1)
    assert np.array_equal(sig[1].counts, coarse.to_counts(rec.humerus.gyr, rec.humerus.acc, rec.humerus.mag))


@pytest.mark.broad
def test_broad_source_is_the_trial_resampled_to_the_body_rate():
    trials = list_broad_trials()
    if broad_data_dir() is None or not trials:
        pytest.skip("BROAD trials not found (set WSNMOCAP_BROAD or put them in ../shared/data/broad)")
    name = trials[0].stem
    sig = load_source(f"broad:{name}", arm_body(), duration=5.0)
    r = resample_trial(load_broad_trial(name), RATE)
    want = SensorConfig().to_counts(r.gyr[:250], r.acc[:250], r.mag[:250])
    assert np.array_equal(sig[1].counts, want) and np.array_equal(sig[2].counts, want)
    assert len(sig[1]) == 250


def test_a_recording_source_never_sends_what_the_recording_lost(tmp_path):
    body = arm_body()
    sig = load_source("sim", body, duration=6.0, seed=5)
    emu = Emulator(body, sig, loss={1: "burst:at=10,packets=3", 2: "none"})
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    path = tmp_path / "src.h5"
    recorder = Recorder(path, body, clock=clock)
    rx.add_listener(recorder)
    ft = FakeTime()
    emu.run(ft.send, clock=ft.clock, sleep=ft.sleep)
    for t, b in ft.sent:
        clock.advance_to(t)
        rx.feed(b, t)
    rx.flush()
    recorder.close(rx.statistics())
    again = load_source(str(path), body)
    assert np.array_equal(again[1].present, np.repeat(~emu.plans[0].dropped, P)[: len(again[1])])
    assert again[2].present.all()
    present = again[1].present
    assert np.array_equal(again[1].counts[present], sig[1].counts[: len(present)][present])
    ft = FakeTime()
    res = Emulator(body, again).run(ft.send, clock=ft.clock, sleep=ft.sleep)
    assert res.nodes[1].source_gaps == 3 and res.nodes[1].dropped == 0 and res.nodes[1].lost_between == 3


def test_source_errors_name_the_source(tmp_path):
    body = arm_body()
    with pytest.raises(ValueError, match="sim:walk"):
        load_source("sim:walk", body)
    with pytest.raises(FileNotFoundError, match="nope.h5"):
        load_source("nope.h5", body)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="junk.h5"):
        load_source(str(junk), body)
    with pytest.raises(ValueError, match="duration"):
        load_source("sim", body, duration=-1)
    with pytest.raises(ValueError, match="broad:"):
        load_source("broad:", body)


def test_loss_options_global_per_segment_and_per_id():
    body = arm_body()
    m = parse_loss_options(["ge:p=0.028,r=0.25"], body)
    assert m == {1: GilbertElliottLoss(0.028, 0.25), 2: GilbertElliottLoss(0.028, 0.25)}
    m = parse_loss_options(["humerus=ge:p=0.028,r=0.25", "forearm=none"], body)
    assert m == {1: GilbertElliottLoss(0.028, 0.25), 2: NoLoss()}
    m = parse_loss_options(["bernoulli:0.1", "2=bernoulli:0.3"], body)
    assert m == {1: BernoulliLoss(0.1), 2: BernoulliLoss(0.3)}
    assert parse_loss_options([], body) == {1: NoLoss(), 2: NoLoss()}
    with pytest.raises(ValueError, match="elbow"):
        parse_loss_options(["elbow=none"], body)
    with pytest.raises(ValueError, match="humerus=ge:p=2"):
        parse_loss_options(["humerus=ge:p=2,r=0.1"], body)


def test_plan_is_seeded_and_follows_the_loss_model(sim_signals):
    body = arm_body()
    model = parse_profile("ge:p=0.05,r=0.3")
    a = Emulator(body, sim_signals, loss=model, seed=8)
    b = Emulator(body, sim_signals, loss=model, seed=8)
    c = Emulator(body, sim_signals, loss=model, seed=9)
    for pa, pb in zip(a.plans, b.plans):
        assert np.array_equal(pa.dropped, pb.dropped)
    assert any(not np.array_equal(pa.dropped, pc.dropped) for pa, pc in zip(a.plans, c.plans))
    # The two nodes draw independently.
    assert not np.array_equal(a.plans[0].dropped, a.plans[1].dropped)
    for plan in a.plans:
        assert len(plan) == len(sim_signals[plan.node_id]) // P
        first = decode_packet(plan.packets[0])
        assert (first.node_id, first.seq, first.counter) == (plan.node_id, 0, 0)
        assert np.array_equal(first.raw, sim_signals[plan.node_id].counts[:P])


@pytest.mark.parametrize("send_cost", [0.0, 0.004, 0.025])
def test_pacing_uses_absolute_deadlines(sim_signals, send_cost):
    """Sends happen at their deadlines; a stall delays only what fell due meanwhile, then the schedule resumes (no drift)."""
    body = arm_body()
    emu = Emulator(body, sim_signals, speed=2.0)
    spacing = PERIOD / 2 / 2.0  # two nodes, speed 2: one slot every 0.03 s
    ft = FakeTime(send_cost=send_cost)
    stall_at, stall = 40, 0.5
    real_send = ft.send

    def send(b):
        real_send(b)
        if len(ft.sent) == stall_at:
            ft.now += stall

    t0 = ft.now
    res = emu.run(send, clock=ft.clock, sleep=ft.sleep)
    off, who, which = emu.schedule()
    times = np.array([t for t, _ in ft.sent])
    assert len(times) == len(off) == res.sent
    late = times - (t0 + off)
    assert np.all(late >= -1e-9)
    # Each send costs less than the slot spacing: outside the stall every send is exactly on time
    # (relative sleeps would drift by send_cost per packet).
    assert np.allclose(late[:stall_at], 0.0, atol=1e-9)
    # Catching up gains (spacing − send_cost) per slot.
    caught_up = stall_at + int(np.ceil(stall / (spacing - send_cost))) + 2
    assert np.allclose(late[caught_up:], 0.0, atol=1e-9)
    assert late.max() <= stall + send_cost + 1e-9 and res.late_max == pytest.approx(late.max(), abs=1e-9)
    # Each node's packets go out in order and interleave with the other node's.
    for plan in emu.plans:
        mine = [decode_packet(b).seq for _, b in ft.sent if decode_packet(b).node_id == plan.node_id]
        assert mine == list(range(len(plan)))
    assert off[1] - off[0] == pytest.approx(spacing)


def test_receiver_counts_equal_the_emulators(sim_signals):
    body = arm_body(receiver=ReceiverSettings(reorder_timeout=None))
    emu = Emulator(body, sim_signals, loss={1: "ge:p=0.06,r=0.25", 2: "bernoulli:0.08"}, seed=5,
                   duplicate=0.05, corrupt=0.05, seq0=65500)
    ft = FakeTime()
    res = emu.run(ft.send, clock=ft.clock, sleep=ft.sleep)
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])
    for t, b in ft.sent:
        clock.advance_to(t)
        rx.feed(b, t)
    rx.flush()
    st = rx.statistics()
    assert st["datagrams"] == res.sent == len(ft.sent)
    for nid, n in res.nodes.items():
        s = st["nodes"][nid]
        assert n.dropped > 0 and n.corrupted > 0 and n.duplicates > 0
        assert s["lost"] == n.lost_between
        assert s["received"] == n.delivered
        assert s["duplicates"] == n.duplicates
        assert s["crc_errors"] == n.corrupted
        assert s["restarts"] == 0  # the 65535 -> 0 wrap is one step
        assert n.sent == n.delivered + n.corrupted + n.duplicates
        assert n.packets == n.dropped + n.corrupted + n.delivered + n.source_gaps
    assert st["decode_errors"]["crc"] == sum(n.corrupted for n in res.nodes.values())


def test_stop_and_duration_end_a_run_early(sim_signals):
    body = arm_body()
    emu = Emulator(body, sim_signals, loss="bernoulli:0.2", seed=1)
    ft = FakeTime()
    res = emu.run(ft.send, clock=ft.clock, sleep=ft.sleep, duration=3.0)
    assert all(n.packets == 25 for n in res.nodes.values()) and not res.stopped
    assert sum(n.dropped for n in res.nodes.values()) == sum(int(p.dropped[:25].sum()) for p in emu.plans)
    stop = threading.Event()
    calls = []

    def send(b):
        calls.append(b)
        if len(calls) == 7:
            stop.set()

    ft = FakeTime()
    res = Emulator(body, sim_signals).run(send, stop=stop, clock=ft.clock, sleep=ft.sleep)
    assert res.stopped and len(calls) == 7 and sum(n.packets for n in res.nodes.values()) == 7


def test_a_send_error_is_counted_not_raised(sim_signals):
    body = arm_body()

    def refuse(_):
        raise ConnectionRefusedError("nobody listening")

    ft = FakeTime()
    res = Emulator(body, sim_signals).run(refuse, clock=ft.clock, sleep=ft.sleep, duration=1.2)
    assert res.sent == 0 and all(n.packets == 10 for n in res.nodes.values())


def test_bad_arguments_are_value_errors(sim_signals):
    body = arm_body()
    for kw, match in (({"speed": 0}, "speed"), ({"seed": -1}, "seed"), ({"duplicate": 2}, "duplicate"),
                      ({"corrupt": -0.1}, "corrupt"), ({"seq0": 70000}, "seq0"), ({"loss": "nope"}, "nope")):
        with pytest.raises(ValueError, match=match):
            Emulator(body, sim_signals, **kw)
    with pytest.raises(ValueError, match="node 9"):
        Emulator(body, {9: NodeSignal(9, "x", np.zeros((6, 9), np.int16), np.ones(6, bool))})
    with pytest.raises(ValueError, match="body"):
        Emulator("arm", sim_signals)
    with pytest.raises(ValueError, match="duration"):
        Emulator(body, sim_signals).run(lambda b: None, duration=0)
