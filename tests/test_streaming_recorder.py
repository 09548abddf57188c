"""Recorder: every datagram and estimate written, flushed on schedule, statistics, and offline re-evaluation."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wsnmocap.hybrid import RecoverySettings
from wsnmocap.io import read_recording, recording_to_node_data
from wsnmocap.loss import inject
from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    EstimatorConfig,
    NodeConfig,
    Packet,
    Receiver,
    ReceiverSettings,
    SensorConfig,
    UpdateCollector,
    VirtualClock,
    arm_body,
    body_from_dict,
    encode_packet,
    load_body,
    packets_from_counts,
)
from wsnmocap.streaming.recorder import (
    DATAGRAM_BYTES,
    Recorder,
    _fit_statistics,
    body_from_recording,
    body_to_dict,
    read_datagrams,
    reevaluate,
)
from wsnmocap.streaming.transports import Datagram

RATE, P = 50.0, 6
PERIOD = P / RATE
DOCS = __import__("pathlib").Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def rec():
    return simulate_arm(RandomMotion(seed=3, length=16.0), seed=7)  # 800 samples, 133 packets per node


def counts_of(rec, seg):
    n = rec[seg]
    c = np.hstack([n.gyr_counts, n.acc_counts, n.mag_counts])
    return c[: len(c) // P * P]  # whole packets


def lossy_stream(rec, seeds=(21, 22), profile="ge:p=0.08,r=0.3"):
    """(arrival, bytes) of both nodes with loss, plus a duplicate, a corrupt, an unknown-node and a junk datagram."""
    items, keeps = [], {}
    for nid, seg, seed in ((1, "humerus", seeds[0]), (2, "forearm", seeds[1])):
        pks = packets_from_counts(nid, counts_of(rec, seg))
        keep = inject(len(pks) * P, profile, seed=seed).packet_received
        keep[0] = keep[-1] = True
        keeps[nid] = keep
        items += [(100.0 + 0.01 * nid + (k + 1) * PERIOD, encode_packet(p)) for k, p in enumerate(pks) if keep[k]]
    items.sort(key=lambda x: x[0])
    dup = items[10]
    bad = bytearray(items[20][1])
    bad[30] ^= 0x10
    extras = [
        (items[10][0] + 0.001, dup[1]),                                    # MAC retransmission
        (items[20][0] + 0.001, bytes(bad)),                                # CRC error
        (items[30][0] + 0.001, encode_packet(Packet(9, 0, 0, np.zeros((6, 9), np.int16)))),  # unknown node
        (items[40][0] + 0.001, b"\x01\x02junk"),                           # too short
        (items[50][0] + 0.001, bytes(range(256)) * 2),                     # too long, cut to 117 bytes in the log
        (items[60][0] + 0.001, encode_packet(Packet(1, 4000, 4000 * 6 % 65536, np.zeros((3, 9), np.int16)))),  # P = 3
    ]
    items = sorted(items + extras, key=lambda x: x[0])
    return items, keeps


def run_live(body, items, path, **kw):
    clock = VirtualClock()
    col = UpdateCollector()
    rx = Receiver(body, clock=clock, listeners=[col])
    recorder = Recorder(path, body, clock=clock, statistics=rx.statistics, **kw)
    rx.add_listener(recorder)
    for t, b in items:
        clock.advance_to(t)
        rx.feed(b, t)
    rx.flush()
    recorder.close(rx.statistics())
    return rx, col, recorder


def test_every_datagram_estimate_joint_and_the_statistics_are_recorded(rec, tmp_path):
    body = load_body(DOCS / "body-arm.toml")
    items, _ = lossy_stream(rec)
    path = tmp_path / "r.h5"
    rx, col, recorder = run_live(body, items, path)
    log = read_datagrams(path)
    assert len(log) == len(items) == rx.stats.datagrams
    assert np.array_equal(log.arrival_time, [t for t, _ in items])
    assert np.array_equal(log.size, [len(b) for _, b in items])
    for i, (_, b) in enumerate(items):
        assert log.payload(i) == b[:DATAGRAM_BYTES]
    r = read_recording(path, require_complete=True)
    live = rx.statistics()
    assert r.statistics["datagrams"] == live["datagrams"] and r.statistics["decode_errors"] == live["decode_errors"]
    assert r.statistics["unknown_nodes"] == {"9": 1}
    for nid, n in live["nodes"].items():
        got = r.statistics["nodes"][str(nid)]
        assert {k: got[k] for k in ("received", "lost", "duplicates", "wrong_size", "crc_errors")} == \
               {k: n[k] for k in ("received", "lost", "duplicates", "wrong_size", "crc_errors")}
    assert live["nodes"][1]["duplicates"] + live["nodes"][2]["duplicates"] == 1
    assert live["nodes"][1]["wrong_size"] == 1 and live["decode_errors"]["crc"] == 1
    assert r.metadata["body_exact"] and body_from_recording(path).nodes == body.nodes
    assert recorder.unmatched_updates == 0 and recorder.packets_logged == len(col.segments)
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        node = r.nodes[str(nid)]
        # The packets released to the estimator, in release order, with their arrival times.
        ups = [u for u in col.segments if u.node_id == nid]
        assert len(node.packets) == len(ups)
        assert np.array_equal(node.packets.arrival_time, [u.arrival_time for u in ups])
        assert np.array_equal(node.packets.seq, [u.seq for u in ups])
        assert np.all(node.packets.status == 0)
        got = col.segment_arrays(seg)
        assert np.array_equal(node.estimates.t, got["t"])
        assert np.array_equal(node.estimates.q, got["q"], equal_nan=True)
        assert np.array_equal(node.estimates.in_gap, got["in_gap"])
        assert node.estimates.lam.sum() == rx.node_stats(nid).lost * P
    j = col.joint_arrays("elbow")
    assert np.array_equal(r.joints["elbow"].t, j["t"])
    assert np.array_equal(r.joints["elbow"].angle, np.column_stack([j["angle_rad"], j["pitch_difference_rad"]]), equal_nan=True)
    assert recorder.write_errors == 0


def test_samples_in_the_recording_rebuild_the_counts_exactly(rec, tmp_path):
    body = arm_body()
    items, keeps = lossy_stream(rec)
    path = tmp_path / "r.h5"
    run_live(body, items, path)
    r = read_recording(path)
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        gyr, acc, mag, received, _ = recording_to_node_data(r, str(nid))
        keep = keeps[nid]
        assert np.array_equal(received, np.repeat(keep, P))
        counts = SensorConfig().to_counts(*(np.nan_to_num(x) for x in (gyr, acc, mag)))
        assert np.array_equal(counts[received], counts_of(rec, seg)[received])


@pytest.mark.parametrize("strategy", ["hold", "interp+slerp", "adaptive-gain"])
def test_reevaluation_with_another_strategy_equals_the_batch_estimator(rec, tmp_path, strategy):
    body = arm_body()
    items, keeps = lossy_stream(rec)
    path = tmp_path / "r.h5"
    run_live(body, items, path)
    replay = reevaluate(path, strategy)
    batch = reevaluate(path, strategy, method="batch")
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        gyr, acc, mag = SensorConfig().to_si(counts_of(rec, seg))
        want = EstimatorConfig(strategy=strategy).build().run(gyr, acc, mag, dt=1 / RATE, received=np.repeat(keeps[nid], P))
        for r in (replay, batch):
            got = r.segments[seg]
            assert np.array_equal(got["q"], want.q, equal_nan=True), (r.method, seg)
            assert np.array_equal(got["in_gap"], want.in_gap)
            assert np.array_equal(got["lam"], want.lam)
    assert replay.body.nodes[0].estimator.strategy == strategy
    assert len(replay.joints["elbow"]["t"]) > 0


def test_replay_with_the_recorded_strategy_reproduces_the_live_session(rec, tmp_path):
    body = load_body(DOCS / "body-arm.toml")
    items, _ = lossy_stream(rec)
    path = tmp_path / "r.h5"
    rx, col, _ = run_live(body, items, path)
    again = reevaluate(path, poll_interval=None)  # run_live never polls either
    assert again.statistics == rx.statistics()
    for seg in body.segments:
        live = col.segment_arrays(seg)
        for k in ("t", "q", "in_gap", "sample_index", "session"):
            assert np.array_equal(again.segments[seg][k], live[k], equal_nan=True), (seg, k)
    assert np.array_equal(again.joints["elbow"]["angle_rad"], col.joint_arrays("elbow")["angle_rad"], equal_nan=True)


def test_without_the_datagram_table_the_packets_are_rebuilt_from_the_node_tables(rec, tmp_path):
    body = arm_body()
    items, _ = lossy_stream(rec)
    path = tmp_path / "r.h5"
    rx, col, _ = run_live(body, items, path)
    with h5py.File(path, "a") as f:
        del f["datagrams"]
    with pytest.raises(ValueError, match="no /datagrams table"):
        read_datagrams(path)
    again = reevaluate(path)
    for seg in body.segments:
        assert np.array_equal(again.segments[seg]["q"], col.segment_arrays(seg)["q"], equal_nan=True)
    for nid in (1, 2):
        a, b = again.statistics["nodes"][nid], rx.statistics()["nodes"][nid]
        # The node tables hold the released packets only: no duplicates or other rejects to count again.
        assert (a["received"], a["lost"], a["duplicates"], a["wrong_size"]) == (b["received"], b["lost"], 0, 0)


def test_flush_schedule_and_what_a_reader_sees_before_close(rec, tmp_path):
    body = arm_body()
    items, _ = lossy_stream(rec)
    clock = VirtualClock(items[0][0])
    rx = Receiver(body, clock=clock)
    path = tmp_path / "r.h5"
    recorder = Recorder(path, body, clock=clock, flush_interval=1.0, auto_flush_after=2.0, statistics=rx.statistics,
                        statistics_interval=5.0)
    rx.add_listener(recorder)
    flushed_at = []
    for t, b in items:
        clock.advance_to(t)
        before = recorder.flushes
        rx.feed(b, t)
        if recorder.flushes > before:
            flushed_at.append(t)
        # Nothing buffered is older than auto_flush_after.
        assert recorder.seconds_since_flush() < 2.0 or recorder.pending_datagrams == 0
    assert len(flushed_at) >= 2 and np.all(np.diff(flushed_at) >= 2.0)
    # The timer's schedule: maybe_flush writes once flush_interval has passed, not before.
    assert not recorder.maybe_flush() or recorder.pending_datagrams == 0
    clock.advance_to(clock.now + 0.5)
    assert not recorder.maybe_flush()
    clock.advance_to(clock.now + 0.6)
    assert recorder.maybe_flush() and recorder.pending_datagrams == 0
    mid = read_recording(path)
    assert not mid.complete and len(read_datagrams(path)) == recorder.flushed_datagrams == len(items)
    # Statistics of a running session are stored every statistics_interval (here 5 s of the 16 s stream).
    assert 0 < mid.statistics["datagrams"] <= len(items)
    recorder.close()
    recorder.close()  # idempotent
    assert read_recording(path).complete


def test_a_killed_writer_leaves_the_last_flush(rec, tmp_path):
    """Rows appended after the last flush are lost and nothing else (the file is abandoned, never closed)."""
    body = arm_body()
    items, _ = lossy_stream(rec)
    path = tmp_path / "r.h5"
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    recorder = Recorder(path, body, clock=clock, auto_flush_after=1e9)
    rx.add_listener(recorder)
    half = len(items) // 2
    for t, b in items[:half]:
        rx.feed(b, t)
    recorder.flush()
    flushed_packets = recorder.packets_logged
    for t, b in items[half:]:
        rx.feed(b, t)
    # Simulate the kill: the HDF5 file is flushed to disk at each flush; drop the process's view of it.
    recorder.writer._f.id.close()
    r = read_recording(path)
    assert not r.complete and len(read_datagrams(path)) == half
    assert sum(len(n.packets) for n in r.nodes.values()) == flushed_packets > 0


def test_statistics_of_many_nodes_are_compacted_to_fit():
    node = {"segment": "s", "packets": 1, "received": 1, "lost": 0, "duplicates": 0, "late": 0, "stale": 0, "reordered": 0,
            "restarts": 0, "crc_errors": 0, "burst_lengths": {str(k): k for k in range(30)}, "latency_p50_s": 0.001}
    big = {"datagrams": 5, "nodes": {i: dict(node) for i in range(250)}}
    small = _fit_statistics(big)
    assert small["nodes_compacted"] and set(small["nodes"][0]) < set(node)
    huge = {"datagrams": 5, "nodes": {i: dict(node) for i in range(5000)}}
    tiny = _fit_statistics(huge)
    assert tiny["nodes_omitted"] and tiny["node_totals"]["packets"] == 5000 and tiny["datagrams"] == 5
    assert _fit_statistics({"datagrams": 1}) == {"datagrams": 1}


def test_statistics_with_numpy_values_are_sized_and_kept():
    # receiver statistics carry numpy scalars and arrays (latency percentiles, burst counts)
    stats = {"datagrams": np.int64(7), "latency_s": np.array([0.001, 0.002]), "rate": np.float64(50.0)}
    assert _fit_statistics(stats) is stats


def test_the_recording_process_runs_below_the_session_and_writes_everything(rec, tmp_path):
    import os
    import time

    from wsnmocap.streaming.record_process import CHILD_NICENESS

    body = arm_body()
    clock = VirtualClock(10.0)
    rx = Receiver(body, clock=clock)
    recorder = Recorder(tmp_path / "p.h5", body, clock=clock, background="process")
    rx.add_listener(recorder)
    pid, mine = recorder._writing._proc.pid, os.getpriority(os.PRIO_PROCESS, 0)
    deadline = time.monotonic() + 30
    while os.getpriority(os.PRIO_PROCESS, pid) == mine and time.monotonic() < deadline:
        time.sleep(0.05)  # the child lowers its own priority first thing
    assert os.getpriority(os.PRIO_PROCESS, pid) == min(19, mine + CHILD_NICENESS)
    pks = packets_from_counts(1, counts_of(rec, "humerus"))[:40]
    for k, p in enumerate(pks):
        clock.advance_to(10.0 + 0.12 * (k + 1))
        rx.feed(encode_packet(p), clock())
        if k % 10 == 9:
            recorder.flush(wait=False)  # several packed batches through the pipe
    rx.flush()
    recorder.close(rx.statistics())
    r = read_recording(tmp_path / "p.h5")
    assert len(read_datagrams(tmp_path / "p.h5")) == 40 and len(r.nodes["1"].packets) == 40
    assert len(r.nodes["1"].estimates.t) == 40 * P and r.complete


def _row_tables(path):
    """Every table's committed rows by name; a recording's node tables (a node column) split by node, named
    ``nodes/<id>/<table>/<column>``: the rows of one node keep their order, those of different nodes interleave as
    the writes went."""
    with h5py.File(path, "r") as f:
        out = {}
        node_id = {int(g.attrs["index"]): name for name, g in f["nodes"].items()}

        def visit(name, obj):
            if not isinstance(obj, h5py.Dataset):
                return
            rows = obj[: int(obj.parent.attrs["n_rows"])]
            if "node" not in obj.parent:
                out[name] = rows
                return
            if name.endswith("/node"):
                return  # the split says it
            node = obj.parent["node"][: len(rows)]
            for i, nid in node_id.items():
                out[f"nodes/{nid}/{name}"] = rows[node == i]
        f.visititems(visit)
        return out


def test_merged_batches_write_what_the_batches_write_one_by_one(rec, tmp_path):
    from wsnmocap.streaming.record_batch import merge
    from wsnmocap.streaming.record_writer import BatchWriter, InlineWriter

    items, _ = lossy_stream(rec)
    batches = []
    real_pack = __import__("wsnmocap.streaming.recorder", fromlist=["pack"]).pack

    def keep(batch):
        packed = real_pack(batch)
        batches.append(packed)
        return packed

    import wsnmocap.streaming.recorder as recorder_module

    recorder_module.pack, saved = keep, recorder_module.pack
    try:
        run_live(arm_body(), items, tmp_path / "one.h5", flush_interval=0.5, auto_flush_after=0.5)
    finally:
        recorder_module.pack = saved
    assert len(batches) > 10 and sum(len(b.joint_names) > 0 for b in batches) > 5
    other = Recorder(tmp_path / "merged.h5", arm_body())  # the same nodes and tables, written inline
    writing = other._writing
    assert isinstance(writing, InlineWriter) and isinstance(writing.batch_writer, BatchWriter)
    writing.submit(merge(batches[:3]))
    writing.submit(merge(batches[3:]))
    other.close()
    one, merged = _row_tables(tmp_path / "one.h5"), _row_tables(tmp_path / "merged.h5")
    assert sorted(one) == sorted(merged) and "datagrams/data" in one and any(k.startswith("joints/") for k in one)
    for k in one:
        np.testing.assert_array_equal(one[k], merged[k], err_msg=k)


def test_merge_renumbers_joints_named_in_another_order():
    from wsnmocap.streaming.record_batch import RecordBatch, merge, pack
    from wsnmocap.streaming.updates import JointUpdate

    def joint(name, t):
        return JointUpdate(name, "a", "b", np.array([t]), np.array([t + 0.5]), np.array([-t]), np.zeros(1, bool), t)

    a = pack(RecordBatch(joints=[joint("knee", 1.0), joint("elbow", 2.0)]))
    b = pack(RecordBatch(joints=[joint("elbow", 3.0), joint("hip", 4.0), joint("knee", 5.0)], statistics={"n": 2}))
    m = merge([a, b, pack(RecordBatch())])
    assert [m.joint_names[i] for i in m.joint_index] == ["knee", "elbow", "elbow", "hip", "knee"]
    assert m.joint_t.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0] and m.joint_pitch.tolist() == [-1.0, -2.0, -3.0, -4.0, -5.0]
    assert m.statistics == {"n": 2} and m.n_datagrams == 0


def test_body_round_trips_through_its_dict():
    est = EstimatorConfig(filter="mahony", filter_options={"kp": 2.0}, strategy="hold",
                          settings=RecoverySettings(rho=2, gap_output="predict"))
    base = arm_body()
    odd = NodeConfig(7, "hand", SensorConfig(gyr_lsb=1e-3, acc_lsb=(1e-2, 2e-2, 3e-2)), est)
    body = dataclasses.replace(base, nodes=base.nodes + (odd,), receiver=ReceiverSettings(reorder_timeout=None, jump_tolerance=0.5))
    for b in (body, load_body(DOCS / "body-arm.toml"), base):
        again = body_from_dict(body_to_dict(b))
        assert again.nodes == b.nodes and again.joints == b.joints and again.receiver == b.receiver and again.rate == b.rate


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=40))
def test_any_bytes_are_logged_and_never_break_the_recording(tmp_path_factory, blobs):
    body = arm_body()
    path = tmp_path_factory.mktemp("h") / "x.h5"
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    recorder = Recorder(path, body, clock=clock)
    rx.add_listener(recorder)
    for i, b in enumerate(blobs):
        rx.feed(b, 1.0 + 0.01 * i)
    recorder.close(rx.statistics())
    log = read_datagrams(path)
    assert len(log) == len(blobs)
    assert [log.payload(i) for i in range(len(blobs))] == [b[:DATAGRAM_BYTES] for b in blobs]
    assert list(log.size) == [len(b) for b in blobs]
    assert recorder.write_errors == 0 and rx.stats.listener_errors == 0
    assert read_recording(path, require_complete=True).statistics["datagrams"] == len(blobs)


def test_bad_arguments_are_value_errors(tmp_path):
    body = arm_body()
    with pytest.raises(ValueError, match="body"):
        Recorder(tmp_path / "a.h5", "arm")
    with pytest.raises(ValueError, match="flush_interval"):
        Recorder(tmp_path / "a.h5", body, flush_interval=0)
    Recorder(tmp_path / "a.h5", body).close()
    with pytest.raises(ValueError, match="exists"):
        Recorder(tmp_path / "a.h5", body)
    Recorder(tmp_path / "a.h5", body, overwrite=True).close()
    with pytest.raises(ValueError, match="method"):
        reevaluate(tmp_path / "a.h5", method="nope")
    with pytest.raises(ValueError, match="strategy|unknown"):
        reevaluate(tmp_path / "a.h5", "no-such-strategy")
    with pytest.raises(FileNotFoundError):
        reevaluate(tmp_path / "missing.h5")
    from wsnmocap.io import write_recording
    from wsnmocap.io.recording import Recording

    write_recording(tmp_path / "plain.h5", Recording(metadata={}, nodes={}))
    with pytest.raises(ValueError, match="body"):
        reevaluate(tmp_path / "plain.h5")


# -- the batched receive path's listener calls (issue 15) ----------------------------------------------
class _Events:
    """Every listener call of a live run, in order (what a recorder would have been handed)."""

    def __init__(self):
        self.calls = []

    def on_datagram(self, d):
        self.calls.append(("datagram", d))

    def on_segment(self, u):
        self.calls.append(("segment", u))

    def on_joint(self, u):
        self.calls.append(("joint", u))


def _all_datasets(path):
    """Every dataset of the file, whole (committed rows and the chunk space beyond), as bytes."""
    with h5py.File(path, "r") as f:
        out = {}
        f.visititems(lambda name, obj: out.__setitem__(name, (obj.dtype.str, obj.shape, obj[()].tobytes()))
                     if isinstance(obj, h5py.Dataset) else None)
        return out


def test_batched_listener_calls_record_the_same_file_as_per_packet_calls(rec, tmp_path):
    from wsnmocap.streaming import SegmentBatch
    from wsnmocap.streaming.joint_batch import JointBank
    body = load_body(DOCS / "body-arm.toml")
    items, _ = lossy_stream(rec)
    clock, events = VirtualClock(), _Events()
    rx = Receiver(body, clock=clock, listeners=[events])
    chunks = []  # the calls each fed chunk of datagrams caused (a drained batch's worth)
    for k in range(0, len(items), 23):
        before = len(events.calls)
        for t, b in items[k:k + 23]:
            clock.advance_to(t)
            rx.feed(b, t)
        chunks.append(events.calls[before:])
    before = len(events.calls)
    rx.flush()
    chunks.append(events.calls[before:])
    keep = int(np.ceil(body.receiver.track_seconds * body.rate)) + body.samples_per_packet
    bank = JointBank(list(body.segments), body.joints, keep)
    one = Recorder(tmp_path / "one.h5", body, clock=lambda: 0.0)
    batched = Recorder(tmp_path / "batched.h5", body, clock=lambda: 0.0)
    for i, calls in enumerate(chunks):
        for kind, x in calls:
            getattr(one, f"on_{kind}")(x)
        grams = [x for kind, x in calls if kind == "datagram"]
        assert all(isinstance(d, Datagram) for d in grams)
        batched.on_datagram_batch(grams)
        segs = [x for kind, x in calls if kind == "segment"]
        # Odd chunks start with per-packet calls (a poll()'s release between two batches): order must hold.
        head = segs[:2] if i % 2 else []
        for u in head:
            batched.on_segment(u)
        batched.on_segment_batch(SegmentBatch.from_updates(segs[len(head):]))
        joints = bank.update_batch(SegmentBatch.from_updates(segs))  # the same rows, one call (test_joint_batch)
        if i % 4 == 1 or joints is None:
            for kind, x in calls:
                if kind == "joint":
                    batched.on_joint(x)
        else:
            batched.on_joint_batch(joints)
        if i % 3 == 2:  # flushes at the same places in both
            one.flush()
            batched.flush()
    for r in (one, batched):
        r.close()
    n_segments = sum(kind == "segment" for c in chunks for kind, _ in c)
    assert one.packets_logged == batched.packets_logged == n_segments > 150
    assert batched.datagrams == one.datagrams == len(items) and batched.unmatched_updates == 0
    a, b = _all_datasets(tmp_path / "one.h5"), _all_datasets(tmp_path / "batched.h5")
    assert sorted(a) == sorted(b) and {"datagrams/data", "estimates/q", "estimates/node"} <= set(a)
    assert any(k.startswith("joints/") for k in a)
    for k in a:
        assert a[k] == b[k], k
    tables = _row_tables(tmp_path / "batched.h5")
    got = np.concatenate([u.q for c in chunks for kind, u in c if kind == "segment" and u.node_id == 1])
    np.testing.assert_array_equal(tables["nodes/1/estimates/q"], got)


def test_a_correction_flushes_on_its_own_once_the_interval_passed(tmp_path):
    from wsnmocap.streaming.corrections import CorrectionUpdate

    now = [0.0]
    r = Recorder(tmp_path / "c.h5", arm_body(), clock=lambda: now[0], flush_interval=1.0)
    fix = CorrectionUpdate(node_id=1, segment="humerus", seq=3, session=0, sample_index=np.arange(2, dtype=np.int64),
                           t=np.array([0.1, 0.12]), q=np.tile([1.0, 0, 0, 0], (2, 1)), published_time=0.2)
    flushes = r.flushes
    r.on_correction(fix)
    assert r.flushes == flushes  # not yet due
    now[0] = 1.5
    r.on_correction(fix)
    assert r.flushes == flushes + 1 and not r._batch.corrections  # handed to the writer
    r.close()
    from wsnmocap.streaming.corrections import read_corrections

    assert len(read_corrections(tmp_path / "c.h5")[1]["t"]) == 4


def test_a_joint_batch_of_several_joints_packs_as_its_updates():
    from wsnmocap.joints import Joint
    from wsnmocap.streaming.joint_batch import JointBank
    from wsnmocap.streaming.record_batch import RecordBatch, pack

    rng = np.random.default_rng(3)
    bank = JointBank(["a", "b", "c"], [Joint("ab", "a", "b"), Joint("bc", "b", "c")], 40)
    q = rng.normal(size=(30, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = np.r_[np.arange(6.0), np.arange(6.0), np.arange(6.0), np.arange(6.0, 12.0), np.arange(6.0, 12.0)]
    jb = bank.update([0, 1, 2, 1, 0], [0] * 5, [0, 6, 12, 18, 24, 30], t, q, np.arange(30) % 5 == 0, 3.0)
    # ab: b's rows 0..5 (after b's packet), then 6..11 (once a reached them); bc: c's rows.
    assert len(jb) == 2 and jb.joint.tolist() == [0, 1] and np.diff(jb.start).tolist() == [12, 6]
    whole, each = pack(RecordBatch(joints=[jb])), pack(RecordBatch(joints=jb.updates()))
    assert whole.joint_names == each.joint_names == ["ab", "bc"]
    for name in ("joint_index", "joint_len", "joint_t", "joint_angle", "joint_pitch"):
        assert np.array_equal(getattr(whole, name), getattr(each, name)), name


@pytest.mark.parametrize("parts, grams", [(1, 1), (3, 7)])
def test_rows_packed_as_they_come_write_the_file_one_pack_per_flush_writes(rec, tmp_path, parts, grams):
    # The recorder packs every pack_parts listener objects / pack_datagrams datagrams as they come (so the
    # flush on the event loop only hands packed pieces on): the file must not change, and nothing waits unpacked longer.
    items, _ = lossy_stream(rec)
    body = arm_body()

    def run(path, parts, grams):
        clock = VirtualClock()
        rx = Receiver(body, clock=clock)
        r = Recorder(path, body, clock=clock, flush_interval=2.0, statistics=rx.statistics)
        r.pack_parts, r.pack_datagrams = parts, grams
        rx.add_listener(r)
        most = [0, 0, 0]  # unpacked objects, unpacked datagrams, packed pieces waiting for the flush
        for t, b in items:
            clock.advance_to(t)
            rx.feed(b, t)
            u = r._batch
            most = [max(most[0], len(u.segments) + len(u.joints) + len(u.corrections)),
                    max(most[1], len(u.datagrams)), max(most[2], len(r._packed))]
            assert r.pending_datagrams == r.datagrams - r._writing.counts()["flushed_datagrams"]
        rx.flush()
        r.close(rx.statistics())
        return most, r

    (objs, grams_seen, pieces), r = run(tmp_path / "pieces.h5", parts, grams)
    _, whole = run(tmp_path / "whole.h5", 10**9, 10**9)
    assert objs < parts and grams_seen < grams and pieces > 10  # packed as they came, merged at each flush
    assert r.packets_logged == whole.packets_logged > 150 and r.datagrams == whole.datagrams == len(items)
    a, b = _all_datasets(tmp_path / "pieces.h5"), _all_datasets(tmp_path / "whole.h5")
    assert sorted(a) == sorted(b) and any(k.startswith("joints/") for k in a)
    for k in a:
        assert a[k] == b[k], k


def _bank_batches():
    """Joint batches of one bank (one ``names`` tuple), joints first having rows in another order than the bank's."""
    from wsnmocap.joints import Joint
    from wsnmocap.streaming.joint_batch import JointBank

    rng = np.random.default_rng(5)
    bank = JointBank(["a", "b", "c", "d"], [Joint("ab", "a", "b"), Joint("bc", "b", "c"), Joint("cd", "c", "d")], 60)
    out = []
    for k, nodes in enumerate(([2, 3], [0, 1, 2, 3], [3, 2, 1], [1, 0], [0, 1, 2, 3])):
        q = rng.normal(size=(6 * len(nodes), 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        t = np.concatenate([np.arange(6.0) + 6 * k] * len(nodes))
        jb = bank.update(nodes, [0] * len(nodes), 6 * np.arange(len(nodes) + 1), t, q, np.zeros(len(t), bool), 1.0 + k)
        if jb is not None:
            out.append(jb)
    return out


def test_joint_batches_of_one_bank_pack_as_each_group_numbered_by_name():
    # One bank's batches are packed by whole arrays (record_batch._bank_joint_columns); the reference is the
    # group-by-group numbering, which a batch whose names are another (equal) tuple takes.
    from wsnmocap.streaming.record_batch import _joint_columns

    batches = _bank_batches()
    assert len(batches) >= 3 and len({b.joint.tolist()[0] for b in batches}) > 1
    assert all(b.names is batches[0].names for b in batches)
    fast = _joint_columns(batches)
    slow = _joint_columns([dataclasses.replace(b, names=tuple(list(b.names))) for b in batches])
    assert fast["joint_names"] == slow["joint_names"] and fast["joint_names"][0] != "ab"  # first rows: not the bank's order
    for name in ("joint_index", "joint_len", "joint_t", "joint_angle", "joint_pitch"):
        assert fast[name].dtype == slow[name].dtype and np.array_equal(fast[name], slow[name]), name
    assert int(fast["joint_len"].sum()) == fast["joint_t"].shape[0]


@pytest.mark.parametrize("pattern", ["batches", "mixed"])
def test_segment_batches_in_runs_pack_as_their_updates(rec, pattern):
    # Runs of SegmentBatch es are packed by one concatenation per column (record_batch._batch_columns); updates
    # between them split the runs. Every column must be what the same packets' per-packet updates pack to.
    from wsnmocap.streaming import SegmentBatch
    from wsnmocap.streaming.record_batch import RecordBatch, pack

    items, _ = lossy_stream(rec)
    body = arm_body()
    clock, events = VirtualClock(), _Events()
    rx = Receiver(body, clock=clock, listeners=[events])
    for t, b in items[:400]:
        clock.advance_to(t)
        rx.feed(b, t)
    ups = [x for kind, x in events.calls if kind == "segment"]
    parts, k = [], 0
    for n in (1, 5, 0, 3, 7, 2, 9, 4, 6):
        chunk = ups[k : k + n]
        k += n
        parts += chunk[:1] if pattern == "mixed" and n % 2 else []
        parts.append(SegmentBatch.from_updates(chunk[1:] if pattern == "mixed" and n % 2 else chunk))
    assert k < len(ups)
    a, b = pack(RecordBatch(segments=parts)), pack(RecordBatch(segments=ups[:k]))
    for f in ("seg_node", "seg_seq", "seg_arrival", "seg_len", "seg_lam", "t", "q", "in_gap"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f


def test_recorded_samples_are_the_counts_times_their_lsb_bit_for_bit(rec, tmp_path):
    # value = count · lsb exactly (the module docstring): the recording process converts all nodes' counts at once,
    # and must give each node's to_si products, not values that round back to the same counts.
    body = arm_body()
    items, keeps = lossy_stream(rec)
    run_live(body, items, tmp_path / "r.h5")
    r = read_recording(tmp_path / "r.h5")
    for nid, seg in ((1, "humerus"), (2, "forearm")):
        gyr, acc, mag, received, _ = recording_to_node_data(r, str(nid))
        want = body.node(nid).sensors.to_si(counts_of(rec, seg)[received])
        for got, w in zip((gyr, acc, mag), want):
            assert got[received].tobytes() == w.tobytes()


def test_datagrams_kept_by_reference_are_recorded_as_their_bytes_and_bad_ones_counted(tmp_path):
    # The listener copies the datagrams' bytes and times into buffers at the call (record_batch.DatagramColumns,
    # one join per call): any buffer is recorded as its bytes (bytes(data), as the listener once copied it), and a
    # datagram without bytes or a time is left out and counted, never taking the rest of the flush with it.
    wide = np.array([1, -2], np.int16)  # a view of 2 items, 4 bytes
    r = Recorder(tmp_path / "d.h5", arm_body(), clock=lambda: 0.0)
    r.on_datagram_batch([Datagram(b"abc", 1.0), Datagram(bytearray(b"de"), 2), Datagram(memoryview(b"fgh"), 3.0)])
    r.on_datagram_batch([Datagram(memoryview(wide), 4.0)])
    r.flush()
    r.on_datagram_batch([Datagram("text", 5.0), Datagram(b"ij", "soon"), Datagram(b"kl", np.float32(6.5))])
    r.on_datagram(Datagram(b"mn", 7.0))
    assert r.pending_datagrams == 4 and r.datagrams == 8
    r.close()
    log = read_datagrams(tmp_path / "d.h5")
    assert log.arrival_time.tolist() == [1.0, 2.0, 3.0, 4.0, 6.5, 7.0]
    assert [log.payload(i) for i in range(len(log))] == [b"abc", b"de", b"fgh", wide.tobytes(), b"kl", b"mn"]
    assert log.size.tolist() == [3, 2, 3, 4, 2, 2]
    assert r.bad_datagrams == 2 and r.counters()["bad_datagrams"] == 2
    assert r.write_errors == 0 and r.counters()["write_errors"] == 0  # bad input, not a failed write


def test_a_datagram_buffer_the_caller_reuses_is_recorded_as_it_was_handed_over(tmp_path):
    # on_datagram keeps the datagram until the flush: a bytearray the caller refills must not change what is recorded.
    buf = bytearray(b"abc")
    r = Recorder(tmp_path / "d.h5", arm_body(), clock=lambda: 0.0)
    r.on_datagram(Datagram(buf, 1.0))
    buf[:] = b"xyz"
    r.on_datagram(Datagram(memoryview(buf), 2.0))
    buf[:] = b"zzz"
    r.close()
    log = read_datagrams(tmp_path / "d.h5")
    assert [log.payload(i) for i in range(len(log))] == [b"abc", b"xyz"]


def test_auto_flush_after_set_later_takes_effect_at_once(tmp_path):
    t = [0.0]
    r = Recorder(tmp_path / "a.h5", arm_body(), clock=lambda: t[0], auto_flush_after=1e9)
    flushes = r.flushes
    r.auto_flush_after = 1.5
    t[0] = 1.4
    r.on_datagram(Datagram(b"ab", 1.4))
    assert r.flushes == flushes  # not yet 1.5 s since the last flush
    t[0] = 1.6
    r.on_datagram(Datagram(b"cd", 1.6))
    assert r.flushes == flushes + 1 and r.pending_datagrams == 0
    with pytest.raises(ValueError, match="auto_flush_after"):
        r.auto_flush_after = 0.0
    r.close()


def _lockstep(rec, tmp_path, n, tick=None, slack=0.125, profile="ge:p=0.08,r=0.3", **kw):
    """``n`` recorders (made one after another, as a process's sessions make theirs), each behind its own receiver,
    fed the same stream in step; every ``tick`` s of stream time each one's ``maybe_flush(slack)``, in turn.

    Returns the recorders and, per recorder, the stream indices at which it packed and at which it flushed
    in a listener call, and how many of its timer calls handed over with rows collected.
    """
    body = arm_body()
    items, _ = lossy_stream(rec, profile=profile)
    clock = VirtualClock(items[0][0])
    rxs = [Receiver(body, clock=clock) for _ in range(n)]
    recs = [Recorder(tmp_path / f"r{k}.h5", body, clock=clock, **kw) for k in range(n)]
    for rx, r in zip(rxs, recs):
        rx.add_listener(r)
    packed, flushed, timer_with_rows = ([[] for _ in range(n)] for _ in range(3))
    next_tick = items[0][0] + (tick or 0.0)
    for i, (t, b) in enumerate(items):
        clock.advance_to(t)
        for k, (rx, r) in enumerate(zip(rxs, recs)):
            pieces, flushes = len(r._packed), r.flushes
            rx.feed(b, t)
            if r.flushes > flushes:
                flushed[k].append(i)
            elif len(r._packed) > pieces:
                packed[k].append(i)
        if tick is not None and t >= next_tick:
            next_tick += tick
            for k, r in enumerate(recs):
                rows = r.pending_datagrams
                if r.maybe_flush(slack=slack) and rows:
                    timer_with_rows[k].append(i)
    return recs, packed, flushed, timer_with_rows


def test_recorders_fed_in_the_same_wake_ups_pack_in_different_ones(rec, tmp_path):
    # A shared receive loop hands every body's recorder its objects in the same wake-ups: with one pack
    # threshold counted from the same start, all of them packed in the same wake-up (8 packs in a row at
    # 2,000 nodes). Each recorder's phase starts its count elsewhere.
    recs, packed, _, _ = _lockstep(rec, tmp_path, 4, flush_interval=1e9, auto_flush_after=1e9)
    assert all(len(p) >= 5 for p in packed), [len(p) for p in packed]
    at = [i for p in packed for i in p]
    assert len(at) == len(set(at)), "two recorders packed at the same datagram"
    for r in recs:
        r.close()


def test_recorders_ticked_together_flush_in_different_listener_calls(rec, tmp_path):
    # Sessions started together tick together; their timers used to hand all recorders' rows over in the
    # same tick (8 flushes in a row at 2,000 nodes). With rows collected, a timer flush is left to the
    # recorder's first listener call phase * slack later. (This stream has a datagram every ~60 ms, so the
    # timer's slack is 1 s here, not the serve loop's 0.125 s with a datagram every ~60 us.)
    # Without loss: two deadlines 0.15 s apart in a gap of the stream would meet at the datagram after it.
    recs, _, flushed, timer_with_rows = _lockstep(rec, tmp_path, 4, tick=2.0, slack=1.0, profile="none",
                                                  flush_interval=3.0, auto_flush_after=6.0)
    assert all(len(f) >= 4 for f in flushed), [len(f) for f in flushed]
    assert not any(timer_with_rows), timer_with_rows  # traffic flowed: never handed over in the timer call
    at = [i for f in flushed for i in f]
    assert len(at) == len(set(at)), "two recorders flushed at the same datagram"
    for f in flushed:  # still once a timer tick or two (every 2 s, due 1 s early): never waiting for auto_flush_after
        assert np.diff(f).max() * PERIOD / 2 < 5.0
    for r in recs:
        r.close()


def _phased_recorder(tmp_path, phase, auto_flush_after):
    """A recorder on a settable clock ``t[0]`` (s), flushing every 1 s, with its stagger phase set."""
    t = [0.0]
    r = Recorder(tmp_path / "a.h5", arm_body(), clock=lambda: t[0], flush_interval=1.0, auto_flush_after=auto_flush_after)
    r.phase = phase
    return t, r


def test_a_timer_flush_with_rows_collected_is_left_to_a_listener_call_or_the_next_tick(tmp_path):
    t, r = _phased_recorder(tmp_path, phase=0.5, auto_flush_after=2.0)
    f0 = r.flushes
    t[0] = 1.0
    r.on_datagram(Datagram(b"ab", 1.0))
    assert not r.maybe_flush(slack=0.2) and r.flushes == f0  # due, rows collected: 0.5 * 0.2 s later
    t[0] = 1.05
    r.on_datagram(Datagram(b"cd", 1.05))
    assert r.flushes == f0 and r.pending_datagrams == 2
    t[0] = 1.11
    r.on_datagram(Datagram(b"ef", 1.11))
    assert r.flushes == f0 + 1 and r.pending_datagrams == 0
    t[0] = 2.2
    assert r.maybe_flush(slack=0.2) and r.flushes == f0 + 2  # nothing collected: at once
    t[0] = 3.3
    r.on_datagram(Datagram(b"gh", 3.3))
    assert not r.maybe_flush(slack=0.2)
    t[0] = 3.6  # the traffic stopped: the next tick hands over
    assert r.maybe_flush(slack=0.2) and r.flushes == f0 + 3 and r.pending_datagrams == 0
    t[0] = 4.7
    r.on_datagram(Datagram(b"ij", 4.7))
    assert r.maybe_flush(slack=0.0) and r.pending_datagrams == 0  # no slack: at once
    r.close()
    assert len(read_datagrams(tmp_path / "a.h5")) == 5


def test_a_piece_that_cannot_be_packed_is_left_out_and_counted_once(rec, tmp_path):
    # An object pack() cannot read (the receiver never hands one over) used to raise into the receiver at the
    # pack and again at every later listener call, each over a bigger piece, until the flush.
    body = arm_body()
    items, _ = lossy_stream(rec)
    clock = VirtualClock(items[0][0])
    rx = Receiver(body, clock=clock)
    r = Recorder(tmp_path / "p.h5", body, clock=clock, flush_interval=1e9, auto_flush_after=1e9)
    r.pack_parts, r._unpacked_parts = 8, 0
    rx.add_listener(r)
    packs = []
    import wsnmocap.streaming.recorder as module

    saved = module.pack

    def counting(batch):
        packs.append(len(batch.segments) + len(batch.joints))
        return saved(batch)

    module.pack = counting
    try:
        half = len(items) // 2
        for t, b in items[:half]:
            clock.advance_to(t)
            rx.feed(b, t)
        r.on_segment(object())  # no node_id, seq, ...: pack() raises
        n_packs = len(packs)
        for t, b in items[half:]:
            clock.advance_to(t)
            rx.feed(b, t)
        rx.flush()
        r.close(rx.statistics())
    finally:
        module.pack = saved
    assert rx.stats.listener_errors == 0  # nothing raised into the receiver
    assert r.write_errors == 1 and r.counters()["write_errors"] == 1
    assert all(p <= 8 for p in packs[n_packs:])  # not retried over a growing piece
    lost = r.dropped_datagrams
    assert 0 < lost <= 8 and r.counters()["dropped_datagrams"] == lost  # exact counts: the test below
    assert len(read_datagrams(tmp_path / "p.h5")) == len(items) - lost


def test_timer_calls_closer_than_the_deferral_do_not_push_the_hand_over_back(tmp_path):
    """phase 0.9, slack 0.5: a tick every 0.25 s is closer than the 0.45 s deferral. The hand-over stays at the first
    tick's time + 0.45 s and the listener call there flushes (it used to move with every tick: never flushed)."""
    t, r = _phased_recorder(tmp_path, phase=0.9, auto_flush_after=9.0)
    f0 = r.flushes
    t[0] = 1.0
    r.on_datagram(Datagram(b"ab", 1.0))
    assert not r.maybe_flush(slack=0.5)  # due at 1.0 + 0.45
    t[0] = 1.25
    assert not r.maybe_flush(slack=0.5)
    r.on_datagram(Datagram(b"cd", 1.25))
    assert r.flushes == f0
    t[0] = 1.44
    r.on_datagram(Datagram(b"ef", 1.44))
    assert r.flushes == f0
    t[0] = 1.46
    r.on_datagram(Datagram(b"gh", 1.46))
    assert r.flushes == f0 + 1 and r.pending_datagrams == 0
    r.close()
    assert len(read_datagrams(tmp_path / "a.h5")) == 4


def test_a_failed_pack_counts_every_datagram_of_its_piece(tmp_path):
    """The piece's datagrams come as drained batches (lists of several): all of them are counted lost, not one a list."""
    r = Recorder(tmp_path / "q.h5", arm_body(), flush_interval=1e9, auto_flush_after=1e9)
    r.on_datagram(Datagram(b"zz", 0.9))
    r.on_datagram_batch([Datagram(b"ab", 1.0), Datagram(b"cd", 1.0), Datagram(b"ef", 1.0)])
    r.on_datagram_batch([Datagram(b"gh", 1.1), Datagram(b"ij", 1.1)])
    r.on_segment(object())  # pack() raises on it: the whole piece is left out
    r.flush()
    assert (r.write_errors, r.dropped_datagrams) == (1, 6)
    r.close()
    assert len(read_datagrams(tmp_path / "q.h5")) == 0


def test_a_recorders_phase_is_its_slot_among_the_open_recorders_not_how_many_were_made(tmp_path):
    # The phase (packs and deferred hand-overs staggered between the recorders of one process) follows the lowest
    # slot no open recorder holds: a closed recorder's slot and phase go to the next one made, so recorders opened
    # together keep the first slots' well-spread phases however many came and went before.
    a, b = Recorder(tmp_path / "a.h5", arm_body()), Recorder(tmp_path / "b.h5", arm_body())
    assert a.slot != b.slot and a.phase != b.phase
    for k in range(3):
        Recorder(tmp_path / f"gone{k}.h5", arm_body()).close()
    slot, phase = a.slot, a.phase
    a.close()
    c = Recorder(tmp_path / "c.h5", arm_body())
    assert (c.slot, c.phase) == (slot, phase)
    b.close()
    c.close()


def test_the_listener_keeps_no_datagram_or_batch_object_only_their_columns(rec, tmp_path):
    # Objects a recorder held until its pack (every 64 batches, tens of ms at 2,000 nodes) survived the young
    # collections and were walked by every one of them (GC pauses of the serve loop 1-3 ms with recording against
    # 0.3 without). What it keeps of them the collector does not walk: three buffers of the datagrams' bytes and
    # times, whatever their number; the batches' column tuples, untracked at their first collection. Same file.
    import gc
    import weakref

    from wsnmocap.streaming.record_batch import DatagramColumns

    items, _ = lossy_stream(rec)
    body = arm_body()
    clock = VirtualClock()
    rx = Receiver(body, clock=clock)
    r = Recorder(tmp_path / "k.h5", body, clock=clock, flush_interval=1e9, auto_flush_after=1e9)
    r.pack_parts = r.pack_datagrams = 10**9
    rx.add_listener(r)
    gone, published = [], []
    rx.add_listener(type("Spy", (), {"on_segment_batch": lambda self, b: published.append(weakref.ref(b)),
                                     "on_joint_batch": lambda self, b: published.append(weakref.ref(b))})())
    for k in range(0, 60, 6):
        ds = [Datagram(b, t, "x") for t, b in items[k:k + 6]]
        clock.advance_to(ds[-1].arrival_time)
        rx.feed_batch(ds)
        gone += map(weakref.ref, ds)
        del ds
    held = r._batch
    columns = [p for p in held.segments + held.joints if type(p) is tuple]  # the rest: the first packets' updates
    assert len(held.datagrams) == 60 and len(columns) >= 10 and len(published) >= 10
    assert all(w() is None for w in gone), "a datagram is still referenced"
    assert all(w() is None for w in published), "a segment or joint batch is still referenced"
    gc.collect()
    d = held.datagrams
    assert type(d) is DatagramColumns and len(gc.get_referents(d.data, d.sizes, d.times)) <= 3  # their types at most
    assert not any(map(gc.is_tracked, columns))
    r.close()
    log = read_datagrams(tmp_path / "k.h5")
    assert log.arrival_time.tolist() == [t for t, _ in items[:60]]
    assert [log.payload(i) for i in range(len(log))] == [b[:DATAGRAM_BYTES] for _, b in items[:60]]
    assert log.size.tolist() == [len(b) for _, b in items[:60]]
