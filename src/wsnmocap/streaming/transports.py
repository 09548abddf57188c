"""Getting packets into the receiver: UDP (asyncio), serial (pyserial, COBS/SLIP framing), replay.

Every transport hands over :class:`Datagram` objects, one per received
packet: the bytes (not yet decoded; the receiver decodes and counts bad ones)
and the arrival time on a monotonic clock (``time.monotonic`` unless a
``clock`` is given; the receiver must use the same clock). Senders for the
emulator are here too: :class:`UdpSender` and :class:`SerialSender`.

* UDP: one packet per datagram (e.g. from a border router forwarding
  802.15.4 frames). :func:`open_udp_receiver` binds a non-blocking socket,
  drains it at each wake-up of the event loop (:class:`UdpBatchReader`) and
  calls ``callback(datagram)`` per datagram, or ``batch_callback(list)``
  per batch, from the event loop.
* Serial: a sink node on a UART writes each packet framed with COBS (or SLIP,
  :mod:`.framing`). :class:`SerialReader` reads in a background thread and
  calls ``callback(datagram)`` from that thread; :class:`DatagramQueue`
  carries them into an event loop safely.
* Replay: :class:`Replay` iterates ``(arrival_time, bytes)`` pairs (a list,
  or the packets of a recording) as datagrams, as fast as possible with the
  recorded times (and a :class:`VirtualClock` following them) or paced in
  real time.
"""

from __future__ import annotations

import asyncio
import logging
import math
import platform
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from ..extras import import_extra
from ..arrays import check_int, check_real
from .framing import FRAMINGS, frame, make_deframer

__all__ = [
    "Datagram",
    "DatagramQueue",
    "UdpPacketProtocol",
    "UdpReceiver",
    "UdpBatchReader",
    "open_udp_receiver",
    "UdpSender",
    "open_serial",
    "SerialReader",
    "SerialSender",
    "VirtualClock",
    "Replay",
]

log = logging.getLogger(__name__)

#: Largest UDP payload read; anything longer than a packet is handed on and rejected by the decoder.
MAX_DATAGRAM = 2048


@dataclass(frozen=True)
class Datagram:
    """Bytes of one (claimed) packet and when they arrived.

    data : bytes
        As received, not yet decoded or checked.
    arrival_time : float, s
        Receiver's monotonic clock at reception.
    source : str
        Where it came from (``"udp:127.0.0.1:40000"``, ``"serial:loop://"``, ``"replay"``).
    """

    data: bytes
    arrival_time: float
    source: str = ""


DatagramCallback = Callable[[Datagram], None]


class DatagramQueue:
    """A bounded queue of datagrams into an asyncio event loop, fed from any thread.

    When full, the *oldest* datagram is dropped (stale motion data is worth
    less than fresh) and counted in ``dropped``. ``put`` and ``put_many``
    must be called in the loop's thread (e.g. a UDP callback);
    ``put_threadsafe`` from others (a serial reader thread). ``get_batch``
    takes everything queued at once (the receiver's batched path).
    """

    def __init__(self, maxsize: int = 4096, loop: asyncio.AbstractEventLoop | None = None):
        self.maxsize = check_int(maxsize, "maxsize", lo=1)
        self._q: deque[Datagram] = deque()
        self._ready = asyncio.Event()
        self._loop = loop
        self.dropped = 0

    def put(self, d: Datagram) -> None:
        q = self._q
        if len(q) >= self.maxsize:
            q.popleft()
            self.dropped += 1
        q.append(d)
        self._ready.set()

    def put_many(self, batch: Iterable[Datagram]) -> None:
        """``put`` of each datagram of ``batch`` in order (one wake-up of the consumer)."""
        q = self._q
        q.extend(batch)
        over = len(q) - self.maxsize
        if over > 0:
            for _ in range(over):
                q.popleft()
            self.dropped += over
        if q:
            self._ready.set()

    def put_threadsafe(self, d: Datagram) -> None:
        loop = self._loop
        if loop is None:
            raise RuntimeError("DatagramQueue needs loop= to accept datagrams from another thread")
        try:
            loop.call_soon_threadsafe(self.put, d)
        except RuntimeError:
            # The loop closed while the reader thread was still running.
            self.dropped += 1

    async def get(self) -> Datagram:
        while not self._q:
            self._ready.clear()
            await self._ready.wait()
        return self._q.popleft()

    async def get_batch(self, max_items: int | None = None) -> list[Datagram]:
        """Wait for at least one datagram, then take all queued (at most ``max_items``), oldest first."""
        while not self._q:
            self._ready.clear()
            await self._ready.wait()
        q = self._q
        if max_items is None or max_items >= len(q):
            out = list(q)
            q.clear()
            return out
        return [q.popleft() for _ in range(max_items)]

    def take_all(self) -> list[Datagram]:
        """Every queued datagram, oldest first (none: an empty list); does not wait."""
        out = list(self._q)
        self._q.clear()
        return out

    def share_wake_up(self, ready: asyncio.Event) -> None:
        """Set ``ready`` (instead of this queue's own event) whenever datagrams are queued: one consumer waits for many queues."""
        self._ready = ready
        if self._q:
            ready.set()

    def get_nowait(self) -> Datagram | None:
        return self._q.popleft() if self._q else None

    def qsize(self) -> int:
        return len(self._q)


