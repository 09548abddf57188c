"""The live status is drawn off the event loop: the loop only builds the table, the live display's thread draws it."""

from __future__ import annotations

import asyncio
import threading
import time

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


DRAWN = 3  # tables the live display's thread must have drawn before the session is stopped
BOUND = 120.0  # s: how long the session may take to get there (a wait on a condition, not the test's duration)


def test_the_status_table_is_drawn_by_another_thread_than_the_loop():
    log = _ThreadLog()
    console = Console(file=log, force_terminal=True, width=200)
    session = Session(ServeConfig(body=arm_body(), udp_ports=(0,), status=True), console=console, install_signals=False)
    log.session = session
    loop_thread = threading.get_ident()  # asyncio.run below runs the loop in this thread

    def drawn_elsewhere():
        return [tid for tid, stopping, text in list(log.writes) if "rcvd" in text and tid != loop_thread and not stopping]

    def stop_once_drawn():
        # Not a fixed duration: the session's start-up collection (gc.collect of a full suite's heap) and rich's
        # drawing take seconds on a loaded machine, so a 2.5 s session left too few draws there.
        deadline = time.monotonic() + BOUND
        while time.monotonic() < deadline and not (
                session.board is not None and session.board.renders >= DRAWN + 1 and len(drawn_elsewhere()) >= DRAWN):
            time.sleep(0.02)
        session.request_stop()

    watcher = threading.Thread(target=stop_once_drawn, name="stop-once-drawn", daemon=True)
    watcher.start()
    result = asyncio.run(session.run())
    watcher.join(BOUND)
    assert result.errors == [] and session.board.renders >= DRAWN + 1  # the loop renewed the table every tick
    tables = [(tid, stopping) for tid, stopping, text in log.writes if "rcvd" in text]
    assert len([tid for tid, stopping in tables if tid != loop_thread and not stopping]) >= DRAWN
    assert not [tid for tid, stopping in tables if tid == loop_thread and not stopping]  # the loop drew none
    assert any(tid == loop_thread and stopping for tid, stopping in tables)  # the final table, at the stop
