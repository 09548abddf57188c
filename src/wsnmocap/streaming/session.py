"""The serve loop: transports → receiver → outputs, recorder and live status, with a clean shutdown.

:class:`Session` wires the existing pieces on one asyncio event loop:

* UDP endpoints (:func:`~.udp.open_udp_receiver`) and serial readers
  (:class:`~.transports.SerialReader`, in their own threads) put datagrams in
  one :class:`~.transports.DatagramQueue`;
* :func:`~.receiver.consume` feeds the :class:`~.receiver.Receiver` from it
  and polls it (reorder timeouts during silence);
* the receiver's listeners: a :class:`~wsnmocap.outputs.AlignedFrameListener`
  (one whole-body frame per sample instant, see :mod:`wsnmocap.outputs.frames`) over a
  :class:`~wsnmocap.outputs.FanOut` of the chosen outputs (LSL, OSC,
  WebSocket), a :class:`~.recorder.Recorder`, the
  :class:`~.status.StatusBoard`, and any extra listener given;
* a ticker (every ``status_interval``, 0.25 s) that renews the status table
  (drawn on the terminal by the live display's own thread, off the loop),
  flushes the recorder once a second (quiet periods included) and ends the
  session after ``duration``.

Stopping (:meth:`Session.request_stop`, thread-safe; SIGINT/SIGTERM when the
loop runs in the main thread; or ``duration``): the transports are closed, the
datagrams already queued are processed, the receiver is flushed (held
packets released, the missing ones declared lost), the recording gets the
final statistics and is closed, the outputs are closed. Every step runs even
if an earlier one failed.

Listening sockets bind 127.0.0.1 unless another ``host`` is given
explicitly.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import gc
import logging
import math
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path


from ..extras import import_extra
from .body import BodyConfig
from .corrections import CorrectionForwarder
from .pinning import SourcePinning
from .receiver import Receiver, consume
from .receiver_group import SharedReceiveLoop
from .recorder import Recorder
from .serve_config import OUTPUT_KEYS, ServeConfig, load_serve_file
from .status import StatusBoard
from .transports import DatagramQueue, SerialReader, open_serial
from .udp import open_udp_receiver
from .warmup import warm_up

__all__ = ["OUTPUT_KEYS", "ServeConfig", "SessionResult", "Session", "load_serve_file", "warm_up", "run_session", "with_strategy"]

log = logging.getLogger(__name__)

@dataclass
class SessionResult:
    """What a finished session reports.

    ``statistics`` is :meth:`Receiver.statistics` after the final flush;
    ``queue_dropped`` datagrams dropped because the receiver fell
    ``queue_size`` behind; ``outputs`` per sink label its counters;
    ``recording`` the file written (or None) and ``recorded_datagrams`` its
    datagram rows; ``recording_error`` why the recording stopped early (disk
    full, write failure; the session went on without it), ``recorder`` its
    counters; ``errors`` what went wrong (empty when clean); ``started``
    False when the session could not open its inputs and outputs.
    """

    statistics: dict
    elapsed: float
    queue_dropped: int = 0
    outputs: dict = field(default_factory=dict)
    recording: Path | None = None
    recorded_datagrams: int = 0
    udp_addresses: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    started: bool = True
    recording_error: str | None = None
    recorder: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "started": self.started,
            "statistics": self.statistics, "elapsed_s": self.elapsed, "queue_dropped": self.queue_dropped,
            "outputs": self.outputs, "recording": str(self.recording) if self.recording else None,
            "recorded_datagrams": self.recorded_datagrams,
            "udp_addresses": [f"{h}:{p}" for h, p in self.udp_addresses], "errors": self.errors,
            "recording_error": self.recording_error, "recorder": self.recorder,
        }


class Session:
    """One serve session (see the module docstring). Build, then ``await run()`` (or :func:`run_session`).

    ``listeners`` are added to the receiver after the built-in ones.
    ``console`` (a :class:`rich.console.Console`) shows the live status
    (default: a console on stderr). ``install_signals`` makes SIGINT and
    SIGTERM request a clean stop when the loop runs in the main thread.

    ``receive_loop`` (a :class:`~.receiver_group.SharedReceiveLoop`) makes
    the session's receiver a member of one receive task shared with the other
    sessions given the same loop (one process serving several bodies: one
    estimator call and one joint call per wake-up for all of them); by
    default the session runs its own :func:`~.receiver.consume`.

    ``ready`` (a :class:`threading.Event`) is set once every input and output
    is open; then :attr:`udp_addresses`, :attr:`receiver`, :attr:`sinks` and
    :attr:`recorder` are in place.
    """

    def __init__(self, config: ServeConfig, *, listeners: Iterable = (), console=None, install_signals: bool = True,
                 receive_loop: SharedReceiveLoop | None = None):
        if not isinstance(config, ServeConfig):
            raise ValueError(f"config must be a ServeConfig, got {type(config).__name__}")
        self.config = config
        self.extra_listeners = list(listeners)
        self.console = console
        self.install_signals = install_signals
        if receive_loop is not None and not isinstance(receive_loop, SharedReceiveLoop):
            raise ValueError(f"receive_loop must be a SharedReceiveLoop or None, got {type(receive_loop).__name__}")
        self.receive_loop = receive_loop
        self.ready = threading.Event()
        self.finished = threading.Event()
        self.udp_addresses: list[tuple[str, int]] = []
        #: Effective receive buffer of each UDP endpoint (bytes, as the kernel reports it).
        self.receive_buffers: list[int] = []
        self.receiver: Receiver | None = None
        #: The source pins in front of the receiver (:mod:`.pinning`).
        self.pinning: SourcePinning | None = None
        self.recorder: Recorder | None = None
        self.outputs = None
        self._frames = None
        self.sinks: dict = {}
        self.board: StatusBoard | None = None
        self.queue: DatagramQueue | None = None
        self.warm_up_seconds = 0.0
        self.started = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._stop_requested = False
        self._udp: list = []
        self._serial: list[SerialReader] = []
        self._t_start = 0.0
        self._status_view = None  # the latest status table, drawn by the live display's thread

    # -- control -------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the session to end cleanly; safe from any thread and from signal handlers."""
        self._stop_requested = True
        loop, ev = self._loop, self._stop
        if loop is None or ev is None:
            return
        try:
            if threading.current_thread() is threading.main_thread() and _running_loop() is loop:
                ev.set()
            else:
                loop.call_soon_threadsafe(ev.set)
        except RuntimeError:
            pass  # the loop already closed: the session is over

    # -- wiring ----------------------------------------------------------------
    def _build_sinks(self) -> list:
        from ..outputs import LslSink, OscSink, WebSocketSink

        c = self.config
        sinks = []
        if c.lsl is not None:
            if c.lsl_scope == "machine":
                _lsl_on_this_machine()
            # One whole-body frame per sample instant (AlignedFrameListener): the body's rate.
            self.sinks["lsl"] = LslSink(c.lsl, nominal_rate=c.body.rate)
        if c.osc is not None:
            self.sinks["osc"] = OscSink(c.osc[0], c.osc[1])
        if c.ws is not None:
            self.sinks["ws"] = WebSocketSink(c.host, c.ws, origins=c.ws_origins, max_clients=c.ws_max_clients)
        sinks = list(self.sinks.values())
        return sinks

    def _open_outputs(self) -> list:
        from ..outputs import AlignedFrameListener, FanOut

        sinks = self._build_sinks()
        if not sinks:
            return []
        body = self.config.body
        self.outputs = FanOut(sinks)
        self.outputs.open(list(body.segments), [j.name for j in body.joints])
        failed = [f"output {s.label} could not be opened: {reason}" for s, reason in self.outputs.disabled_sinks]
        if failed:
            # Like a UDP port in use: a session missing an output it was asked for does not start.
            raise OSError("; ".join(failed))
        # time.monotonic and pylsl.local_clock read the same clock on Linux; elsewhere measure the offset.
        offset = 0.0
        if "lsl" in self.sinks and not sys.platform.startswith("linux"):
            pylsl = import_extra("pylsl", "the LSL output (--lsl)")

            offset = pylsl.local_clock() - time.monotonic()
        # Frames wait for a lagging node up to one packet period (nodes' phases) plus the jitter buffer's hold.
        wait = body.samples_per_packet / body.rate + (body.receiver.reorder_timeout or 0.0) + 0.03
        self._frames = AlignedFrameListener(self.outputs, list(body.segments),
                                            [(j.name, j.parent, j.child) for j in body.joints],
                                            rate=body.rate, max_wait=wait, clock_offset=offset)
        # bridge+fill corrections bypass the frames (frames never change): to the sinks that take them (ws).
        takers = CorrectionForwarder(sinks)
        return [self._frames, takers] if takers.sinks else [self._frames]

    def _info(self) -> dict:
        out = {}
        if self.queue is not None and self.queue.dropped:
            out["queue dropped"] = str(self.queue.dropped)
        if self.outputs is not None:
            active = {id(s) for s in self.outputs.active_sinks}
            parts = []
            for name, s in self.sinks.items():
                state = f"{s.frames_sent}" if id(s) in active else "off"
                if name == "ws" and id(s) in active:
                    state += f" ({s.clients} clients)"
                parts.append(f"{name} {state}")
            out["outputs"] = ", ".join(parts)
        rec = self.recorder
        if rec is not None:
            text = f"{rec.path.name} ({rec.flushed_datagrams} flushed"
            text += f", {rec.dropped_datagrams} dropped)" if rec.dropped_datagrams else ")"
            out["recording"] = f"STOPPED: {rec.error} ({text})" if rec.error else text
        return out

    async def _open_inputs(self, loop) -> None:
        c = self.config
        for port in c.udp_ports:
            udp = await open_udp_receiver(None, c.host, port, batch_callback=self.queue.put_many)
            self._udp.append(udp)
            self.udp_addresses.append(tuple(udp.address))
            sock = udp.transport.get_extra_info("socket")
            if c.receive_buffer is not None and sock is not None:
                try:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, c.receive_buffer)
                except OSError as exc:
                    log.warning("cannot set the UDP receive buffer to %d bytes: %s", c.receive_buffer, exc)
            if sock is not None:
                self.receive_buffers.append(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        for url in c.serial:
            port = open_serial(url, c.baudrate)
            self._serial.append(SerialReader(port, self.queue.put_threadsafe, framing=c.framing, name=url).start())

    def _add_listeners(self, rx: Receiver, pins: SourcePinning) -> None:
        """Outputs (through the frame aligner), the recorder, the status board and the extra listeners, in that order."""
        c = self.config
        listeners = self._open_outputs()
        if c.record is not None:
            self.recorder = Recorder(
                c.record, c.body, metadata={"source": "wsnmocap serve", **c.metadata},
                flush_interval=c.flush_interval, auto_flush_after=2 * c.flush_interval,
                # The snapshots every 10 s leave out the latency percentiles (a 0.1 s stall at 200 nodes);
                # the final statistics at close have them.
                overwrite=c.overwrite, statistics=functools.partial(pins.statistics, latency=False),
                background=c.record_writer, min_free_bytes=c.record_reserve,
            )
            listeners.append(self.recorder)
        if c.status:
            self.board = StatusBoard(rx, info=self._info)
            listeners.append(self.board)
        for lis in listeners + self.extra_listeners:
            rx.add_listener(lis)

    def _install_signal_handlers(self, loop) -> list:
        if not self.install_signals or threading.current_thread() is not threading.main_thread():
            return []
        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        return installed

    # -- the loop ----------------------------------------------------------------
    async def run(self) -> SessionResult:
        """Run until stopped; return the final :class:`SessionResult`."""
        c = self.config
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._stop = asyncio.Event()
        if self._stop_requested:
            self._stop.set()
        errors: list[str] = []
        installed: list = []
        live = None
        consume_stop = asyncio.Event()
        consumer = None
        try:
            self.warm_up_seconds = warm_up(c.body)
            self.receiver = rx = Receiver(c.body)
            # Every datagram goes through the source pins before the receiver (docs/wire-format.md, threat model).
            self.pinning = pins = SourcePinning(rx)
            # Inputs first (a port in use fails before any file or output is created); what arrives
            # meanwhile waits in the queue until the receive loop starts.
            self.queue = DatagramQueue(c.queue_size, loop=loop)
            await self._open_inputs(loop)
            self._add_listeners(rx, pins)
            installed = self._install_signal_handlers(loop)
            if self.board is not None:
                from rich.console import Console
                from rich.live import Live

                console = self.console or Console(stderr=True)
                # The loop only builds the table (a few ms); drawing it (≈ 40 ms of rich at 24 rows) is done by
                # Live's own refresh thread, which reads the latest one without a lock the loop could wait on.
                self._status_view = self.board.render()
                live = Live(console=console, get_renderable=lambda: self._status_view, auto_refresh=True,
                            refresh_per_second=1.0 / c.status_interval, transient=False)
                live.start()
            self._t_start = time.monotonic()
            self.started = True
            _freeze_start_up_objects()
            self.ready.set()
            if self.receive_loop is not None:
                consumer = asyncio.ensure_future(self.receive_loop.serve(self.queue, pins, stop=consume_stop))
            else:
                consumer = asyncio.ensure_future(consume(self.queue, pins, poll_interval=c.poll_interval, stop=consume_stop))
            await self._tick(consumer, live)
        except (OSError, ValueError) as exc:
            # Expected failures (port in use, file exists, serial port missing): the message says it all.
            errors.append(f"session failed: {exc}")
            log.debug("serve session failed: %s", exc)  # reported in SessionResult.errors
        except Exception as exc:
            errors.append(f"session failed: {exc!r}")
            log.exception("serve session failed")
        finally:
            self.ready.set()
            await self._shutdown(consumer, consume_stop, live, installed, errors)
        return self._result(errors)

    async def _tick(self, consumer, live) -> None:
        c = self.config
        last_progress = time.monotonic()
        live_frozen = False
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._stop.wait(), c.status_interval)
            except asyncio.TimeoutError:
                pass
            if consumer.done():
                consumer.result()  # raises what ended the receive loop
                return
            if not live_frozen and self.receiver.stats.datagrams:
                live_frozen = True
                _freeze_live_objects()
            now = time.monotonic()
            if c.duration is not None and now - self._t_start >= c.duration:
                self._stop.set()
            rec = self.recorder
            if rec is not None:
                try:
                    # False is "not due" or "left to the recorder's next listener call" (its phase in the tick:
                    # Recorder.maybe_flush), which hands over on its own, or this ticker's next call if none comes;
                    # nothing is left for the session to do (the shutdown's close writes whatever is collected).
                    rec.maybe_flush(slack=c.status_interval / 2)
                except Exception:
                    log.exception("recording flush failed")
            for r in self._serial:
                if r.error is not None and not getattr(r, "_reported", False):
                    log.error("serial input %s stopped: %s", r.source, r.error)
                    r._reported = True
            if live is not None:
                try:
                    self._status_view = self.board.render()
                except Exception:
                    log.exception("status refresh failed")
            if c.progress and now - last_progress >= 1.0:
                last_progress = now
                s = self.receiver.stats
                flushed = f" flushed={rec.flushed_datagrams}" + (" recording=STOPPED" if rec.error else "") if rec is not None else ""
                print(f"serve: t={now - self._t_start:.1f}s datagrams={s.datagrams} updates={s.segment_updates}{flushed}",
                      file=sys.stderr, flush=True)

    async def _shutdown(self, consumer, consume_stop, live, installed, errors) -> None:
        loop = self._loop
        for sig in installed:
            try:
                loop.remove_signal_handler(sig)
            except Exception:
                pass
        for udp in self._udp:
            try:
                udp.close()
            except Exception as exc:
                errors.append(f"closing UDP: {exc!r}")
        for r in self._serial:
            try:
                r.stop()
                r.port.close()
            except Exception as exc:
                errors.append(f"closing serial {r.source}: {exc!r}")
        rx = self.receiver
        if consumer is not None:
            # Let the receive loop take what is already queued, then stop it (it flushes the receiver).
            deadline = time.monotonic() + 2.0
            while not consumer.done() and self.queue.qsize() and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            consume_stop.set()
            try:
                await asyncio.wait_for(consumer, 5.0)
            except Exception as exc:
                errors.append(f"receive loop: {exc!r}")
        if rx is not None:
            try:
                while self.queue is not None and (d := self.queue.get_nowait()) is not None:
                    self.pinning.feed_datagram(d)
                rx.flush()
                if self._frames is not None:
                    self._frames.flush()  # the last frames, which waited for nodes that will not send again
            except Exception as exc:
                errors.append(f"final flush: {exc!r}")
        if live is not None:
            try:
                self._status_view = self.board.render()
                live.stop()  # draws the final table once more
            except Exception as exc:
                errors.append(f"status: {exc!r}")
        if self.recorder is not None:
            try:
                self.recorder.close(self.pinning.statistics() if rx is not None else None)
            except Exception as exc:
                errors.append(f"closing the recording: {exc!r}")
                log.exception("closing the recording failed")
            if self.recorder.error:
                errors.append(self.recorder.error)
        if self.outputs is not None:
            try:
                self.outputs.close()
            except Exception as exc:
                errors.append(f"closing outputs: {exc!r}")
        if self.started:
            gc.unfreeze()
        self.finished.set()

    def _result(self, errors) -> SessionResult:
        rx = self.receiver
        outputs = {}
        if self.outputs is not None:
            disabled = {id(s): r for s, r in self.outputs.disabled_sinks}
            for name, s in self.sinks.items():
                outputs[name] = {"label": s.label, "frames_sent": s.frames_sent, "errors": s.errors,
                                 "disabled": disabled.get(id(s))}
        rec = self.recorder
        return SessionResult(
            statistics=self.pinning.statistics() if rx is not None else {},
            elapsed=time.monotonic() - self._t_start if self._t_start else 0.0,
            queue_dropped=self.queue.dropped if self.queue is not None else 0,
            outputs=outputs,
            recording=rec.path if rec is not None else None,
            recorded_datagrams=rec.flushed_datagrams if rec is not None else 0,
            recording_error=rec.error if rec is not None else None,
            recorder=rec.counters() if rec is not None else {},
            udp_addresses=list(self.udp_addresses),
            errors=list(errors),
            started=self.started,
        )


