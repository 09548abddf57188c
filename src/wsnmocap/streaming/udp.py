"""UDP into the receiver: one packet per datagram, read in bounded batches with the kernel's receive times.

:func:`open_udp_receiver` binds a non-blocking socket and drains it at each
wake-up of the event loop (:class:`UdpBatchReader`), at most ``max_batch``
datagrams per wake-up, each a :class:`~.transports.Datagram` stamped with
when it reached the socket (Linux: the kernel's receive time), and calls
``callback(datagram)`` per datagram or ``batch_callback(list)`` per batch
from the event loop. :class:`UdpPacketProtocol` is asyncio's own transport,
one datagram per wake-up; :class:`UdpSender` is the emulator's radio.
"""

from __future__ import annotations

import asyncio
import logging
import math
import platform
import socket
import struct
import sys
import time
from collections.abc import Callable

from ..arrays import check_int
from .transports import Datagram, DatagramCallback

__all__ = ["MAX_BATCH", "MAX_DATAGRAM", "UdpPacketProtocol", "UdpBatchReader", "UdpReceiver", "open_udp_receiver", "UdpSender"]

log = logging.getLogger(__name__)

#: Largest UDP payload read; anything longer than a packet is handed on and rejected by the decoder.
MAX_DATAGRAM = 2048


class UdpPacketProtocol(asyncio.DatagramProtocol):
    """asyncio datagram protocol: stamps each datagram with ``clock()`` and calls ``callback``.

    A callback that raises is logged and counted (``callback_errors``); the
    endpoint keeps running.
    """

    def __init__(self, callback: DatagramCallback, clock: Callable[[], float] = time.monotonic):
        self.callback = callback
        self.clock = clock
        self.transport: asyncio.DatagramTransport | None = None
        self.datagrams = 0
        self.callback_errors = 0
        self.socket_errors = 0
        self.closed = asyncio.Event()

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        t = self.clock()
        self.datagrams += 1
        src = _udp_source(addr)
        try:
            self.callback(Datagram(bytes(data), t, src))
        except Exception:
            self.callback_errors += 1
            log.exception("UDP datagram callback failed")

    def error_received(self, exc) -> None:
        # ICMP errors (e.g. port unreachable replies) do not stop a receiver.
        self.socket_errors += 1

    def connection_lost(self, exc) -> None:
        self.closed.set()


#: Most datagrams read from a UDP socket per wake-up of the event loop (the rest wait in the socket for the next one).
#: A bound, so that a loop that fell behind hands the receiver slices it publishes in a few ms, not one batch of
#: thousands (benchmarks/realtime.py --trace); nothing is lost across it, and with kernel timestamps the datagrams
#: left in the socket keep the time they arrived.
MAX_BATCH = 128

#: The kernel's receive time of each datagram: Linux ``SO_TIMESTAMPNS`` (also the type of the control message
#: carrying a ``struct timespec`` of two C longs). Python does not name it; 35 is its value in Linux's
#: asm-generic/socket.h, which these 64-bit architectures use (others, e.g. SPARC and MIPS, number it otherwise).
_SO_TIMESTAMPNS = (getattr(socket, "SO_TIMESTAMPNS", 35)
                   if sys.platform.startswith("linux") and platform.machine() in ("x86_64", "aarch64") else None)
_TIMESPEC = struct.Struct("@ll")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def _udp_source(addr) -> str:
    return f"udp:{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else "udp"


def _enable_kernel_timestamps(sock: socket.socket) -> bool:
    if _SO_TIMESTAMPNS is None or not _ANCILLARY:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


