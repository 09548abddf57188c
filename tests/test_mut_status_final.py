"""Mutation review (session 7) of the live status's final table (streaming/session.py, the shutdown's render).

At the stop the session flushes the receiver (what waited in the jitter buffer is published) and then builds the
status table once more for the live display's last draw. Session 6's review left dropping that last build as a
gap: the suite passed with a final table that showed the counts from before the flush. Here each node's last two
packets wait behind a lost one (a 30 s reorder timeout, a status interval longer than the run), so the flush
publishes four more updates, and the last table drawn must count them.
"""

from __future__ import annotations

import asyncio
import re
import socket
import threading
import time

from rich.console import Console

from test_receiver_batch import arms_body, stream

from wsnmocap.streaming import ReceiverSettings, ServeConfig, Session


class _Writes:
    def __init__(self):
        self.text: list[str] = []
        self.lock = threading.Lock()

    def write(self, text: str) -> int:
        with self.lock:
            self.text.append(text)
        return len(text)

    def flush(self) -> None:
        pass


def _datagrams_with_a_late_gap(body, packets=25):
    per_node: dict[int, list] = {}
    for _, d, _ in stream(body, seed=81, seconds=4.0):
        per_node.setdefault(d[1], []).append(d)
    out = []
    for grams in per_node.values():
        kept = grams[:packets]
        out += kept[:-3] + kept[-2:]
    return out


def test_the_last_status_table_counts_what_the_final_flush_published():
    body = arms_body(1, receiver=ReceiverSettings(reorder_timeout=30.0))
    log = _Writes()
    console = Console(file=log, force_terminal=True, width=240)
    session = Session(ServeConfig(body=body, udp_ports=(0,), status=True, status_interval=30.0), console=console,
                      install_signals=False)
    results = {}
    th = threading.Thread(target=lambda: results.setdefault("r", asyncio.run(session.run())), daemon=True)
    th.start()
    assert session.ready.wait(120), "session did not start"
    data = _datagrams_with_a_late_gap(body)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for d in data:
        sock.sendto(d, session.udp_addresses[0])
        time.sleep(0.001)
    sock.close()
    deadline = time.monotonic() + 30
    while session.receiver.stats.datagrams < len(data) and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.1)
    rx = session.receiver
    held = sum(rx.pending(n) for n in rx.node_ids)
    session.request_stop()
    th.join(60)
    assert not th.is_alive()
    result = results["r"]
    assert result.errors == []
    assert rx.stats.datagrams == len(data) and held == 4  # the scene: two packets of each node behind its gap
    final = result.statistics["segment_updates"]
    assert final == len(data)
    with log.lock:
        drawn = [m.groups() for t in log.text for m in re.finditer(r"datagrams (\d+) \(.*?updates (\d+)/", t)]
    assert drawn, "no status table was drawn"
    assert drawn[-1] == (str(len(data)), str(final))
