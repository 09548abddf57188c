"""Recording format constants, data types (:class:`NodeData`, :class:`Recording`, ...) and their validation.

The file layout is described in :mod:`wsnmocap.io.recording`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import __version__
from ...arrays import as_rows, check_int, check_real, json_default

FORMAT_NAME = "wsnmocap-recording"
#: 1: three tables per node (``/nodes/<id>/packets`` ...); 2: three tables per recording with a ``node`` column.
FORMAT_VERSION = 2

#: Packet status: its first sample is at or after every sample seen before.
PACKET_IN_ORDER = 0
#: Packet status: it arrived after a newer one (late or duplicate); its samples fill gaps only.
PACKET_LATE = 1
#: Packet status: its counter jumped implausibly far; kept in the log, left out of the timeline.
PACKET_REJECTED = 2

_QUANTITIES = ("gyr", "acc", "mag")
_INT16 = (-32768, 32767)
# HDF5 (default library version) keeps attributes in the object header, 64 KiB at most.
_MAX_JSON_ATTR = 60000
_DEFAULT_COUNTER_MODULUS = 2**32
_DEFAULT_SEQ_MODULUS = 2**16
_DEFAULT_MAX_JUMP_S = 3600.0
_MAX_PACKET_SAMPLES = 4096

# table name -> column -> (dtype, trailing shape)
_PACKET_COLUMNS = {
    "arrival_time": (np.float64, ()),
    "seq": (np.int64, ()),
    "counter": (np.int64, ()),
    "first_index": (np.int64, ()),
    "n_samples": (np.int64, ()),
    "status": (np.int8, ()),
}
_ESTIMATE_COLUMNS = {
    "t": (np.float64, ()),
    "q": (np.float64, (4,)),
    "in_gap": (np.bool_, ()),
    "lam": (np.int64, ()),
}


#: Format 2: the column naming each row's node (the node group's ``index`` attribute), first in every node table.
_NODE_COLUMN = {"node": (np.int32, ())}
#: Format 2: where the samples of nodes without and with a ``scale`` (SI floats, int16 counts) are.
_SAMPLE_TABLES = {False: "/samples", True: "/samples_raw"}


def _sample_columns(raw: bool) -> dict:
    cols = {"index": (np.int64, ()), "packet": (np.int64, ())}
    for q in _QUANTITIES:
        cols[f"{q}_raw" if raw else q] = (np.int16 if raw else np.float64, (3,))
    return cols


# ------------------------------------------------------------------ data types
@dataclass(frozen=True, eq=False)
class PacketLog:
    """Received packets of one node, in arrival order (all arrays ``(P,)``).

    ``arrival_time`` s (recorder clock); ``seq``, ``counter`` as sent (counter
    −1 when absent); ``first_index`` sample index of the first sample (−1 if
    rejected); ``n_samples``; ``status`` (``PACKET_IN_ORDER``/``LATE``/``REJECTED``).
    """

    arrival_time: np.ndarray
    seq: np.ndarray
    counter: np.ndarray
    first_index: np.ndarray
    n_samples: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.arrival_time)


@dataclass(frozen=True, eq=False)
class SampleLog:
    """Received samples of one node, in arrival order.

    ``index`` ``(S,)`` sample index (−1: from a rejected packet); ``packet``
    ``(S,)`` row in the :class:`PacketLog`; ``gyr`` rad/s, ``acc`` m/s²,
    ``mag`` µT ``(S, 3)`` float64 (mag NaN for nodes without one); ``raw``
    the int16 counts ``{"gyr": (S, 3), ...}`` behind them, or None.
    """

    index: np.ndarray
    packet: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    raw: dict | None = None

    def __len__(self) -> int:
        return len(self.index)


@dataclass(frozen=True, eq=False)
class Estimates:
    """Orientation estimates of one node: ``t`` (M,) s, ``q`` (M, 4) scalar first sensor→ENU, ``in_gap`` (M,) bool, ``lam`` (M,) int."""

    t: np.ndarray
    q: np.ndarray
    in_gap: np.ndarray
    lam: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class JointTrack:
    """One joint's angle over time: ``t`` (K,) s, ``angle`` (K,) or (K, d) rad."""

    t: np.ndarray
    angle: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class Timeline:
    """A node's samples on its own clock, lost ones included (all ``(N, ...)``).

    ``t`` s; ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT ``(N, 3)`` with NaN rows
    where not received (``mag`` None for nodes without one); ``received``
    bool; ``arrival_time`` s of the packet that delivered each sample (NaN if lost).
    """

    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray | None
    received: np.ndarray
    arrival_time: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class NodeData:
    """Everything recorded of one sensor node.

    ``sensor_config`` holds ``rate`` (Hz) and optionally ``samples_per_packet``,
    ``counter_modulus``, ``seq_modulus``, ``scale`` ({quantity: SI per
    count}), ``mag`` (bool), ``max_jump_s``, and anything else the recorder
    stores. ``t0`` anchors the sample clock (sample ``i`` at ``t0 + i/rate``).
    """

    node_id: str
    segment: str
    sensor_config: dict
    rate: float
    t0: float
    has_mag: bool
    packets: PacketLog
    samples: SampleLog
    estimates: Estimates

    def timeline(self) -> Timeline:
        """The per-sample view: every sample index from 0 to the newest, lost ones as NaN rows."""
        s = self.samples
        valid = np.flatnonzero(s.index >= 0)
        n = int(s.index[valid].max()) + 1 if valid.size else 0
        idx, first = np.unique(s.index[valid], return_index=True)
        rows = valid[first]  # first arrival of each index
        out = {}
        for q in _QUANTITIES:
            a = np.full((n, 3), np.nan)
            a[idx] = getattr(s, q)[rows]
            out[q] = a
        received = np.zeros(n, dtype=bool)
        received[idx] = True
        arrival = np.full(n, np.nan)
        if len(self.packets):
            arrival[idx] = self.packets.arrival_time[s.packet[rows]]
        return Timeline(
            t=self.t0 + np.arange(n) / self.rate,
            gyr=out["gyr"],
            acc=out["acc"],
            mag=out["mag"] if self.has_mag else None,
            received=received,
            arrival_time=arrival,
        )

    @classmethod
    def from_samples(
        cls,
        node_id: str,
        segment: str,
        rate: float,
        gyr,
        acc,
        mag=None,
        *,
        received=None,
        samples_per_packet: int = 6,
        t0: float = 0.0,
        latency: float = 0.0,
        sensor_config: dict | None = None,
        estimates: Estimates | None = None,
    ) -> "NodeData":
        """Build a node from evenly spaced SI samples (e.g. a simulation) and a received mask.

        Samples are grouped ``samples_per_packet`` to a packet (sequence number
        ``k``, counter = index of its first sample); a packet exists when any of
        its samples was received and arrives ``latency`` s after its last
        sample. Only received samples are kept, as a live recording would.
        Sample ``i`` of the arrays is at ``t0 + i / rate``; the node's
        timeline starts at its first received sample.
        """
        gyr, acc, mag, rec = _checked_sample_arrays(gyr, acc, mag, received)
        has_mag = mag is not None
        if not has_mag:
            mag = np.full((len(gyr), 3), np.nan)
        config = _from_samples_config(sensor_config, node_id, rate, samples_per_packet, has_mag)
        idx = np.flatnonzero(rec)
        # Stored indices count from the first received sample, as a live recording's would.
        base = int(idx[0]) if idx.size else 0
        packets, pk_row = _packets_of_received(idx, base, len(gyr), config, float(t0), float(latency))
        samples = SampleLog(
            index=(idx - base).astype(np.int64),
            packet=pk_row.astype(np.int64).reshape(-1),
            gyr=gyr[idx],
            acc=acc[idx],
            mag=mag[idx],
        )
        return cls(
            node_id=str(node_id),
            segment=str(segment),
            sensor_config=config,
            rate=float(rate),
            t0=float(t0) + base / float(rate),
            has_mag=has_mag,
            packets=packets,
            samples=samples,
            estimates=estimates if estimates is not None else _empty_estimates(),
        )