class UdpBatchReader:
    """Reads a non-blocking UDP socket in batches: at each wake-up, the queued datagrams, at most ``max_batch``.

    asyncio's own datagram transport reads one datagram per wake-up of the
    event loop; at thousands of datagrams per second the per-wake-up cost
    dominates. A read stops at ``max_batch`` datagrams (``full_batches``
    counts those reads): the rest stay in the socket for the next wake-up, so
    a loop that fell behind hands its receiver bounded slices.

    Each datagram keeps its own arrival time and source address
    (``Datagram.source``). The arrival time is never later than the datagram
    was there to be read, whatever waited in the socket meanwhile:

    * with ``kernel_timestamps`` (default: on where the kernel offers them,
      Linux ``SO_TIMESTAMPNS``, and ``clock`` is ``time.monotonic``) it is the
      kernel's receive time, brought onto ``clock`` and kept between the last
      time the socket was found empty (or the datagram before it, since the
      kernel queues in arrival order) and the read;
    * else ``clock()`` at the read, but at most the time a read stopped at the
      bound while this one has not yet emptied the socket (datagrams left
      behind then were already there).

    ``batch_callback(list)`` gets a whole batch; without it ``callback(datagram)``
    is called per datagram. A callback that raises is logged and counted
    (``callback_errors``); socket errors (e.g. ICMP port-unreachable reports)
    are counted (``socket_errors``). Counters match
    :class:`UdpPacketProtocol`'s, plus ``batches`` and ``full_batches``.
    """

    def __init__(self, sock: socket.socket, callback: DatagramCallback | None, clock: Callable[[], float] = time.monotonic,
                 batch_callback: Callable[[list], None] | None = None, max_batch: int = MAX_BATCH,
                 kernel_timestamps: bool | None = None):
        if callback is None and batch_callback is None:
            raise ValueError("give callback or batch_callback")
        self.sock = sock
        self.callback = callback
        self.batch_callback = batch_callback
        self.clock = clock
        self.max_batch = check_int(max_batch, "max_batch", lo=1)
        if kernel_timestamps is None:
            kernel_timestamps = clock is time.monotonic
        #: Whether arrival times are the kernel's receive times (asked for and granted by the socket).
        self.kernel_timestamps = bool(kernel_timestamps) and _enable_kernel_timestamps(sock)
        self.datagrams = 0
        self.batches = 0
        self.full_batches = 0
        self.callback_errors = 0
        self.socket_errors = 0
        self.closed = asyncio.Event()
        self._sources: dict = {}
        self._empty_at = -math.inf  # when a read last found the socket empty: every datagram queued now came later
        self._offset, self._offset_clean = None, False  # CLOCK_REALTIME − clock, see _realtime_offset
        self._cut_at = math.inf  # when a read last stopped at the bound without the socket being emptied since
        self._last_arrival = -math.inf  # the arrival time given to the last stamped datagram

    def _source(self, addr) -> str:
        src = self._sources.get(addr)
        if src is None:
            if len(self._sources) > 4096:
                self._sources.clear()
            src = self._sources[addr] = _udp_source(addr)
        return src

    def read_batch(self) -> list[Datagram]:
        """The datagrams queued in the socket now (at most ``max_batch``), oldest first."""
        batch = self._read()
        if len(batch) == self.max_batch:
            self.full_batches += 1
            self._cut_at = min(self._cut_at, self.clock())
        return batch

    def _realtime_offset(self) -> float:
        """``time.time() − clock()``: the kernel stamps on CLOCK_REALTIME, brought onto the monotonic clock.

        Read between two ``clock()`` calls: a reading the process was
        preempted in (the two over 50 µs apart) is not taken unless there is
        none yet, and a change under 1 ms is a reading's error, not a step of
        the wall clock (the two clocks run at one rate: NTP slews both), so the
        offset stays and arrival times keep the kernel's order across reads.
        """
        m1 = self.clock()
        real = time.time()
        m2 = self.clock()
        offset, clean = real - 0.5 * (m1 + m2), m2 - m1 <= 50e-6
        kept = self._offset
        if kept is None or (clean and (not self._offset_clean or abs(offset - kept) > 1e-3)):
            self._offset, self._offset_clean = offset, clean
        return self._offset

    def _read(self) -> list[Datagram]:
        stamped, clock, sources, unpack = self.kernel_timestamps, self.clock, self._sources, _TIMESPEC.unpack
        recv = self.sock.recvmsg if stamped else self.sock.recvfrom
        size = (MAX_DATAGRAM, _ANCILLARY) if stamped else (MAX_DATAGRAM,)
        # A stamp brought onto the clock carries the offset's error (µs): a datagram read at once may come out after
        # its read and be clamped to it, and the next one's stamp before that. Arrival times stay in the kernel's
        # order because each datagram's lower bound is the one before it.
        lo, cut = max(self._empty_at, self._last_arrival), self._cut_at
        offset = self._realtime_offset() if stamped else 0.0
        batch = []
        for _ in range(self.max_batch):
            try:
                got = recv(*size)  # (data, addr), or (data, ancillary, flags, addr)
            except (BlockingIOError, InterruptedError):
                self._empty_at, self._cut_at = clock(), math.inf
                break
            except OSError:
                self.socket_errors += 1
                break
            addr = got[-1]
            src = sources.get(addr) or self._source(addr)
            t = clock()
            if stamped:
                ancillary = got[1]
                if ancillary and ancillary[0][1] == _SO_TIMESTAMPNS:
                    sec, ns = unpack(ancillary[0][2])
                    k = sec - offset + 1e-9 * ns
                    t = k if lo < k < t else (lo if k <= lo else t)
                lo = t
            elif t > cut:
                t = cut
            batch.append(Datagram(got[0], t, src))
        if stamped:
            self._last_arrival = lo
        return batch

    def drain(self, max_reads: int = 1024) -> int:
        """Hand on what is still queued in the socket, read after read (at most ``max_reads``); return how many.

        For closing: what the bound per wake-up left in the socket would be
        thrown away with it.
        """
        start = self.datagrams
        for _ in range(max_reads):
            before = self.datagrams
            self.read_ready()
            if self.datagrams - before < self.max_batch:
                break  # the socket is empty (or failed: counted)
        return self.datagrams - start

    def read_ready(self) -> None:
        """Event-loop reader: read a batch and hand it on."""
        batch = self.read_batch()
        if not batch:
            return
        self.datagrams += len(batch)
        self.batches += 1
        try:
            if self.batch_callback is not None:
                self.batch_callback(batch)
                return
        except Exception:
            self.callback_errors += 1
            log.exception("UDP batch callback failed")
            return
        for d in batch:
            try:
                self.callback(d)
            except Exception:
                self.callback_errors += 1
                log.exception("UDP datagram callback failed")


