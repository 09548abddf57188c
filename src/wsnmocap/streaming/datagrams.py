"""The ``/datagrams`` table of a recording: every datagram fed to the receiver, as received.

Attribute ``n_rows`` (rows committed by the last flush, as for every table of
the format) and three datasets, one row per datagram in arrival order:
``arrival_time`` (float64, s, receiver clock), ``size`` (int32, the
datagram's true length) and ``data`` (``(D, 117)`` uint8, the first
``min(size, 117)`` bytes, zero padded). A valid packet is at most 116 bytes;
anything longer is rejected by the decoder as ``long`` whatever its contents,
so keeping 117 bytes of it reproduces the receiver's verdict exactly.
:func:`read_datagrams` reads it; :func:`~wsnmocap.io.recording.read_recording`
ignores it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..io.recording import open_recording_file
from ..io.recording.writer import append_rows, set_row_count
from .wire import MAX_PACKET_SIZE

__all__ = ["DATAGRAM_BYTES", "DATAGRAMS_GROUP", "DatagramTable", "DatagramLog", "read_datagrams", "datagram_rows"]

#: Bytes of each datagram kept in ``/datagrams/data`` (one more than the longest valid packet).
DATAGRAM_BYTES = MAX_PACKET_SIZE + 1
#: Where the table lives in the file.
DATAGRAMS_GROUP = "/datagrams"
_DATAGRAMS = DATAGRAMS_GROUP


def datagram_rows(sizes: np.ndarray, data: bytes) -> np.ndarray:
    """``data`` ``(D, 117)`` uint8 rows of the datagrams joined in ``data`` (lengths ``sizes``): first 117 bytes, zero padded."""
    n = len(sizes)
    if n and np.all(sizes == DATAGRAM_BYTES - 1):
        # Every datagram a packet-sized one (the common case): one reshape and a pad column.
        buf = np.zeros((n, DATAGRAM_BYTES), np.uint8)
        buf[:, :-1] = np.frombuffer(data, np.uint8).reshape(n, DATAGRAM_BYTES - 1)
        return buf
    buf = np.zeros((n, DATAGRAM_BYTES), np.uint8)
    flat = np.frombuffer(data, np.uint8)
    start = 0
    for i, size in enumerate(sizes.tolist()):
        k = min(size, DATAGRAM_BYTES)
        buf[i, :k] = flat[start : start + k]
        start += size
    return buf


class DatagramTable:
    """``/datagrams`` in an open h5py file: :meth:`flush` appends rows and then commits them (``n_rows``)."""

    def __init__(self, chunk_rows: int = 4096):
        self.chunk_rows = chunk_rows
        self.n_committed = 0
        self._group = None
        self._file_id = None

    def _open(self, f: h5py.File):
        g = f.require_group(_DATAGRAMS)
        if "data" not in g:
            g.create_dataset("arrival_time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(self.chunk_rows,))
            g.create_dataset("size", shape=(0,), maxshape=(None,), dtype=np.int32, chunks=(self.chunk_rows,))
            g.create_dataset("data", shape=(0, DATAGRAM_BYTES), maxshape=(None, DATAGRAM_BYTES), dtype=np.uint8,
                             chunks=(self.chunk_rows, DATAGRAM_BYTES))
            g.attrs["n_rows"] = np.int64(0)
            g.attrs["row_bytes"] = np.int64(DATAGRAM_BYTES)
        self._group = g
        self._datasets = [g[k] for k in ("arrival_time", "size", "data")]
        self._capacity = self._datasets[0].shape[0]
        self._file_id = f.id

    def flush(self, f: h5py.File, times: np.ndarray = np.empty(0), sizes: np.ndarray = np.empty(0, np.int32),
              data: bytes = b"") -> None:
        """Append the datagrams (arrival ``times``, true ``sizes``, their bytes joined in ``data``) and commit them."""
        if self._group is None or self._file_id != f.id:
            self._open(f)
        n = len(times)
        if not n:
            return
        total = self.n_committed + n
        grow = total > self._capacity
        if grow:
            # Grow by whole chunks, at least doubling, as the other tables do.
            self._capacity = max(total, 2 * self._capacity, self.chunk_rows)
        for ds, arr in zip(self._datasets, (np.asarray(times, np.float64), np.asarray(sizes, np.int32),
                                            datagram_rows(np.asarray(sizes), data))):
            if grow:
                ds.id.set_extent((self._capacity, *arr.shape[1:]))
            append_rows(ds.id, self.n_committed, arr)
        # Written last: a reader trusts only rows below n_rows.
        set_row_count(self._group.id, total)
        self.n_committed = total


@dataclass(frozen=True, eq=False)
class DatagramLog:
    """Every datagram a recorded receiver was fed, in arrival order.

    ``arrival_time`` (D,) s on the receiver clock; ``size`` (D,) true
    lengths; ``data`` (D, 117) uint8, the first ``min(size, 117)`` bytes of
    each.
    """

    arrival_time: np.ndarray
    size: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        return len(self.arrival_time)

    def payload(self, i: int) -> bytes:
        """Bytes of datagram ``i`` (cut to 117 bytes if it was longer)."""
        return self.data[i, : min(int(self.size[i]), DATAGRAM_BYTES)].tobytes()

    def items(self) -> Iterator[tuple[float, bytes]]:
        """``(arrival_time, bytes)`` pairs, as :class:`~.transports.Replay` takes them."""
        for i in range(len(self)):
            yield float(self.arrival_time[i]), self.payload(i)


def read_datagrams(recording_path) -> DatagramLog:
    """The ``/datagrams`` table of a recording (rows of its last flush). ``ValueError`` if it has none."""
    p = Path(recording_path)
    with open_recording_file(p) as f:
        if _DATAGRAMS not in f or not isinstance(f[_DATAGRAMS], h5py.Group):
            raise ValueError(f"recording {p}: no {_DATAGRAMS} table (not written by wsnmocap.streaming.Recorder)")
        g = f[_DATAGRAMS]
        n = g.attrs.get("n_rows")
        if n is None or int(n) < 0:
            raise ValueError(f"recording {p}: {_DATAGRAMS} has no valid 'n_rows' attribute")
        n = int(n)
        out = {}
        for name, shape in (("arrival_time", ()), ("size", ()), ("data", (DATAGRAM_BYTES,))):
            if name not in g or tuple(g[name].shape[1:]) != shape or g[name].shape[0] < n:
                raise ValueError(f"recording {p}: dataset {_DATAGRAMS}/{name} is missing, of the wrong shape or shorter than n_rows = {n}")
            out[name] = np.asarray(g[name][:n])
    return DatagramLog(out["arrival_time"].astype(np.float64), out["size"].astype(np.int64), out["data"].astype(np.uint8))
