"""Loopback end to end, wire v2: emulate --format v2 → UDP 127.0.0.1 → serve --record → reevaluate == batch v2.

The emulator's own seeded loss model decides which packets are sent, so the
batch run (:func:`wsnmocap.hybrid.run_bridged` over every packet the node
made, ``received`` = what the emulator delivered) sees the same samples and
the same losses as the live path; both the live output and the output with
the late ``bridge+fill`` corrections must match it bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap.io import read_recording
from wsnmocap.streaming import UdpSender
from wsnmocap.streaming.corrections import apply_corrections, read_corrections
from wsnmocap.streaming.emulator import Emulator, load_source
from wsnmocap.streaming.reevaluate import reevaluate
from wsnmocap.streaming.session import ServeConfig

from test_realtime_e2e import start_session, stop_session, wait_for
from test_v2_live import batch, v2_body

LOSS = {1: "ge:p=0.1,r=0.3", 2: "bernoulli:0.1"}


@pytest.fixture(scope="module")
def loopback(tmp_path_factory):
    body = v2_body("bridge+fill")
    path = tmp_path_factory.mktemp("v2") / "live.h5"
    session, th, out = start_session(ServeConfig(body=body, udp_ports=(0,), record=path, status=False))
    port = session.udp_addresses[0][1]
    emu = Emulator(body, load_source("sim", body, duration=16.0, seed=6), loss=LOSS, seed=6, speed=10.0, packet_format="v2")
    with UdpSender("127.0.0.1", port) as udp:
        sent = emu.run(udp.send)
    wait_for(lambda: session.receiver.stats.datagrams >= sum(c.sent for c in sent.nodes.values()), what="all datagrams")
    result = stop_session(session, th, out)
    assert result.errors == [] and result.recording_error is None
    return body, emu, path, result


def _batch_pair(body, plan):
    live, _ = batch(body, plan, fill=False)
    filled, counts = batch(body, plan, fill=True)
    return live, filled, counts


def test_reevaluate_replay_equals_the_batch_v2_run_bit_for_bit(loopback):
    body, emu, path, result = loopback
    rev = reevaluate(path)
    for plan in emu.plans:
        seg = body.node(plan.node_id).segment
        s = rev.segments[seg]
        idx = s["sample_index"]
        live, filled, counts = _batch_pair(body, plan)
        delivered = np.flatnonzero(~plan.dropped)
        assert idx[0] == delivered[0] * 6 and idx[-1] == delivered[-1] * 6 + 5
        assert np.array_equal(s["q"], live.q[idx], equal_nan=True)
        assert np.array_equal(s["q_filled"], filled.q[idx], equal_nan=True)
        assert not np.array_equal(s["q_filled"], s["q"])
        st = rev.statistics["nodes"][plan.node_id]
        assert st["lost"] == int(plan.dropped[delivered[0]:delivered[-1]].sum()) and st["v2"]["gaps"] == counts.gaps > 5


def test_the_recording_holds_the_live_output_and_the_corrections(loopback):
    body, emu, path, result = loopback
    rec = read_recording(path)
    corr = read_corrections(path)
    for plan in emu.plans:
        live, filled, counts = _batch_pair(body, plan)
        est = rec.nodes[str(plan.node_id)].estimates
        delivered = np.flatnonzero(~plan.dropped)
        idx = np.arange(delivered[0] * 6, delivered[-1] * 6 + 6)
        assert np.array_equal(est.q, live.q[idx], equal_nan=True)
        c = corr[plan.node_id]
        assert len(np.unique(c["seq"])) == counts.gaps == result.statistics["nodes"][plan.node_id]["v2"]["corrections"]
        assert np.array_equal(apply_corrections(idx, 0, est.q, c), filled.q[idx], equal_nan=True)
        # The node tables hold every released v2 packet (the received mask of the batch run).
        pk = rec.nodes[str(plan.node_id)].packets
        assert len(pk) == len(delivered) and np.array_equal(np.asarray(pk.seq) % 65536, delivered % 65536)


def test_batch_reevaluation_of_a_bridge_recording_names_the_nodes(loopback):
    _, _, path, _ = loopback
    with pytest.raises(ValueError, match=r"node\(s\) \[1, 2\] needs the node's v2 orientation.*method='replay'"):
        reevaluate(path, method="batch")
