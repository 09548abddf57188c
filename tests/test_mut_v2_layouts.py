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
