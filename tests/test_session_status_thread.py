"""The live status is drawn off the event loop: the loop only builds the table, the live display's thread draws it."""

from __future__ import annotations

import asyncio
import threading

from rich.console import Console

from wsnmocap.streaming import ServeConfig, Session, arm_body


class _ThreadLog:
    """A console file remembering which thread wrote what, and whether the session was already stopping."""

    def __init__(self):
        self.writes: list[tuple[int, bool, str]] = []
        self.session: Session | None = None

    def write(self, text: str) -> int:
        s = self.session
        stopping = s is not None and s._stop is not None and s._stop.is_set()
        self.writes.append((threading.get_ident(), stopping, text))
        return len(text)

    def flush(self) -> None:
        pass


def test_the_status_table_is_drawn_by_another_thread_than_the_loop():
    log = _ThreadLog()
    console = Console(file=log, force_terminal=True, width=200)
    session = Session(ServeConfig(body=arm_body(), udp_ports=(0,), status=True, duration=2.5), console=console,
                      install_signals=False)
    log.session = session
    result = asyncio.run(session.run())  # the loop runs in this thread
    assert result.errors == [] and session.board.renders >= 4
    loop_thread = threading.get_ident()
    tables = [(tid, stopping) for tid, stopping, text in log.writes if "rcvd" in text]
    drawn_elsewhere = [tid for tid, stopping in tables if tid != loop_thread and not stopping]
    assert len(drawn_elsewhere) >= 3  # about 4 a second for 2.5 s
    assert not [tid for tid, stopping in tables if tid == loop_thread and not stopping]  # the loop drew none
    assert any(tid == loop_thread and stopping for tid, stopping in tables)  # the final table, at the stop
