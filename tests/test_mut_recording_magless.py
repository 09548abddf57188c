"""Mutation review (session 11) of a recording's nodes without magnetometer (io/recording writer.py and reader.py).

A node added with ``sensor_config['mag'] = False`` has no mag readings: the writer fills its ``mag`` column
with NaN (SI nodes; int16 counts cannot hold one, so a node with a scale stores zeros) and the reader gives
NaN for it whatever the column holds. Two mutations kept the suite green:

* the bulk path (``append_packets``) filling the column with zeros instead, as the one-packet path does not:
  read back the same only because the reader masks it, while the file itself claimed 0 µT readings to any
  other HDF5 reader;
* the reader not masking: then a mag-less node's column is read as mag readings.
"""

from __future__ import annotations

import h5py
import numpy as np

from wsnmocap.io import RecordingWriter, read_recording

RATE = 50.0
P = 3


def _write(path, bulk: bool) -> None:
    with RecordingWriter(path, {}, flush_interval=3600) as w:
        w.add_node("m", "humerus", {"rate": RATE})
        w.add_node("n", "forearm", {"rate": RATE, "mag": False})
        g, a = np.full((4, P, 3), 0.5), np.ones((4, P, 3))
        w.append_packets("m", 1.0 + 0.06 * np.arange(4), np.arange(4), P * np.arange(4), g, a, np.full((4, P, 3), 40.0))
        if bulk:
            w.append_packets("n", 1.0 + 0.06 * np.arange(4), np.arange(4), P * np.arange(4), g, a)
        else:
            for k in range(4):
                w.append_packet("n", 1.0 + 0.06 * k, k, P * k, g[k], a[k])


def test_a_node_without_magnetometer_has_nan_mag_in_the_file_however_its_packets_were_appended(tmp_path):
    for bulk in (False, True):
        path = tmp_path / f"bulk{bulk}.h5"
        _write(path, bulk)
        with h5py.File(path, "r") as f:
            n = int(f["samples"].attrs["n_rows"])
            node = f["samples/node"][:n]
            mag = f["samples/mag"][:n]
            index = {k: int(f[f"nodes/{k}"].attrs["index"]) for k in ("m", "n")}
        assert n == 8 * P
        assert np.isnan(mag[node == index["n"]]).all(), bulk
        assert (mag[node == index["m"]] == 40.0).all()
        back = read_recording(path)
        assert not back.nodes["n"].has_mag and np.isnan(back.nodes["n"].samples.mag).all()
        np.testing.assert_array_equal(back.nodes["n"].samples.gyr, np.full((4 * P, 3), 0.5))


def test_the_reader_gives_nan_mag_for_a_node_without_magnetometer_whatever_its_column_holds(tmp_path):
    path = tmp_path / "other.h5"
    _write(path, bulk=True)
    with h5py.File(path, "r+") as f:
        # As another writer might leave it: numbers in the column of a node that has no magnetometer.
        n = int(f["samples"].attrs["n_rows"])
        rows = np.flatnonzero(f["samples/node"][:n] == int(f["nodes/n"].attrs["index"]))
        mag = f["samples/mag"][...]
        mag[rows] = 7.0
        f["samples/mag"][...] = mag
    back = read_recording(path)
    assert len(back.nodes["n"].samples.mag) == 4 * P and np.isnan(back.nodes["n"].samples.mag).all()
    assert (back.nodes["m"].samples.mag == 40.0).all()
