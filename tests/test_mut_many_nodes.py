"""Mutation review (session 11) of io/recording/many_nodes.py: bad values in a batch otherwise taken in one sum.

``append_packets_of_nodes`` must log what one ``append_packets`` per node logs and refuse what it refuses.
The existing comparison's refusals come from a NaN arrival time, which sends the whole batch to the per-node
calls, so the one-sum path's own range checks (sequence number and counter within their moduli) were never
reached: without them the suite stayed green while a node's out-of-range packets were logged instead of
refused. Here the bad values sit in an otherwise clean batch, beside nodes that do go the one-sum way. The
existing batches' late packets step back by three packets, so a packet overlapping the one before it (a counter
step under one packet: late, placed one by one) never met the one-sum path's in-order test either, and no node
without a magnetometer ever met its mag test. The scene check (clean batches do go the one-sum way) also catches a
slip that sends every node one by one: the same file, but none of the module's saving.
"""

from __future__ import annotations

import numpy as np
import pytest

from test_recording_many_nodes import K, NODES, _config, _datasets

from wsnmocap.io.recording import RecordingWriter

MOD = 1 << 16


def _write(path, bad: tuple[str, str, int] | None, many: bool) -> list:
    """Two batches of every node in order; in the second, node ``bad[0]``'s field ``bad[1]`` of its last packet set to ``bad[2]``."""
    rng = np.random.default_rng(3)
    refused = []
    with RecordingWriter(path, {}, flush_interval=1e12) as w:
        for n in NODES:
            w.add_node(n, f"seg{n}", _config(n))
        for b in range(2):
            counts = np.full(len(NODES), 3, np.int64)
            total = int(counts.sum())
            arrival = 100.0 + b + 0.001 * np.arange(total)
            within = np.tile(np.arange(3), len(NODES)) + 3 * b
            seq = (1000 * np.repeat(np.arange(len(NODES)), 3) + within).astype(np.int64)
            counter = (K * within + 7).astype(np.int64)
            if b == 1 and bad is not None:
                node, field, value = bad
                row = 3 * NODES.index(node) + 2
                if field == "overlap":  # a counter step under one packet: its first samples are the last one's
                    field, value = "counter", counter[row - 1] + value
                (seq if field == "seq" else counter)[row] = value
            g, a, m = (rng.normal(size=(total, K, 3)) for _ in range(3))
            if many:
                refused += [n for n, _ in w.append_packets_of_nodes(NODES, counts, arrival, seq, counter, g, a, m)]
            else:
                for i, n in enumerate(NODES):
                    s = slice(3 * i, 3 * i + 3)
                    try:
                        w.append_packets(n, arrival[s], seq[s], counter[s], g[s], a[s], m[s])
                    except ValueError:
                        refused.append(n)
            w.flush()
    return refused


@pytest.mark.parametrize("bad", [("3", "seq", MOD), ("3", "seq", -1), ("2", "counter", MOD), ("4", "counter", -5)])
def test_a_value_outside_its_modulus_is_refused_as_the_per_node_call_refuses_it(tmp_path, bad):
    many = _write(tmp_path / "many.h5", bad, True)
    each = _write(tmp_path / "each.h5", bad, False)
    assert many == each == [bad[0]]
    a, b = _datasets(tmp_path / "many.h5"), _datasets(tmp_path / "each.h5")
    assert sorted(a) == sorted(b)
    for key in a:
        assert a[key] == b[key], key
    assert a["n_rows"]["packets"] == 2 * 3 * len(NODES) - 3  # the refused call's three packets are not logged


