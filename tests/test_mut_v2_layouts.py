"""Mutation review (session 7) of the v2 history layouts that alternate by sequence number (session 6: ef76d16,
4e36d2e): node/wire_v2.py, node/history.py, hybrid/bridged.py, streaming/v2_channel.py.

Each test names the mutation that left the suite green. Quaternions Hamilton, scalar first ``[w, x, y, z]``; rad.
"""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap.node import DEFAULT_SPANS
from wsnmocap.node.wire_v2 import node_packets


@pytest.mark.parametrize("k", [4, 6])
def test_node_packets_refuses_a_history_length_its_layouts_do_not_have_naming_the_spans(k):
    """Mutation: node_packets' check of ``k`` against the cycle's layouts dropped (the history encoder then failed
    with a message about increments, not naming the layout)."""
    q = np.tile([1.0, 0.0, 0.0, 0.0], (60, 1))
    with pytest.raises(ValueError, match=f"history spans must be {k} positive integers"):
        node_packets(0, np.zeros((60, 9), np.int16), q, 6, k, spans=DEFAULT_SPANS)
    assert len(node_packets(0, np.zeros((60, 9), np.int16), q, 6, 5, spans=DEFAULT_SPANS)) == 10


def _exact_packets(m=40, seed=2):
    """``m`` received packets of a turning node whose histories (default cycle, each packet its own spans) are exact."""
    from wsnmocap import quaternion as qt
    from wsnmocap.hybrid import NodePackets
    from wsnmocap.node.history import packet_spans

    rng = np.random.default_rng(seed)
    node = qt.from_rotvec(np.cumsum(rng.normal(0.0, 0.3, (m, 3)), axis=0))
    spans = np.array([packet_spans(DEFAULT_SPANS, i) for i in range(m)])
    k = spans.shape[1]
    hist = np.full((m, k, 3), np.nan)
    for i in range(m):
        offs = np.concatenate([[0], np.cumsum(spans[i])])
        for j in range(k):
            if i - 1 - offs[j + 1] >= 0:
                hist[i, j] = qt.as_rotvec(qt.multiply(qt.conjugate(node[i - 1 - offs[j + 1]]), node[i - 1 - offs[j]]))
    return NodePackets(np.ones(m, bool), node, hist, np.full((m, k), 1e-9), spans)


@pytest.mark.parametrize("packet", [20, 21])  # an even (spans 1, 1, 2, 4, 4) and an odd (2, 2, 4, 6, 8) packet
def test_the_history_check_counts_a_contradiction_just_beyond_the_closure_tolerance(packet):
    """check_history counts a first entry whose rotation differs from the received ends' by more than
    closure_tolerance of its step, and not one within it. Mutation: the tolerance doubled (the suite's
    contradictions were 0.4 rad, far beyond either)."""
    from wsnmocap import quaternion as qt
    from wsnmocap.hybrid.bridge import closure_tolerance
    from wsnmocap.hybrid.bridged import BridgeCounts, check_history

    tol = closure_tolerance([1e-9])
    axis = np.array([0.36, 0.48, 0.8])
    for factor, counted in ((1.5, 1), (0.6, 0)):
        pk = _exact_packets()
        h = pk.history[packet, 0]
        pk.history[packet, 0] = qt.as_rotvec(qt.multiply(qt.from_rotvec(h), qt.from_rotvec(factor * tol * axis)))
        c = BridgeCounts()
        check_history(pk, c)
        assert c.history_inconsistent == counted, factor
