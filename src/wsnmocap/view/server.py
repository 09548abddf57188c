"""One port for the page and its feed: static files over HTTP, JSON messages over a WebSocket.

``GET /`` serves ``static/index.html`` (and ``/view.js``, ``/view.css``):
package data, so the page works with no network. ``/feed`` upgrades to a
WebSocket: on connect the client gets the ``hello`` message (the layout, see
:mod:`.layout`) and whatever the owner queued since; afterwards every
:meth:`ViewServer.publish` call reaches every client as one text message, a
JSON array of messages (``docs/view.md``); what is published while the loop
is busy is sent together. Every text ends with a ``sent`` message stamped
with the server's epoch clock as it goes to the socket (:func:`stamp_sent`).

The server runs its own asyncio loop in a daemon thread, so a synchronous
receiver thread can publish without waiting. Each client has a bounded queue;
when it is full (a page that stopped reading), new messages for that client
are dropped and counted in ``messages_dropped``: the page only draws the
latest state, and a frozen tab must never slow the session.

Binds 127.0.0.1 unless told otherwise. A browser page on another site may
open a WebSocket to localhost, so the upgrade is refused (HTTP 403) when the
``Origin`` header names any origin but this server's own (clients that send
no ``Origin``, i.e. not browsers, are let in).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable
from importlib import resources
from typing import Any

from ..extras import import_extra
from ..outputs.loop_thread import run_event_loop

__all__ = ["ViewServer", "FEED_PATH", "STATIC_FILES", "encode_messages", "stamp_sent"]

#: Path of the WebSocket feed.
FEED_PATH = "/feed"
#: URL path → (package file, content type) of everything the page needs.
STATIC_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/view.js": ("view.js", "text/javascript; charset=utf-8"),
    "/view.css": ("view.css", "text/css; charset=utf-8"),
}


def _static(name: str) -> bytes:
    return resources.files(__package__).joinpath("static", name).read_bytes()


def encode_messages(messages: list[dict]) -> str:
    """The text of one feed message: a strict-JSON array (no NaN: the producers put ``null`` there)."""
    return json.dumps(messages, allow_nan=False, separators=(",", ":"))


def stamp_sent(text: str, wall: float) -> str:
    """``text`` (an encoded, non-empty message array) with a last ``{"type": "sent", "wall": wall}`` message.

    ``wall`` is the server's epoch clock (s) as the text goes to the socket;
    the page measures the delivery (socket to its message handler) against
    it. Appended to the encoded text so that one encoding serves every client.
    """
    if not (text.startswith("[") and text.endswith("]") and len(text) > 2):
        raise ValueError("stamp_sent: text must be a non-empty JSON array")
    return f'{text[:-1]},{{"type":"sent","wall":{float(wall)!r}}}]'


class ViewServer:
    """Serve the page and its feed on ``host:port`` (0 picks a free port; read :attr:`port`).

    ``hello`` returns the first message a new client gets (a dict with
    ``"type": "hello"``); ``on_command`` (optional) is called on the server
    loop with each JSON object a client sends (replay controls); ``on_connect``
    (optional) is called on the loop after a client got its hello, with a
    function that sends a list of messages to that client only.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, hello: Callable[[], dict],
                 on_command: Callable[[dict], None] | None = None,
                 on_connect: Callable[[Callable[[list], None]], None] | None = None,
                 queue_size: int = 512, start_timeout: float = 5.0) -> None:
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be a non-empty string, got {host!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port < 65536:
            raise ValueError(f"port must be an integer in 0..65535, got {port!r}")
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f"queue_size must be an integer >= 1, got {queue_size!r}")
        self.host, self.requested_port, self.queue_size = host, port, queue_size
        self.start_timeout = float(start_timeout)
        self._hello, self._on_command, self._on_connect = hello, on_command, on_connect
        self._static = {path: (_static(name), kind) for path, (name, kind) in STATIC_FILES.items()}
        self.messages_sent = 0
        self.messages_dropped = 0
        self.origins_refused = 0
        self.command_errors = 0
        self._clients: dict[Any, asyncio.Queue[str]] = {}
        self._pending: list[dict] = []
        self._pending_lock = threading.Lock()
        self._flush_scheduled = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._port: int | None = None

    # -- addresses -------------------------------------------------------------
    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("ViewServer is not running: call start()")
        return self._port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def clients(self) -> int:
        return len(self._clients)

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise RuntimeError("ViewServer is not running: call start()")
        return self._loop

    def _own_origins(self) -> set[str]:
        hosts = {self.host, "127.0.0.1", "localhost"} if self.host in ("127.0.0.1", "localhost") else {self.host}
        return {f"http://{h}:{self._port}" for h in hosts}

    # -- life cycle ------------------------------------------------------------
    def start(self) -> "ViewServer":
        """Bind and start serving; returns ``self``. Raises ``OSError`` if the port is taken."""
        if self._thread is not None:
            raise RuntimeError("ViewServer is already running")
        loop = asyncio.new_event_loop()
        ready = threading.Event()
        failure: list[BaseException] = []
        thread = threading.Thread(target=self._run, args=(loop, ready, failure), name="wsnmocap-view", daemon=True)
        thread.start()
        if not ready.wait(self.start_timeout):
            loop.call_soon_threadsafe(loop.stop)
            raise TimeoutError(f"view server on {self.host}:{self.requested_port} did not start in {self.start_timeout} s")
        if failure:
            thread.join(2.0)
            raise failure[0]
        self._loop, self._thread = loop, thread
        return self

    def close(self) -> None:
        """Close every client (going away) and stop the loop. Safe to call twice."""
        loop, thread = self._loop, self._thread
        self._loop = self._thread = None
        if loop is None or thread is None:
            return
        if thread.is_alive():
            fut = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
            try:
                fut.result(timeout=3.0)
            except Exception:
                fut.cancel()
            loop.call_soon_threadsafe(loop.stop)
        thread.join(3.0)
        self._port = None

    def __enter__(self) -> "ViewServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self, loop: asyncio.AbstractEventLoop, ready: threading.Event, failure: list) -> None:
        run_event_loop(loop, self._start, ready, failure)

    async def _start(self) -> None:
        serve = import_extra("websockets.asyncio.server", "the live 3-D view").serve

        self._server = await serve(self._handler, self.host, self.requested_port, process_request=self._http,
                                   compression=None, max_size=2**16, close_timeout=1.0)
        self._port = self._server.sockets[0].getsockname()[1]

    async def _shutdown(self) -> None:
        if self._server is not None:
            self._server.close()
            try:
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
            except TimeoutError:
                pass

    # -- HTTP ------------------------------------------------------------------
    def _http(self, connection: Any, request: Any) -> Any:
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = request.path.split("?", 1)[0]
        if path == FEED_PATH:
            origin = request.headers.get("Origin")
            if origin is not None and origin not in self._own_origins():
                self.origins_refused += 1
                return connection.respond(403, f"origin {origin} may not read this feed\n")
            return None  # go on with the WebSocket handshake
        if path == "/favicon.ico":
            return Response(204, "No Content", Headers([("Content-Length", "0")]), b"")
        if path not in self._static:
            return connection.respond(404, f"{path}: not found\n")
        body, kind = self._static[path]
        headers = Headers([("Content-Type", kind), ("Content-Length", str(len(body))), ("Cache-Control", "no-store")])
        return Response(200, "OK", headers, body)

    # -- WebSocket -------------------------------------------------------------
    async def _handler(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=self.queue_size)
        queue.put_nowait(encode_messages([self._hello()]))
        self._clients[ws] = queue
        if self._on_connect is not None:
            self._on_connect(lambda msgs: self._put(ws, queue, encode_messages(msgs)))
        writer = asyncio.ensure_future(self._writer(ws, queue))
        try:
            async for text in ws:
                self._command(text)
        except ConnectionClosed:
            pass
        finally:
            self._clients.pop(ws, None)
            writer.cancel()
            await asyncio.gather(writer, return_exceptions=True)

    def _command(self, text: Any) -> None:
        if self._on_command is None:
            return
        try:
            cmd = json.loads(text)
            if not isinstance(cmd, dict):
                raise ValueError("a command must be a JSON object")
            self._on_command(cmd)
        except Exception:  # a bad command from a page is counted, never fatal
            self.command_errors += 1

    @staticmethod
    async def _writer(ws: Any, queue: asyncio.Queue[str]) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            while True:
                text = await queue.get()
                await ws.send(stamp_sent(text, time.time()))
        except ConnectionClosed:
            pass

    def _put(self, ws: Any, queue: asyncio.Queue[str], text: str) -> None:
        try:
            queue.put_nowait(text)
        except asyncio.QueueFull:
            self.messages_dropped += 1

    def _broadcast(self, text: str) -> None:
        self.messages_sent += 1
        for ws, queue in list(self._clients.items()):
            self._put(ws, queue, text)

    # -- publishing (any thread) -----------------------------------------------
    def publish(self, messages: list[dict]) -> None:
        """Send ``messages`` (a list of dicts, JSON-compatible, no NaN) to every client, from any thread.

        Messages published while the loop has not sent the previous ones yet
        go out together, in order, as one WebSocket message: under load (100
        nodes: 1,600 updates a second) the page parses fewer, larger texts.
        """
        loop = self._loop
        if loop is None or not messages:
            return
        if not self._clients:
            return  # nobody looking: skip the encoding
        with self._pending_lock:
            self._pending.extend(messages)
            if self._flush_scheduled:
                return
            self._flush_scheduled = True
        loop.call_soon_threadsafe(self._flush)

    def _flush(self) -> None:
        with self._pending_lock:
            batch, self._pending = self._pending, []
            self._flush_scheduled = False
        if batch:
            self._broadcast(encode_messages(batch))

    def wait_for_clients(self, n: int, timeout: float) -> bool:
        """Wait up to ``timeout`` s until at least ``n`` clients are connected."""
        deadline = time.monotonic() + float(timeout)
        while len(self._clients) < n:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True
