"""Issue 9, item 2: a spoofed node id from another source does not take the node over (source pinning)."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import numpy as np
import pytest

from wsnmocap.simulation import RandomMotion, simulate_arm
from wsnmocap.streaming import (
    Receiver,
    ReceiverSettings,
    SourcePinning,
    UpdateCollector,
    VirtualClock,
    arm_body,
    encode_packet,
    packets_from_counts,
    parse_body,
)
from wsnmocap.streaming.serve_config import ServeConfig
from wsnmocap.streaming.session import Session
from wsnmocap.streaming.status import StatusBoard

P, PERIOD = 6, 6 / 50.0
REAL, SPOOF = "udp:127.0.0.1:40001", "udp:127.0.0.1:40002"


@pytest.fixture(scope="module")
def streams():
    rec = simulate_arm(RandomMotion(seed=5, length=16.0), seed=2)
    n = rec["humerus"]
    counts = np.hstack([n.gyr_counts, n.acc_counts, n.mag_counts])[: 128 * P]
    real = packets_from_counts(1, counts)
    # The attacker replays other (valid-CRC) readings under node 1, one sequence number ahead of the real node.
    fake_counts = np.roll(counts, 300, axis=0)
    fake = packets_from_counts(1, fake_counts, seq0=1)
    return [encode_packet(p) for p in real], [encode_packet(p) for p in fake]


def attack(feed, real, fake, n=64):
    """Real packet k at t_k, the spoofed packet with sequence k+1 just after it; returns nothing."""
    for k in range(n):
        t = 10.0 + k * PERIOD
        feed(real[k], t, REAL)
        feed(fake[k], t + 0.001, SPOOF)


def body():
    return arm_body(receiver=ReceiverSettings(jump_tolerance=None))


def clean_run(real, n=64):
    col = UpdateCollector()
    rx = Receiver(body(), clock=VirtualClock(), listeners=[col])
    for k in range(n):
        rx.feed(real[k], 10.0 + k * PERIOD, REAL)
    rx.flush()
    return col


def test_without_pinning_the_spoofer_takes_the_node_over(streams):
    # The attack as the issue measured it: it must work on a bare receiver, or the test below proves nothing.
    real, fake = streams
    rx = Receiver(body(), clock=VirtualClock())
    attack(rx.feed, real, fake)
    rx.flush()
    st = rx.node_stats(1)
    assert st.received >= 60 and st.stale + st.duplicates + st.late >= 60


def test_pinning_drops_the_spoofer_and_the_node_is_untouched(streams):
    real, fake = streams
    col = UpdateCollector()
    rx = Receiver(body(), clock=VirtualClock(), listeners=[col])
    pins = SourcePinning(rx)
    attack(pins.feed, real, fake)
    pins.flush()
    st = rx.node_stats(1)
    assert pins.owner(1) == REAL and pins.learned == {1: REAL}
    assert st.conflicts == 64 and st.received == 64 and st.stale == st.late == st.duplicates == 0
    assert st.filter_resets == 0 and st.restarts == 0
    stats = pins.statistics()
    assert stats["nodes"][1]["conflicts"] == 64 and stats["source_conflicts"] == 64 and stats["sources"] == {1: REAL}
    # Every estimate is what the real node alone gives, bit for bit.
    ref = clean_run(real)
    got, want = col.segment_arrays("humerus"), ref.segment_arrays("humerus")
    assert np.array_equal(got["q"], want["q"]) and np.array_equal(got["t"], want["t"])
    # The status table shows the conflicts.
    board = StatusBoard(rx)
    table = board.render().renderables[1]
    assert table.columns[-1].header == "confl" and list(table.columns[-1].cells)[0] == "64"


def test_a_source_in_the_body_file_pins_the_node_before_any_traffic(streams):
    real, fake = streams
    b = parse_body(f"""
[receiver]
jump_tolerance = 1e6
[[nodes]]
id = 1
segment = "humerus"
source = "udp:127.0.0.1"
[[nodes]]
id = 2
segment = "forearm"
""", "b.toml")
    assert b.node(1).source == "udp:127.0.0.1" and b.node(2).source is None
    rx = Receiver(b, clock=VirtualClock())
    pins = SourcePinning(rx)
    # The spoofer comes first, from another host: with the pin it never owns node 1.
    pins.feed(fake[0], 9.0, "udp:192.0.2.7:40000")
    pins.feed(real[0], 10.0, REAL)  # any port of 127.0.0.1
    assert rx.node_stats(1).conflicts == 1 and rx.node_stats(1).packets == 1 and not pins.learned
    with pytest.raises(ValueError, match=r"b.toml: nodes\[0\].source"):
        parse_body('[[nodes]]\nid = 1\nsegment = "a"\nsource = "10.0.0.5"\n', "b.toml")


def test_first_valid_packet_pins_junk_does_not_and_a_silent_owner_is_released(streams):
    real, fake = streams
    rx = Receiver(body(), clock=VirtualClock())
    pins = SourcePinning(rx)
    pins.feed(b"\x01\x01\x00\x00junk", 9.0, SPOOF)  # junk naming node 1 first: no pin
    assert pins.owner(1) is None
    pins.feed(real[0], 10.0, REAL)
    assert pins.owner(1) == REAL
    pins.feed(fake[5], 10.5, SPOOF)
    assert rx.node_stats(1).conflicts == 1
    # The owner silent for longer than resync_after (30 s): a new source may take over (a restarted bridge).
    pins.feed(fake[40], 10.0 + 31.0, SPOOF)
    assert pins.owner(1) == SPOOF and rx.node_stats(1).conflicts == 1


def test_a_session_pins_udp_sources(streams):
    real, fake = streams
    col = UpdateCollector()
    config = ServeConfig(body=body(), udp_ports=(0,), status=False)
    session = Session(config, listeners=[col], install_signals=False)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", asyncio.run(session.run())), daemon=True)
    th.start()
    assert session.ready.wait(120) and session.started  # the warm-up compiles first: slow with an empty numba cache
    addr = session.udp_addresses[0]
    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.sendto(real[0], addr)
        port_a = a.getsockname()[1]
        for k in range(64):
            if k:
                a.sendto(real[k], addr)
            time.sleep(0.002)
            b.sendto(fake[k], addr)
            time.sleep(0.002)
        deadline = time.monotonic() + 20
        while session.receiver.node_stats(1).conflicts < 64 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        a.close()
        b.close()
        session.request_stop()
        th.join(20)
    st = out["r"].statistics["nodes"][1]
    assert st["conflicts"] == 64 and st["received"] == 64 and st["stale"] == 0
    assert out["r"].statistics["sources"] == {1: f"udp:127.0.0.1:{port_a}"}
