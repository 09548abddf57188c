"""Writers of a recording: the incremental :class:`RecordingWriter` (live sessions) and :func:`write_recording`.

Crash safety and the file layout are described in :mod:`wsnmocap.io.recording`.
"""

from __future__ import annotations

import math
import time
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from ... import __version__
from ...arrays import check_int
from .many_nodes import ManyNodeRows, place_in_order
from .tables import Table, append_rows, set_row_count  # noqa: F401 (append_rows, set_row_count: re-exported)
from .schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    PACKET_IN_ORDER,
    PACKET_LATE,
    PACKET_REJECTED,
    _ESTIMATE_COLUMNS,
    _INT16,
    _NODE_COLUMN,
    _SAMPLE_TABLES,
    _MAX_PACKET_SAMPLES,
    _PACKET_COLUMNS,
    _QUANTITIES,
    NodeData,
    Recording,
    _check_name,
    _check_sensor_config,
    _json_text,
    _sample_columns,
)


# ------------------------------------------------------------------ writer
class _NodeState:
    def __init__(self, node_id: str, segment: str, config: dict, index: int):
        self.node_id = node_id
        self.segment = segment
        self.config = config
        self.raw = config.get("scale") is not None
        self.has_mag = config["mag"]
        self.index = index  # the node's number in the recording's tables (their node column)
        self.t0 = math.nan
        self.dirty_attrs = True
        self.attrs_written = False  # all attributes written once (then only t0, the one that changes)
        # Counter unwrapping: raw value and unwrapped index of the newest in-order packet.
        self.last_raw: int | None = None
        self.last_index = 0
        self.expected = 0  # index after the newest sample placed in order
        self.n_packets = 0
        self.n_flushed = 0  # of them in the file

    def write_attrs(self, f: h5py.File) -> None:
        g = f.require_group(f"/nodes/{self.node_id}")
        if self.attrs_written:
            # Only t0 changes after add_node (at the first packet): rewriting all seven attributes of 250 nodes cost
            # a recording process ~0.2 s of CPU in its first write with traffic.
            g.attrs["t0"] = float(self.t0)
            self.dirty_attrs = False
            return
        self.attrs_written = True
        g.attrs["segment"] = self.segment
        g.attrs["sensor_config"] = _json_text(self.config, f"sensor_config of node {self.node_id!r}")
        g.attrs["rate"] = float(self.config["rate"])
        g.attrs["t0"] = float(self.t0)
        g.attrs["raw"] = bool(self.raw)
        g.attrs["has_mag"] = bool(self.has_mag)
        g.attrs["index"] = np.int64(self.index)
        self.dirty_attrs = False


