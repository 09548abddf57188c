"""The batched path's sequencing as one compiled loop over a receiver's channel state arrays.

:func:`take_rows` is what :meth:`~.channel._NodeChannel.take_in_order` does for one datagram, for a
whole wake-up's datagrams at once: for each datagram, in arrival order, whether its channel would
release it at once and alone (the channel in the simple state, the packet the next expected one, its
counter right, no implausible jump), and if so the channel's state updated as
:meth:`~.channel._NodeChannel.accept` and ``_release`` update it. The state lives in
:class:`~.channel.SeqTable` (one row per channel); the per-packet path reads and writes the same arrays,
so the two can be interleaved freely. Pure: NumPy arrays in, arrays updated in place.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["NO_NUMBER", "take_rows"]

#: "No sequence number": a channel with nothing expected yet, a datagram not taken, an empty history slot.
NO_NUMBER = np.iinfo(np.int64).min


@njit(cache=True, _nrt=False)
def _take_one(c, seq, counter, crc, arrival, fast, next_u, highest, highest_arrival, last_arrival, anchor_u,
              anchor_counter, hist_key, hist_crc, P, rate, resync_after, jump_tolerance):
    """Channel ``c``'s unwrapped number for this packet and its state updated, or NO_NUMBER with nothing changed."""
    if not fast[c] or arrival - last_arrival[c] > resync_after:
        return NO_NUMBER
    u = next_u[c]
    h = highest[c]
    # accept unwraps seq to h + signed16(seq - h), within [h - 2**15, h + 2**15): that is the expected u, and a new
    # highest, exactly when seq is u's low 16 bits and 0 < u - h < 2**15. The bound is that range itself, not implied by
    # resync_after (P = 1 at 1 kHz: 2**15 packets are 32.8 s); in the fast state u is normally h + 1.
    if (seq - u) & 0xFFFF or not (0 < u - h < 0x8000) or counter != (anchor_counter[c] + P * (u - anchor_u[c])) & 0xFFFF:
        return NO_NUMBER
    jump = (u - h) * P / rate
    # jump_tolerance is +inf for "None": x + inf is never exceeded by a finite jump.
    if jump > resync_after or jump > (arrival - highest_arrival[c]) + jump_tolerance:
        return NO_NUMBER
    if arrival > last_arrival[c]:
        last_arrival[c] = arrival
    highest[c] = u
    highest_arrival[c] = arrival
    next_u[c] = u + 1
    slot = u % hist_key.shape[1]
    hist_key[c, slot] = u
    hist_crc[c, slot] = crc
    return u


@njit(cache=True, _nrt=False)
def take_rows(chan, is_row, seq, counter, crc, arrival, fast, next_u, highest, highest_arrival, last_arrival, anchor_u,
              anchor_counter, hist_key, hist_crc, P, rate, resync_after, jump_tolerance, blocked, out_u):
    """Sequence a batch's datagrams in order; ``out_u[i]`` the unwrapped number of datagram ``i`` when taken, else NO_NUMBER.

    ``chan[i]`` is the datagram's channel (row of the state arrays), -1 for none (an unknown node, or not
    a packet); ``is_row[i]`` whether it is a valid v1 datagram with ``seq``, ``counter``, ``crc`` (else it
    goes to the per-datagram path and so does every later datagram of its channel, as does every later
    datagram of a channel once one was not taken: each node's packets keep their arrival order).
    ``blocked`` (one per channel, all False) is scratch, left all False.
    """
    for i in range(chan.shape[0]):
        out_u[i] = NO_NUMBER
        c = chan[i]
        if c < 0:
            continue
        if is_row[i] and not blocked[c]:
            u = _take_one(c, seq[i], counter[i], crc[i], arrival[i], fast, next_u, highest, highest_arrival, last_arrival,
                          anchor_u, anchor_counter, hist_key, hist_crc, P, rate, resync_after, jump_tolerance)
            if u != NO_NUMBER:
                out_u[i] = u
                continue
        blocked[c] = True
    for i in range(chan.shape[0]):
        if chan[i] >= 0:
            blocked[chan[i]] = False
