"""Rows of many nodes appended at once (RecordingWriter.append_packets_of_nodes, io.recording.many_nodes) against
one RecordingWriter call per node, and against one call per packet.

The reference is the per-node API the recording process used before: the same packets and estimates, node by
node in node order, must give the same file, dataset for dataset and byte for byte, whatever mix of first, in-order,
late, wrapped, rejected (a counter jump) and refused (a bad value) packets a batch brings, and the same refusals.
One ``append_packet`` per packet is the independent reference: it places each packet by the scalar rule
(``_place``), never by the cumulative sum the other two share (``place_in_order``).
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from wsnmocap.io.recording import RecordingWriter

K = 6
NODES = ["1", "2", "3", "4", "5"]


def _config(node: str) -> dict:
    return {"rate": 50.0, "samples_per_packet": K, "counter_modulus": 1 << 16, "seq_modulus": 1 << 16, "mag": True,
            "max_jump_s": 10.0, "node_id": int(node)}


def _datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, (obj.dtype.str, obj.shape, obj[()].tobytes()))
                     if isinstance(obj, h5py.Dataset) else None)
        out["n_rows"] = {name: int(g.attrs["n_rows"]) for name, g in f.items() if "n_rows" in g.attrs}
    return out


def _batches(seed: int):
    """Per batch, per node: (arrival, seq, counter) of its packets; counters mostly in order, with the odd mishap."""
    rng = np.random.default_rng(seed)
    counter = {n: int(rng.integers(0, 1 << 16)) for n in NODES}
    seq = {n: int(rng.integers(0, 1 << 16)) for n in NODES}
    t = 100.0
    for b in range(8):
        batch = {}
        for n in NODES:
            if rng.random() < 0.2 and b:
                continue  # no packet of this node in this batch
            rows = []
            for _ in range(int(rng.integers(1, 5))):
                luck = rng.random()
                step = K * (1 + int(rng.random() < 0.2))  # a lost packet now and then
                if luck < 0.06:
                    step = -3 * K  # late: before the newest placed one
                elif luck < 0.09:
                    step = K * 2000  # a jump beyond max_jump_s: rejected
                counter[n] = (counter[n] + step) % (1 << 16)
                seq[n] = (seq[n] + 1) % (1 << 16)
                t += 0.001
                rows.append((t, seq[n], counter[n]))
            if rng.random() < 0.05:
                rows[-1] = (float("nan"), *rows[-1][1:])  # refused by append_packets: nothing of that call logged
            batch[n] = rows
        yield batch


def _write(path, seed: int, mode: str) -> list:
    """Write the batches of ``seed``; ``mode`` "many" (one call per batch), "node" (per node) or "packet"."""
    rng = np.random.default_rng(seed + 100)
    refused = []
    with RecordingWriter(path, {}, flush_interval=1e12) as w:
        for n in NODES:
            w.add_node(n, f"seg{n}", _config(n))
        for batch in _batches(seed):
            nodes = list(batch)
            counts = np.array([len(batch[n]) for n in nodes], np.int64)
            cols = np.array([r for n in nodes for r in batch[n]], np.float64)
            arrival, seqs, counters = cols[:, 0], cols[:, 1].astype(np.int64), cols[:, 2].astype(np.int64)
            g, a, m = (rng.normal(size=(len(cols), K, 3)) for _ in range(3))
            rows = int(counts.sum()) * K
            t, q = np.cumsum(rng.random(rows)), rng.normal(size=(rows, 4))
            gap, lam = rng.random(rows) < 0.3, rng.integers(0, 4, rows)
            if mode == "many":
                refused += [n for n, _ in w.append_packets_of_nodes(nodes, counts, arrival, seqs, counters, g, a, m)]
                assert w.append_estimates_of_nodes(nodes, counts * K, t, q, gap, lam)
            else:
                bounds = np.concatenate([[0], np.cumsum(counts)])
                for i, n in enumerate(nodes):
                    s = slice(bounds[i], bounds[i + 1])
                    if mode == "node":
                        try:
                            w.append_packets(n, arrival[s], seqs[s], counters[s], g[s], a[s], m[s])
                        except ValueError:
                            refused.append(n)
                    elif np.all(np.isfinite(arrival[s])):  # append_packets checks everything before it logs
                        for p in range(s.start, s.stop):
                            w.append_packet(n, arrival[p], int(seqs[p]), int(counters[p]), g[p], a[p], m[p])
                    else:
                        refused.append(n)
                    r = slice(bounds[i] * K, bounds[i + 1] * K)
                    w.append_estimates(n, t[r], q[r], gap[r], lam[r])
            w.flush()
    return refused


@pytest.mark.parametrize("seed", range(12))
def test_many_nodes_at_once_write_the_file_one_call_per_node_writes(tmp_path, seed):
    refused = {mode: _write(tmp_path / f"{mode}.h5", seed, mode) for mode in ("many", "node", "packet")}
    assert refused["many"] == refused["node"] == refused["packet"]
    a = _datasets(tmp_path / "many.h5")
    assert "packets/status" in a and "samples/gyr" in a
    for mode in ("node", "packet"):
        b = _datasets(tmp_path / f"{mode}.h5")
        assert sorted(a) == sorted(b)
        for key in a:
            assert a[key] == b[key], (mode, key)


def test_the_batches_bring_every_kind_of_packet(tmp_path):
    # The comparison above means something only if the batches hold first, in-order, late and rejected packets.
    from wsnmocap.io.recording.schema import PACKET_IN_ORDER, PACKET_LATE, PACKET_REJECTED

    statuses, refused = set(), 0
    for seed in range(12):
        refused += len(_write(tmp_path / f"s{seed}.h5", seed, "many"))
        with h5py.File(tmp_path / f"s{seed}.h5", "r") as f:
            statuses |= set(f["packets/status"][: int(f["packets"].attrs["n_rows"])].tolist())
    assert statuses == {PACKET_IN_ORDER, PACKET_LATE, PACKET_REJECTED} and refused > 0


def test_estimates_with_a_bad_row_are_left_to_the_per_node_calls(tmp_path):
    with RecordingWriter(tmp_path / "e.h5", {}, flush_interval=1e12) as w:
        w.add_node("1", "s", _config("1"))
        ok = w.append_estimates_of_nodes(["1"], np.array([2]), np.zeros(2), np.zeros((2, 4)), np.zeros(2, bool),
                                         np.array([0, -1]))
        assert not ok and w._estimates.n_pending == 0
