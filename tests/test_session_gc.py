"""Session (issue 15): what the first wake-ups of a shared receive loop built is frozen out of the collector's view."""

import asyncio
import time


def test_a_session_moves_what_its_first_wake_ups_built_out_of_the_collectors_view():
    """The shared receive group is built at the first wake-up, after the start-up freeze: once datagrams flow the
    session freezes again, so full collections do not walk it (issue 15: gen2 pauses on the live path)."""
    import gc
    import threading

    from wsnmocap.streaming import ServeConfig, Session, UdpSender, arm_body, encode_packet
    from wsnmocap.streaming.receiver_group import SharedReceiveLoop

    session = Session(ServeConfig(body=arm_body(), udp_ports=(0,), status=False, status_interval=0.05),
                      install_signals=False, receive_loop=SharedReceiveLoop())
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", asyncio.run(session.run())), daemon=True)
    th.start()
    try:
        assert session.ready.wait(120)
        time.sleep(0.3)  # ticks with no datagram yet: nothing more frozen
        frozen_idle = gc.get_freeze_count()
        leftover = [[object()] for _ in range(1000)]  # tracked objects made after the start-up freeze
        with UdpSender(*session.udp_addresses[0]) as tx:
            for p in packets(5, node=1):
                tx.send(encode_packet(p))
        deadline = time.monotonic() + 30
        while gc.get_freeze_count() < frozen_idle + 1000 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert session.receiver.stats.datagrams == 5
        assert gc.get_freeze_count() >= frozen_idle + 1000
        del leftover
    finally:
        session.request_stop()
        th.join(60)
    assert out["r"].errors == [] and gc.get_freeze_count() == 0  # unfrozen at the end, as before


def packets(n, node=1, seed=0):
    import numpy as np

    from wsnmocap.streaming import Packet

    rng = np.random.default_rng(seed)
    return [Packet(node, k, 6 * k, rng.integers(-2000, 2000, (6, 9)).astype(np.int16)) for k in range(n)]
