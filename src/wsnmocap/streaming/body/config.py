"""The body configuration's types: nodes, segments, joints, estimator recipes, receiver settings.

:class:`BodyConfig` and its parts check themselves on construction, each
error naming the field; :class:`Limit` rows hold every numeric bound in one
table. Reading and writing them as TOML tables is :mod:`.tables`; the file
layout is described in :mod:`wsnmocap.streaming.body`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from ...arrays import check_int
from ...calibration import bodyfile
from ...hybrid import LossTolerantEstimator, RecoverySettings, parse_strategy
from ...hybrid.strategy import BRIDGE
from ...joints import Joint
from ..wire import MAX_SAMPLES_PER_PACKET, SensorConfig

__all__ = [
    "BodyConfigError",
    "EstimatorConfig",
    "NodeConfig",
    "ReceiverSettings",
    "BodyConfig",
    "arm_body",
    "Limit",
    "BODY_LIMITS",
    "MAX_RATE",
    "MAX_TRACK_SAMPLES",
]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
_SOURCE = re.compile(r"^(udp:[^\s]+|serial:[^\s]+)$")


class BodyConfigError(ValueError):
    """A body configuration that cannot be used; the message names the key."""


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Limit:
    """The type and range of one configuration value; :meth:`check` names ``name`` in its error.

    ``kind`` is ``int`` or ``float``; ``lo``/``hi`` bound it (``lo_open``: ``lo`` itself not
    allowed); ``unit`` goes into the message; ``none`` allows None. One row per setting keeps
    every bound in one table (:data:`_RECEIVER_LIMITS`, :data:`BODY_LIMITS`) that other
    modules reading a body file can extend with their own rows.
    """

    name: str
    kind: type
    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    none: bool = False

    def check(self, v):
        if v is None and self.none:
            return None
        ok_type = _is_number(v) and (self.kind is float or isinstance(v, (int, np.integer)))
        if ok_type and math.isfinite(v) and (v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi:
            return self.kind(v)
        what = "an integer" if self.kind is int else "a finite number"
        unit = f" {self.unit}" if self.unit else ""
        lo = f"{'(' if self.lo_open else '['}{self.lo:g}"
        raise ValueError(f"{self.name} must be {what}{unit} in {lo}, {self.hi:g}]{' or None' if self.none else ''}, got {v!r}")


#: Highest node sample rate a body may declare (Hz): IMU nodes on 802.15.4 run at tens to hundreds of Hz.
MAX_RATE = 10_000.0
#: Most orientation samples the joint tracker keeps per segment (track_seconds × rate).
MAX_TRACK_SAMPLES = 1 << 20

# The sequence number has 16 bits: a window of more than half of it cannot tell late from restarted.
_RECEIVER_LIMITS = (
    Limit("reorder_packets", int, 0, 1024, "packets"),
    Limit("reorder_timeout", float, 0, 60.0, "s", lo_open=True, none=True),
    Limit("resync_after", float, 0, 3600.0, "s", lo_open=True),
    Limit("jump_tolerance", float, 0, 1e9, "s", none=True),  # only compared: any finite value is safe
    Limit("history_packets", int, 1, 1 << 15, "packets"),
    Limit("track_seconds", float, 0, 3600.0, "s", lo_open=True),
    Limit("latency_window", int, 1, 1_000_000, "packets"),
)
#: Limits of the body's top-level numbers.
BODY_LIMITS = (
    Limit("rate", float, 0, MAX_RATE, "Hz", lo_open=True),
    Limit("samples_per_packet", int, 1, MAX_SAMPLES_PER_PACKET, "samples (the wire format's limit)"),
)


@dataclass(frozen=True, eq=False)
class EstimatorConfig:
    """How one node's orientation is estimated: a :class:`~wsnmocap.hybrid.LossTolerantEstimator` recipe.

    ``filter`` and ``filter_options`` build the fusion filter
    (:func:`wsnmocap.filters.make_filter`), ``strategy`` and
    ``single_frame`` the recovery, ``settings`` its parameters. The recipe is
    checked on construction by building one estimator.
    """

    filter: str = "madgwick"
    filter_options: dict = field(default_factory=dict)
    strategy: str = "slerp"
    single_frame: str = "triad"
    settings: RecoverySettings = field(default_factory=RecoverySettings)

    def __post_init__(self):
        if not isinstance(self.filter, str):
            raise ValueError(f"filter must be a filter name, got {self.filter!r}")
        if not isinstance(self.filter_options, dict):
            raise ValueError(f"filter_options must be a table of keyword settings, got {self.filter_options!r}")
        if not isinstance(self.settings, RecoverySettings):
            raise ValueError(f"settings must be a RecoverySettings, got {type(self.settings).__name__}")
        object.__setattr__(self, "filter_options", dict(self.filter_options))
        self.build()

    def build(self) -> LossTolerantEstimator:
        """A fresh estimator (filter not yet initialised). Orientations it returns are scalar first, sensor→ENU."""
        try:
            return LossTolerantEstimator(self.filter, self.strategy, self.single_frame, self.settings, self.filter_options)
        except TypeError as exc:
            raise ValueError(f"filter_options {sorted(self.filter_options)} do not fit filter {self.filter!r}: {exc}") from None

    def __eq__(self, other):
        if not isinstance(other, EstimatorConfig):
            return NotImplemented
        return (self.filter, self.filter_options, self.strategy, self.single_frame, self.settings) == (
            other.filter, other.filter_options, other.strategy, other.single_frame, other.settings)


@dataclass(frozen=True)
class NodeConfig:
    """One IMU node: its id byte, the segment it sits on, its sensor scaling and estimator.

    ``source``, if given, pins the node to one transport source
    (``udp:HOST:PORT``, ``udp:HOST`` for any port, ``serial:NAME``): datagrams
    with its id from elsewhere are dropped (:mod:`~.pinning`).
    """

    node_id: int
    segment: str
    sensors: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    source: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "node_id", check_int(self.node_id, "node_id", lo=0, hi=255))
        if not isinstance(self.segment, str) or not _NAME.match(self.segment):
            raise ValueError(f"segment must be a name (letter, then letters, digits, '_' or '-'), got {self.segment!r}")
        if not isinstance(self.sensors, SensorConfig):
            raise ValueError(f"sensors must be a SensorConfig, got {type(self.sensors).__name__}")
        if not isinstance(self.estimator, EstimatorConfig):
            raise ValueError(f"estimator must be an EstimatorConfig, got {type(self.estimator).__name__}")
        src = self.source
        if src is not None and not (isinstance(src, str) and _SOURCE.match(src)):
            raise ValueError(f"source must be 'udp:HOST:PORT', 'udp:HOST' or 'serial:NAME', got {src!r}")


@dataclass(frozen=True)
class ReceiverSettings:
    """Jitter buffer, restart detection and bookkeeping of :class:`~wsnmocap.streaming.Receiver`.

    Each field has a type and range (:data:`_RECEIVER_LIMITS`); a value outside
    it is a ``ValueError`` naming the field.

    reorder_packets : int in [0, 1024]
        A missing packet is waited for until a packet more than this many
        sequence numbers after it has arrived (then it is declared lost).
        0 releases every packet at once (no reordering).
    reorder_timeout : float s > 0, or None
        ... or until the earliest-arrived held packet has waited this long
        (receiver clock). None: only ``reorder_packets`` decides. Default
        0.05 s: every packet after a loss waits this long before it is
        estimated, so the default trades a little reordering tolerance (a
        single-hop 802.15.4 link rarely reorders, and a node sends every
        0.12 s) for latency.
    resync_after : float, s
        A node silent for longer than this (or a sequence jump implying a
        longer gap) starts a new session: estimator reset, clock re-anchored.
        Must stay well below the sequence wrap period (65536 packets).
    jump_tolerance : float s >= 0, or None
        A forward sequence jump implying more sample time than elapsed
        between arrivals plus this tolerance is impossible for a running
        node and is taken as a restart. None disables the check.
    history_packets : int in [1, 32768] (half the sequence space)
        Sequence numbers remembered per node to tell duplicates and late
        packets from a restart; a packet further back than this is a restart.
    track_seconds : float s > 0
        Orientation history kept per segment for the joints.
    latency_window : int >= 1
        Latencies kept per node for the p50/p99 statistics.
    """

    reorder_packets: int = 4
    reorder_timeout: float | None = 0.05
    resync_after: float = 30.0
    jump_tolerance: float | None = 2.0
    history_packets: int = 256
    track_seconds: float = 10.0
    latency_window: int = 10000

    def __post_init__(self):
        for limit in _RECEIVER_LIMITS:
            object.__setattr__(self, limit.name, limit.check(getattr(self, limit.name)))
        if self.history_packets <= self.reorder_packets:
            raise ValueError(f"history_packets ({self.history_packets}) must exceed reorder_packets ({self.reorder_packets})")


def _check_node_strategies(nodes, wire_format: str) -> None:
    """``bridge`` / ``bridge+fill`` need the node's own orientation, which only wire format v2 carries."""
    for i, n in enumerate(nodes):
        s = n.estimator.strategy
        if parse_strategy(s) & BRIDGE and wire_format != "v2":
            raise ValueError(f"nodes[{i}] (id {n.node_id}): strategy {s!r} needs wire format v2 (the node's orientation "
                             "and history); set [wire] format = \"v2\" in the body file, or choose a v1 strategy")


