"""A learned source pin is not released by a late-stamped datagram of its owner (session-8 mutation review of
``SourcePinning.admit``'s inline path).

A node's pin, learned from the first source it was heard from, is released only when that source has been
silent for ``resync_after``: the time it was last heard is the latest arrival seen from it. A datagram of the
owner stamped earlier than that (a stamp the kernel or a clock step put in the past) must not move it back, or a
datagram from another source right after could take the node over as if the owner had gone silent.
Both the batched path (``feed_batch``) and the per-datagram one (``feed_datagram``) must keep the pin.
"""

from __future__ import annotations

import numpy as np
import pytest

from wsnmocap.streaming import Receiver, VirtualClock, arm_body, encode_packet, packets_from_counts
from wsnmocap.streaming.pinning import SourcePinning
from wsnmocap.streaming.transports import Datagram

OWNER = "udp:10.0.0.1:5000"
OTHER = "udp:10.0.0.2:5000"


@pytest.mark.parametrize("batched", [True, False])
def test_a_late_stamped_datagram_of_the_owner_does_not_release_its_pin(batched):
    body = arm_body()
    assert body.receiver.resync_after < 50.0
    clock = VirtualClock()
    clock.advance_to(200.0)
    pins = SourcePinning(Receiver(body, clock=clock))
    P = body.samples_per_packet
    counts = np.tile(np.array([0, 0, 0, 0, 0, 2000, 300, 0, -500], dtype=np.int64), (6 * P, 1))
    pks = [encode_packet(p) for p in packets_from_counts(1, counts, P, seq0=0, counter0=0)]

    def feed(ds):
        if batched:
            pins.feed_batch(ds)
        else:
            for d in ds:
                pins.feed_datagram(d)

    feed([Datagram(pks[0], 100.0, OWNER)])
    assert pins.owner(1) == OWNER
    feed([Datagram(pks[1], 100.1, OWNER), Datagram(pks[2], 100.0 - 60.0, OWNER)])  # the second stamped a minute early
    conflicts = pins.receiver.node_stats(1).conflicts
    feed([Datagram(pks[3], 100.2, OTHER)])  # 0.1 s after the owner was last heard
    assert pins.owner(1) == OWNER
    assert pins.receiver.node_stats(1).conflicts == conflicts + 1
