"""``wsnmocap view RECORDING.h5`` (replay in the browser) and the live page behind ``serve --view PORT``.

The page and its feed are :mod:`wsnmocap.view`; this module parses options,
starts the server and prints where it listens.
"""

from __future__ import annotations

import threading
from pathlib import Path

import click

from ._common import CONTEXT as _CONTEXT

__all__ = ["view_command", "start_live_view"]


def start_live_view(body, port: int, host: str = "127.0.0.1"):
    """Start the page for a live session of ``body``: returns ``(server, feed)``.

    Add ``feed`` to the session's listeners and set ``feed.statistics`` to the
    receiver's ``statistics`` once it exists; close ``server`` at the end.
    """
    from ..view import LiveFeed, ViewServer, body_layout

    holder: dict = {}
    server = ViewServer(host, port, hello=lambda: holder["feed"].hello())
    feed = LiveFeed(server, body_layout(body))
    holder["feed"] = feed
    server.start()
    return server, feed


@click.command("view", context_settings=_CONTEXT)
@click.argument("recording", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--port", type=click.IntRange(0, 65535), default=8780, show_default=True,
              help="HTTP/WebSocket port of the page (0 picks a free one).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to bind (127.0.0.1: this machine only; other interfaces only when named here).")
@click.option("--speed", type=click.FloatRange(0.1, 16), default=1.0, show_default=True, help="Initial replay speed.")
@click.option("--paused", is_flag=True, help="Wait at the beginning for the page's play button.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop serving after this many seconds [default: until Ctrl-C].")
def view_command(recording, port, host, speed, paused, duration):
    """Replay RECORDING (written by `serve --record`) in the browser page: 3-D body, link panel, joint chart.

    Open the printed address; playing starts when the first page connects
    (--paused: on its play button). The page has pause, seek and speed controls.
    """
    from ..io import read_recording
    from ..streaming.corrections import read_corrections
    from ..view import Replay, ViewServer

    try:
        rec = read_recording(recording)
        replay = Replay(rec, speed=speed, corrections=read_corrections(recording))
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="RECORDING") from None
    replay.paused = True  # until the first page connects: opening the page late must not find the replay over
    first = [True]

    def on_connect(send):
        if first[0]:
            first[0] = False
            replay.paused = paused
        send([replay.state(), *replay.rows_between(replay.position - replay.window, replay.position), replay.status()])

    server = ViewServer(host, port, hello=replay.hello, on_command=replay.command, on_connect=on_connect)
    try:
        server.start()
    except OSError as exc:
        raise click.ClickException(f"cannot listen on {host}:{port}: {exc}") from None
    replay.server = server
    import asyncio

    asyncio.run_coroutine_threadsafe(replay.play(), server.loop)  # cancelled when the server closes
    click.echo(f"view: {rec.path} ({replay.duration:.1f} s, {len(replay.tracks)} nodes) on {server.url}", err=True)
    stop = threading.Event()
    try:
        while not stop.wait(duration if duration is not None else 3600) and duration is None:
            pass
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


if __name__ == "__main__":
    view_command()
