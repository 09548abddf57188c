"""What a :class:`~.recorder.Recorder` hands its writer at each flush: the rows of one flush interval.

The listener methods collect what the receiver hands them with a few C calls each, whatever it carries
(:class:`RecordBatch`): the datagrams' bytes and arrival times go at once into growing buffers
(:class:`DatagramColumns`: the :class:`~.transports.Datagram` objects are not kept); of a
:class:`~.updates.SegmentBatch` or :class:`~.joint_batch.JointBatch` the columns recorded, as a plain tuple (the
batch object is not kept); per-packet :class:`~.updates.SegmentUpdate` / :class:`~.updates.JointUpdate` objects as
they are, in call order. So what a recorder holds between its packs is next to nothing the garbage collector walks:
the objects it held (thousands of datagrams and batches at 2,000 nodes, each with its references) survived young
collections and made every collection of the session's loop walk them (GC pauses of 1-3 ms with recording).
:func:`pack` turns a batch into a :class:`PackedBatch` of a few flat NumPy arrays and joined byte strings, with one
concatenation (or join) per column:

* pickling it for the recording process is a copy of a few buffers, not a
  walk over thousands of small objects (at 200 nodes, pickling the objects
  took the feeder thread ≈ 90 ms of the session's GIL every second);
* a :class:`~.updates.SegmentBatch` (the batched receive path) goes in as
  its columns: no per-packet Python object is made for it, and the packed
  arrays are the ones the same packets' per-packet updates give;
* the writer writes each node's rows with one call per table
  (:mod:`.record_writer`), not one per packet, and finds each released
  packet's datagram there (off the live path).

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

import logging
import operator
from array import array
from dataclasses import dataclass, field, fields

import numpy as np

from .corrections import CorrectionUpdate, correction_columns
from .datagrams import DATAGRAM_BYTES
from .updates import JointUpdate, SegmentBatch, SegmentUpdate

__all__ = ["RecordBatch", "DatagramColumns", "PackedBatch", "pack", "merge", "as_one", "datagram_count"]

log = logging.getLogger(__name__)
_ARRIVAL, _DATA = operator.attrgetter("arrival_time"), operator.attrgetter("data")


class DatagramColumns:
    """Datagrams kept as their columns from the moment they are handed over: bytes joined, sizes, arrival times.

    :meth:`add` takes a sequence of :class:`~.transports.Datagram` (any objects with ``data``, bytes-like, and
    ``arrival_time``, a number) and copies what is recorded of them into a ``bytearray`` and two ``array`` s (one
    join and a few C loops per call): nothing of the datagrams is referenced afterwards (a buffer the caller reuses
    is recorded as it was handed over), and none of the three is an object the garbage collector walks. A
    datagram whose data is not bytes-like (or whose ``len()`` is not its bytes: a ``memoryview`` of int16) or
    whose time is not a number sends its call through :meth:`_add_checked`: it is recorded as ``bytes(data)``,
    or left out and counted in ``bad``. ``len()`` is every datagram handed over, the bad ones included.
    """

    __slots__ = ("data", "sizes", "times", "bad")

    def __init__(self):
        self.data, self.sizes, self.times, self.bad = bytearray(), array("i"), array("d"), 0

    def __len__(self) -> int:
        return len(self.times) + self.bad

    def add(self, datagrams) -> None:
        n = len(self.times)
        try:
            datas = list(map(_DATA, datagrams))
            blob = b"".join(datas)
            sizes = array("i", map(len, datas))
            self.times.extend(map(float, map(_ARRIVAL, datagrams)))
        except (TypeError, ValueError, AttributeError, OverflowError):
            del self.times[n:]
            return self._add_checked(datagrams)
        if sum(sizes) != len(blob):  # a buffer whose len() is not its bytes
            del self.times[n:]
            return self._add_checked(datagrams)
        self.data += blob
        self.sizes += sizes

    def _add_checked(self, datagrams) -> None:
        """:meth:`add` one datagram at a time, leaving out those without bytes and a time (counted in ``bad``)."""
        bad = 0
        for d in datagrams:
            try:
                t, blob = float(d.arrival_time), bytes(d.data)
            except (TypeError, ValueError, AttributeError, OverflowError):
                bad += 1
                continue
            self.times.append(t)
            self.sizes.append(len(blob))
            self.data += blob
        if bad:
            self.bad += bad
            log.warning("%d datagrams handed to the recorder without bytes or an arrival time were left out", bad)

    def columns(self) -> tuple[np.ndarray, np.ndarray, bytes, int]:
        """``times`` (D,) float64, ``sizes`` (D,) int32, the joined ``data`` and how many were bad."""
        return (np.array(self.times, np.float64).reshape(-1), np.array(self.sizes, np.int32).reshape(-1),
                bytes(self.data), self.bad)


#: What is recorded of a :class:`~.updates.SegmentBatch` / :class:`~.joint_batch.JointBatch`, in this order
#: (:meth:`RecordBatch.add_segment_batch`, :meth:`RecordBatch.add_joint_batch`).
_BATCH_FIELDS = operator.attrgetter("node_id", "seq", "arrival_time", "start", "lam", "t", "q", "in_gap")
_JOINT_FIELDS = operator.attrgetter("names", "joint", "start", "t", "angle_rad", "pitch_difference_rad")


@dataclass(eq=False)
class RecordBatch:
    """Rows collected between two flushes (owned by the writer once handed over).

    ``datagrams``: a :class:`DatagramColumns` (:meth:`add_datagrams`).
    ``segments`` holds, in the order the receiver published them (a node's rows stay in release order across both
    paths), :class:`~.updates.SegmentUpdate` objects and :class:`~.updates.SegmentBatch` es, the latter as the
    tuple of their recorded columns (:meth:`add_segment_batch`; a batch object itself is packed alike);
    ``joints`` likewise :class:`~.updates.JointUpdate` objects and :class:`~.joint_batch.JointBatch` es
    (:meth:`add_joint_batch`). The batches' arrays are kept, not copied: the receiver hands each call arrays of
    its own and never changes them.
    """

    datagrams: DatagramColumns = field(default_factory=DatagramColumns)
    segments: list = field(default_factory=list)
    joints: list = field(default_factory=list)  # JointUpdate objects and JointBatch columns, in order
    corrections: list[CorrectionUpdate] = field(default_factory=list)
    statistics: dict | None = None

    def __len__(self) -> int:
        return len(self.datagrams) + len(self.segments) + len(self.joints) + len(self.corrections)

    def add_datagrams(self, datagrams) -> None:
        """Keep the recorded columns of a sequence of datagrams (:meth:`DatagramColumns.add`)."""
        self.datagrams.add(datagrams)

    def add_segment_batch(self, batch: SegmentBatch) -> None:
        """Keep a :class:`~.updates.SegmentBatch` as the tuple of its recorded columns (an object without them as
        it is: :func:`pack` then fails on it, off the listener call)."""
        try:
            self.segments.append(_BATCH_FIELDS(batch))
        except AttributeError:
            self.segments.append(batch)

    def add_joint_batch(self, batch) -> None:
        """Keep a :class:`~.joint_batch.JointBatch` as the tuple of its recorded columns (as :meth:`add_segment_batch`)."""
        try:
            self.joints.append(_JOINT_FIELDS(batch))
        except AttributeError:
            self.joints.append(batch)


def _cat(arrays: list, dtype, trail=()) -> np.ndarray:
    return np.concatenate(arrays).astype(dtype, copy=False) if arrays else np.empty((0, *trail), dtype)


@dataclass(eq=False)
class PackedBatch:
    """A :class:`RecordBatch` as flat arrays (see the module docstring).

    Datagrams: ``times`` (D,) s, ``sizes`` (D,) int32, ``data`` their bytes
    joined. Released packets, one entry per published segment update:
    ``seg_node``, ``seg_seq``, ``seg_arrival`` (s), ``seg_len`` rows,
    ``seg_lam`` (U,) and the rows ``t`` (S,), ``q`` (S, 4) Hamilton, scalar first
    sensor→ENU, ``in_gap`` (S,). Joint updates: ``joint_names`` and, per
    update, ``joint_index`` into them and ``joint_len``; rows ``joint_t``,
    ``joint_angle``, ``joint_pitch`` (rad). ``corrections``: the
    ``bridge+fill`` corrections' rows as columns
    (:func:`~.corrections.correction_columns`, with ``node``), empty without any.
    ``bad_datagrams``: datagrams handed over whose ``data`` was not bytes-like
    or whose ``arrival_time`` was not a number, left out (and counted).
    """

    times: np.ndarray
    sizes: np.ndarray
    data: bytes
    seg_node: np.ndarray
    seg_seq: np.ndarray
    seg_arrival: np.ndarray
    seg_len: np.ndarray
    seg_lam: np.ndarray
    t: np.ndarray
    q: np.ndarray
    in_gap: np.ndarray
    joint_names: list[str]
    joint_index: np.ndarray
    joint_len: np.ndarray
    joint_t: np.ndarray
    joint_angle: np.ndarray
    joint_pitch: np.ndarray
    statistics: dict | None = None
    corrections: dict = field(default_factory=dict)
    bad_datagrams: int = 0

    @property
    def n_datagrams(self) -> int:
        return int(self.times.shape[0])

    def nbytes(self) -> int:
        """A bound on what the batch adds to the file (rows; HDF5 chunks come on top)."""
        samples = int(self.t.shape[0]) + int(self.joint_t.shape[0]) + len(self.corrections.get("t", ()))
        return self.n_datagrams * (DATAGRAM_BYTES + 12) + int(self.seg_node.shape[0]) * 512 + samples * 64

    def estimate_rows(self) -> np.ndarray:
        """``lam`` per estimate row, as the batch estimator reports it: λ at the first sample after the gap, else 0."""
        lam = np.zeros(self.t.shape[0], np.int64)
        starts = np.cumsum(self.seg_len) - self.seg_len
        hit = (self.seg_lam > 0) & (self.seg_lam < self.seg_len)
        lam[starts[hit] + self.seg_lam[hit]] = self.seg_lam[hit]
        return lam


#: Per-packet columns of :class:`PackedBatch` (name, dtype), then its per-row columns (name, dtype, trailing shape).
_PACKET_COLUMNS = (("seg_node", np.int64), ("seg_seq", np.int64), ("seg_arrival", np.float64), ("seg_len", np.int64),
                   ("seg_lam", np.int64))
_ROW_COLUMNS = (("t", np.float64, ()), ("q", np.float64, (4,)), ("in_gap", np.bool_, ()))


def _update_columns(ups: list[SegmentUpdate]) -> tuple:
    """The packed columns of a run of per-packet updates."""
    n = len(ups)
    return (np.fromiter((u.node_id for u in ups), np.int64, n), np.fromiter((u.seq for u in ups), np.int64, n),
            np.fromiter((u.arrival_time for u in ups), np.float64, n), np.fromiter(map(len, ups), np.int64, n),
            np.fromiter((u.lam for u in ups), np.int64, n),
            _cat([u.t for u in ups], np.float64), _cat([u.q for u in ups], np.float64, (4,)),
            _cat([u.in_gap for u in ups], np.bool_))


def _lengths(starts: list) -> np.ndarray:
    """Rows per entry of several ``start`` offset arrays ((k_i + 1,) each, from 0), in order: one diff for all."""
    steps = np.diff(np.concatenate(starts))
    keep = np.ones(steps.shape[0], np.bool_)
    keep[np.cumsum(list(map(len, starts[:-1])), dtype=np.int64) - 1] = False  # from each array's last offset to a 0
    return steps[keep]


def _batch_columns(run: list) -> tuple:
    """The packed columns of a run of :class:`~.updates.SegmentBatch` es, each as its tuple of columns
    (:data:`_BATCH_FIELDS`; their own arrays: no object per packet).

    One concatenation per column for the whole run: per batch (a wake-up's ~8 packets of a 250-node body at 2,000
    nodes) the few numpy calls each cost more than the packets' rows.
    """
    node, seq, arrival, start, lam, t, q, in_gap = zip(*run)  # C loops, no bytecode per batch
    return (np.concatenate(node), np.concatenate(seq), np.concatenate(arrival), _lengths(start), np.concatenate(lam),
            np.concatenate(t), np.concatenate(q), np.concatenate(in_gap))


def _segment_columns(parts: list) -> dict[str, np.ndarray]:
    """Per-packet and per-row columns of ``parts`` (updates and batches or their column tuples, in order), concatenated."""
    chunks, updates, batches = [], [], []
    for part in parts:
        if type(part) is tuple or isinstance(part, SegmentBatch):
            if updates:
                chunks.append(_update_columns(updates))
                updates = []
            batches.append(part if type(part) is tuple else _BATCH_FIELDS(part))
        else:
            if batches:
                chunks.append(_batch_columns(batches))
                batches = []
            updates.append(part)
    if updates:
        chunks.append(_update_columns(updates))
    if batches:
        chunks.append(_batch_columns(batches))
    specs = [(name, dtype, ()) for name, dtype in _PACKET_COLUMNS] + list(_ROW_COLUMNS)
    if len(chunks) == 1:  # one run (the batched path): its columns are new arrays already, not copied again
        return {name: chunks[0][k].astype(dtype, copy=False) for k, (name, dtype, _) in enumerate(specs)}
    return {name: _cat([c[k] for c in chunks], dtype, trail) for k, (name, dtype, trail) in enumerate(specs)}


def _joint_columns(parts: list) -> dict:
    """Joint columns of ``parts`` (:class:`~.updates.JointUpdate` s and :class:`~.joint_batch.JointBatch` es or
    their column tuples, :data:`_JOINT_FIELDS`, in order)."""
    # (A JointBatch is what is not a JointUpdate: importing joint_batch would bring its kernels into the child.)
    parts = [p if type(p) is tuple or isinstance(p, JointUpdate) else _JOINT_FIELDS(p) for p in parts]
    if parts and _one_bank(parts):
        return _bank_joint_columns(parts)
    names: dict[str, int] = {}
    index, lens, t, angle, pitch = [], [], [], [], []
    for u in parts:
        if isinstance(u, JointUpdate):
            index.append(np.array([names.setdefault(u.name, len(names))], np.int64))
            lens.append(np.array([len(u)], np.int64))
            rows = u.t, u.angle_rad, u.pitch_difference_rad
        else:  # a JointBatch's columns: its groups as they are
            bank_names, joint, start, *rows = u
            index.append(np.array([names.setdefault(bank_names[j], len(names)) for j in joint.tolist()], np.int64))
            lens.append(np.diff(start))
        t.append(rows[0])
        angle.append(rows[1])
        pitch.append(rows[2])
    return {"joint_names": list(names), "joint_index": _cat(index, np.int64), "joint_len": _cat(lens, np.int64),
            "joint_t": _cat(t, np.float64), "joint_angle": _cat(angle, np.float64),
            "joint_pitch": _cat(pitch, np.float64)}


def _one_bank(parts: list) -> bool:
    """Whether ``parts`` are joint batches' columns of one bank: one ``names`` object, each name once."""
    try:
        banks = set(map(id, map(_FIRST, parts)))  # a JointUpdate is not a tuple
    except TypeError:
        return False
    names = parts[0][0]
    return len(banks) == 1 and len(set(names)) == len(names)


