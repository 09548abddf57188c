"""Mutation review (session 10) of recording format 2's reader (io/recording/reader.py): damage its checks let through.

tests/test_io_recording.py rejects many damaged copies of a format-2 file; the checks below were each removed
or loosened by a mutation that kept the suite green. Each damaged copy here must be refused with a
``ValueError`` naming what is wrong, and the undamaged file must read back as written.

The writer's side: a flush writes the packets table before the sample tables, so a kill between two tables never
leaves a sample naming a packet the file does not hold. Flushing them the other way round kept the suite green
(no test interrupted a flush between its tables).
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from wsnmocap.io import RecordingWriter, read_recording

RATE = 50.0
P = 3  # samples per packet


@pytest.fixture
def recording(tmp_path):
    """Two nodes' packets (one in SI units, one in int16 counts with a scale) and estimates, format 2."""
    path = tmp_path / "two.h5"
    with RecordingWriter(path, {"source": "test"}, flush_interval=3600) as w:
        w.add_node("a", "humerus", {"rate": RATE})
        w.add_node("b", "forearm", {"rate": RATE, "scale": {"gyr": 0.001, "acc": 0.01, "mag": 0.1}})
        for k in range(4):
            w.append_packet("a", 1.0 + 0.06 * k, k, P * k, np.full((P, 3), k + 0.5), np.ones((P, 3)), np.ones((P, 3)))
            w.append_packet("b", 1.0 + 0.06 * k, k, P * k, np.full((P, 3), k, np.int16), np.ones((P, 3), np.int16),
                            np.ones((P, 3), np.int16))
            w.append_estimates("a", 0.06 * k, [1.0, 0.0, 0.0, 0.0], False, 0)
    return path


def test_the_undamaged_file_reads_back_as_written(recording):
    back = read_recording(recording, require_complete=True)
    assert back.format_version == 2 and sorted(back.nodes) == ["a", "b"]
    a, b = back.nodes["a"], back.nodes["b"]
    np.testing.assert_array_equal(a.samples.index, np.arange(4 * P))
    np.testing.assert_array_equal(a.samples.packet, np.repeat(np.arange(4), P))
    np.testing.assert_array_equal(a.samples.gyr[:, 0], np.repeat(np.arange(4) + 0.5, P))
    np.testing.assert_array_equal(b.samples.raw["gyr"][:, 0], np.repeat(np.arange(4), P))
    np.testing.assert_allclose(b.samples.gyr[:, 0], 0.001 * np.repeat(np.arange(4), P), rtol=1e-15)
    assert len(a.estimates) == 4 and len(b.estimates) == 0
    assert a.t0 == pytest.approx(1.0 - (P - 1) / RATE)


def _node_rows(f, table, index):
    """Positions in ``table`` (a format-2 table group) of the rows of the node with ``index``."""
    return np.flatnonzero(f[f"{table}/node"][: f[table].attrs["n_rows"]] == index)


def _set(ds, rows, value):
    data = ds[...]
    data[rows] = value
    ds[...] = data


DAMAGES = [
    # a sample naming the packet row just past node a's last (4 packets: rows 0..3): the boundary of the check
    (lambda f: _set(f["samples/packet"], _node_rows(f, "/samples", 0)[-1], 4), "samples/packet refers to packets beyond the 4"),
    (lambda f: _set(f["samples/packet"], _node_rows(f, "/samples", 0)[0], -1), "samples/packet refers to packets beyond"),
    (lambda f: _set(f["samples/index"], _node_rows(f, "/samples", 0)[0], -2), r"samples/index must be >= -1"),
    (lambda f: f["nodes/a"].attrs.__setitem__("t0", np.nan), "attribute 't0' must be finite once samples are recorded"),
    (lambda f: f["nodes/a"].attrs.__setitem__("rate", np.inf), "attribute 'rate' must be a positive number of Hz"),
    (lambda f: f["nodes/a"].attrs.__setitem__("rate", 0.0), "attribute 'rate' must be a positive number of Hz"),
    (lambda f: f["nodes/a"].attrs.__setitem__("index", np.int64(-1)), "attribute 'index' must be an integer >= 0"),
    (lambda f: f["nodes/a"].attrs.__setitem__("index", True), "attribute 'index' must be an integer >= 0"),
    (lambda f: f.attrs.__setitem__("format_version", np.int64(0)), "format_version 0 is not supported"),
    (lambda f: (f["estimates"].__delitem__("q"), f["estimates"].create_dataset("q", data=np.zeros((4, 3)))),
     r"estimates/q must have shape \(n, 4\)"),
]


@pytest.mark.parametrize("damage,message", DAMAGES)
def test_a_damaged_format_2_file_is_refused_naming_what_is_wrong(recording, damage, message):
    with h5py.File(recording, "r+") as f:
        damage(f)
    with pytest.raises(ValueError, match=message):
        read_recording(recording)


def _write_then_interrupt(path, monkeypatch, tables_written):
    """Two nodes' rows, flushed; more rows, then a flush that stops (as if killed) after ``tables_written`` tables."""
    from wsnmocap.io.recording import tables

    w = RecordingWriter(path, flush_interval=3600)
    w.add_node("a", "humerus", {"rate": RATE})
    w.add_node("b", "forearm", {"rate": RATE, "scale": {"gyr": 0.001, "acc": 0.01, "mag": 0.1}})

    def rows(k):
        w.append_packet("a", 1.0 + 0.06 * k, k, P * k, np.full((P, 3), k + 0.5), np.ones((P, 3)), np.ones((P, 3)))
        w.append_packet("b", 1.0 + 0.06 * k, k, P * k, np.full((P, 3), k, np.int16), np.ones((P, 3), np.int16),
                        np.ones((P, 3), np.int16))
        w.append_estimates("a", 0.06 * k, [1.0, 0.0, 0.0, 0.0], False, 0)

    for k in range(2):
        rows(k)
    w.flush()
    for k in range(2, 5):
        rows(k)
    real, calls = tables.Table.flush, []

    def dies_after(self, f):
        if len(calls) == tables_written:
            raise KeyboardInterrupt("killed during the flush")
        calls.append(self.where)
        return real(self, f)

    monkeypatch.setattr(tables.Table, "flush", dies_after)
    with pytest.raises(KeyboardInterrupt):
        w.flush()
    monkeypatch.setattr(tables.Table, "flush", real)
    w._f.close()  # the process ends here: nothing more is written
    return calls


@pytest.mark.parametrize("tables_written", range(4))  # packets, the two sample tables, estimates
def test_a_flush_stopped_after_any_of_its_tables_leaves_a_readable_file(tmp_path, monkeypatch, tables_written):
    """The writer flushes the packets table before the sample tables (a sample row names its packet's row), so
    whichever table a kill interrupts the flush at, every sample read refers to a packet read: the file reads, with
    the rows of the first flush at least."""
    path = tmp_path / "cut.h5"
    calls = _write_then_interrupt(path, monkeypatch, tables_written)
    assert len(calls) == tables_written
    back = read_recording(path)
    assert not back.complete
    for nid in ("a", "b"):
        node = back.nodes[nid]
        assert len(node.packets) in (2, 5) and len(node.samples.index) in (2 * P, 5 * P)
        assert len(node.samples.index) <= P * len(node.packets)