@dataclass(frozen=True)
class BodyConfig:
    """Nodes, segments and joints of a tracked body, and how they are processed.

    ``rate`` (Hz) and ``samples_per_packet`` are shared by all nodes.
    Quaternions produced for it are scalar first, sensor→ENU.
    """

    nodes: tuple[NodeConfig, ...]
    joints: tuple[Joint, ...] = ()
    rate: float = 50.0
    samples_per_packet: int = 6
    receiver: ReceiverSettings = field(default_factory=ReceiverSettings)
    name: str = ""
    #: Body model and calibration of the file's [body_model]/[segment_lengths]/[calibration] tables, or None.
    biomechanics: bodyfile.Biomechanics | None = None
    #: Wire format the nodes send ("v1" or "v2", the file's [wire] format): what ``emulate`` sends by default.
    wire_format: str = "v1"

    def __post_init__(self):
        nodes = tuple(self.nodes)
        if not nodes:
            raise ValueError("nodes: a body needs at least one node")
        for n in nodes:
            if not isinstance(n, NodeConfig):
                raise ValueError(f"nodes must hold NodeConfig entries, got {type(n).__name__}")
        ids = [n.node_id for n in nodes]
        segs = [n.segment for n in nodes]
        for what, vals in (("node id", ids), ("segment", segs)):
            dup = sorted({v for v in vals if vals.count(v) > 1}, key=str)
            if dup:
                raise ValueError(f"nodes: {what} {dup[0]!r} is used by more than one node")
        joints = tuple(self.joints)
        names = set()
        for j in joints:
            if not isinstance(j, Joint):
                raise ValueError(f"joints must hold wsnmocap.joints.Joint entries, got {type(j).__name__}")
            if not isinstance(j.name, str) or not _NAME.match(j.name):
                raise ValueError(f"joint name must be a name (letter, then letters, digits, '_' or '-'), got {j.name!r}")
            if j.name in names:
                raise ValueError(f"joints: name {j.name!r} is used twice")
            names.add(j.name)
            for role in ("parent", "child"):
                if getattr(j, role) not in segs:
                    raise ValueError(f"joint {j.name!r}: {role} {getattr(j, role)!r} is no node's segment (segments: {', '.join(segs)})")
            if j.parent == j.child:
                raise ValueError(f"joint {j.name!r}: parent and child are the same segment {j.parent!r}")
        for limit in BODY_LIMITS:
            object.__setattr__(self, limit.name, limit.check(getattr(self, limit.name)))
        if not isinstance(self.receiver, ReceiverSettings):
            raise ValueError(f"receiver must be a ReceiverSettings, got {type(self.receiver).__name__}")
        if self.receiver.track_seconds * self.rate > MAX_TRACK_SAMPLES:
            raise ValueError(f"rate × receiver.track_seconds = {self.rate:g} Hz × {self.receiver.track_seconds:g} s "
                             f"is more than {MAX_TRACK_SAMPLES} samples kept per segment")
        if not isinstance(self.name, str):
            raise ValueError(f"name must be a string, got {self.name!r}")
        if self.wire_format not in ("v1", "v2"):
            raise ValueError(f"wire_format must be 'v1' or 'v2', got {self.wire_format!r}")
        _check_node_strategies(nodes, self.wire_format)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "joints", joints)

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return 1.0 / self.rate

    @property
    def segments(self) -> tuple[str, ...]:
        return tuple(n.segment for n in self.nodes)

    def node(self, node_id: int) -> NodeConfig | None:
        """The node with id byte ``node_id``, or None."""
        for n in self.nodes:
            if n.node_id == node_id:
                return n
        return None

    def node_for_segment(self, segment: str) -> NodeConfig | None:
        for n in self.nodes:
            if n.segment == segment:
                return n
        return None


def arm_body(
    humerus_id: int = 1,
    forearm_id: int = 2,
    *,
    estimator: EstimatorConfig | None = None,
    sensors: SensorConfig | None = None,
    receiver: ReceiverSettings | None = None,
    rate: float = 50.0,
    samples_per_packet: int = 6,
) -> BodyConfig:
    """The paper's two-node arm: humerus and forearm nodes, the elbow joint (humerus → forearm)."""
    est = estimator or EstimatorConfig()
    sens = sensors or SensorConfig()
    return BodyConfig(
        nodes=(NodeConfig(humerus_id, "humerus", sens, est), NodeConfig(forearm_id, "forearm", sens, est)),
        joints=(Joint("elbow", "humerus", "forearm"),),
        rate=rate,
        samples_per_packet=samples_per_packet,
        receiver=receiver or ReceiverSettings(),
        name="arm",
    )
