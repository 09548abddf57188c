"""Open Sound Control output over UDP, for avatar tools (Unity, Blender, TouchDesigner, Max).

Each frame becomes one OSC bundle (or, with ``bundle=False``, one datagram
per message) holding, with the default prefix ``/wsnmocap``:

==================================  ==========  =====================================
address                             arguments   meaning
==================================  ==========  =====================================
``/wsnmocap/frame``                 ``d i``     frame time ``t`` (float64 s, LSL
                                                clock) and a frame counter (int32,
                                                wraps) to spot lost datagrams
``/wsnmocap/segment/<name>``        ``f f f f`` ``w x y z``: Hamilton, scalar first,
                                                rotating sensor-frame vectors into
                                                the earth frame (ENU)
``/wsnmocap/joint/<name>``          ``f``       joint angle, rad
``/wsnmocap/joint/<name>/deg``      ``f``       the same in degrees (``degrees=True``)
``/wsnmocap/gap/<name>``            ``i``       1 while the segment is bridged over
                                                lost packets, else 0 (only for
                                                segments the frame's ``in_gap``
                                                names)
==================================  ==========  =====================================

Only the segments and joints present in a frame are sent; ``serve`` sends
time-aligned frames holding every segment, joint and gap flag (:mod:`.frames`).

Time: the bundle's time tag is "immediately" (1), and the frame time travels
as the first message's float64 argument. OSC time tags tell a receiver *when
to act*; a capture time there would make receivers that honour tags (such as
python-osc's default dispatcher) hold or reorder frames whenever the two
machines' clocks disagree. Receivers that cannot parse ``d`` arguments can
drop the ``/frame`` message with ``send_time=False``. Unity and Blender expect
quaternions in their own axis conventions; converting from ENU is up to the
receiving script.

Datagrams are encoded here with :mod:`struct` (the tests check they are
byte-identical to python-osc's builders, which cost ~40× more per frame) and
sent from a non-blocking UDP socket, so :meth:`publish` never waits; a full
socket buffer is a counted error and that frame is dropped.
"""

from __future__ import annotations

import math
import socket
import struct

from ..arrays import check_int
from .base import BodyFrame, Sink

__all__ = ["OscSink", "OSC_RESERVED"]

#: Characters an OSC address part may not contain (OSC 1.0 address syntax).
OSC_RESERVED = " #*,/?[]{}"

_IMMEDIATELY = b"\x00\x00\x00\x00\x00\x00\x00\x01"
_BUNDLE_HEAD = b"#bundle\x00" + _IMMEDIATELY
_SIZE = struct.Struct(">i")
_QUAT = struct.Struct(">4f")
_ONE_F = struct.Struct(">f")
_ONE_I = struct.Struct(">i")
_FRAME = struct.Struct(">di")
_MAX_UDP = 65507


def _osc_string(s: str) -> bytes:
    raw = s.encode("utf-8") + b"\x00"
    return raw + b"\x00" * (-len(raw) % 4)


def _head(address: str, tags: str) -> bytes:
    return _osc_string(address) + _osc_string("," + tags)


def _f32(x: float) -> float:
    # '>f' refuses floats beyond float32 range; OSC receivers get ±inf instead
    if math.isfinite(x) and abs(x) > 3.4028234663852886e38:
        return math.copysign(math.inf, x)
    return x


