"""The row tables of a recording: resizable, chunked HDF5 datasets of equal length, committed by ``n_rows``.

The file layout is described in :mod:`wsnmocap.io.recording`.
"""

from __future__ import annotations

import h5py
import numpy as np
from h5py import h5a, h5s

__all__ = ["append_rows", "set_row_count", "Table"]


def append_rows(ds_id, start: int, data: np.ndarray) -> None:
    """Write ``data`` as rows ``start:start + len(data)`` of the (already large enough) dataset ``ds_id`` (low level).

    h5py's ``ds[a:b] = data`` builds its selection in Python (shape queries,
    broadcasting checks): for the small per-second writes of a live recording
    of many nodes that, not the bytes, was most of a flush's time.
    """
    data = np.ascontiguousarray(data)
    fspace = ds_id.get_space()
    fspace.select_hyperslab((start,) + (0,) * (data.ndim - 1), data.shape)
    ds_id.write(h5s.create_simple(data.shape), fspace, data)


def set_row_count(group_id, total: int) -> None:
    """Set the ``n_rows`` attribute (int64) of the group ``group_id`` (low level; the attribute exists)."""
    attr = h5a.open(group_id, b"n_rows")
    try:
        attr.write(np.array(total, dtype=np.int64))
    finally:
        attr.close()


class Table:
    """A group of equally long, resizable, chunked datasets, buffered in memory between flushes."""

    def __init__(self, where: str, columns: dict, chunk_rows: int):
        self.where = where
        self.columns = columns
        self.chunk_rows = chunk_rows
        self.pending = {k: [] for k in columns}
        self.n_pending = 0
        self.n_committed = 0
        self._group = None
        self._datasets = None
        self._file_id = None
        self._capacity = 0

    def add(self, **arrays) -> None:
        n = len(next(iter(arrays.values())))
        for k, (dtype, trail) in self.columns.items():
            a = np.asarray(arrays[k], dtype=dtype)
            assert a.shape == (n, *trail), (k, a.shape)
            self.pending[k].append(a)
        self.n_pending += n

    def flush(self, f: h5py.File) -> None:
        # Datasets are looked up once and written at the low level, the length kept here: a live recording
        # of many nodes flushes hundreds of tables a second.
        if self._datasets is None or self._file_id != f.id:
            self._open(f)
        if not self.n_pending:
            return
        total = self.n_committed + self.n_pending
        grow = total > self._capacity
        if grow:
            # Grow by whole chunks, at least doubling: few resizes; readers trust n_rows, not the length.
            self._capacity = max(total, 2 * self._capacity, self.chunk_rows)
        for k, ds in self._datasets.items():
            pending = self.pending[k]
            data = pending[0] if len(pending) == 1 else np.concatenate(pending)
            if grow:
                ds.id.set_extent((self._capacity, *self.columns[k][1]))
            append_rows(ds.id, self.n_committed, data)
            self.pending[k] = []
        # Written last: a reader trusts only rows below n_rows.
        set_row_count(self._group.id, total)
        self.n_committed = total
        self.n_pending = 0

    def _open(self, f: h5py.File) -> None:
        if self.where not in f:
            self._create(f)
            return
        g = f.require_group(self.where)
        for k in self.columns:
            if k not in g:
                self._new_dataset(g, k)
        if "n_rows" not in g.attrs:
            g.attrs["n_rows"] = np.int64(0)
        self._group = g
        self._datasets = {k: g[k] for k in self.columns}
        self._file_id = f.id  # (group.file builds a File object each time it is read)
        self._capacity = min(ds.shape[0] for ds in self._datasets.values())

    def _new_dataset(self, g: h5py.Group, k: str) -> h5py.Dataset:
        """Column ``k``'s dataset, made in ``g`` (the one home of its shape, growth, type and chunks): empty."""
        dtype, trail = self.columns[k]
        return g.create_dataset(k, shape=(0, *trail), maxshape=(None, *trail), dtype=dtype,
                                chunks=(self.chunk_rows, *trail))

    def _create(self, f: h5py.File) -> None:
        """:meth:`_open` of a table not yet in the file (the usual case: a writer makes its file), the same objects.

        No existence checks and the datasets as ``create_dataset`` returns them, not looked up again: the first
        write of a recording creates 125 joint tables, and h5py's lookups were about a third of their cost.
        """
        g = f.create_group(self.where)
        self._datasets = {k: self._new_dataset(g, k) for k in self.columns}
        g.attrs["n_rows"] = np.int64(0)
        self._group = g
        self._file_id = f.id
        self._capacity = 0