# -- UDP ---------------------------------------------------------------------------------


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
      time the socket was found empty and the read;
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
        self._cut_at = math.inf  # when a read last stopped at the bound without the socket being emptied since

    def _source(self, addr) -> str:
        src = self._sources.get(addr)
        if src is None:
            if len(self._sources) > 4096:
                self._sources.clear()
            src = self._sources[addr] = _udp_source(addr)
        return src

    def read_batch(self) -> list[Datagram]:
        """The datagrams queued in the socket now (at most ``max_batch``), oldest first."""
        batch = self._read_stamped() if self.kernel_timestamps else self._read_at_clock()
        if len(batch) == self.max_batch:
            self.full_batches += 1
            self._cut_at = min(self._cut_at, self.clock())
        return batch

    def _emptied(self) -> None:
        self._empty_at = self.clock()
        self._cut_at = math.inf

    def _read_at_clock(self) -> list[Datagram]:
        recv, clock, sources, cut = self.sock.recvfrom, self.clock, self._sources, self._cut_at
        batch = []
        for _ in range(self.max_batch):
            try:
                data, addr = recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                self._emptied()
                break
            except OSError:
                self.socket_errors += 1
                break
            src = sources.get(addr) or self._source(addr)
            t = clock()
            batch.append(Datagram(data, t if t < cut else cut, src))
        return batch

    def _read_stamped(self) -> list[Datagram]:
        recv, clock, sources, unpack = self.sock.recvmsg, self.clock, self._sources, _TIMESPEC.unpack
        lo = self._empty_at
        offset = time.time() - clock()  # the kernel stamps CLOCK_REALTIME: onto the monotonic clock
        batch = []
        for _ in range(self.max_batch):
            try:
                data, ancillary, _, addr = recv(MAX_DATAGRAM, _ANCILLARY)
            except (BlockingIOError, InterruptedError):
                self._emptied()
                break
            except OSError:
                self.socket_errors += 1
                break
            src = sources.get(addr) or self._source(addr)
            t = clock()
            if ancillary and ancillary[0][1] == _SO_TIMESTAMPNS:
                sec, ns = unpack(ancillary[0][2])
                k = sec - offset + 1e-9 * ns
                t = k if lo < k < t else (lo if k <= lo else t)
            batch.append(Datagram(data, t, src))
        return batch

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
        if self._sock.fileno() >= 0:
            self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
        self._reader.closed.set()


class UdpReceiver:
    """A bound UDP endpoint (from :func:`open_udp_receiver`); ``address`` is ``(host, port)``."""

    def __init__(self, transport, protocol):
        self.transport = transport
        self.protocol = protocol
        self.address: tuple[str, int] = transport.get_extra_info("sockname")[:2]

    def close(self) -> None:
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


# -- serial ------------------------------------------------------------------------------


def open_serial(url: str, baudrate: int = 115200, timeout: float = 0.05):
    """Open a serial port or pyserial URL (``/dev/ttyUSB0``, ``loop://``, ``socket://host:port``)."""
    serial = import_extra("serial", "the serial transport")

    baudrate = check_int(baudrate, "baudrate", lo=1)
    check_real(timeout, "timeout", lo=0)
    return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)


