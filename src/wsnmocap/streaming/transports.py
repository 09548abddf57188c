"""Getting packets into the receiver: UDP (asyncio), serial (pyserial, COBS/SLIP framing), replay.

Every transport hands over :class:`Datagram` objects, one per received
packet: the bytes (not yet decoded; the receiver decodes and counts bad ones)
and the arrival time on a monotonic clock (``time.monotonic`` unless a
``clock`` is given; the receiver must use the same clock). Senders for the
emulator are here too: :class:`SerialSender` (``UdpSender`` in :mod:`.udp`).

* UDP (:mod:`.udp`): one packet per datagram (e.g. from a border router
  forwarding 802.15.4 frames). ``open_udp_receiver`` binds a non-blocking
  socket, drains it at each wake-up of the event loop (``UdpBatchReader``:
  a bounded number per wake-up, kernel receive times) and calls
  ``callback(datagram)`` per datagram, or ``batch_callback(list)`` per
  batch, from the event loop.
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
    "open_serial",
    "SerialReader",
    "SerialSender",
    "VirtualClock",
    "Replay",
]

log = logging.getLogger(__name__)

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
