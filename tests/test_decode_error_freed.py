"""A datagram that does not decode leaves nothing for the garbage collector.

The per-datagram path gets each undecodable datagram's :class:`~wsnmocap.streaming.wire.DecodeError` as a value
(``try_decode_packet``, ``batch_decode.decode_one``). Returned with its traceback, the error held the decoding
frame, whose local held the error: a cycle that refcounting never frees, so every corrupt datagram of a lossy radio
left an error, a traceback and frames for the collector, which reached gen 2 and brought full collections into the
live loop (the soak's longest stalls, rxpub's measurement in session 9). With the collector off, the error must die
when its last reference goes, and the frames with it.
"""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

from wsnmocap.streaming import encode_packet
from wsnmocap.streaming.batch_decode import decode_one
from wsnmocap.streaming.wire import DecodeError, Packet, try_decode_packet

GOOD = encode_packet(Packet(3, 7, 42, np.zeros((6, 9), np.int16)))
BAD = {"crc": GOOD[:-1] + bytes([GOOD[-1] ^ 0xFF]), "short": GOOD[:3], "not bytes": object()}


@pytest.mark.parametrize("decode", [try_decode_packet, decode_one])
@pytest.mark.parametrize("kind", list(BAD))
def test_a_decode_error_is_freed_by_refcount_alone(decode, kind):
    was = gc.isenabled()
    gc.disable()
    try:
        err = decode(BAD[kind])
        assert isinstance(err, DecodeError) and err.__traceback__ is None
        dead = weakref.ref(err)
        del err
        assert dead() is None
    finally:
        if was:
            gc.enable()


def test_a_good_datagram_still_decodes():
    p = decode_one(GOOD)
    assert isinstance(p, Packet) and (p.node_id, p.seq, p.counter) == (3, 7, 42)
