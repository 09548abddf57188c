"""Tests for wsnmocap.io.recording: round trips, the incremental writer, crash safety, malformed files."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from wsnmocap.io import (
    Estimates,
    JointTrack,
    NodeData,
    Recording,
    RecordingWriter,
    read_recording,
    recording_to_node_data,
    write_recording,
)
from wsnmocap.io.recording import writer as recording_writer
from wsnmocap.io.recording import FORMAT_VERSION, PACKET_IN_ORDER, PACKET_LATE, PACKET_REJECTED

RATE = 50.0


def _signals(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) + [0, 0, 9.81], rng.normal(size=(n, 3)) * 10


def _sample_recording(n=120):
    g, a, m = _signals(n)
    received = np.ones(n, bool)
    received[30:42] = False  # two lost packets of six
    received[90:96] = False
    est = Estimates(
        t=np.arange(n) / RATE,
        q=np.tile([1.0, 0, 0, 0], (n, 1)),
        in_gap=~received,
        lam=np.where(np.arange(n) == 42, 12, 0),
    )
    h = NodeData.from_samples("h1", "humerus", RATE, g, a, m, received=received, t0=0.0, latency=0.004,
                              sensor_config={"model": "MPU-9250"}, estimates=est)
    f = NodeData.from_samples("f1", "forearm", RATE, g[::-1], a[::-1], None)  # a 6-axis node
    joints = {"elbow": JointTrack(np.arange(n) / RATE, np.linspace(0, 1, n)),
              "elbow_euler": JointTrack(np.arange(3) / RATE, np.arange(9.0).reshape(3, 3))}
    return Recording(
        metadata={"body": {"segments": ["humerus", "forearm"]}, "strategy": "slerp"},
        nodes={"h1": h, "f1": f},
        joints=joints,
        statistics={"loss_rate": float(1 - received.mean()), "n": np.int64(n)},
    ), (g, a, m, received)


# ------------------------------------------------------------------ batch round trip
def test_write_read_round_trip(tmp_path):
    rec, (g, a, m, received) = _sample_recording()
    path = tmp_path / "r.h5"
    write_recording(path, rec)
    back = read_recording(path)
    assert back.complete and back.format_version == FORMAT_VERSION == 2 and back.path == path
    assert back.metadata == rec.metadata
    assert back.statistics == {"loss_rate": pytest.approx(18 / 120), "n": 120}
    assert set(back.nodes) == {"h1", "f1"} and set(back.joints) == {"elbow", "elbow_euler"}
    h = back.nodes["h1"]
    assert h.segment == "humerus" and h.sensor_config["model"] == "MPU-9250" and h.rate == RATE and h.has_mag
    for name in ("arrival_time", "seq", "counter", "first_index", "n_samples", "status"):
        np.testing.assert_array_equal(getattr(h.packets, name), getattr(rec.nodes["h1"].packets, name))
    np.testing.assert_array_equal(h.estimates.lam, rec.nodes["h1"].estimates.lam)
    np.testing.assert_array_equal(back.joints["elbow_euler"].angle, np.arange(9.0).reshape(3, 3))

    gyr, acc, mag, rcv, t = recording_to_node_data(back, "h1")
    np.testing.assert_array_equal(rcv, received)
    np.testing.assert_array_equal(gyr[rcv], g[received])
    np.testing.assert_array_equal(mag[rcv], m[received])
    assert np.isnan(acc[~rcv]).all()
    np.testing.assert_allclose(t, np.arange(120) / RATE, atol=1e-12)

    fg, fa, fm, frcv, _ = recording_to_node_data(back, "f1")
    assert fm is None and frcv.all()
    np.testing.assert_array_equal(fa, a[::-1])
    with pytest.raises(ValueError, match="no node 'x'"):
        recording_to_node_data(back, "x")
    with pytest.raises(ValueError, match="exists"):
        write_recording(path, rec)
    write_recording(path, back, overwrite=True)  # a read recording writes back unchanged
    again = read_recording(path)
    np.testing.assert_array_equal(again.nodes["h1"].samples.gyr, h.samples.gyr)
    assert again.created == back.created


def test_rerunning_a_strategy_offline_matches_the_direct_run(tmp_path):
    from wsnmocap.hybrid import LossTolerantEstimator
    from wsnmocap.simulation import simulate_arm
    from wsnmocap.simulation.motions import ArmExtension

    sim = simulate_arm(ArmExtension(), seed=1)
    node = sim.humerus
    n = len(sim)
    received = np.ones(n, bool)
    received[78:102] = False
    rec = Recording(metadata={}, nodes={"h": NodeData.from_samples("h", "humerus", sim.rate, node.gyr, node.acc, node.mag,
                                                                     received=received)})
    write_recording(tmp_path / "sim.h5", rec)
    gyr, acc, mag, rcv, t = recording_to_node_data(read_recording(tmp_path / "sim.h5"), "h")
    direct = LossTolerantEstimator("madgwick", "slerp").run(node.gyr, node.acc, node.mag, dt=sim.dt, received=received)
    offline = LossTolerantEstimator("madgwick", "slerp").run(gyr, acc, mag, t=t, received=rcv)
    np.testing.assert_allclose(offline.q, direct.q, atol=1e-12)
    np.testing.assert_array_equal(offline.in_gap, direct.in_gap)


# ------------------------------------------------------------------ incremental writer
def _packet(k, spp=6, value=None):
    v = float(k) if value is None else value
    return np.full((spp, 3), v), np.ones((spp, 3)), np.ones((spp, 3)) * 2


def test_writer_places_packets_by_counter_with_wrap_duplicates_and_glitches(tmp_path):
    path = tmp_path / "w.h5"
    lost_packets = (5, 6, 17, 45)
    with RecordingWriter(path, {"session": 1}) as w:
        w.add_node("n", "humerus", {"rate": RATE, "counter_modulus": 256, "seq_modulus": 8, "max_jump_s": 10})
        statuses = []
        arrival = 10.0
        for k in range(60):  # the counter wraps at 256 samples (packet 42.7), seq every 8 packets
            if k in lost_packets:
                continue
            arrival += 0.12
            statuses.append(w.append_packet("n", arrival, k % 8, (6 * k) % 256, *_packet(k)))
        # A duplicate of packet 55, 24 samples behind: within half the counter range, so recognised.
        statuses.append(w.append_packet("n", arrival + 0.01, 55 % 8, (6 * 55) % 256, *_packet(55, value=-1.0)))
        assert statuses[-1] == PACKET_LATE
        assert set(statuses[:-1]) == {PACKET_IN_ORDER}
    r = read_recording(path)
    n = r.nodes["n"]
    assert len(n.packets) == 57 and n.packets.status.tolist().count(PACKET_LATE) == 1
    tl = n.timeline()
    assert len(tl) == 360
    lost = np.zeros(360, bool)
    for k in lost_packets:
        lost[6 * k : 6 * k + 6] = True
    np.testing.assert_array_equal(tl.received, ~lost)
    np.testing.assert_array_equal(tl.gyr[~lost, 0], (np.arange(360) // 6)[~lost])  # first arrival wins over the duplicate
    # The sample clock: the last sample of the first packet at its arrival time.
    assert tl.t[5] == pytest.approx(10.12) and np.allclose(np.diff(tl.t), 1 / RATE)
    assert np.isnan(tl.arrival_time[lost]).all() and tl.arrival_time[0] == pytest.approx(10.12)


def test_writer_without_counter_uses_sequence_numbers_and_rejects_jumps(tmp_path):
    path = tmp_path / "s.h5"
    with RecordingWriter(path) as w:
        w.add_node("n", "forearm", {"rate": RATE, "samples_per_packet": 6, "max_jump_s": 1.0, "mag": False})
        assert w.append_packet("n", 0.1, 0, None, *_packet(0)[:2]) == PACKET_IN_ORDER
        assert w.append_packet("n", 0.2, 2, None, *_packet(2)[:2]) == PACKET_IN_ORDER
        assert w.append_packet("n", 0.3, 1, None, *_packet(1)[:2]) == PACKET_LATE  # late, fills the gap
        assert w.append_packet("n", 0.4, 40, None, *_packet(40)[:2]) == PACKET_REJECTED  # 4.8 s jump
        assert w.append_packet("n", 0.5, 3, None, *_packet(3)[:2]) == PACKET_IN_ORDER
    tl = read_recording(path).nodes["n"].timeline()
    assert tl.mag is None and len(tl) == 24 and tl.received.all()
    np.testing.assert_array_equal(tl.gyr[:, 0], np.arange(24) // 6)


def test_raw_counts_are_stored_as_int16_and_scaled_on_read(tmp_path):
    path = tmp_path / "raw.h5"
    scale = {"gyr": np.deg2rad(2000 / 32768), "acc": 16 * 9.80665 / 32768, "mag": 0.15}
    with RecordingWriter(path) as w:
        w.add_node("n", "humerus", {"rate": RATE, "scale": scale})
        counts = np.array([[-32768, 0, 32767]] * 6)
        w.append_packet("n", 1.0, 0, 0, counts, counts // 2, counts // 4)
        with pytest.raises(ValueError, match="int16 counts"):
            w.append_packet("n", 1.1, 1, 6, counts + 1, counts, counts)
        with pytest.raises(ValueError, match="integer counts"):
            w.append_packet("n", 1.1, 1, 6, counts + 0.5, counts, counts)
    with h5py.File(path, "r") as f:
        assert f["samples_raw/gyr_raw"].dtype == np.int16 and "gyr" not in f["samples_raw"] and f["samples"].attrs["n_rows"] == 0
    node = read_recording(path).nodes["n"]
    np.testing.assert_array_equal(node.samples.raw["acc"], counts // 2)
    np.testing.assert_allclose(node.samples.gyr, counts * scale["gyr"])
    np.testing.assert_allclose(node.samples.mag, (counts // 4) * scale["mag"])
    assert len(node.packets) == 1  # the rejected appends left nothing behind


def test_invalid_arguments_raise_and_leave_the_file_unchanged(tmp_path):
    path = tmp_path / "bad.h5"
    w = RecordingWriter(path, {"a": 1})
    with pytest.raises(ValueError, match="rate"):
        w.add_node("n", "s", {})
    with pytest.raises(ValueError, match="node_id"):
        w.add_node("a/b", "s", {"rate": 50})
    w.add_node("n", "s", {"rate": 50})
    with pytest.raises(ValueError, match="already added"):
        w.add_node("n", "s", {"rate": 50})
    g, a, m = _packet(0)
    with pytest.raises(ValueError, match="unknown node 'zz'"):
        w.append_packet("zz", 0.0, 0, 0, g, a, m)
    with pytest.raises(ValueError, match=r"samples_acc of node 'n' has 5 samples"):
        w.append_packet("n", 0.0, 0, 0, g, a[:5], m)
    with pytest.raises(ValueError, match=r"samples_gyr of node 'n' must have shape \(k, 3\)"):
        w.append_packet("n", 0.0, 0, 0, g[:, :2], a, m)
    with pytest.raises(ValueError, match="samples_mag of node 'n' is missing"):
        w.append_packet("n", 0.0, 0, 0, g, a, None)
    with pytest.raises(ValueError, match="Expected `counter of node 'n'` to be an integer"):
        w.append_packet("n", 0.0, 0, -3, g, a, m)
    with pytest.raises(ValueError, match="arrival_time must be finite"):
        w.append_packet("n", float("nan"), 0, 0, g, a, m)
    with pytest.raises(ValueError, match="needs sensor_config\\['samples_per_packet'\\]"):
        w.append_packet("n", 0.0, 0, None, g, a, m)
    with pytest.raises(ValueError, match=r"q must have shape \(2, 4\)"):
        w.append_estimates("n", [0, 1], [1, 0, 0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="lam must be 1 non-negative"):
        w.append_estimates("n", 0.0, [1, 0, 0, 0], False, -1)
    with pytest.raises(ValueError, match="JSON serialisable"):
        w.set_statistics({"x": object()})
    w.append_joint("elbow", 0.0, 0.3)
    with pytest.raises(ValueError, match="like before"):
        w.append_joint("elbow", [0.1], [[0.1, 0.2]])
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.append_packet("n", 0.0, 0, 0, g, a, m)
    r = read_recording(path)
    assert len(r.nodes["n"].packets) == 0 and len(r.nodes["n"].estimates) == 0 and len(r.joints["elbow"]) == 1
    assert r.nodes["n"].timeline().received.shape == (0,)
    with pytest.raises(ValueError, match="exists"):
        RecordingWriter(path)


def test_read_while_the_writer_is_open_sees_the_last_flush(tmp_path):
    path = tmp_path / "live.h5"
    w = RecordingWriter(path, {"live": True}, flush_interval=3600)
    w.add_node("n", "humerus", {"rate": RATE})
    for k in range(10):
        w.append_packet("n", 0.12 * k, k, 6 * k, *_packet(k))
    w.flush()
    w.append_packet("n", 1.2, 10, 60, *_packet(10))  # buffered, not yet in the file
    r = read_recording(path)
    assert not r.complete and len(r.nodes["n"].packets) == 10 and w.flushed_packets("n") == 10
    with pytest.raises(ValueError, match="not closed"):
        read_recording(path, require_complete=True)
    # From another process too (no HDF5 file lock is held).
    code = "import sys; from wsnmocap.io import read_recording; r = read_recording(sys.argv[1]); print(len(r.nodes['n'].packets), r.complete)"
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["10", "False"]
    w.close()
    r = read_recording(path)
    assert r.complete and len(r.nodes["n"].packets) == 11


def test_appends_flush_on_their_own_once_the_interval_has_passed(tmp_path, monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr(recording_writer.time, "monotonic", lambda: clock[0])
    path = tmp_path / "auto.h5"
    w = RecordingWriter(path, flush_interval=1.0)
    w.add_node("n", "humerus", {"rate": RATE})
    for k in range(5):
        clock[0] += 0.15
        w.append_packet("n", clock[0], k, 6 * k, *_packet(k))
    assert w.flushed_packets("n") == 0 and len(read_recording(path).nodes) == 0
    clock[0] += 0.3  # 1.05 s since the last flush
    w.append_packet("n", clock[0], 5, 30, *_packet(5))
    assert w.flushed_packets("n") == 6
    assert len(read_recording(path).nodes["n"].packets) == 6
    w.close()


KILL_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from wsnmocap.io import RecordingWriter
    w = RecordingWriter(sys.argv[1], {"kill_test": True})
    w.add_node("n", "humerus", {"rate": 50.0})
    g = np.ones((6, 3)); a = np.ones((6, 3)); m = np.ones((6, 3))
    start = time.monotonic()
    k = 0
    while True:
        w.append_packet("n", time.monotonic(), k % 65536, 6 * k, g * k, a, m)
        w.append_estimates("n", time.monotonic(), [1.0, 0.0, 0.0, 0.0], False, 0)
        k += 1
        print(k, w.flushed_packets("n"), f"{time.monotonic() - start:.3f}", flush=True)
        time.sleep(0.002)
    """
)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")
def test_a_killed_writer_leaves_a_readable_file_with_everything_flushed(tmp_path):
    path = tmp_path / "killed.h5"
    script = tmp_path / "writer.py"
    script.write_text(KILL_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    flushed = appended = 0
    deadline = time.monotonic() + 60
    try:
        for line in proc.stdout:
            appended, flushed, elapsed = int(line.split()[0]), int(line.split()[1]), float(line.split()[2])
            if (elapsed > 1.5 and flushed > 0) or time.monotonic() > deadline:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert flushed > 0, "the writer never flushed on its own"
    r = read_recording(path)
    assert not r.complete
    node = r.nodes["n"]
    assert flushed <= len(node.packets) <= appended
    assert len(node.estimates) >= flushed - 1
    tl = node.timeline()
    assert tl.received.all() and len(tl) == 6 * len(node.packets)
    np.testing.assert_array_equal(tl.gyr[::6, 0], np.arange(len(node.packets)))


# ------------------------------------------------------------------ malformed files
@pytest.fixture
def good_file(tmp_path):
    rec, _ = _sample_recording(36)
    path = tmp_path / "good.h5"
    write_recording(path, rec)
    return path


def _damage(path, fn):
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


@pytest.mark.parametrize(
    "damage,message",
    [
        (lambda f: f.attrs.__delitem__("format"), "missing attribute 'format'"),
        (lambda f: f.attrs.__setitem__("format", "other"), "attribute 'format' is 'other'"),
        (lambda f: f.attrs.__setitem__("format_version", 99), "format_version 99 is not supported"),
        (lambda f: f.attrs.__setitem__("metadata", "{not json"), "'metadata' is not valid JSON"),
        (lambda f: f["samples"].__delitem__("gyr"), "missing dataset /samples/gyr"),
        (lambda f: f.__delitem__("estimates"), "missing group '/estimates'"),
        (lambda f: f["nodes/h1"].attrs.__delitem__("rate"), "node 'h1': missing attribute 'rate'"),
        (lambda f: f["nodes/h1"].attrs.__setitem__("rate", "fast"), "attribute 'rate' must be a number"),
        (lambda f: f["samples"].attrs.__setitem__("n_rows", 10**6), "fewer than n_rows"),
        (lambda f: f["packets"].attrs.__setitem__("n_rows", 1), "samples/packet refers to packets beyond"),
        (lambda f: (f["samples"].__delitem__("acc"),
                    f["samples"].create_dataset("acc", data=np.zeros((66, 4)))), r"samples/acc must have shape \(n, 3\)"),
        (lambda f: (f["estimates"].__delitem__("lam"),
                    f["estimates"].create_dataset("lam", data=np.zeros(36))), "estimates/lam has dtype float64"),
        (lambda f: f["nodes/h1"].attrs.__delitem__("index"), "node 'h1': missing attribute 'index'"),
        (lambda f: f["nodes/h1"].attrs.__setitem__("index", f["nodes/f1"].attrs["index"]), "that no other node has"),
        (lambda f: f["estimates/node"].__setitem__(0, 7), "/estimates/node has rows of node index 7, which no node has"),
        (lambda f: f["nodes/h1"].attrs.__setitem__("raw", True), "samples are raw counts but sensor_config has no 'scale'"),
        (lambda f: (f["nodes/h1"].attrs.__setitem__("raw", True), f["nodes/h1"].attrs.__setitem__(
            "sensor_config", '{"rate": 50.0, "scale": {"gyr": 1, "acc": 1, "mag": 1}}')), "node 'h1': has samples in /samples,"),
        (lambda f: f["nodes/h1"].attrs.__setitem__("sensor_config", '{"rate": -1}'), "sensor_config\\['rate'\\]"),
        (lambda f: f.__delitem__("joints"), "missing group 'joints'"),
    ],
)
def test_malformed_files_are_rejected(good_file, damage, message):
    _damage(good_file, damage)
    with pytest.raises(ValueError, match=message):
        read_recording(good_file)


def test_rows_of_many_nodes_interleaved_read_back_per_node_in_the_order_written(tmp_path):
    # One table per kind holds every node's rows: each node's come back in the order they were appended.
    path = tmp_path / "many.h5"
    rng = np.random.default_rng(7)
    order = rng.integers(0, 5, size=3000)
    with RecordingWriter(path, flush_interval=3600) as w:
        for n in range(5):
            w.add_node(f"n{n}", "s", {"rate": RATE, "samples_per_packet": 1})
        count = np.zeros(5, int)
        for j, n in enumerate(order.tolist()):
            k = int(count[n])
            w.append_packet(f"n{n}", 0.02 * j, k, None, np.full((1, 3), float(j)), np.ones((1, 3)), np.ones((1, 3)))
            w.append_estimates(f"n{n}", 0.02 * j, [1.0, 0, 0, 0], False, j)
            count[n] += 1
            if j % 700 == 0:
                w.flush()
    back = read_recording(path)
    for n in range(5):
        mine = np.flatnonzero(order == n)
        node = back.nodes[f"n{n}"]
        np.testing.assert_array_equal(node.samples.gyr[:, 0], mine)
        np.testing.assert_array_equal(node.estimates.lam, mine)
        np.testing.assert_array_equal(node.packets.seq, np.arange(len(mine)))
        assert node.timeline().received.all()


# ------------------------------------------------------------------ format 1 (three tables per node), still read
V1_FILE = Path(__file__).parent / "data" / "recording_v1.h5"  # written by format 1's writer: data/make_recording_v1.py


def test_a_format_1_file_reads_as_it_was_written(tmp_path):
    back = read_recording(V1_FILE)
    want, (g, _, _, _) = _sample_recording(36)
    assert back.format_version == 1 and back.complete and back.metadata == want.metadata
    assert back.created == "2026-12-16T20:00:00+00:00" and back.statistics == {"loss_rate": pytest.approx(1 / 6), "n": 36}
    for nid in ("h1", "f1"):
        got, exp = back.nodes[nid], want.nodes[nid]
        assert got.segment == exp.segment and got.t0 == exp.t0 and got.has_mag == exp.has_mag
        for part in ("packets", "samples", "estimates"):
            for name in {"packets": ("arrival_time", "seq", "counter", "first_index", "n_samples", "status"),
                         "samples": ("index", "packet", "gyr", "acc", "mag"), "estimates": ("t", "q", "in_gap", "lam")}[part]:
                np.testing.assert_array_equal(getattr(getattr(got, part), name), getattr(getattr(exp, part), name),
                                              err_msg=f"{nid} {part}.{name}")
    gyr, _, _, rcv, _ = recording_to_node_data(back, "h1")  # up to the newest sample received (the last packet lost)
    assert len(rcv) == 30
    np.testing.assert_array_equal(gyr, g[:30])
    np.testing.assert_array_equal(back.joints["elbow_euler"].angle, np.arange(9.0).reshape(3, 3))
    r = back.nodes["r"]  # raw counts appended one by one: in order, in order, late, rejected
    counts = np.arange(18).reshape(6, 3)
    assert r.packets.status.tolist() == [PACKET_IN_ORDER, PACKET_IN_ORDER, PACKET_LATE, PACKET_REJECTED]
    assert r.packets.first_index.tolist() == [0, 12, 6, -1] and r.t0 == pytest.approx(10.0 - 5 / RATE)
    np.testing.assert_array_equal(r.samples.raw["gyr"][:6], counts)
    np.testing.assert_allclose(r.samples.acc[:6], -counts * 0.01)
    np.testing.assert_array_equal(r.estimates.lam, [0, 6])
    # Written again by today's writer, it reads back the same (in format 2).
    write_recording(tmp_path / "v2.h5", back)
    again = read_recording(tmp_path / "v2.h5")
    assert again.format_version == FORMAT_VERSION and sorted(again.nodes) == sorted(back.nodes)
    for nid in back.nodes:
        for q in ("gyr", "acc", "mag", "index", "packet"):
            np.testing.assert_array_equal(getattr(again.nodes[nid].samples, q), getattr(back.nodes[nid].samples, q))


@pytest.mark.parametrize(
    "damage,message",
    [
        (lambda f: f["nodes/h1/samples"].__delitem__("gyr"), "missing dataset /nodes/h1/samples/gyr"),
        (lambda f: f["nodes/h1"].__delitem__("estimates"), "missing group '/nodes/h1/estimates'"),
        (lambda f: f["nodes/h1/packets"].attrs.__setitem__("n_rows", 1), "samples/packet refers to packets beyond"),
    ],
)
def test_a_damaged_format_1_file_is_rejected(tmp_path, damage, message):
    path = tmp_path / "v1.h5"
    shutil.copyfile(V1_FILE, path)
    _damage(path, damage)
    with pytest.raises(ValueError, match=message):
        read_recording(path)


def test_not_hdf5_and_absent(tmp_path):
    p = tmp_path / "x.h5"
    p.write_text("hello")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        read_recording(p)
    with pytest.raises(FileNotFoundError):
        read_recording(tmp_path / "absent.h5")


def test_write_recording_checks_its_input(tmp_path):
    rec, _ = _sample_recording(12)
    bad = Recording(metadata={}, nodes={"other": rec.nodes["h1"]})
    with pytest.raises(ValueError, match="differs from its node_id"):
        write_recording(tmp_path / "a.h5", bad)
    with pytest.raises(ValueError, match="must be a Recording"):
        write_recording(tmp_path / "a.h5", {"nodes": {}})
    assert not (tmp_path / "a.h5").exists()


@settings(max_examples=15, deadline=None)
@given(
    lost=st.lists(st.booleans(), min_size=1, max_size=40),
    spp=st.integers(1, 8),
    modulus=st.sampled_from([16, 256, 2**32]),
)
def test_live_writer_and_batch_view_agree(tmp_path_factory, lost, spp, modulus):
    """Packets sent through the live writer (wrapping counters) give the timeline from_samples describes."""
    n_packets = len(lost)
    n = n_packets * spp
    g, a, m = _signals(n, seed=n)
    received = np.repeat(~np.array(lost), spp)
    d = tmp_path_factory.mktemp("prop")
    with RecordingWriter(d / "live.h5") as w:
        w.add_node("n", "s", {"rate": RATE, "counter_modulus": modulus, "seq_modulus": modulus})
        for k in range(n_packets):
            if not lost[k]:
                sl = slice(k * spp, (k + 1) * spp)
                w.append_packet("n", k * spp / RATE, k % modulus, (k * spp) % modulus, g[sl], a[sl], m[sl])
    tl = read_recording(d / "live.h5").nodes["n"].timeline()
    if not received.any():
        assert len(tl) == 0
        return
    ref = NodeData.from_samples("n", "s", RATE, g, a, m, received=received, samples_per_packet=spp).timeline()
    first = int(np.argmax(received))
    jumps = np.diff(np.flatnonzero(~np.array(lost))) * spp
    if np.all(jumps <= modulus // 2):  # counters unwrap unambiguously only over less than half their range
        np.testing.assert_array_equal(tl.received, ref.received)
        np.testing.assert_array_equal(tl.gyr, ref.gyr)
        np.testing.assert_array_equal(tl.received, received[first : first + len(tl)])
        np.testing.assert_allclose(tl.t - tl.t[0], ref.t - ref.t[0], atol=1e-12)


# ------------------------------------------------------------------ bulk appends (the live recorder's path)
def _tables(path):
    with h5py.File(path, "r") as f:
        out = {}
        f.visititems(lambda name, obj: out.__setitem__(name, obj[: int(f[name.rsplit("/", 1)[0]].attrs["n_rows"])])
                     if isinstance(obj, h5py.Dataset) else None)
        return out


@pytest.mark.parametrize("raw", [False, True])
def test_append_packets_writes_what_append_packet_writes_one_by_one(tmp_path, raw):
    # Wraps, a duplicate (late), a rejected jump and lost packets, in two bulk calls split mid-stream.
    order = [0, 1, 2, 4, 3, 7, 8, 9, 9, 40, 10, 11] + list(range(12, 70))
    cfg = {"rate": RATE, "counter_modulus": 256, "seq_modulus": 8, "max_jump_s": 0.5}
    if raw:
        cfg["scale"] = {"gyr": 0.01, "acc": 0.01, "mag": 0.1}
    rng = np.random.default_rng(4)
    samples = rng.integers(-300, 300, size=(len(order), 3, 6, 3))
    args = [(10.0 + 0.12 * i, k % 8, (6 * k) % 256) for i, k in enumerate(order)]
    one, bulk = tmp_path / "one.h5", tmp_path / "bulk.h5"
    with RecordingWriter(one, created="x") as w:
        w.add_node("n", "humerus", cfg)
        single = [w.append_packet("n", t, s, c, *samples[i]) for i, (t, s, c) in enumerate(args)]
    with RecordingWriter(bulk, created="x") as w:
        w.add_node("n", "humerus", cfg)
        statuses = []
        for part in (slice(0, 5), slice(5, None)):
            t, s, c = (list(x) for x in zip(*args[part]))
            statuses += w.append_packets("n", t, s, c, *(samples[part, j] for j in range(3))).tolist()
    assert statuses == single and {PACKET_LATE, PACKET_REJECTED} <= set(single)
    a, b = _tables(one), _tables(bulk)
    assert sorted(a) == sorted(b) and any(k.endswith("samples/index") for k in a)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@settings(max_examples=60, deadline=None)
@example(steps=[1, 1, 40, 1], calls=[2, 3], counter=True, max_jump_s=0.5)  # a rejected jump inside a bulk call
@example(steps=[1, 1, 1, 0, 1, 1], calls=[2], counter=True, max_jump_s=3600.0)  # a duplicate opening a call
@example(steps=[1, 1, -1, 1], calls=[2], counter=True, max_jump_s=3600.0)  # late by a wrapped difference
@given(steps=st.lists(st.sampled_from([1, 1, 1, 1, 2, 5, 0, -1, -3, 40, 255]), min_size=1, max_size=40),
       calls=st.lists(st.integers(1, 6), min_size=1, max_size=8), counter=st.booleans(),
       max_jump_s=st.sampled_from([0.5, 3600.0]))
def test_bulk_placement_is_the_one_by_one_placement(tmp_path_factory, steps, calls, counter, max_jump_s):
    # Runs of packets in order (placed by a cumulative sum) and every other case (late, duplicate, rejected jump,
    # wrap of an 8-bit counter or 4-bit sequence number), cut into bulk calls of 1-6 packets.
    cfg = {"rate": RATE, "counter_modulus": 256, "seq_modulus": 16, "samples_per_packet": 3, "max_jump_s": max_jump_s}
    k = np.cumsum([0] + steps)
    args = [(1.0 + 0.06 * i, int(x) % 16, (3 * int(x)) % 256 if counter else None) for i, x in enumerate(k)]
    g = np.ones((len(k), 3, 3))
    folder = tmp_path_factory.mktemp("place")
    with RecordingWriter(folder / "one.h5") as w:
        w.add_node("n", "s", cfg)
        single = [w.append_packet("n", t, s, c, g[i], g[i], g[i]) for i, (t, s, c) in enumerate(args)]
    bounds = [0]
    while bounds[-1] < len(k):
        bounds.append(min(len(k), bounds[-1] + calls[len(bounds) % len(calls)]))
    with RecordingWriter(folder / "bulk.h5") as w:
        w.add_node("n", "s", cfg)
        bulk = []
        for a, b in zip(bounds, bounds[1:]):
            t, s, c = (list(x) for x in zip(*args[a:b]))
            bulk += w.append_packets("n", t, s, c if counter else None, g[a:b], g[a:b], g[a:b]).tolist()
    assert bulk == single
    one, many = read_recording(folder / "one.h5").nodes["n"], read_recording(folder / "bulk.h5").nodes["n"]
    np.testing.assert_array_equal(one.packets.first_index, many.packets.first_index)
    np.testing.assert_array_equal(one.samples.index, many.samples.index)


def test_append_packets_checks_everything_before_logging_anything(tmp_path):
    with RecordingWriter(tmp_path / "c.h5") as w:
        w.add_node("n", "humerus", {"rate": RATE, "seq_modulus": 8})
        g = np.zeros((2, 6, 3))
        with pytest.raises(ValueError, match="seqs of node 'n' must be 2 integers in \\[0, 8\\)"):
            w.append_packets("n", [1.0, 2.0], [1, 8], [0, 6], g, g, g)
        with pytest.raises(ValueError, match="arrival_times must be finite"):
            w.append_packets("n", [1.0, np.nan], [1, 2], [0, 6], g, g, g)
        with pytest.raises(ValueError, match=r"samples_acc of node 'n' must have shape \(2, k, 3\)"):
            w.append_packets("n", [1.0, 2.0], [1, 2], [0, 6], g, g[:1], g)
        assert w.append_packets("n", [1.0, 2.0], [1, 2], [0, 6], g, g, g).tolist() == [PACKET_IN_ORDER] * 2
    assert len(read_recording(tmp_path / "c.h5").nodes["n"].packets) == 2


def test_tables_new_to_the_file_and_reopened_are_made_alike(tmp_path):
    # Table._create (a table not yet in the file: no lookups) and _open's checked path (the group exists) must make
    # the same datasets: dtype, trailing shape, growable rows, chunks of chunk_rows, and n_rows.
    from wsnmocap.io.recording.tables import Table

    columns = {"t": (np.float64, ()), "angle": (np.float64, (2,)), "flag": (np.int8, ())}

    def props(g):
        return {k: (g[k].dtype.str, g[k].shape, g[k].maxshape, g[k].chunks, g[k].fillvalue, g[k].compression)
                for k in sorted(g)}, dict(g.attrs)

    with h5py.File(tmp_path / "t.h5", "w") as f:
        new = Table("/joints/a", columns, 7)
        new.add(t=np.arange(3.0), angle=np.zeros((3, 2)), flag=np.ones(3, np.int8))
        new.flush(f)
        f.create_group("/joints/b")
        f["/joints/b"].create_dataset("t", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(7,))
        old = Table("/joints/b", columns, 7)  # a group already there (one column of it too): the checked path
        old.add(t=np.arange(3.0), angle=np.zeros((3, 2)), flag=np.ones(3, np.int8))
        old.flush(f)
        a, b = props(f["/joints/a"]), props(f["/joints/b"])
    assert a == b
    assert a[0]["angle"][1:4] == ((7, 2), (None, 2), (7, 2)) and a[1] == {"n_rows": 3}