class SerialReader:
    """Read framed packets from a serial port and call ``callback(Datagram)`` per frame.

    ``port`` is an open pyserial port (:func:`open_serial`); its read timeout
    bounds how long :meth:`stop` waits. :meth:`read_available` does one
    non-threaded read (tests, custom loops); :meth:`start` runs reads in a
    daemon thread, and the callback is then called from that thread. Bad
    frames (garbage on the line) are counted by ``deframer`` and skipped; a
    port error stops the thread and is kept in ``error``.
    """

    def __init__(
        self,
        port,
        callback: DatagramCallback,
        *,
        framing: str = "cobs",
        clock: Callable[[], float] = time.monotonic,
        max_frame: int = 512,
        name: str | None = None,
    ):
        if framing not in FRAMINGS:
            raise ValueError(f"framing must be one of {FRAMINGS}, got {framing!r}")
        self.port = port
        self.callback = callback
        self.clock = clock
        self.deframer = make_deframer(framing, max_frame)
        self.framing = framing
        self.source = f"serial:{name or getattr(port, 'name', None) or getattr(port, 'port', '')}"
        self.datagrams = 0
        self.callback_errors = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def read_available(self) -> int:
        """Read what the port has (waiting up to its timeout for the first byte); return frames handed on."""
        waiting = getattr(self.port, "in_waiting", 0) or 0
        chunk = self.port.read(max(1, waiting))
        if not chunk:
            return 0
        t = self.clock()
        n = 0
        for payload in self.deframer.feed(chunk):
            self.datagrams += 1
            n += 1
            try:
                self.callback(Datagram(payload, t, self.source))
            except Exception:
                self.callback_errors += 1
                log.exception("serial datagram callback failed")
        return n

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.read_available()
        except Exception as exc:  # the port went away: keep the reason, end the thread
            self.error = exc
            log.error("serial reader stopped: %s", exc)

    def start(self) -> "SerialReader":
        if self._thread is not None:
            raise RuntimeError("SerialReader already started")
        self._thread = threading.Thread(target=self._run, name=f"wsnmocap-{self.source}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the thread to end and wait for it (at most ``timeout`` s)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


class SerialSender:
    """Write packets framed with COBS (default) or SLIP to a serial port (the sink node's side)."""

    def __init__(self, port, framing: str = "cobs"):
        if framing not in FRAMINGS:
            raise ValueError(f"framing must be one of {FRAMINGS}, got {framing!r}")
        self.port = port
        self.framing = framing
        self.sent = 0

    def send(self, data: bytes) -> None:
        self.port.write(frame(data, self.framing))
        self.sent += 1


# -- replay ------------------------------------------------------------------------------


class VirtualClock:
    """A settable clock: ``clock()`` returns ``now``. Replays set it to each datagram's time."""

    def __init__(self, now: float = 0.0):
        self.now = float(now)

    def __call__(self) -> float:
        return self.now

    def advance_to(self, t: float) -> None:
        """Move forward to ``t`` (never backwards)."""
        if t > self.now:
            self.now = float(t)


class Replay:
    """Datagrams from ``(arrival_time, bytes)`` pairs, in the given order.

    ``realtime=False`` (default): yields at once with the recorded arrival
    times, and ``clock`` (a :class:`VirtualClock`) follows them, so a
    receiver built with ``clock=replay.clock`` sees the recorded timing
    exactly (latency then counts only the jitter-buffer hold). ``realtime=True``
    sleeps to reproduce the recorded spacing (divided by ``speed``) and stamps
    datagrams with the wall clock at release.

    Items that are not a (finite number, bytes-like) pair, or whose time runs
    backwards, are skipped and counted in ``skipped``; a recording cannot
    crash the session. ``wall_clock`` and ``sleep`` (real-time mode) default
    to ``time.monotonic`` and ``time.sleep``.
    """

    def __init__(
        self,
        items: Iterable,
        *,
        realtime: bool = False,
        speed: float = 1.0,
        source: str = "replay",
        wall_clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a positive number, got {speed!r}")
        self._items = items
        self.realtime = bool(realtime)
        self.speed = float(speed)
        self.source = source
        self.clock = VirtualClock(-math.inf)
        self.skipped = 0
        self.yielded = 0
        self._wall = wall_clock
        self._sleep = sleep

    def _valid(self) -> Iterator[tuple[float, bytes]]:
        last = -math.inf
        for item in self._items:
            try:
                t, data = item
                t = float(t)
                data = bytes(data)
            except Exception:
                self.skipped += 1
                continue
            if not math.isfinite(t) or t < last:
                self.skipped += 1
                continue
            last = t
            yield t, data

    def __iter__(self) -> Iterator[Datagram]:
        if not self.realtime:
            for t, data in self._valid():
                self.clock.advance_to(t)
                self.yielded += 1
                yield Datagram(data, t, self.source)
            return
        for data, delay in self._paced():
            if delay > 0:
                self._sleep(delay)
            self.yielded += 1
            yield Datagram(data, self._wall(), self.source)

    def _paced(self) -> Iterator[tuple[bytes, float]]:
        """Real-time pacing shared by the sync and async paths: each payload with the
        wall-clock wait still due before it (computed when it is handed out)."""
        start_wall = None
        start_rec = 0.0
        for t, data in self._valid():
            if start_wall is None:
                start_wall, start_rec = self._wall(), t
            yield data, start_wall + (t - start_rec) / self.speed - self._wall()

    async def run(self, callback: DatagramCallback) -> int:
        """Hand every datagram to ``callback`` from the event loop (pacing with ``asyncio.sleep``); return the count."""
        n = 0
        if not self.realtime:
            for d in self:
                callback(d)
                n += 1
                if n % 256 == 0:
                    await asyncio.sleep(0)
            return n
        for data, delay in self._paced():
            if delay > 0:
                await asyncio.sleep(delay)
            self.yielded += 1
            callback(Datagram(data, self._wall(), self.source))
            n += 1
        return n