_FIRST = operator.itemgetter(0)


def _bank_joint_columns(parts: list) -> dict:
    """:func:`_joint_columns` of joint batches' columns of one bank (one ``names``), by whole arrays, not per group.

    The names are numbered in the order they first have rows, as the per-group numbering does.
    """
    names = parts[0][0]
    _, joint, start, t, angle, pitch = zip(*parts)
    bank_index = np.concatenate(joint).astype(np.int64, copy=False)
    seen, first = np.unique(bank_index, return_index=True)
    order = seen[np.argsort(first, kind="stable")]  # bank indices in order of first rows
    number = np.zeros(len(names), np.int64)
    number[order] = np.arange(order.shape[0])
    return {"joint_names": [names[j] for j in order.tolist()], "joint_index": number[bank_index],
            "joint_len": _lengths(start).astype(np.int64, copy=False),
            **{key: np.concatenate(rows).astype(np.float64, copy=False)
               for key, rows in (("joint_t", t), ("joint_angle", angle), ("joint_pitch", pitch))}}


def pack(batch: RecordBatch) -> PackedBatch:
    """``batch`` as a :class:`PackedBatch` (the same rows; the objects are not kept)."""
    times, sizes, data, bad = batch.datagrams.columns()
    return PackedBatch(
        times=times, sizes=sizes, data=data, bad_datagrams=bad,
        **_segment_columns(batch.segments),
        **_joint_columns(batch.joints),
        statistics=batch.statistics,
        corrections=correction_columns(batch.corrections) if batch.corrections else {},
    )