class OscSink(Sink):
    """Send frames as OSC messages over UDP (see the module docstring for the address space).

    Segment quaternions are Hamilton, scalar first ``[w, x, y, z]``, rotating
    sensor-frame vectors into the earth frame (ENU), sent as float32.

    Parameters
    ----------
    host, port : str, int
        Receiver address. The name is resolved once, at :meth:`open`.
    prefix : str
        Address prefix, e.g. ``/wsnmocap`` or ``/avatar1``.
    bundle : bool
        One bundle per frame (True) or one datagram per message.
    degrees : bool
        Also send ``/joint/<name>/deg`` in degrees.
    send_time : bool
        Send the ``/frame t seq`` message (float64 time).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 9000,
        *,
        prefix: str = "/wsnmocap",
        bundle: bool = True,
        degrees: bool = False,
        send_time: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be a non-empty string, got {host!r}")
        port = check_int(port, "port", lo=1, hi=65535)
        if not isinstance(prefix, str) or not prefix.startswith("/") or prefix.endswith("/"):
            raise ValueError(f"prefix must start with '/' and not end with one, got {prefix!r}")
        bad = [p for p in prefix[1:].split("/") if not p or any(c in OSC_RESERVED for c in p)]
        if bad:
            raise ValueError(f"prefix has empty parts or OSC reserved characters: {prefix!r}")
        self.host = host
        self.port = port
        self.prefix = prefix
        self.bundle = bool(bundle)
        self.degrees = bool(degrees)
        self.send_time = bool(send_time)
        self._sock: socket.socket | None = None
        self._addr: tuple = ()
        self._seq = 0
        self._frame_head = _head(f"{prefix}/frame", "di")
        self._seg_head: dict[str, bytes] = {}
        self._joint_head: dict[str, bytes] = {}
        self._deg_head: dict[str, bytes] = {}
        self._gap_head: dict[str, bytes] = {}

    @property
    def label(self) -> str:
        return f"OscSink({self.host}:{self.port}{self.prefix})"

    def _check_layout(self, segment_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        for what, names in (("segment_names", segment_names), ("joint_names", joint_names)):
            bad = [n for n in names if any(c in OSC_RESERVED for c in n)]
            if bad:
                raise ValueError(
                    f"{what} must not contain OSC reserved characters {OSC_RESERVED!r}: {bad}"
                )

    def _open_transport(self, segment_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        p = self.prefix
        seg_head = {s: _head(f"{p}/segment/{s}", "ffff") for s in segment_names}
        gap_head = {s: _head(f"{p}/gap/{s}", "i") for s in segment_names}
        joint_head = {j: _head(f"{p}/joint/{j}", "f") for j in joint_names}
        deg_head = {j: _head(f"{p}/joint/{j}/deg", "f") for j in joint_names}
        if self.bundle:
            # size of a frame naming everything: 4-byte length + head + payload per message
            worst = len(_BUNDLE_HEAD) + (4 + len(self._frame_head) + _FRAME.size) * self.send_time
            worst += sum(8 + len(h) + _QUAT.size for h in seg_head.values())
            worst += sum(8 + len(h) for h in gap_head.values())
            worst += sum(8 + len(h) for h in joint_head.values())
            worst += sum(8 + len(h) for h in deg_head.values()) * self.degrees
            if worst > _MAX_UDP:
                raise ValueError(
                    f"a full frame makes an OSC bundle of {worst} bytes, more than one UDP "
                    f"datagram ({_MAX_UDP}); use fewer names or bundle=False"
                )
        family, _, _, _, addr = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setblocking(False)
        self._sock, self._addr = sock, addr
        self._seq = 0
        self._seg_head, self._gap_head = seg_head, gap_head
        self._joint_head, self._deg_head = joint_head, deg_head

    def encode(self, frame: BodyFrame) -> list[bytes]:
        """The OSC messages (each one datagram's worth) for ``frame``, in send order.

        The ``/frame`` message carries the number of the next frame to be sent.
        """
        self._require_open()
        msgs: list[bytes] = []
        if self.send_time:
            msgs.append(self._frame_head + _FRAME.pack(frame.t, self._seq))
        for name, q in frame.segments.items():
            msgs.append(self._seg_head[name] + _QUAT.pack(*(_f32(float(v)) for v in q)))
        for name, a in frame.joints.items():
            msgs.append(self._joint_head[name] + _ONE_F.pack(_f32(a)))
            if self.degrees:
                msgs.append(self._deg_head[name] + _ONE_F.pack(_f32(math.degrees(a))))
        for name, g in frame.in_gap.items():
            msgs.append(self._gap_head[name] + _ONE_I.pack(int(g)))
        return msgs

    @staticmethod
    def bundle_of(messages: list[bytes]) -> bytes:
        """An OSC bundle (time tag "immediately") holding ``messages``."""
        parts = [_BUNDLE_HEAD]
        for m in messages:
            parts.append(_SIZE.pack(len(m)))
            parts.append(m)
        return b"".join(parts)

    def _send(self, frame: BodyFrame) -> None:
        msgs = self.encode(frame)
        self._seq = (self._seq + 1) & 0x7FFFFFFF
        if not msgs:
            return
        sock = self._sock
        assert sock is not None
        if self.bundle:
            sock.sendto(self.bundle_of(msgs), self._addr)
        else:
            for m in msgs:
                sock.sendto(m, self._addr)

    def _close_transport(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