class _SocketTransport:
    """What users of an asyncio datagram transport read from it: ``get_extra_info`` and ``close``."""

    def __init__(self, sock: socket.socket, loop: asyncio.AbstractEventLoop, reader: UdpBatchReader):
        self._sock = sock
        self._loop = loop
        self._reader = reader

    def get_extra_info(self, name: str, default=None):
        if self._sock.fileno() < 0:
            return default
        return {"socket": self._sock, "sockname": self._sock.getsockname()}.get(name, default)

    def close(self) -> None:
        """Stop reading and close the socket; what is still queued in it is handed on first."""
        if self._sock.fileno() >= 0:
            self._loop.remove_reader(self._sock.fileno())
            try:
                self._reader.drain()
            finally:
                self._sock.close()
        self._reader.closed.set()


class UdpReceiver:
    """A bound UDP endpoint (from :func:`open_udp_receiver`); ``address`` is ``(host, port)``."""

    def __init__(self, transport, protocol):
        self.transport = transport
        self.protocol = protocol
        self.address: tuple[str, int] = transport.get_extra_info("sockname")[:2]

    def close(self) -> None:
        """Stop: the datagrams still queued in the socket are handed to the callback, then it is closed."""
        self.transport.close()

    async def __aenter__(self) -> "UdpReceiver":
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()


async def open_udp_receiver(
    callback: DatagramCallback | None,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    clock: Callable[[], float] = time.monotonic,
    batch_callback: Callable[[list], None] | None = None,
    max_batch: int = MAX_BATCH,
    kernel_timestamps: bool | None = None,
) -> UdpReceiver:
    """Bind UDP ``host:port`` (port 0: any free one) and call ``callback(Datagram)`` per datagram.

    With ``batch_callback`` the datagrams read at one wake-up go to it as one
    list instead (:class:`UdpBatchReader`: at most ``max_batch`` per wake-up,
    arrival times from the kernel where it stamps them, ``kernel_timestamps``). Must be awaited in the event loop
    that will run the callbacks. Use the returned object's ``address`` for the
    bound port and ``close()`` to stop.
    """
    port = check_int(port, "port", lo=0, hi=65535)
    max_batch = check_int(max_batch, "max_batch", lo=1)
    loop = asyncio.get_running_loop()
    family, _, _, _, addr = (await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM))[0]
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.bind(addr)
        sock.setblocking(False)
        reader = UdpBatchReader(sock, callback, clock, batch_callback, max_batch, kernel_timestamps)
        loop.add_reader(sock.fileno(), reader.read_ready)
    except BaseException:
        sock.close()
        raise
    return UdpReceiver(_SocketTransport(sock, loop, reader), reader)


class UdpSender:
    """Blocking UDP sender of packet bytes to ``host:port`` (the emulator's radio)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.address = (host, check_int(port, "port", lo=1, hi=65535))
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sent = 0

    def send(self, data: bytes) -> None:
        self._sock.sendto(bytes(data), self.address)
        self.sent += 1

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "UdpSender":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