def _freeze_start_up_objects() -> None:
    """Collect once, then move every object alive now (modules, compiled kernels, estimators, the body) out of the GC's view.

    A full collection walks every tracked object: with a few hundred nodes'
    receiver, estimators and numba's dispatchers that stalled the loop for
    0.1-0.3 s every few tens of seconds (benchmarks/soak.py). Frozen
    objects are not walked; the session's own garbage is collected as
    before. :meth:`Session._shutdown` unfreezes them.
    """
    gc.collect()
    gc.freeze()


def _freeze_live_objects() -> None:
    """Once datagrams flow, move what the first wake-ups built out of the GC's view too (no collection: O(1)).

    A shared receive loop builds its group (every member's channels and
    banks) at its first wake-up, after :func:`_freeze_start_up_objects`;
    left in the collector's view, each full collection walked it
    (``benchmarks/realtime.py --trace`` at 2,000 nodes: gen2 pauses up to
    0.1 s on a loaded machine). Garbage alive at this moment stays (refcounts
    still free it; only cycles among it are kept).
    """
    gc.freeze()


_LSL_CONFIG_DIR: list[str] = []


def _lsl_on_this_machine() -> None:
    """Point liblsl at the machine-only configuration (once per process; it reads it at its first use)."""
    import os
    import tempfile

    from ..outputs import LOCAL_ONLY_CONFIG, use_local_only_config

    current = os.environ.get("LSLAPICFG")
    try:
        if current and Path(current).read_text(encoding="utf-8") == LOCAL_ONLY_CONFIG:
            return  # already machine-only (a test session, or a second session in this process)
    except OSError:
        pass
    if not _LSL_CONFIG_DIR:
        _LSL_CONFIG_DIR.append(tempfile.mkdtemp(prefix="wsnmocap-lsl-"))
        use_local_only_config(_LSL_CONFIG_DIR[0])


def _running_loop():
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None


def run_session(config: ServeConfig, **kwargs) -> SessionResult:
    """Run a :class:`Session` to its end on a new event loop (blocking); keyword arguments go to :class:`Session`."""
    return asyncio.run(Session(config, **kwargs).run())


def with_strategy(body: BodyConfig, strategy: str | None = None, filter: str | None = None) -> BodyConfig:
    """``body`` with every node's estimator strategy (and/or filter) replaced."""
    if strategy is None and filter is None:
        return body
    nodes = []
    for n in body.nodes:
        changes = {}
        if strategy is not None:
            changes["strategy"] = strategy
        if filter is not None and filter != n.estimator.filter:
            changes["filter"] = filter
            changes["filter_options"] = {}
        nodes.append(dataclasses.replace(n, estimator=dataclasses.replace(n.estimator, **changes)))
    return dataclasses.replace(body, nodes=tuple(nodes))
