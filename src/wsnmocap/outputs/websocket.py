"""WebSocket output: JSON frames broadcast to every connected client (browsers, web viewers).

Each frame is one text message::

    {"t": 1234.567,                                  # s, LSL clock (pylsl.local_clock())
     "segments": {"humerus": [w, x, y, z], ...},     # Hamilton, scalar first,
                                                     # sensor -> earth (ENU)
     "joints": {"elbow": 0.52, ...},                 # rad
     "in_gap": {"forearm": true, ...}}

holding what the frame holds: from ``serve``, every segment and joint and
every segment's gap flag, one frame per sample instant (:mod:`.frames`);
frames built elsewhere may be partial. NaN becomes ``null`` so the message
stays strict JSON. Client messages are read and ignored.

A node whose strategy is ``bridge+fill`` (wire format v2) also sends, when a
gap's rows were rebuilt, one correction message (:meth:`WebSocketSink.publish_correction`,
:func:`correction_to_json`)::

    {"type": "correction", "segment": "humerus", "node_id": 1, "session": 0,
     "seq": 123,                                     # the packet that ended the gap
     "index": [..], "t": [..],                       # node sample counter, s (receiver clock)
     "q": [[w, x, y, z], ..]}                        # replaces the held rows of those samples

Frames have no ``"type"`` key; frames already sent are never changed.

The server runs on its own asyncio event loop in a background thread, so a
synchronous receiver can call :meth:`~wsnmocap.outputs.base.Sink.publish`:
the frame is encoded in the caller's thread and handed to the loop without
waiting. Each client has a bounded queue; a client that lets it fill (it
reads more slowly than frames arrive) is disconnected with close code 1008
and counted in ``clients_dropped``, so one slow viewer never delays the
others or the publisher. If the loop itself falls ``max_pending`` frames
behind, new frames are skipped and counted in ``frames_dropped``.

Who may connect: a browser names the page that opens a connection in its
``Origin`` header, so a page from any web site could otherwise read the
frames. By default only pages served from this machine (``http(s)://``
``localhost``, ``127.0.0.1`` or ``[::1]``, any port) and clients that send no
``Origin`` (non-browser programs) are accepted; ``origins`` adds more. Others
get HTTP 403 and are counted in ``clients_refused``, as are connections beyond
``max_clients`` (HTTP 503).
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import threading
import time
from typing import Any

import numpy as np

from .base import BodyFrame, Sink
from .loop_thread import run_event_loop
from ..extras import import_extra
from ..arrays import check_int, check_real

__all__ = ["WebSocketSink", "frame_to_json", "correction_to_json"]

#: Close code sent to a client dropped for reading too slowly (policy violation).
SLOW_CLIENT_CLOSE_CODE = 1008
#: Origins of pages served from this machine (any port): accepted by default.
LOCAL_ORIGINS = re.compile(r"https?://(localhost|127\.\d{1,3}\.\d{1,3}\.\d{1,3}|\[::1\])(:\d{1,5})?")
#: Clients served at once by default.
DEFAULT_MAX_CLIENTS = 16


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def frame_to_json(frame: BodyFrame) -> str:
    """The JSON text the WebSocket sink sends for ``frame`` (NaN and ±inf as null).

    Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor → earth.
    """
    segments = {}
    for name, q in frame.segments.items():
        if np.isfinite(q).all():
            segments[name] = q.tolist()
        else:
            segments[name] = [_finite_or_none(v) for v in q.tolist()]
    payload = {
        "t": frame.t,
        "segments": segments,
        "joints": {k: _finite_or_none(v) for k, v in frame.joints.items()},
        "in_gap": frame.in_gap,
    }
    return json.dumps(payload, allow_nan=False, separators=(",", ":"))


def correction_to_json(correction) -> str:
    """The JSON text of a :class:`~wsnmocap.streaming.corrections.CorrectionUpdate` (NaN as null).

    ``{"type": "correction", "segment", "node_id", "session", "seq", "index", "t", "q"}``;
    ``q`` rows are Hamilton, scalar first ``[w, x, y, z]``, sensor → earth (ENU).
    """
    c = correction
    payload = {
        "type": "correction", "segment": c.segment, "node_id": int(c.node_id), "session": int(c.session),
        "seq": int(c.seq), "index": [int(i) for i in c.sample_index], "t": [_finite_or_none(v) for v in c.t.tolist()],
        "q": [[_finite_or_none(v) for v in row] for row in c.q.tolist()],
    }
    return json.dumps(payload, allow_nan=False, separators=(",", ":"))


class WebSocketSink(Sink):
    """Broadcast frames as JSON to WebSocket clients (see the module docstring).

    Segment quaternions are Hamilton, scalar first ``[w, x, y, z]``,
    rotating sensor-frame vectors into the earth frame (ENU).

    Parameters
    ----------
    host : str
        Address to listen on; the default keeps the server on this machine.
    port : int
        TCP port; 0 picks a free one (read it back from :attr:`port`).
    queue_size : int
        Frames a client may have waiting before it is dropped.
    max_pending : int
        Frames the server loop may lag behind the publisher before new
        frames are skipped.
    start_timeout, close_timeout : float
        Bounds, in seconds, on starting the server and on closing it (and on
        each client's closing handshake).
    origins : sequence of str
        ``Origin`` values accepted besides :data:`LOCAL_ORIGINS` and none.
    max_clients : int
        Clients served at once; further connections are refused.

    Attributes
    ----------
    frames_sent : int
        Frames accepted by :meth:`publish`, including those published while
        no client was connected (they go nowhere).
    clients_dropped : int
        Clients disconnected for letting their queue fill.
    frames_dropped : int
        Frames skipped because the server loop was ``max_pending`` behind.
    clients_refused : int
        Connections refused: an ``Origin`` not allowed, or ``max_clients`` reached.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        queue_size: int = 64,
        max_pending: int = 256,
        start_timeout: float = 5.0,
        close_timeout: float = 2.0,
        origins: tuple[str, ...] = (),
        max_clients: int = DEFAULT_MAX_CLIENTS,
    ) -> None:
        super().__init__()
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be a non-empty string, got {host!r}")
        port = check_int(port, "port", lo=0, hi=65535)
        if isinstance(origins, str) or not all(isinstance(o, str) and o for o in origins):
            raise ValueError(f"origins must be a list of origins such as 'http://host:8000', got {origins!r}")
        for what, v in (("queue_size", queue_size), ("max_pending", max_pending), ("max_clients", max_clients)):
            check_int(v, what, lo=1)
        for what, v in (("start_timeout", start_timeout), ("close_timeout", close_timeout)):
            check_real(v, what, lo=0, lo_open=True, finite=False)
        self.host = host
        self.requested_port = port
        self.queue_size = queue_size
        self.max_pending = max_pending
        self.start_timeout = float(start_timeout)
        self.close_timeout = float(close_timeout)
        self.origins = tuple(origins)
        self.max_clients = max_clients
        self.clients_dropped = 0
        self.frames_dropped = 0
        self.clients_refused = 0
        self._port: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._clients: dict[Any, asyncio.Queue[str]] = {}
        self._closing: set[asyncio.Future[None]] = set()
        # written by one thread each, so their difference is a safe lag count
        self._scheduled = 0
        self._done = 0

    @property
    def label(self) -> str:
        port = self._port if self._port is not None else self.requested_port
        return f"WebSocketSink(ws://{self.host}:{port})"

    @property
    def port(self) -> int:
        """The port the server listens on (only while open)."""
        self._require_open()
        assert self._port is not None
        return self._port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def clients(self) -> int:
        """Clients currently connected and receiving frames."""
        return len(self._clients)

    def wait_for_clients(self, n: int, timeout: float) -> bool:
        """Wait up to ``timeout`` s until at least ``n`` clients are connected."""
        deadline = time.monotonic() + float(timeout)
        while len(self._clients) < n:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    # -- server thread -------------------------------------------------------
    def _open_transport(self, segment_names: tuple[str, ...], joint_names: tuple[str, ...]) -> None:
        loop = asyncio.new_event_loop()
        ready = threading.Event()
        failure: list[BaseException] = []
        self._clients = {}
        self._scheduled = self._done = 0
        thread = threading.Thread(
            target=self._run, args=(loop, ready, failure), name="wsnmocap-websocket", daemon=True
        )
        thread.start()
        if not ready.wait(self.start_timeout):
            loop.call_soon_threadsafe(loop.stop)
            thread.join(self.close_timeout)
            raise TimeoutError(
                f"WebSocket server on {self.host}:{self.requested_port} did not start "
                f"within {self.start_timeout} s"
            )
        if failure:
            thread.join(self.close_timeout)
            raise failure[0]
        self._loop, self._thread = loop, thread

    def _run(self, loop: asyncio.AbstractEventLoop, ready: threading.Event, failure: list) -> None:
        run_event_loop(loop, self._start, ready, failure)

    async def _start(self) -> None:
        serve = import_extra("websockets.asyncio.server", "the WebSocket output (--ws)").serve

        self._server = await serve(
            self._handler,
            self.host,
            self.requested_port,
            compression=None,  # frames are small; deflate would cost CPU per client per frame
            max_size=2**16,  # clients have nothing to send us
            close_timeout=self.close_timeout,
            origins=[None, LOCAL_ORIGINS, *self.origins],
            process_request=self._admit,
        )
        self._port = self._server.sockets[0].getsockname()[1]

    def _admit(self, connection: Any, request: Any) -> Any:
        # Runs before the origin check, so both refusals are counted here (``origins`` answers 403 itself).
        origin = request.headers.get("Origin")
        if origin is not None and origin not in self.origins and not LOCAL_ORIGINS.fullmatch(origin):
            self.clients_refused += 1
            return None
        if len(self._clients) >= self.max_clients:
            self.clients_refused += 1
            return connection.respond(503, f"at most {self.max_clients} clients\n")
        return None

    async def _handler(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=self.queue_size)
        self._clients[ws] = queue
        writer = asyncio.ensure_future(self._writer(ws, queue))
        try:
            async for _ in ws:  # ignore what clients send; ends when they go
                pass
        except ConnectionClosed:
            pass
        finally:
            self._clients.pop(ws, None)
            writer.cancel()
            await asyncio.gather(writer, return_exceptions=True)

    @staticmethod
    async def _writer(ws: Any, queue: asyncio.Queue[str]) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            while True:
                await ws.send(await queue.get())
        except ConnectionClosed:
            pass

    def _broadcast(self, message: str) -> None:
        self._done += 1
        for ws, queue in list(self._clients.items()):
            try:
                queue.put_nowait(message)
            except asyncio.QueueFull:
                del self._clients[ws]
                self.clients_dropped += 1
                task = asyncio.ensure_future(
                    ws.close(SLOW_CLIENT_CLOSE_CODE, f"too slow: {self.queue_size} frames waiting")
                )
                # the loop keeps only weak references to tasks
                self._closing.add(task)
                task.add_done_callback(self._closing.discard)

    # -- publisher side --------------------------------------------------------
    def _schedule(self, message: str) -> None:
        loop = self._loop
        assert loop is not None
        if self._scheduled - self._done >= self.max_pending:
            self.frames_dropped += 1
            return
        self._scheduled += 1
        try:
            loop.call_soon_threadsafe(self._broadcast, message)
        except BaseException:
            self._scheduled -= 1
            raise

    def _send(self, frame: BodyFrame) -> None:
        if self._thread is None or not self._thread.is_alive():
            raise RuntimeError("WebSocket server thread is not running")
        if not self._clients:
            return  # nobody listening: skip the encoding
        self._schedule(frame_to_json(frame))

    def publish_correction(self, correction) -> None:
        """Send a ``bridge+fill`` correction to every client (see the module docstring); nothing when closed."""
        if self._loop is None or not self._clients:
            return
        self._schedule(correction_to_json(correction))

    def _close_transport(self) -> None:
        loop, thread = self._loop, self._thread
        self._loop = self._thread = None
        if loop is None or thread is None:
            return
        try:
            if thread.is_alive():
                future = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
                try:
                    future.result(timeout=self.close_timeout + 1.0)
                except Exception:
                    future.cancel()
                loop.call_soon_threadsafe(loop.stop)
            thread.join(self.close_timeout + 1.0)
        finally:
            self._server = None
            self._clients = {}
            self._port = None
        if thread.is_alive():
            raise TimeoutError("WebSocket server thread did not stop")

    async def _shutdown(self) -> None:
        server = self._server
        if server is None:
            return
        server.close()  # stops listening, closes clients with 1001 (going away)
        try:
            await asyncio.wait_for(server.wait_closed(), self.close_timeout)
        except TimeoutError:
            pass