@pytest.mark.parametrize("step", [1, K // 2, K - 1])
def test_a_packet_overlapping_the_one_before_is_late_as_the_per_node_call_places_it(tmp_path, step):
    from wsnmocap.io.recording.schema import PACKET_LATE

    assert _write(tmp_path / "many.h5", ("2", "overlap", step), True) == []
    assert _write(tmp_path / "each.h5", ("2", "overlap", step), False) == []
    a, b = _datasets(tmp_path / "many.h5"), _datasets(tmp_path / "each.h5")
    for key in a:
        assert a[key] == b[key], key
    status = np.frombuffer(a["packets/status"][2], np.int8)
    assert (status == PACKET_LATE).sum() == 1  # the scene: that one packet, placed one by one


def test_the_clean_batches_go_the_one_sum_way(tmp_path, monkeypatch):
    # The scene above means something only if the good nodes' packets are placed by the one sum, not per node.
    calls = []
    plain = RecordingWriter.append_packets
    monkeypatch.setattr(RecordingWriter, "append_packets", lambda self, n, *a: calls.append(n) or plain(self, n, *a))
    assert _write(tmp_path / "ok.h5", None, True) == []
    assert calls == NODES  # the first batch: no node has a placed packet yet; the second: all in one sum


def test_a_node_without_magnetometer_is_left_to_its_own_call_which_refuses_mag_readings(tmp_path):
    # The one sum takes nodes with a magnetometer only; a node added without one goes to its own append_packets,
    # which refuses a batch that brings mag readings for it (as one call per node would). Letting it into the sum
    # logged them instead.
    rng = np.random.default_rng(5)
    with RecordingWriter(tmp_path / "m.h5", {}, flush_interval=1e12) as w:
        for n in ("1", "2", "3"):
            w.add_node(n, f"seg{n}", {**_config(n), "mag": n != "3"})
        for i, n in enumerate(("1", "2", "3")):  # a placed packet each: all could go the one-sum way next
            g, a, m = (rng.normal(size=(1, K, 3)) for _ in range(3))
            w.append_packets(n, np.array([100.0]), np.array([10 * i]), np.array([7]), g, a, m if n != "3" else None)
        g, a, m = (rng.normal(size=(6, K, 3)) for _ in range(3))
        refused = w.append_packets_of_nodes(["1", "2", "3"], np.array([2, 2, 2]), 101.0 + 0.01 * np.arange(6),
                                            np.array([1, 2, 11, 12, 21, 22]), np.array([7 + K, 7 + 2 * K] * 3), g, a, m)
        assert [n for n, _ in refused] == ["3"] and "samples_mag" in str(refused[0][1])
        w.flush()
        assert w._packets.n_committed == 3 + 4  # node 3's two packets are not logged


@pytest.mark.parametrize("call", ["packets", "estimates"])
def test_a_bulk_call_flushes_on_its_own_once_the_flush_interval_passed(tmp_path, call):
    # Mutant MN13: the bulk calls' own _maybe_flush() removed left every test green (the recording process
    # flushes after each batch anyway), while a library writer fed only bulk calls would keep its rows in
    # memory past flush_interval. The clean in-order batch here goes the one-sum way: no per-node call flushes.
    with RecordingWriter(tmp_path / "f.h5", {}, flush_interval=1e12) as w:
        for n in NODES:
            w.add_node(n, f"seg{n}", _config(n))
        w.flush()
        flushes = []
        real = w.flush
        w.flush = lambda: (flushes.append(1), real())[1]
        counts = np.full(len(NODES), 2, np.int64)
        total = int(counts.sum())
        rng = np.random.default_rng(4)

        def bulk(b):
            if call == "packets":  # batch b: every node's next two packets, in order
                within = np.tile(np.arange(2), len(NODES)) + 2 * b
                seq = (1000 * np.repeat(np.arange(len(NODES)), 2) + within).astype(np.int64)
                g, a, m = (rng.normal(size=(total, K, 3)) for _ in range(3))
                assert w.append_packets_of_nodes(NODES, counts, 100.0 + b + 0.001 * np.arange(total), seq,
                                                 (K * within + 7).astype(np.int64), g, a, m) == []
            else:
                q = np.tile([1.0, 0.0, 0.0, 0.0], (total * K, 1))
                assert w.append_estimates_of_nodes(NODES, counts * K, (b * total * K + np.arange(total * K)) * 0.02, q,
                                                   np.zeros(total * K, bool), np.zeros(total * K, np.int64))

        bulk(0)
        assert flushes == []  # flush_interval not yet passed
        w.flush_interval = 0.0
        bulk(1)
        assert flushes == [1]
