"""Mutation review (session 11) of io/recording/many_nodes.py: bad values in a batch otherwise taken in one sum.

``append_packets_of_nodes`` must log what one ``append_packets`` per node logs and refuse what it refuses.
The existing comparison's refusals come from a NaN arrival time, which sends the whole batch to the per-node
calls, so the one-sum path's own range checks (sequence number and counter within their moduli) were never
reached: without them the suite stayed green while a node's out-of-range packets were logged instead of
refused. Here the bad values sit in an otherwise clean batch, beside nodes that do go the one-sum way.
"""

from __future__ import annotations

import numpy as np
import pytest

from test_recording_many_nodes import K, NODES, _config, _datasets

from wsnmocap.io.recording import RecordingWriter
from wsnmocap.io.recording.many_nodes import append_packets_of_nodes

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
                (seq if field == "seq" else counter)[row] = value
            g, a, m = (rng.normal(size=(total, K, 3)) for _ in range(3))
            if many:
                refused += [n for n, _ in append_packets_of_nodes(w, NODES, counts, arrival, seq, counter, g, a, m)]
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


def test_the_clean_batches_go_the_one_sum_way(tmp_path, monkeypatch):
    # The scene above means something only if the good nodes' packets are placed by the one sum, not per node.
    calls = []
    plain = RecordingWriter.append_packets
    monkeypatch.setattr(RecordingWriter, "append_packets", lambda self, n, *a: calls.append(n) or plain(self, n, *a))
    assert _write(tmp_path / "ok.h5", None, True) == []
    assert calls == NODES  # the first batch: no node has a placed packet yet; the second: all in one sum