@dataclass(frozen=True, eq=False)
class Recording:
    """A whole recording: metadata, nodes, joints, statistics.

    ``metadata`` (body configuration, strategy, …) and ``statistics`` are
    JSON-compatible dicts; ``nodes`` maps node id to :class:`NodeData`,
    ``joints`` joint name to :class:`JointTrack`. ``complete`` is False for a
    file whose writer was not closed (killed, or still running): it then holds
    the rows of the writer's last flush.
    """

    metadata: dict
    nodes: dict[str, NodeData]
    joints: dict[str, JointTrack] = field(default_factory=dict)
    statistics: dict = field(default_factory=dict)
    created: str = ""
    wsnmocap_version: str = __version__
    format_version: int = FORMAT_VERSION
    complete: bool = True
    path: Path | None = None

    def node(self, node_id: str) -> NodeData:
        """The node ``node_id`` (``ValueError`` naming the known ones if absent)."""
        if node_id not in self.nodes:
            raise ValueError(f"recording has no node {node_id!r}; nodes are {sorted(self.nodes)}")
        return self.nodes[node_id]


def recording_to_node_data(rec: Recording, node_id: str):
    """``(gyr, acc, mag, received, t)`` of one node, ready for any estimator.

    ``gyr`` rad/s, ``acc`` m/s², ``mag`` µT (``(N, 3)``, NaN rows where lost;
    ``mag`` None when the node has no magnetometer), ``received`` ``(N,)``
    bool, ``t`` ``(N,)`` s evenly spaced at the node's rate, e.g.
    ``LossTolerantEstimator(...).run(gyr, acc, mag, t=t, received=received)``.
    """
    tl = rec.node(node_id).timeline()
    return tl.gyr, tl.acc, tl.mag, tl.received, tl.t


