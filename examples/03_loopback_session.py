"""A live session on this machine: virtual nodes send packets over UDP, the receiver tracks them.

This is ``wsnmocap emulate`` → ``wsnmocap serve`` in one process: a receiving
:class:`~wsnmocap.streaming.Session` listens on 127.0.0.1 on a free port, an
:class:`~wsnmocap.streaming.Emulator` replays a simulated arm (humerus + forearm,
50 Hz, 6 samples per packet) with the humerus radio losing packets
(Gilbert–Elliott), and the session counts what arrived and what was lost and
runs each node's loss-tolerant estimator. The run is bounded: 3 s of motion
sent at 4× real time. Needs the realtime extra (``pip install 'wsnmocap[realtime]'``).

Run:  .venv/bin/python examples/03_loopback_session.py
"""

import asyncio
import threading

from wsnmocap.streaming import Emulator, ServeConfig, Session, UdpSender, arm_body, load_source, parse_loss_options

body = arm_body()
session = Session(ServeConfig(body=body, udp_ports=(0,), status=False), install_signals=False)
result = {}
receiving = threading.Thread(target=lambda: result.setdefault("session", asyncio.run(session.run())), daemon=True)
receiving.start()
# The first start compiles the receive path before it listens: a minute or more with an empty numba cache.
if not session.ready.wait(180) or not session.started:
    raise SystemExit("the session did not start")
host, port = session.udp_addresses[0][:2]
print(f"receiver listening on udp://{host}:{port}")

sender = UdpSender(host, port)
try:
    signals = load_source("sim", body, duration=3.0, seed=0)          # a simulated arm, no file needed
    loss = parse_loss_options(["humerus=ge:p=0.1,r=0.3", "forearm=none"], body)
    sent = Emulator(body, signals, loss=loss, seed=0, speed=4.0).run(sender.send)
finally:
    sender.close()
    session.request_stop()      # ends after the receiver's final flush
    receiving.join(30)

stats = result["session"].statistics["nodes"]
for node_id, node in sent.nodes.items():
    got = stats[node_id]
    print(f"node {node_id}: emulator sent {node.sent:2d} of {node.packets} packets (dropped {node.dropped}); "
          f"receiver got {got['received']:2d}, counted {got['lost']} lost "
          f"(the emulator's drops between the first and last delivered packet: {node.lost_between})")
