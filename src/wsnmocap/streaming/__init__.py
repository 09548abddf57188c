"""The real-time path: radio packets in, segment orientations and joint angles out.

* :mod:`.wire`: the packet format (header, 6 × 9 int16 readings,
  CRC-16/CCITT-FALSE; byte table in ``docs/wire-format.md``) and the per-node
  :class:`SensorConfig` scaling counts to SI;
* :mod:`.framing`: COBS and SLIP for the serial link;
* :mod:`.transports`: UDP (asyncio), serial (pyserial) and replay sources of
  :class:`Datagram` objects, and the matching senders;
* :mod:`.body`: the body configuration (TOML): nodes, segments, joints,
  sensors, estimators, receiver settings;
* :mod:`.receiver`: per-node sequencing (wrap-around, duplicates, jitter
  buffer, restarts), loss-tolerant estimation and statistics;
* :mod:`.updates`: the published :class:`SegmentUpdate` / :class:`JointUpdate`
  and the listener protocol.

Minimal use::

    body = load_body("docs/body-arm.toml")
    rx = Receiver(body, listeners=[my_sink])        # my_sink.on_segment / on_joint
    udp = await open_udp_receiver(rx, "127.0.0.1", 5005)   # rx is a datagram callback

Quaternions are Hamilton, scalar first, sensor→ENU; SI units; times in s on
the receiver's monotonic clock.
"""

from .body import (
    BodyConfig,
    BodyConfigError,
    EstimatorConfig,
    NodeConfig,
    ReceiverSettings,
    arm_body,
    body_from_dict,
    load_body,
    parse_body,
)
from .framing import (
    CobsDeframer,
    FramingError,
    SlipDeframer,
    cobs_decode,
    cobs_encode,
    frame,
    make_deframer,
    slip_decode,
    slip_encode,
)
from .receiver import NodeStats, Receiver, ReceiverStats, consume
from .transports import (
    Datagram,
    DatagramQueue,
    Replay,
    SerialReader,
    SerialSender,
    VirtualClock,
    open_serial,
)
from .udp import UdpReceiver, UdpSender, open_udp_receiver
from .updates import JointUpdate, Listener, SegmentBatch, SegmentUpdate, UpdateCollector
from .wire import (
    MAX_PACKET_SIZE,
    WIRE_VERSION,
    DecodeError,
    Packet,
    SensorConfig,
    crc16_ccitt_false,
    decode_packet,
    encode_packet,
    packet_size,
    packets_from_counts,
    try_decode_packet,
)

__all__ = [
    "BodyConfig",
    "BodyConfigError",
    "EstimatorConfig",
    "NodeConfig",
    "ReceiverSettings",
    "arm_body",
    "body_from_dict",
    "load_body",
    "parse_body",
    "CobsDeframer",
    "FramingError",
    "SlipDeframer",
    "cobs_decode",
    "cobs_encode",
    "frame",
    "make_deframer",
    "slip_decode",
    "slip_encode",
    "NodeStats",
    "Receiver",
    "ReceiverStats",
    "consume",
    "Datagram",
    "DatagramQueue",
    "Replay",
    "SerialReader",
    "SerialSender",
    "UdpReceiver",
    "UdpSender",
    "VirtualClock",
    "open_serial",
    "open_udp_receiver",
    "JointUpdate",
    "Listener",
    "SegmentBatch",
    "SegmentUpdate",
    "UpdateCollector",
    "MAX_PACKET_SIZE",
    "WIRE_VERSION",
    "DecodeError",
    "Packet",
    "SensorConfig",
    "crc16_ccitt_false",
    "decode_packet",
    "encode_packet",
    "packet_size",
    "packets_from_counts",
    "try_decode_packet",
]

# -- the real-time path's top: recorder and re-evaluation, emulator, serve loop, live status --
from .emulator import Emulator, EmulatorResult, NodeEmulation, NodeSignal, load_source, parse_loss_options
from .recorder import (
    DatagramLog,
    Recorder,
    Reevaluation,
    body_from_recording,
    body_to_dict,
    read_datagrams,
    reevaluate,
)
from .pinning import SourcePinning
from .session import ServeConfig, Session, SessionResult, load_serve_file, run_session
from .status import StatusBoard, statistics_table

__all__ += [
    "Emulator",
    "EmulatorResult",
    "NodeEmulation",
    "NodeSignal",
    "load_source",
    "parse_loss_options",
    "DatagramLog",
    "Recorder",
    "Reevaluation",
    "body_from_recording",
    "body_to_dict",
    "read_datagrams",
    "reevaluate",
    "ServeConfig",
    "SourcePinning",
    "Session",
    "SessionResult",
    "load_serve_file",
    "run_session",
    "StatusBoard",
    "statistics_table",
]