# ------------------------------------------------------------------ validation helpers
def _empty_estimates() -> Estimates:
    return Estimates(np.zeros(0), np.zeros((0, 4)), np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64))


def _json_text(value, what: str) -> str:
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a dict, got {type(value).__name__}")
    try:
        text = json.dumps(value, default=json_default, allow_nan=True, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON serialisable: {exc}") from exc
    if len(text.encode("utf-8")) > _MAX_JSON_ATTR:
        raise ValueError(f"{what} is too large for an HDF5 attribute ({len(text)} characters of JSON, max {_MAX_JSON_ATTR})")
    return text


def _check_name(name, what: str) -> str:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"{what} must be a non-empty string without '/', got {name!r}")
    return name


def _check_sensor_config(config, node_id) -> dict:
    if not isinstance(config, dict):
        raise ValueError(f"sensor_config of node {node_id!r} must be a dict")
    c = dict(config)
    rate = c.get("rate")
    c["rate"] = check_real(rate, f"sensor_config['rate'] of node {node_id!r}", lo=0, lo_open=True)
    if c.get("samples_per_packet") is not None:
        c["samples_per_packet"] = check_int(c["samples_per_packet"], f"sensor_config['samples_per_packet'] of node {node_id!r}", lo=1)
    c["counter_modulus"] = check_int(c.get("counter_modulus", _DEFAULT_COUNTER_MODULUS), "sensor_config['counter_modulus']", lo=1)
    c["seq_modulus"] = check_int(c.get("seq_modulus", _DEFAULT_SEQ_MODULUS), "sensor_config['seq_modulus']", lo=1)
    c["mag"] = bool(c.get("mag", True))
    c["max_jump_s"] = check_real(c.get("max_jump_s", _DEFAULT_MAX_JUMP_S), f"sensor_config['max_jump_s'] of node {node_id!r}",
                                 lo=0, lo_open=True, finite=False)
    scale = c.get("scale")
    if scale is not None:
        need = _QUANTITIES if c["mag"] else _QUANTITIES[:2]
        if not isinstance(scale, dict) or any(q not in scale for q in need):
            raise ValueError(f"sensor_config['scale'] of node {node_id!r} must map {', '.join(need)} to SI units per count")
        c["scale"] = {q: check_real(scale[q], f"sensor_config['scale'][{q!r}] of node {node_id!r}", lo=0, lo_open=True)
                      for q in need}
    return c


# ------------------------------------------------------------------ NodeData.from_samples steps
def _checked_sample_arrays(gyr, acc, mag, received):
    """``(gyr, acc, mag, received)`` as float64 ``(N, 3)`` rows (mag None if absent) and an ``(N,)`` bool mask."""
    gyr = as_rows(gyr, "gyr")
    n = len(gyr)
    acc = as_rows(acc, "acc", n=n)
    mag = as_rows(mag, "mag", n=n) if mag is not None else None
    rec = np.ones(n, dtype=bool) if received is None else np.asarray(received, dtype=bool)
    if rec.shape != (n,):
        raise ValueError(f"received must have shape ({n},), got {rec.shape}")
    return gyr, acc, mag, rec


def _from_samples_config(sensor_config, node_id, rate, samples_per_packet, has_mag: bool) -> dict:
    """The checked sensor_config of a node built from samples: the caller's, with rate, packet size and mag set."""
    spp = int(samples_per_packet)
    if spp < 1:
        raise ValueError(f"samples_per_packet must be >= 1, got {samples_per_packet}")
    config = dict(sensor_config or {})
    config.update(rate=float(rate), samples_per_packet=spp, mag=has_mag)
    return _check_sensor_config(config, node_id)


def _packets_of_received(idx, base: int, n: int, config: dict, t0: float, latency: float):
    """The :class:`PacketLog` of received sample indices ``idx`` grouped ``samples_per_packet`` to a packet,
    and the packet row of each received sample.

    Packet ``k`` arrives ``latency`` s after its last sample ``last_k``, at
    ``t0 + last_k / rate + latency``; its counter is the index of its first
    sample; stored indices count from ``base``.
    """
    spp, rate = config["samples_per_packet"], config["rate"]
    pk_of_sample = idx // spp
    pks, first_row, pk_row = np.unique(pk_of_sample, return_index=True, return_inverse=True)
    first = idx[first_row].astype(np.int64)
    count = np.bincount(pk_row, minlength=len(pks)).astype(np.int64)
    last = np.minimum((pks + 1) * spp, n) - 1
    packets = PacketLog(
        arrival_time=t0 + last / rate + latency,
        seq=(pks % config["seq_modulus"]).astype(np.int64),
        counter=(first % config["counter_modulus"]).astype(np.int64),
        first_index=first - base,
        n_samples=count,
        status=np.zeros(len(pks), dtype=np.int8),
    )
    return packets, pk_row
