"""Byte-stream framing for the serial link: COBS (default) and SLIP (RFC 1055).

A serial line has no packet boundaries, so each packet is framed:

* **COBS** (Cheshire & Baker, "Consistent Overhead Byte Stuffing", 1999):
  the frame holds no zero byte and is delimited by ``0x00``; overhead is one
  byte per 254 plus the delimiters (a 116-byte packet takes 119 bytes on the
  wire).
* **SLIP** (RFC 1055): ``0xC0`` ends a frame, ``0xC0``/``0xDB`` inside are
  escaped as ``0xDB 0xDC`` / ``0xDB 0xDD``.

Encoded frames (:func:`frame`) carry the delimiter at both ends, so line
noise before a frame is flushed as its own (bad) frame instead of spoiling
the next good one; the empty frames this produces are skipped.

The streaming deframers take arbitrary chunks of bytes, return every complete
frame's payload and resynchronise on the next delimiter after garbage: a
frame that does not decode, or grows past ``max_frame`` bytes without a
delimiter, is dropped and counted, and never affects the frames after it.
"""

from __future__ import annotations

from ..arrays import check_int

__all__ = [
    "FramingError",
    "cobs_encode",
    "cobs_decode",
    "slip_encode",
    "slip_decode",
    "Deframer",
    "CobsDeframer",
    "SlipDeframer",
    "FRAMINGS",
    "make_deframer",
    "frame",
]


class FramingError(ValueError):
    """Bytes that are not a valid COBS or SLIP frame."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (any bytes); the result holds no zero byte and has no delimiter."""
    out = bytearray()
    # Each zero-free run becomes blocks "length+1, bytes"; a run of 254 or more is
    # split into 0xFF blocks, which imply no zero after them.
    for run in bytes(data).split(b"\x00"):
        while len(run) >= 254:
            out.append(0xFF)
            out += run[:254]
            run = run[254:]
        out.append(len(run) + 1)
        out += run
    return bytes(out)


def cobs_decode(frame: bytes) -> bytes:
    """Inverse of :func:`cobs_encode` (without delimiter); :class:`FramingError` if invalid."""
    frame = bytes(frame)
    out = bytearray()
    i = 0
    n = len(frame)
    if n == 0:
        raise FramingError("empty COBS frame")
    while i < n:
        code = frame[i]
        if code == 0:
            raise FramingError(f"zero byte inside a COBS frame at offset {i}")
        j = i + code
        if j > n:
            raise FramingError("COBS block runs past the end of the frame")
        block = frame[i + 1 : j]
        if 0 in block:
            raise FramingError("zero byte inside a COBS frame")
        out += block
        i = j
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


SLIP_END = 0xC0
SLIP_ESC = 0xDB
SLIP_ESC_END = 0xDC
SLIP_ESC_ESC = 0xDD


def slip_encode(data: bytes) -> bytes:
    """SLIP-escape ``data`` (no delimiters added)."""
    return bytes(data).replace(b"\xdb", b"\xdb\xdd").replace(b"\xc0", b"\xdb\xdc")


def slip_decode(frame: bytes) -> bytes:
    """Undo :func:`slip_encode`; :class:`FramingError` on a bad escape or a raw END byte."""
    frame = bytes(frame)
    if SLIP_END in frame:
        raise FramingError("unescaped SLIP END byte inside a frame")
    out = bytearray()
    i = 0
    n = len(frame)
    while i < n:
        b = frame[i]
        if b == SLIP_ESC:
            if i + 1 >= n:
                raise FramingError("SLIP frame ends inside an escape")
            e = frame[i + 1]
            if e == SLIP_ESC_END:
                out.append(SLIP_END)
            elif e == SLIP_ESC_ESC:
                out.append(SLIP_ESC)
            else:
                raise FramingError(f"bad SLIP escape 0xDB 0x{e:02X}")
            i += 2
        else:
            out.append(b)
            i += 1
    return bytes(out)


class Deframer:
    """Base of the streaming deframers: split on a delimiter byte, decode, count.

    ``feed(chunk)`` returns the payloads of the frames completed by ``chunk``.
    Counters: ``frames`` (good), ``bad_frames`` (did not decode), ``overruns``
    (longer than ``max_frame`` without a delimiter; the bytes up to the next
    delimiter are skipped), ``empty`` (delimiters with nothing between them,
    normal for SLIP's leading END).
    """

    delimiter: int = 0

    def __init__(self, max_frame: int = 512):
        self.max_frame = check_int(max_frame, "max_frame", lo=1)
        self._buf = bytearray()
        self._skipping = False
        self.frames = 0
        self.bad_frames = 0
        self.overruns = 0
        self.empty = 0

    def _decode(self, frame: bytes) -> bytes:
        raise NotImplementedError

    def feed(self, chunk: bytes) -> list[bytes]:
        out: list[bytes] = []
        buf = self._buf
        delim = self.delimiter
        for piece_i, piece in enumerate(bytes(chunk).split(bytes([delim]))):
            if piece_i > 0:
                # A delimiter ended the frame collected so far.
                if self._skipping:
                    self._skipping = False
                elif not buf:
                    self.empty += 1
                else:
                    try:
                        out.append(self._decode(bytes(buf)))
                        self.frames += 1
                    except FramingError:
                        self.bad_frames += 1
                buf.clear()
            if self._skipping:
                continue
            buf += piece
            if len(buf) > self.max_frame:
                self.overruns += 1
                self._skipping = True
                buf.clear()
        return out

    def reset(self) -> None:
        """Drop a partial frame (e.g. after reopening the port)."""
        self._buf.clear()
        self._skipping = False


class CobsDeframer(Deframer):
    """Streaming COBS deframer (frames end with ``0x00``)."""

    delimiter = 0x00

    def __init__(self, max_frame: int = 512):
        super().__init__(max_frame)

    def _decode(self, frame: bytes) -> bytes:
        return cobs_decode(frame)


class SlipDeframer(Deframer):
    """Streaming SLIP deframer (frames end with ``0xC0``)."""

    delimiter = SLIP_END

    def _decode(self, frame: bytes) -> bytes:
        return slip_decode(frame)


FRAMINGS = ("cobs", "slip")


def make_deframer(framing: str = "cobs", max_frame: int = 512) -> Deframer:
    """A deframer for ``framing`` (``"cobs"`` or ``"slip"``)."""
    if framing == "cobs":
        return CobsDeframer(max_frame)
    if framing == "slip":
        return SlipDeframer(max_frame)
    raise ValueError(f"framing must be one of {FRAMINGS}, got {framing!r}")


def frame(data: bytes, framing: str = "cobs") -> bytes:
    """``data`` encoded and delimited for a byte stream (COBS ``00 … 00``; SLIP ``C0 … C0``)."""
    if framing == "cobs":
        return b"\x00" + cobs_encode(data) + b"\x00"
    if framing == "slip":
        return b"\xc0" + slip_encode(data) + b"\xc0"
    raise ValueError(f"framing must be one of {FRAMINGS}, got {framing!r}")