def merge(batches: list[PackedBatch]) -> PackedBatch:
    """One :class:`PackedBatch` holding the rows of ``batches`` in order (a writer behind the queue catching up).

    Arrays are concatenated and byte strings joined, joint indices renumbered
    into one list of names; the newest statistics win.
    """
    index_of: dict[str, int] = {}
    joint_index = []
    for b in batches:
        renumber = np.array([index_of.setdefault(name, len(index_of)) for name in b.joint_names], np.int64)
        joint_index.append(renumber[b.joint_index])
    out = {}
    for f in fields(PackedBatch):
        parts = [getattr(b, f.name) for b in batches]
        if f.name == "joint_names":
            out[f.name] = list(index_of)
        elif f.name == "joint_index":
            out[f.name] = np.concatenate(joint_index)
        elif f.name == "statistics":
            out[f.name] = next((s for s in reversed(parts) if s is not None), None)
        elif f.name == "bad_datagrams":
            out[f.name] = sum(parts)
        elif isinstance(parts[0], dict):
            # Column tables (corrections): concatenated column by column; an empty one has no columns.
            full = [p for p in parts if p]
            out[f.name] = {k: np.concatenate([p[k] for p in full]) for k in full[0]} if full else {}
        elif isinstance(parts[0], bytes):
            out[f.name] = b"".join(parts)
        elif isinstance(parts[0], np.ndarray):
            out[f.name] = np.concatenate(parts)
        else:
            out[f.name] = [x for p in parts for x in p]
    return PackedBatch(**out)


def as_one(batch) -> PackedBatch:
    """A handed-over batch as one :class:`PackedBatch`: ``batch`` itself, or its pieces (a list, in order) merged.

    A recorder hands over a flush interval's packed pieces as they are, so the merge (a copy of every row)
    happens where the batch is written (the recording process, the writer thread; the caller without one), not on the session's loop.
    """
    return merge(batch) if isinstance(batch, list) else batch


def datagram_count(batch) -> int:
    """Datagrams of a handed-over batch (a :class:`PackedBatch` or a list of them)."""
    return sum(p.n_datagrams for p in batch) if isinstance(batch, list) else batch.n_datagrams
