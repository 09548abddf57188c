"""Live ``bridge`` / ``bridge+fill`` in the receiver equal the batch driver (run_bridged) bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wsnmocap import quaternion as qt
from wsnmocap.hybrid import NodePackets, run_bridged
from wsnmocap.node import DEFAULT_EXP_BITS, DEFAULT_SPANS, decode_history, history_entries, packet_spans
from wsnmocap.streaming import Receiver, ReceiverSettings, UpdateCollector, VirtualClock, arm_body
from wsnmocap.outputs.websocket import correction_to_json
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.session import with_strategy
from wsnmocap.streaming.wire import decode_packet

P = 6
LOSS = "ge:p=0.06,r=0.3"


def v2_body(strategy, wire="v2"):
    body = dataclasses.replace(arm_body(receiver=ReceiverSettings(jump_tolerance=None)), wire_format=wire)
    return with_strategy(body, strategy)


def receive(body, plans, listener=None):
    """Feed every delivered packet of ``plans`` in slot order on a virtual clock; the collector and receiver.

    ``listener(rx, clock)``, when given, makes one more listener (e.g. a recorder) before the first packet.
    """
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])
    if listener is not None:
        rx.add_listener(listener(rx, clock))
    n = max(len(p.packets) for p in plans)
    for k in range(n):
        t = 100.0 + (k + 1) * P / body.rate
        clock.advance_to(t)
        for plan in plans:
            if k < len(plan.packets) and not plan.dropped[k]:
                rx.feed(plan.packets[k], t)
    rx.flush()
    return rx, col


def batch(body, plan, fill):
    """run_bridged over every packet the node made, received = what the emulator delivered."""
    dec = [decode_packet(b) for b in plan.packets]
    cfg = body.node(plan.node_id)
    gyr, acc, mag = cfg.sensors.to_si(np.vstack([d.raw for d in dec]))
    k = history_entries(DEFAULT_SPANS)
    hist = np.empty((len(dec), k, 3))
    step = np.empty((len(dec), k))
    spans = np.array([packet_spans(DEFAULT_SPANS, d.seq) for d in dec])  # each packet's layout, by its sequence number
    for i, d in enumerate(dec):
        hist[i], _, step[i] = decode_history(d.history, k, DEFAULT_EXP_BITS, spans[i])
    pk = NodePackets(~plan.dropped, np.array([d.quaternion for d in dec]), hist, step, spans)
    est = dataclasses.replace(cfg.estimator, strategy="hold").build()
    return run_bridged(est, gyr, acc, mag, 1.0 / body.rate, pk, P, fill=fill)


@pytest.fixture(scope="module")
def source():
    body = v2_body("bridge+fill")
    sig = load_source("sim", body, duration=16.0, seed=3)
    emu = Emulator(body, sig, packet_format="v2", loss=LOSS, seed=5)
    return sig, emu.plans


@pytest.mark.parametrize("strategy", ["bridge", "bridge+fill"])
def test_live_output_and_corrections_equal_the_batch_driver(source, strategy):
    _, plans = source
    body = v2_body(strategy)
    rx, col = receive(body, plans)
    for plan in plans:
        seg = body.node(plan.node_id).segment
        live = col.segment_arrays(seg)
        idx = live["sample_index"]
        assert plan.dropped.sum() > 5 and idx.size > 500
        bridge_only, counts_b = batch(body, plan, fill=False)
        # The live output (held rows during gaps) is the batch bridge, row for row.
        assert np.array_equal(live["q"], bridge_only.q[idx], equal_nan=True)
        assert np.array_equal(live["in_gap"], bridge_only.in_gap[idx])
        cs = [c for c in col.corrections if c.segment == seg]
        stats = rx.statistics()["nodes"][plan.node_id]["v2"]
        assert stats["bridged"] == counts_b.bridged > 5
        if strategy == "bridge":
            assert cs == [] and stats["corrections"] == 0
            continue
        filled, counts = batch(body, plan, fill=True)
        q = live["q"].copy()
        pos = {int(i): r for r, i in enumerate(idx)}
        for c in cs:
            assert np.all(live["in_gap"][[pos[int(i)] for i in c.sample_index]])
            q[[pos[int(i)] for i in c.sample_index]] = c.q
        assert np.array_equal(q, filled.q[idx], equal_nan=True)
        assert len(cs) == stats["corrections"] == counts.gaps
        assert {k: stats[k] for k in counts.to_dict()} == counts.to_dict()
        # The fill changed the held rows (it is not the held output again).
        assert not np.array_equal(q, live["q"])


def test_fill_is_closer_to_the_lossless_estimate_than_the_held_rows(source):
    sig, plans = source
    body = v2_body("bridge+fill")
    _, col = receive(body, plans)
    lossless = Emulator(body, sig, packet_format="v2", seed=5).plans
    _, ref = receive(body, lossless)
    err_fill, err_held = [], []
    for c in col.corrections:
        live, truth = col.segment_arrays(c.segment), ref.segment_arrays(c.segment)
        held = live["q"][np.searchsorted(live["sample_index"], c.sample_index)]
        want = truth["q"][np.searchsorted(truth["sample_index"], c.sample_index)]
        err_fill.append(qt.angle_between(c.q, want))
        err_held.append(qt.angle_between(held, want))
    fill, held = np.degrees(np.concatenate(err_fill)), np.degrees(np.concatenate(err_held))
    assert len(col.corrections) > 10
    assert np.sqrt(np.mean(fill**2)) < 0.3 * np.sqrt(np.mean(held**2))


def test_correction_json_names_rows_and_nulls_nan():
    from wsnmocap.streaming.corrections import CorrectionUpdate
    import json

    c = CorrectionUpdate(3, "forearm", 17, 1, np.array([12, 13]), np.array([0.5, 0.52]),
                         np.array([[1.0, 0, 0, 0], [np.nan, 0, 0, 1]]), 9.0)
    d = json.loads(correction_to_json(c))
    assert d == {"type": "correction", "segment": "forearm", "node_id": 3, "session": 1, "seq": 17,
                 "index": [12, 13], "t": [0.5, 0.52], "q": [[1.0, 0.0, 0.0, 0.0], [None, 0.0, 0.0, 1.0]]}


def test_v1_packets_at_a_bridge_node_are_counted_and_run_as_hold(source, caplog):
    body = v2_body("bridge+fill")
    sig = load_source("sim", body, duration=4.0, seed=3)
    plans = Emulator(body, sig, loss=LOSS, seed=5).plans
    rx, col = receive(body, plans)
    hold_rx, hold_col = receive(v2_body("hold"), plans)
    for plan in plans:
        seg = body.node(plan.node_id).segment
        st = rx.statistics()["nodes"][plan.node_id]["v2"]
        assert st["v1_packets"] == rx.node_stats(plan.node_id).received > 0
        assert st["bridged"] == 0
        assert np.array_equal(col.segment_arrays(seg)["q"], hold_col.segment_arrays(seg)["q"], equal_nan=True)
    assert col.corrections == []
    assert any("needs wire format v2" in r.message for r in caplog.records)


def test_packed_recorder_batches_keep_corrections_through_merge():
    from wsnmocap.streaming.corrections import CorrectionUpdate, correction_columns
    from wsnmocap.streaming.record_batch import RecordBatch, merge, pack

    def corr(node, idx):
        return CorrectionUpdate(node, "s", 5, 0, np.array(idx), np.array(idx) / 50.0, np.tile([1.0, 0, 0, 0], (len(idx), 1)), 1.0)

    a = RecordBatch(corrections=[corr(1, [6, 7]), corr(2, [12])])
    b = RecordBatch()
    c = RecordBatch(corrections=[corr(1, [30, 31, 32])])
    merged = merge([pack(a), pack(b), pack(c)]).corrections
    want = correction_columns(a.corrections + c.corrections)
    assert merged.keys() == want.keys()
    assert all(np.array_equal(merged[k], want[k]) for k in want)
    assert merged["node"].tolist() == [1, 1, 2, 1, 1, 1] and pack(b).corrections == {}


def test_a_correction_comes_when_its_fill_packets_are_in_or_the_next_gap_ends_them(source):
    from wsnmocap.hybrid.bridged import FILL_PACKETS

    _, plans = source
    body = v2_body("bridge+fill")

    class Order:
        def __init__(self):
            self.events = []

        def on_segment(self, u):
            self.events.append(("seg", u.node_id, u.seq))

        def on_correction(self, c):
            self.events.append(("corr", c.node_id, c.seq))

    order = Order()
    clock = VirtualClock()
    rx = Receiver(body, clock=clock, listeners=[order])
    n = max(len(p.packets) for p in plans)
    for k in range(n):
        clock.advance_to(100.0 + (k + 1) * P / body.rate)
        for plan in plans:
            if k < len(plan.packets) and not plan.dropped[k]:
                rx.feed(plan.packets[k], 100.0 + (k + 1) * P / body.rate)
    rx.flush()
    short = 0
    for plan in plans:
        ev = [e for e in order.events if e[1] == plan.node_id]
        got = ~plan.dropped
        for i, (kind, _, post) in enumerate(ev):
            if kind != "corr":
                continue
            run = [post]
            while len(run) < FILL_PACKETS and run[-1] + 1 < got.size and got[run[-1] + 1]:
                run.append(run[-1] + 1)
            after = [j for j in range(run[-1] + 1, got.size) if got[j]]
            want = run[-1] if len(run) == FILL_PACKETS else (after[0] if after else None)
            prev = [e[2] for e in ev[:i] if e[0] == "seg"][-1]
            short += len(run) < FILL_PACKETS
            if want is None:  # completed at the end of the stream (flush): after the last packet
                want = [e[2] for e in ev if e[0] == "seg"][-1]
            assert prev == want
    assert short >= 1  # some fills were ended early by the next gap (the case the timing rule is about)


def test_a_v1_body_refuses_bridge_strategies_naming_the_node_and_the_key():
    from wsnmocap.streaming.body import body_from_dict

    with pytest.raises(ValueError, match=r"nodes\[0\] \(id 1\): strategy 'bridge\+fill' needs wire format v2.*\[wire\] format"):
        v2_body("bridge+fill", wire="v1")
    d = {"rate": 50.0, "estimator": {"strategy": "bridge"}, "nodes": [{"id": 3, "segment": "humerus"}]}
    with pytest.raises(ValueError, match=r"id 3.*'bridge' needs wire format v2"):
        body_from_dict(d)
    assert body_from_dict({**d, "wire": {"format": "v2"}}).wire_format == "v2"


def test_contradicting_histories_are_counted_live_as_in_batch(source):
    from wsnmocap.streaming.wire import PacketV2, encode_packet

    _, plans = source
    body = v2_body("bridge+fill")
    bad = []
    for plan in plans:
        pks = [decode_packet(b) for b in plan.packets]
        # A firmware bug: every 5th packet's first history entry garbled (its CRC is valid).
        data = [encode_packet(PacketV2(p.node_id, p.seq, p.counter, p.raw, p.q_end, p.history ^ (0b111 << 6)))
                if i % 5 == 2 else b for i, (p, b) in enumerate(zip(pks, plan.packets))]
        bad.append(dataclasses.replace(plan, packets=data))
    rx, col = receive(body, bad)
    for plan in bad:
        _, counts = batch(body, plan, fill=True)
        stats = rx.statistics()["nodes"][plan.node_id]["v2"]
        assert stats["history_inconsistent"] == counts.history_inconsistent > 10
        assert {k: stats[k] for k in counts.to_dict()} == counts.to_dict()


def test_a_v1_packet_completes_the_waiting_fills_before_it_resets_the_bridge(source):
    """A v1 packet at a bridge+fill node ends the v2 stream: the fills it interrupts are published, not dropped."""
    sig, plans = source
    body = v2_body("bridge+fill")
    _, col = receive(body, plans)
    assert col.corrections, "the stream must have gaps to fill"
    first = min(col.corrections, key=lambda c: (c.node_id, c.seq))
    v1 = Emulator(body, sig, packet_format="v1", seed=5).plans
    mixed = []
    for plan, plan_v1 in zip(plans, v1):
        packets = list(plan.packets)
        if plan.node_id == first.node_id:
            # The packet right after the gap's post-gap packet comes as v1: the fill is still waiting then.
            k = next(i for i, b in enumerate(packets) if decode_packet(b).seq == first.seq) + 1
            assert not plan.dropped[k]
            packets[k] = plan_v1.packets[k]
        mixed.append(dataclasses.replace(plan, packets=packets))
    rx, got = receive(body, mixed)
    assert rx.statistics()["nodes"][first.node_id]["v2"]["v1_packets"] == 1
    early = [c for c in got.corrections if c.node_id == first.node_id and c.seq == first.seq]
    assert len(early) == 1 and np.array_equal(early[0].sample_index, first.sample_index)


def test_a_correction_table_that_fails_is_counted_and_the_recording_goes_on(source, tmp_path, monkeypatch):
    from wsnmocap.io import read_recording
    from wsnmocap.streaming.corrections import CorrectionTable
    from wsnmocap.streaming.recorder import Recorder

    def refuse(self, f, columns):
        raise ValueError("injected: corrections table refused")

    monkeypatch.setattr(CorrectionTable, "append", refuse)
    sig, plans = source
    body = v2_body("bridge+fill")
    path = tmp_path / "r.h5"
    made = []

    def recorder_for(rx, clock):
        made.append(Recorder(path, body, clock=clock, statistics=rx.statistics))
        return made[0]

    rx, _ = receive(body, plans, listener=recorder_for)
    recorder = made[0]
    recorder.close(rx.statistics())
    assert recorder.write_errors >= 1 and recorder.error is None
    r = read_recording(path, require_complete=True)
    for plan in plans:
        assert len(r.nodes[str(plan.node_id)].packets) == rx.node_stats(plan.node_id).received


def test_an_estimator_failure_publishes_the_waiting_fills_before_it_forgets_them(source, monkeypatch):
    from wsnmocap.streaming.v2_channel import LiveBridge

    sig, plans = source
    body = v2_body("bridge+fill")
    _, col = receive(body, plans)
    first = min(col.corrections, key=lambda c: (c.node_id, c.seq))
    push = LiveBridge.push

    def failing_push(self, est, u, packet, *args):
        if packet.node_id == first.node_id and packet.seq == (first.seq + 1) % 65536:
            raise RuntimeError("injected estimator failure")
        return push(self, est, u, packet, *args)

    monkeypatch.setattr(LiveBridge, "push", failing_push)
    rx, got = receive(body, plans)
    assert rx.node_stats(first.node_id).filter_resets >= 1
    early = [c for c in got.corrections if c.node_id == first.node_id and c.seq == first.seq]
    assert len(early) == 1 and np.array_equal(early[0].sample_index, first.sample_index)
