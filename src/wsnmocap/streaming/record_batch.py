"""What a :class:`~.recorder.Recorder` hands its writer at each flush: the rows of one flush interval.

The listener methods collect what the receiver hands them, without turning it
into anything (:class:`RecordBatch`: the datagrams' times and bytes, the
published :class:`~.updates.SegmentUpdate` / :class:`~.updates.SegmentBatch`
and :class:`~.updates.JointUpdate` / :class:`~.joint_batch.JointBatch` objects,
in call order). :func:`pack`
turns a batch into a :class:`PackedBatch` of a few flat NumPy arrays and
joined byte strings, once per flush:

* pickling it for the recording process is a copy of a few buffers, not a
  walk over thousands of small objects (at 200 nodes, pickling the objects
  took the feeder thread ≈ 90 ms of the session's GIL every second);
* a :class:`~.updates.SegmentBatch` (the batched receive path) goes in as
  its columns: no per-packet Python object is made for it, and the packed
  arrays are the ones the same packets' per-packet updates give;
* the writer writes each node's rows with one call per table
  (:mod:`.record_writer`), not one per packet, and finds each released
  packet's datagram there (off the live path).

Quaternions are scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from .corrections import CorrectionUpdate, correction_columns
from .datagrams import DATAGRAM_BYTES
from .updates import JointUpdate, SegmentBatch, SegmentUpdate

__all__ = ["RecordBatch", "PackedBatch", "pack", "merge"]


@dataclass(eq=False)
class RecordBatch:
    """Rows collected between two flushes (owned by the writer once handed over).

    ``segments`` holds :class:`~.updates.SegmentUpdate` and
    :class:`~.updates.SegmentBatch` objects in the order the receiver
    published them (a node's rows stay in release order across both paths).
    """

    times: list[float] = field(default_factory=list)
    blobs: list[bytes] = field(default_factory=list)
    segments: list = field(default_factory=list)
    joints: list = field(default_factory=list)  # JointUpdate and JointBatch objects, in order
    corrections: list[CorrectionUpdate] = field(default_factory=list)
    statistics: dict | None = None

    def __len__(self) -> int:
        return len(self.times) + len(self.segments) + len(self.joints) + len(self.corrections)


def _cat(arrays: list, dtype, trail=()) -> np.ndarray:
    return np.concatenate(arrays).astype(dtype, copy=False) if arrays else np.empty((0, *trail), dtype)


@dataclass(eq=False)
class PackedBatch:
    """A :class:`RecordBatch` as flat arrays (see the module docstring).

    Datagrams: ``times`` (D,) s, ``sizes`` (D,) int32, ``data`` their bytes
    joined. Released packets, one entry per published segment update:
    ``seg_node``, ``seg_seq``, ``seg_arrival`` (s), ``seg_len`` rows,
    ``seg_lam`` (U,) and the rows ``t`` (S,), ``q`` (S, 4) scalar first
    sensor→ENU, ``in_gap`` (S,). Joint updates: ``joint_names`` and, per
    update, ``joint_index`` into them and ``joint_len``; rows ``joint_t``,
    ``joint_angle``, ``joint_pitch`` (rad). ``corrections``: the
    ``bridge+fill`` corrections' rows as columns
    (:func:`~.corrections.correction_columns`, with ``node``), empty without any.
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
    ends = np.cumsum([a.shape[0] for a in starts[:-1]], dtype=np.int64) - 1  # each array's last offset
    return np.delete(np.diff(np.concatenate(starts)), ends)


def _batch_columns(run: list) -> tuple:
    """The packed columns of a run of :class:`~.updates.SegmentBatch` es (their own arrays: no object per packet).

    One concatenation per column for the whole run: per batch (a wake-up's ~8 packets of a 250-node body at 2,000
    nodes) the few numpy calls each cost more than the packets' rows.
    """
    return (*(np.concatenate([getattr(b, name) for b in run]) for name in ("node_id", "seq", "arrival_time")),
            _lengths([b.start for b in run]), np.concatenate([b.lam for b in run]),
            *(np.concatenate([getattr(b, name) for b in run]) for name in ("t", "q", "in_gap")))


def _segment_columns(parts: list) -> dict[str, np.ndarray]:
    """Per-packet and per-row columns of ``parts`` (updates and batches, in order), concatenated."""
    chunks, updates, batches = [], [], []
    for part in parts:
        if isinstance(part, SegmentBatch):
            if updates:
                chunks.append(_update_columns(updates))
                updates = []
            batches.append(part)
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
    return {name: _cat([c[k] for c in chunks], dtype, trail) for k, (name, dtype, trail) in enumerate(specs)}


def _joint_columns(parts: list) -> dict:
    """Joint columns of ``parts`` (:class:`~.updates.JointUpdate` and :class:`~.joint_batch.JointBatch`, in order)."""
    # (A JointBatch is what is not a JointUpdate: importing joint_batch would bring its kernels into the child.)
    bank = parts[0].names if parts and not isinstance(parts[0], JointUpdate) else None
    if bank is not None and len(set(bank)) == len(bank) and all(getattr(u, "names", None) is bank for u in parts):
        return _bank_joint_columns(parts)
    names: dict[str, int] = {}
    index, lens, t, angle, pitch = [], [], [], [], []
    for u in parts:
        if isinstance(u, JointUpdate):
            index.append(np.array([names.setdefault(u.name, len(names))], np.int64))
            lens.append(np.array([len(u)], np.int64))
        else:  # a JointBatch: its groups as they are
            index.append(np.array([names.setdefault(u.names[j], len(names)) for j in u.joint.tolist()], np.int64))
            lens.append(np.diff(u.start))
        t.append(u.t)
        angle.append(u.angle_rad)
        pitch.append(u.pitch_difference_rad)
    return {"joint_names": list(names), "joint_index": _cat(index, np.int64), "joint_len": _cat(lens, np.int64),
            "joint_t": _cat(t, np.float64), "joint_angle": _cat(angle, np.float64),
            "joint_pitch": _cat(pitch, np.float64)}


def _bank_joint_columns(parts: list) -> dict:
    """:func:`_joint_columns` of joint batches of one bank (one ``names``), by whole arrays, not per group.

    The names are numbered in the order they first have rows, as the per-group numbering does.
    """
    bank_index = np.concatenate([u.joint for u in parts]).astype(np.int64, copy=False)
    seen, first = np.unique(bank_index, return_index=True)
    order = seen[np.argsort(first, kind="stable")]  # bank indices in order of first rows
    number = np.zeros(len(parts[0].names), np.int64)
    number[order] = np.arange(order.shape[0])
    names = parts[0].names
    return {"joint_names": [names[j] for j in order.tolist()], "joint_index": number[bank_index],
            "joint_len": _lengths([u.start for u in parts]).astype(np.int64, copy=False),
            **{key: np.concatenate([getattr(u, name) for u in parts]).astype(np.float64, copy=False)
               for key, name in (("joint_t", "t"), ("joint_angle", "angle_rad"), ("joint_pitch", "pitch_difference_rad"))}}


def pack(batch: RecordBatch) -> PackedBatch:
    """``batch`` as a :class:`PackedBatch` (the same rows; the objects are not kept)."""
    return PackedBatch(
        times=np.asarray(batch.times, np.float64), sizes=np.fromiter(map(len, batch.blobs), np.int32, len(batch.blobs)),
        data=b"".join(batch.blobs),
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
