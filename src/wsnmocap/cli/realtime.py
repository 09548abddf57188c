"""``wsnmocap emulate`` (virtual nodes sending over UDP) and ``wsnmocap serve`` (the live receiver).

Thin by design: the work is in :mod:`wsnmocap.streaming.emulator`,
:mod:`wsnmocap.streaming.session` and :mod:`wsnmocap.streaming.status`; this
module parses options and prints. ``python -m wsnmocap.cli.realtime`` runs
both commands without the main ``wsnmocap`` group.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from ..arrays import json_default_or_str
from ._common import CONTEXT as _CONTEXT

__all__ = ["emulate_command", "serve_command", "warmup_command", "EXIT_RECORDING_FAILED"]

#: Exit code of ``serve`` when the only thing that went wrong is the recording (it stopped, e.g. disk full).
EXIT_RECORDING_FAILED = 3


def _body(path):
    from ..streaming import BodyConfigError, arm_body

    if path is None:
        return arm_body(), {}
    from ..streaming.session import load_serve_file

    try:
        return load_serve_file(path)
    except BodyConfigError as exc:
        raise click.BadParameter(str(exc), param_hint="--body") from None


def _dump(obj) -> str:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(obj), default=json_default_or_str)


def _console():
    from rich.console import Console

    # Piped output gets a wide fixed width rather than rich's 80 columns.
    return Console() if sys.stdout.isatty() else Console(width=160)


# ------------------------------------------------------------------ emulate
@click.command("emulate", context_settings=_CONTEXT)
@click.option("--body", "body_file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Body configuration (TOML, see docs/body-arm.toml) [default: the two-node arm, ids 1 and 2].")
@click.option("--source", default="sim", show_default=True, metavar="SOURCE",
              help="What the nodes send: 'sim' (simulated arm, random motion; also sim:extension, sim:elbow), "
                   "'broad:TRIAL' (a BROAD trial resampled to the body's rate) or FILE (a wsnmocap recording "
                   "or a BROAD-format .hdf5 file).")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Seconds of source to send [default: 20 for sim, the whole file otherwise].")
@click.option("--speed", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="Playback speed: 1 is real time, 10 ten times faster (the receiver's real-time checks, e.g. "
                   "jump_tolerance, see sample time run faster than wall time).")
@click.option("--loss", "losses", multiple=True, metavar="[NODE=]PROFILE",
              help="Loss profile of every node, or of one node (segment name or id) with NODE=PROFILE; "
                   "repeatable, e.g. --loss humerus=ge:p=0.028,r=0.25 --loss forearm=none. [default: none]")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the loss draws (per node), duplicates, corruption and the simulation.")
@click.option("--host", default="127.0.0.1", show_default=True, help="Where to send the UDP datagrams.")
@click.option("--port", type=click.IntRange(1, 65535), default=5005, show_default=True, help="UDP port of the receiver.")
@click.option("--serial", "serial_url", default=None, metavar="URL",
              help="Send COBS-framed packets to this serial port or pyserial URL instead of UDP.")
@click.option("--duplicate", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Probability that a packet is sent twice (a retransmission whose ACK was lost).")
@click.option("--corrupt", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Probability that a packet is sent with one reading bit flipped (a CRC error).")
@click.option("--seq0", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="First sequence number of every node (65530 exercises the wrap to 0).")
@click.option("--json", "as_json", is_flag=True, help="Print the per-node counts as one JSON object.")
@click.option("--format", "packet_format", type=click.Choice(["v1", "v2"]), default=None,
              help="Wire format: v1 (raw samples) or v2 (the node's own integrated orientation and its history; "
                   "docs/wire-format.md) [default: the body file's [wire] format, else v1].")
def emulate_command(body_file, source, duration, speed, losses, seed, host, port, serial_url, duplicate, corrupt, seq0,
                    packet_format, as_json):
    """Replay a recording or a simulation as N virtual nodes sending packets in real time.

    Each node of the body sends its packets (the 116-byte wire format) every
    P / rate seconds (0.12 s at 50 Hz) on absolute deadlines, its radio
    dropping the packets its seeded loss model drops. Prints, per node, the
    packets sent and dropped, which the receiver's statistics should match
    (its 'lost' equals the 'lost between' column: losses before a node's
    first or after its last delivered packet are invisible to it).
    """
    from ..streaming.emulator import Emulator, load_source, parse_loss_options

    body, _ = _body(body_file)
    try:
        models = parse_loss_options(losses, body)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--loss") from None
    try:
        signals = load_source(source, body, duration=duration, seed=seed)
    except (ValueError, FileNotFoundError) as exc:
        raise click.BadParameter(str(exc), param_hint="--source") from None
    emu = Emulator(body, signals, loss=models, seed=seed, speed=speed, duplicate=duplicate, corrupt=corrupt, seq0=seq0,
                   packet_format=packet_format or body.wire_format)
    sender, close, where = _open_sender(serial_url, host, port)
    if not as_json:
        click.echo(f"emulate: {len(emu.plans)} node(s) → {where}, {emu.n_packets} packets each, "
                   f"{emu.duration:.1f} s at speed {speed:g}", err=True)
    import threading

    stop = threading.Event()
    try:
        result = emu.run(sender.send, stop=stop)
    except KeyboardInterrupt:
        stop.set()
        raise click.Abort() from None
    finally:
        close()
    if as_json:
        click.echo(_dump(result.as_dict()))
    else:
        _print_emulation(result)
    return result


def _open_sender(serial_url, host: str, port: int):
    """(sender with ``send(bytes)``, its close function, where it sends) for ``--serial`` or UDP."""
    from ..streaming.transports import SerialSender, open_serial
    from ..streaming.udp import UdpSender

    if serial_url is not None:
        try:
            port_ = open_serial(serial_url)
        except Exception as exc:
            raise click.ClickException(f"cannot open serial port {serial_url!r}: {exc}") from None
        return SerialSender(port_), port_.close, f"serial {serial_url}"
    udp = UdpSender(host, port)
    return udp, udp.close, f"udp://{host}:{port}"


def _print_emulation(result) -> None:
    from rich.table import Table

    t = Table(title=f"emulator: {result.sent} datagrams in {result.elapsed:.2f} s (latest send {1e3 * result.late_max:.1f} ms behind)")
    for c in ("node", "segment", "profile", "packets", "sent", "dropped", "loss", "corrupted", "duplicates", "lost between"):
        t.add_column(c, justify="left" if c in ("segment", "profile") else "right")
    for n in result.nodes.values():
        rate = "–" if not n.packets else f"{100 * n.loss_rate:.1f}%"
        t.add_row(str(n.node_id), n.segment, n.profile, str(n.packets), str(n.sent), str(n.dropped), rate,
                  str(n.corrupted), str(n.duplicates), str(n.lost_between))
    _console().print(t)


# ------------------------------------------------------------------ serve
def _host_port(ctx, param, value):
    if value is None:
        return None
    from ..streaming.serve_config import parse_host_port

    try:
        return parse_host_port(value, param.opts[0])
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from None


@click.command("serve", context_settings=_CONTEXT)
@click.option("--body", "body_file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Body configuration (TOML, see docs/body-arm.toml); an optional [outputs] table (udp, host, "
                   "serial, framing, baudrate, lsl, osc, ws, record) chooses outputs, flags override it "
                   "[default: the two-node arm].")
@click.option("--udp", "udp_ports", type=click.IntRange(0, 65535), multiple=True, metavar="PORT",
              help="Listen for packets on this UDP port (repeatable; 0 picks a free one) [default: 5005 unless "
                   "--serial is given].")
@click.option("--host", default=None, metavar="ADDRESS",
              help="Address the UDP and WebSocket servers bind [default: 127.0.0.1, this machine only]. Anything "
                   "else (e.g. 0.0.0.0) lets other machines send packets and read frames, and prints a warning.")
@click.option("--serial", "serial_urls", multiple=True, metavar="URL",
              help="Read COBS/SLIP-framed packets from this serial port or pyserial URL (repeatable).")
@click.option("--framing", type=click.Choice(["cobs", "slip"]), default=None, help="Serial framing [default: cobs].")
@click.option("--baud", "baudrate", type=click.IntRange(min=1), default=None, help="Serial baud rate [default: 115200].")
@click.option("--lsl", "lsl", is_flag=False, flag_value="wsnmocap", default=None, metavar="[NAME]",
              help="Publish LSL streams NAME-segments and NAME-joints [NAME default: wsnmocap], discoverable on "
                   "this machine only (no multicast; liblsl's data port has no bind address: a firewall keeps it "
                   "local).")
@click.option("--lsl-network", "lsl_network", is_flag=True,
              help="Let LSL use liblsl's own configuration (LSLAPICFG, lsl_api.cfg): discoverable on the network.")
@click.option("--osc", callback=_host_port, default=None, metavar="HOST:PORT", help="Send OSC bundles to HOST:PORT.")
@click.option("--ws", "ws_port", type=click.IntRange(0, 65535), default=None, metavar="PORT",
              help="Serve JSON frames to WebSocket clients on PORT (bound to --host), to pages of this machine "
                   "(Origin localhost/127.0.0.1/[::1]) and non-browser clients only.")
@click.option("--ws-origin", "ws_origins", multiple=True, metavar="ORIGIN",
              help="Also accept WebSocket clients whose pages come from ORIGIN, e.g. http://viewer.lab:8000 "
                   "(repeatable).")
@click.option("--ws-max-clients", type=click.IntRange(1, 10000), default=16, show_default=True,
              help="WebSocket clients served at once; more are refused.")
@click.option("--view", "view_port", type=click.IntRange(0, 65535), default=None, metavar="PORT",
              help="Serve the live 3-D view (a page: body, link per node, joint chart) on http://HOST:PORT/.")
@click.option("--record", type=click.Path(dir_okay=False, path_type=Path), default=None, metavar="FILE.h5",
              help="Record every datagram, the estimates and the statistics (HDF5, flushed every second).")
@click.option("--overwrite", is_flag=True, help="Replace an existing --record file.")
@click.option("--record-reserve", type=click.IntRange(min=0), default=4 << 20, show_default=True, metavar="BYTES",
              help="Free space to keep on the recording's disk: below it the recording stops (the session goes on, "
                   "exit code 3).")
@click.option("--strategy", default=None, metavar="NAME",
              help="Recovery strategy of every node, overriding the body file (e.g. slerp, hold, interp+slerp).")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds [default: run until Ctrl-C / SIGTERM].")
@click.option("--no-status", "no_status", is_flag=True,
              help="No live status table (non-interactive runs; also off when stderr is not a terminal).")
@click.option("--progress", is_flag=True, help="Print one progress line per second to stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print the final statistics as one JSON object instead of a table.")
def serve_command(body_file, udp_ports, host, serial_urls, framing, baudrate, lsl, lsl_network, osc, ws_port,
                  ws_origins, ws_max_clients, view_port, record, overwrite, record_reserve, strategy, duration, no_status,
                  progress,
                  as_json):
    """Receive packets, estimate orientations and joint angles live, publish and record them.

    Everything listens on this machine only unless asked otherwise: UDP and
    WebSocket servers bind 127.0.0.1 (--host), LSL streams are discoverable
    on this machine (--lsl-network), WebSocket clients must come from pages
    of this machine (--ws-origin). A recording that cannot be written (disk
    full) stops on its own while the session keeps publishing; the exit code
    is then 3.

    Shows a live status table (about 4 refreshes a second): per node the
    loss rate, the current λ, a burst histogram, latency p50/p99,
    duplicates, reordered packets and CRC errors. Ctrl-C (SIGINT) or SIGTERM
    ends the session cleanly: queued packets are processed, the recording is
    closed with the final statistics, and those are printed.
    """
    config = _serve_config(body_file, udp_ports, host, serial_urls, framing, baudrate, lsl, lsl_network, osc, ws_port,
                           ws_origins, ws_max_clients, record, overwrite, record_reserve, strategy, duration, no_status,
                           progress)
    result = _run_serve(config, view_port)
    _print_result(result, as_json)
    if result.errors:
        for e in result.errors:
            click.echo(f"serve: {e}", err=True)
        raise SystemExit(EXIT_RECORDING_FAILED if result.recording_error and len(result.errors) == 1 else 1)
    return result


def _serve_config(body_file, udp_ports, host, serial_urls, framing, baudrate, lsl, lsl_network, osc, ws_port,
                  ws_origins, ws_max_clients, record, overwrite, record_reserve, strategy, duration, no_status, progress):
    from ..streaming.session import ServeConfig, with_strategy

    body, file_kw = _body(body_file)
    try:
        body = with_strategy(body, strategy)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--strategy") from None
    kw = dict(file_kw)
    if udp_ports:
        kw["udp_ports"] = tuple(udp_ports)
    if serial_urls:
        kw["serial"] = tuple(serial_urls)
        if not udp_ports and "udp_ports" not in file_kw:
            kw["udp_ports"] = ()
    for k, v in (("host", host), ("framing", framing), ("baudrate", baudrate), ("lsl", lsl), ("osc", osc),
                 ("ws", ws_port), ("record", record)):
        if v is not None:
            kw[k] = v
    status = not no_status and sys.stderr.isatty()
    try:
        config = ServeConfig(body=body, overwrite=overwrite, duration=duration, status=status, progress=progress,
                             lsl_scope="network" if lsl_network else "machine", ws_origins=tuple(ws_origins),
                             ws_max_clients=ws_max_clients, record_reserve=record_reserve,
                             metadata={"command": " ".join(sys.argv)}, **kw)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    from ..streaming.serve_config import is_loopback

    if not is_loopback(config.host):
        click.echo(f"serve: WARNING: --host {config.host} listens beyond this machine: anyone who can reach it may "
                   "send packets (spoofing nodes, see docs/wire-format.md) and read the WebSocket frames", err=True)
    if config.record is not None and config.record.exists() and not overwrite:
        raise click.BadParameter(f"{config.record} exists; pass --overwrite to replace it", param_hint="--record")
    return config


def _run_serve(config, view_port=None):
    import asyncio

    from ..streaming.session import Session

    view = None
    if view_port is not None:
        from .view import start_live_view

        try:
            view = start_live_view(config.body, view_port, config.host)
        except OSError as exc:
            raise click.ClickException(f"--view: cannot listen on {config.host}:{view_port}: {exc}") from None
    session = Session(config, listeners=[view[1]] if view else [])

    async def main():
        task = asyncio.ensure_future(session.run())
        while not session.ready.is_set() and not task.done():
            await asyncio.sleep(0.01)
        if session.udp_addresses:
            click.echo("serve: listening on " + ", ".join(f"udp://{h}:{p}" for h, p in session.udp_addresses), err=True)
        ws = session.sinks.get("ws")
        if ws is not None and ws.is_open:
            click.echo(f"serve: WebSocket frames on {ws.url}", err=True)
        if view is not None and session.receiver is not None:
            view[1].statistics = session.receiver.statistics
            click.echo(f"serve: 3-D view on {view[0].url}", err=True)
        lsl_sink = session.sinks.get("lsl")
        if lsl_sink is not None and lsl_sink.is_open:
            click.echo(f"serve: LSL streams {lsl_sink.segments_stream_name}, {lsl_sink.joints_stream_name}", err=True)
        return await task

    try:
        result = asyncio.run(main())
    except KeyboardInterrupt:
        # Only reached when the loop could not install its own handler.
        raise click.Abort() from None
    finally:
        if view is not None:
            view[0].close()
    if not result.started:
        raise click.ClickException("; ".join(result.errors) or "the session could not start")
    return result


def _print_result(result, as_json: bool) -> None:
    if as_json:
        click.echo(_dump(result.as_dict()))
    else:
        from ..streaming.status import statistics_table

        console = _console()
        console.print(statistics_table(result.statistics))
        extra = [f"{result.elapsed:.1f} s"]
        if result.queue_dropped:
            extra.append(f"{result.queue_dropped} datagrams dropped (receiver behind)")
        for name, o in result.outputs.items():
            extra.append(f"{name}: {o['frames_sent']} frames" + (f" (disabled: {o['disabled']})" if o["disabled"] else ""))
        if result.recording is not None:
            extra.append(f"recording {result.recording} ({result.recorded_datagrams} datagrams)")
        if result.recording_error:
            extra.append(f"recording STOPPED: {result.recording_error}")
        console.print("  │  ".join(extra))


# ------------------------------------------------------------------ warmup
@click.command("warmup", context_settings=_CONTEXT)
@click.option("--body", "body_file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Body or serve TOML file whose receive path to compile [default: the built-in arm].")
def warmup_command(body_file):
    """Compile every kernel a `serve` of this body calls into numba's cache, then exit.

    `serve` does the same before it listens, so nothing is lost either way; run this once
    after installing (or after an upgrade) and the first `serve` starts listening in seconds
    instead of waiting for the compiler. Nothing listens and nothing is sent.
    """
    from ..streaming.warmup import warm_up

    body, _ = _body(body_file)
    seconds = warm_up(body)
    click.echo(f"receive path of {len(body.nodes)} node(s) compiled or loaded from numba's cache in {seconds:.1f} s")


@click.group(context_settings=_CONTEXT)
def _main():
    """The real-time commands (``python -m wsnmocap.cli.realtime``)."""


_main.add_command(emulate_command)
_main.add_command(serve_command)
_main.add_command(warmup_command)

if __name__ == "__main__":
    _main()