class RecordingWriter(ManyNodeRows):
    """Incremental writer of a recording, for a live session.

    ``RecordingWriter(path, metadata)`` creates the file (``ValueError`` if it
    exists, unless ``overwrite=True``); then :meth:`add_node` for each node,
    :meth:`append_packet` for every packet as received, :meth:`append_estimates`,
    :meth:`append_joint`, :meth:`set_statistics`, and :meth:`close` (or use it
    as a context manager). Rows are kept in memory and written by
    :meth:`flush`, which every append calls on its own once ``flush_interval``
    seconds (default 1) have passed since the last flush, so a killed process
    loses at most about that much; a session that may go quiet should call
    :meth:`flush` from a timer as well. Invalid arguments raise ``ValueError``
    and leave the recording unchanged.
    """

    def __init__(
        self,
        path,
        metadata: dict | None = None,
        *,
        flush_interval: float = 1.0,
        overwrite: bool = False,
        chunk_rows: int = 1024,
        created: str | None = None,
    ):
        self.path = Path(path)
        if not (isinstance(flush_interval, (int, float)) and flush_interval > 0):
            raise ValueError(f"flush_interval must be a positive number of seconds, got {flush_interval!r}")
        self.flush_interval = float(flush_interval)
        self._chunk_rows = check_int(chunk_rows, "chunk_rows", lo=1)
        self._metadata_text = _json_text(dict(metadata or {}), "metadata")
        self._statistics_text = "{}"
        self._stats_dirty = True
        self._nodes: dict[str, _NodeState] = {}
        self._joints: dict[str, Table] = {}
        # One table of each kind for all nodes (a node column): HDF5's cost is per dataset and write, and a live
        # recording of 250 nodes had 3,750 datasets written every few seconds.
        self._packets = Table("/packets", {**_NODE_COLUMN, **_PACKET_COLUMNS}, self._chunk_rows)
        self._samples = {raw: Table(where, {**_NODE_COLUMN, **_sample_columns(raw)}, self._chunk_rows)
                         for raw, where in _SAMPLE_TABLES.items()}
        self._estimates = Table("/estimates", {**_NODE_COLUMN, **_ESTIMATE_COLUMNS}, self._chunk_rows)
        self._closed = False
        try:
            # No HDF5 file lock: readers (other processes, or this one) may open the file between flushes.
            self._f = h5py.File(self.path, "w" if overwrite else "w-", locking=False)
        except (FileExistsError, OSError) as exc:
            if self.path.exists() and not overwrite:
                raise ValueError(f"recording file {self.path} exists; pass overwrite=True to replace it") from exc
            raise ValueError(f"cannot create recording file {self.path}: {exc}") from exc
        a = self._f.attrs
        a["format"] = FORMAT_NAME
        a["format_version"] = np.int64(FORMAT_VERSION)
        a["wsnmocap_version"] = __version__
        a["created"] = created or datetime.now(timezone.utc).isoformat(timespec="seconds")
        a["metadata"] = self._metadata_text
        a["closed"] = False
        self._f.require_group("nodes")
        self._f.require_group("joints")
        self.flush()

    # -- context manager -----------------------------------------------------
    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    @property
    def node_ids(self) -> list[str]:
        """Ids of the nodes added so far."""
        return list(self._nodes)

    def flushed_packets(self, node_id: str) -> int:
        """Packets of ``node_id`` already in the file (written by a flush); the rest are buffered."""
        return self._node(node_id).n_flushed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"recording {self.path} is closed")

    def _node(self, node_id) -> _NodeState:
        if node_id not in self._nodes:
            raise ValueError(f"unknown node {node_id!r}; call add_node first (nodes: {sorted(self._nodes)})")
        return self._nodes[node_id]

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    # -- structure -----------------------------------------------------------
    def add_node(self, node_id: str, segment: str, sensor_config: dict) -> None:
        """Declare a node: its id, the body segment it is on, and its sensor configuration.

        ``sensor_config`` needs ``rate`` (Hz); optional keys: ``samples_per_packet``
        (needed when packets carry no counter), ``counter_modulus`` (default
        2³²) and ``seq_modulus`` (2¹⁶) at which counter and sequence number
        wrap, ``scale`` ({"gyr", "acc", "mag": SI units per count}: packets then
        carry int16 counts, stored as such), ``mag`` (False for nodes without
        magnetometer), ``max_jump_s`` (counter jumps beyond this many seconds
        are rejected, default 3600); other keys are stored as given.
        """
        self._check_open()
        _check_name(node_id, "node_id")
        if not isinstance(segment, str):
            raise ValueError(f"segment of node {node_id!r} must be a string, got {segment!r}")
        if node_id in self._nodes:
            raise ValueError(f"node {node_id!r} was already added")
        config = _check_sensor_config(sensor_config, node_id)
        _json_text(config, f"sensor_config of node {node_id!r}")
        self._nodes[node_id] = _NodeState(node_id, segment, config, len(self._nodes))
        self._maybe_flush()

    # -- data ----------------------------------------------------------------
    def _packet_samples(self, st: _NodeState, samples, q: str, k: int | None, n: int | None = None):
        """``samples`` of quantity ``q`` checked: ``(k, 3)`` (one packet) or, with ``n``, ``(n, k, 3)`` (n packets)."""
        what = f"samples_{q} of node {st.node_id!r}"
        if samples is None:
            raise ValueError(f"{what} is missing")
        a = np.asarray(samples)
        lead = () if n is None else (n,)
        if a.ndim != 2 + len(lead) or a.shape[:len(lead)] != lead or a.shape[-1] != 3 or not (1 <= a.shape[-2] <= _MAX_PACKET_SAMPLES):
            dims = "(k, 3)" if n is None else f"({n}, k, 3)"
            raise ValueError(f"{what} must have shape {dims} with 1 <= k <= {_MAX_PACKET_SAMPLES}, got {a.shape}")
        if k is not None and a.shape[-2] != k:
            raise ValueError(f"{what} has {a.shape[-2]} samples but samples_gyr has {k}")
        if st.raw:
            if a.dtype.kind not in "iu":
                if a.dtype.kind != "f" or not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
                    raise ValueError(f"{what} must be integer counts (the node has a scale), got dtype {a.dtype}")
            if np.any(a < _INT16[0]) or np.any(a > _INT16[1]):
                raise ValueError(f"{what} must be int16 counts in [-32768, 32767]")
            return a.astype(np.int16)
        if a.dtype.kind not in "iuf":
            raise ValueError(f"{what} must be numbers, got dtype {a.dtype}")
        return a.astype(np.float64)

    def _place(self, st: _NodeState, seq: int, counter: int | None, k: int) -> tuple[int, int]:
        """(first_index, status) of a packet; updates the unwrapping state for in-order packets."""
        cfg = st.config
        if counter is None:
            spp = cfg.get("samples_per_packet")
            if spp is None:
                raise ValueError(
                    f"node {st.node_id!r}: a packet without counter needs sensor_config['samples_per_packet']"
                )
            raw, modulus, unit = seq, cfg["seq_modulus"], spp
        else:
            raw, modulus, unit = counter, cfg["counter_modulus"], 1
        if st.last_raw is None:
            st.last_raw, st.last_index = raw, 0
            st.expected = k
            st.t0 = self._first_arrival - (k - 1) / cfg["rate"]
            st.dirty_attrs = True
            return 0, PACKET_IN_ORDER
        d = (raw - st.last_raw) % modulus
        if d > modulus // 2:
            d -= modulus
        first = st.last_index + d * unit
        if abs(d * unit) > cfg["max_jump_s"] * cfg["rate"] or first < 0:
            return -1, PACKET_REJECTED
        if first >= st.expected:
            st.last_raw, st.last_index = raw, first
            st.expected = first + k
            return first, PACKET_IN_ORDER
        return first, PACKET_LATE

    def append_packet(
        self, node_id: str, arrival_time: float, seq: int, counter: int | None, samples_gyr, samples_acc, samples_mag=None
    ) -> int:
        """Log one packet as received; returns its status (``PACKET_IN_ORDER``, ``_LATE``, ``_REJECTED``).

        ``arrival_time`` s on the recorder's clock; ``seq`` the radio sequence
        number and ``counter`` the node's sample counter of the packet's first
        sample (``None`` if the node sends none: then ``seq ×
        samples_per_packet`` stands in), both as sent (they may wrap);
        ``samples_*`` ``(k, 3)`` in SI (rad/s, m/s², µT) or, for a node with a
        ``scale``, int16 counts; ``samples_mag`` None for nodes without magnetometer.
        """
        self._check_open()
        st = self._node(node_id)
        try:
            arrival = float(arrival_time)
        except (TypeError, ValueError):
            raise ValueError(f"arrival_time must be a number of seconds, got {arrival_time!r}") from None
        if not math.isfinite(arrival):
            raise ValueError(f"arrival_time must be finite, got {arrival_time!r}")
        for name, v, modulus in (("seq", seq, st.config["seq_modulus"]), ("counter", counter, st.config["counter_modulus"])):
            if v is None and name == "counter":
                continue
            check_int(v, f"{name} of node {node_id!r}", lo=0, hi=modulus - 1)
        g = self._packet_samples(st, samples_gyr, "gyr", None)
        k = len(g)
        a = self._packet_samples(st, samples_acc, "acc", k)
        if st.has_mag:
            m = self._packet_samples(st, samples_mag, "mag", k)
        else:
            if samples_mag is not None:
                raise ValueError(f"node {node_id!r} was added with sensor_config['mag'] = False but the packet has samples_mag")
            m = np.zeros((k, 3), np.int16) if st.raw else np.full((k, 3), np.nan)
        seq, counter = int(seq), None if counter is None else int(counter)
        return int(self._log_checked(st, [arrival], [seq], None if counter is None else [counter], g[None], a[None], m[None])[0])

    def append_packets(self, node_id: str, arrival_times, seqs, counters, samples_gyr, samples_acc, samples_mag=None) -> np.ndarray:
        """Log ``n`` packets of one node as received, in that order: :meth:`append_packet` for each, in one call.

        ``arrival_times``, ``seqs`` and ``counters`` (or None) are ``(n,)``;
        ``samples_*`` ``(n, k, 3)``. Everything is checked before any packet is
        logged. Returns the statuses ``(n,)`` int8.
        """
        self._check_open()
        st = self._node(node_id)
        arrival = np.asarray(arrival_times)
        if arrival.ndim != 1 or arrival.dtype.kind not in "iuf" or not np.all(np.isfinite(arrival)):
            raise ValueError(f"arrival_times must be finite numbers of seconds (n,), got {arrival_times!r}")
        n = len(arrival)
        ints = {}
        for name, v, modulus in (("seqs", seqs, st.config["seq_modulus"]), ("counters", counters, st.config["counter_modulus"])):
            if v is None and name == "counters":
                continue
            x = np.asarray(v)
            if x.shape != (n,) or x.dtype.kind not in "iu" or np.any(x < 0) or np.any(x >= modulus):
                raise ValueError(f"{name} of node {node_id!r} must be {n} integers in [0, {modulus}), got {v!r}")
            ints[name] = x.tolist()
        g = self._packet_samples(st, samples_gyr, "gyr", None, n)
        k = g.shape[1]
        a = self._packet_samples(st, samples_acc, "acc", k, n)
        if st.has_mag:
            m = self._packet_samples(st, samples_mag, "mag", k, n)
        elif samples_mag is not None:
            raise ValueError(f"node {node_id!r} was added with sensor_config['mag'] = False but the packets have samples_mag")
        else:
            m = np.zeros((n, k, 3), np.int16) if st.raw else np.full((n, k, 3), np.nan)
        return self._log_checked(st, arrival.astype(np.float64).tolist(), ints["seqs"], ints.get("counters"), g, a, m)

    def _place_in_order(self, st: _NodeState, seq: list, counter: list | None, k: int) -> np.ndarray | None:
        """First indices of packets that are all in order after the newest placed one (state updated), else None.

        What :meth:`_place` gives packet by packet when each packet is in order
        (:func:`~.many_nodes.place_in_order`, the rule :meth:`append_packets_of_nodes` uses for many nodes at
        once). Anything else (a late, rejected or first packet, no counter and no ``samples_per_packet``)
        returns None, for :meth:`_place` to handle one by one.
        """
        cfg = st.config
        if st.last_raw is None or (counter is None and cfg.get("samples_per_packet") is None):
            return None
        if counter is None:
            raw, modulus, unit = np.asarray(seq, np.int64), cfg["seq_modulus"], cfg["samples_per_packet"]
        else:
            raw, modulus, unit = np.asarray(counter, np.int64), cfg["counter_modulus"], 1
        n = raw.shape[0]
        first, ok = place_in_order(np.zeros(n, np.int64), raw, *(np.array([v], np.int64) for v in (
            st.last_raw, st.last_index, st.expected, modulus, unit)), np.array([cfg["max_jump_s"] * cfg["rate"]]), k)
        if not ok[0]:
            return None
        self._advance([st], np.array([n]), raw, first, k)
        return first

    @staticmethod
    def _advance(states: list, counts: np.ndarray, raw: np.ndarray, first: np.ndarray, k: int) -> None:
        """Move the placement state of ``states`` past their packets placed in order (``counts[i]`` each, in turn)."""
        for st, e in zip(states, (np.cumsum(counts) - 1).tolist()):
            st.last_raw, st.last_index, st.expected = int(raw[e]), int(first[e]), int(first[e]) + k

    def _log_checked(self, st: _NodeState, arrival: list, seq: list, counter: list | None, g, a, m) -> np.ndarray:
        """Place and buffer checked packets (``g``, ``a``, ``m`` ``(n, k, 3)``); their statuses."""
        n, k = g.shape[:2]
        first = self._place_in_order(st, seq, counter, k) if n > 1 else None
        if first is not None:
            status = np.full(n, PACKET_IN_ORDER, np.int8)
        else:
            first = np.empty(n, np.int64)
            status = np.empty(n, np.int8)
            for i in range(n):
                self._first_arrival = arrival[i]
                first[i], status[i] = self._place(st, seq[i], None if counter is None else counter[i], k)
        self._buffer_placed([st], np.array([n]), arrival, seq, np.full(n, -1) if counter is None else counter, first,
                            status, g, a, m)
        self._maybe_flush()
        return status

    def _buffer_placed(self, states: list, counts: np.ndarray, arrival, seq, counter, first: np.ndarray,
                       status: np.ndarray, g, a, m) -> None:
        """Buffer the rows of placed packets, ``counts[i]`` of each of ``states`` in turn, and count them.

        ``first`` their first sample indices (−1: rejected), ``status`` theirs; ``g``, ``a``, ``m`` ``(n, k, 3)``
        SI or, when the nodes have a scale (all or none of them), counts.
        """
        n, k = g.shape[:2]
        raw = states[0].raw
        node = np.repeat(np.array([st.index for st in states], np.int64), counts)
        # Each packet's row among its node's packets: the node's count so far plus its place in the node's run.
        before = np.array([st.n_packets for st in states], np.int64) - (np.cumsum(counts) - counts)
        rows = np.repeat(before, counts) + np.arange(n, dtype=np.int64)
        self._packets.add(node=node, arrival_time=arrival, seq=seq, counter=counter, first_index=first,
                          n_samples=np.full(n, k), status=status)
        index = np.where(first[:, None] < 0, -1, first[:, None] + np.arange(k, dtype=np.int64)).reshape(-1)
        cols = {"node": np.repeat(node, k), "index": index, "packet": np.repeat(rows, k)}
        for q, arr in zip(_QUANTITIES, (g, a, m)):
            cols[f"{q}_raw" if raw else q] = arr.reshape(n * k, 3)
        self._samples[raw].add(**cols)
        for st, c in zip(states, counts.tolist()):
            st.n_packets += c

    def append_estimates(self, node_id: str, t, q, in_gap, lam) -> None:
        """Log estimates of one node: ``t`` s, ``q`` Hamilton, scalar first ``[w, x, y, z]`` sensor→ENU, ``in_gap`` bool, ``lam`` int.

        One sample (scalar ``t``, ``q`` of shape ``(4,)``) or ``M`` (``(M,)``, ``(M, 4)``).
        """
        self._check_open()
        st = self._node(node_id)
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"t must be a number or (M,), got shape {t.shape}")
        m = len(t)
        qa = np.asarray(q, dtype=np.float64)
        if qa.shape == (4,):
            qa = qa[None]
        if qa.shape != (m, 4):
            raise ValueError(f"q must have shape ({m}, 4) (scalar first) to match t, got {qa.shape}")
        gap = np.atleast_1d(np.asarray(in_gap))
        if gap.shape != (m,) or gap.dtype.kind not in "biu" or np.any((gap != 0) & (gap != 1)):
            raise ValueError(f"in_gap must be {m} booleans to match t")
        la = np.atleast_1d(np.asarray(lam))
        if la.shape != (m,) or la.dtype.kind not in "iu" or np.any(la < 0):
            raise ValueError(f"lam must be {m} non-negative integers to match t")
        self._estimates.add(node=np.full(m, st.index), t=t, q=qa, in_gap=gap.astype(bool), lam=la.astype(np.int64))
        self._maybe_flush()

    def append_joint(self, name: str, t, angle) -> None:
        """Log a joint angle (rad): scalar ``t`` and angle (number or ``(d,)``), or ``(M,)`` and ``(M,)``/``(M, d)``."""
        self._check_open()
        _check_name(name, "joint name")
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"t must be a number or (M,), got shape {t.shape}")
        m = len(t)
        ang = np.asarray(angle, dtype=np.float64)
        if ang.ndim == 0 or (ang.ndim == 1 and m == 1 and ang.shape[0] != 1):
            ang = ang.reshape(1, *ang.shape)
        if ang.ndim not in (1, 2) or ang.shape[0] != m:
            raise ValueError(f"angle of joint {name!r} must have {m} rows to match t, got shape {ang.shape}")
        trail = ang.shape[1:]
        table = self._joints.get(name)
        if table is None:
            table = Table(f"/joints/{name}", {"t": (np.float64, ()), "angle": (np.float64, trail)}, self._chunk_rows)
            self._joints[name] = table
        elif table.columns["angle"][1] != trail:
            raise ValueError(f"angle of joint {name!r} must have shape (M, {table.columns['angle'][1]}) like before, got {ang.shape}")
        table.add(t=t, angle=ang)
        self._maybe_flush()

    def set_statistics(self, statistics: dict) -> None:
        """Replace the recording's statistics (a JSON-compatible dict), written at the next flush."""
        self._check_open()
        self._statistics_text = _json_text(statistics, "statistics")
        self._stats_dirty = True
        self._maybe_flush()

    # -- bulk (write_recording) ------------------------------------------------
    def _add_logged(self, node: NodeData) -> None:
        st = self._node(node.node_id)
        p, s = node.packets, node.samples
        self._packets.add(
            node=np.full(len(p), st.index), arrival_time=p.arrival_time, seq=p.seq, counter=p.counter,
            first_index=p.first_index, n_samples=p.n_samples, status=p.status,
        )
        cols = {"node": np.full(len(s), st.index), "index": s.index, "packet": s.packet}
        for q in _QUANTITIES:
            if st.raw:
                cols[f"{q}_raw"] = s.raw[q] if q in s.raw else np.zeros((len(s), 3), np.int16)
            else:
                cols[q] = getattr(s, q)
        self._samples[st.raw].add(**cols)
        e = node.estimates
        self._estimates.add(node=np.full(len(e), st.index), t=e.t, q=e.q, in_gap=e.in_gap, lam=e.lam)
        st.t0 = float(node.t0)
        st.n_packets = len(p)
        st.dirty_attrs = True

    # -- flushing ------------------------------------------------------------
    def flush(self) -> None:
        """Write every buffered row and attribute to the file and flush it to disk."""
        if self._closed:
            return
        f = self._f
        for st in self._nodes.values():
            if st.dirty_attrs:
                st.write_attrs(f)
        # Packets first: a samples row names its packet's row, so a reader never finds one beyond n_rows.
        self._packets.flush(f)
        for st in self._nodes.values():
            st.n_flushed = st.n_packets
        for table in (*self._samples.values(), self._estimates, *self._joints.values()):
            table.flush(f)
        if self._stats_dirty:
            f.attrs["statistics"] = self._statistics_text
            self._stats_dirty = False
        f.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Flush, mark the recording complete and close the file (idempotent)."""
        if self._closed:
            return
        try:
            self.flush()
            self._f.attrs["closed"] = True
            self._f.flush()
        finally:
            self._f.close()
            self._closed = True


def write_recording(path, recording: Recording, *, overwrite: bool = False) -> None:
    """Write a whole :class:`Recording` to ``path`` (the layout :class:`RecordingWriter` writes)."""
    if not isinstance(recording, Recording):
        raise ValueError(f"recording must be a Recording, got {type(recording).__name__}")
    for nid, node in recording.nodes.items():
        if nid != node.node_id:
            raise ValueError(f"recording.nodes key {nid!r} differs from its node_id {node.node_id!r}")
        _check_node(node)
    for name, jt in recording.joints.items():
        _check_name(name, "joint name")
        if np.asarray(jt.t).shape[:1] != np.asarray(jt.angle).shape[:1] or np.asarray(jt.t).ndim != 1:
            raise ValueError(f"joint {name!r}: t (K,) and angle (K, ...) must have the same length")
    with RecordingWriter(path, recording.metadata, overwrite=overwrite, created=recording.created or None) as w:
        for nid, node in recording.nodes.items():
            w.add_node(nid, node.segment, node.sensor_config)
            w._add_logged(node)
        for name, jt in recording.joints.items():
            if len(jt):
                w.append_joint(name, jt.t, jt.angle)
        w.set_statistics(dict(recording.statistics))


def _check_node(node: NodeData) -> None:
    where = f"node {node.node_id!r}"
    p, s, e = node.packets, node.samples, node.estimates
    np_ = len(p.arrival_time)
    for k in ("seq", "counter", "first_index", "n_samples", "status"):
        if np.asarray(getattr(p, k)).shape != (np_,):
            raise ValueError(f"{where}: packets.{k} must have shape ({np_},)")
    ns = len(s.index)
    if np.asarray(s.packet).shape != (ns,):
        raise ValueError(f"{where}: samples.packet must have shape ({ns},)")
    for q in _QUANTITIES:
        if np.asarray(getattr(s, q)).shape != (ns, 3):
            raise ValueError(f"{where}: samples.{q} must have shape ({ns}, 3)")
    if ns and (np.min(s.packet) < 0 or np.max(s.packet) >= np_):
        raise ValueError(f"{where}: samples.packet must index rows of packets")
    if node.sensor_config.get("scale") is not None:
        if s.raw is None or any(np.asarray(s.raw.get(q, np.zeros((ns, 3)))).shape != (ns, 3) for q in _QUANTITIES):
            raise ValueError(f"{where}: a node with a scale needs samples.raw counts of shape ({ns}, 3)")
    m = len(e.t)
    if np.asarray(e.q).shape != (m, 4) or np.asarray(e.in_gap).shape != (m,) or np.asarray(e.lam).shape != (m,):
        raise ValueError(f"{where}: estimates t (M,), q (M, 4), in_gap (M,), lam (M,) must match")
