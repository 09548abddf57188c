"""Rows of many nodes appended at once, the same rows as one call per node (a recording process's batches).

Where packets go on their nodes' sample timelines, for runs that are all in order (:func:`place_in_order`, the one
home of that rule: :meth:`~wsnmocap.io.recording.RecordingWriter.append_packets` uses it for one node):

:meth:`~wsnmocap.io.recording.RecordingWriter.append_packets` places a node's
packets by unwrapping its counter from the newest in-order packet; when every
packet of a call is in order each one's reference is the one before it, so
the first indices are a cumulative sum of the unwrapped steps. That sum may
run over the packets of many nodes at once (grouped by node): a recording
process of a 250-node session wrote 250 per-node calls every few seconds,
their Python, not their rows, most of its remaining CPU. :class:`ManyNodeRows`
holds the writer's methods that do so (mixed into
:class:`~wsnmocap.io.recording.RecordingWriter`).
"""

from __future__ import annotations

import numpy as np

from .schema import _MAX_PACKET_SAMPLES, PACKET_IN_ORDER

__all__ = ["place_in_order", "ManyNodeRows"]


def place_in_order(group: np.ndarray, raw: np.ndarray, last_raw: np.ndarray, last_index: np.ndarray,
                   expected: np.ndarray, modulus: np.ndarray, unit: np.ndarray, max_step: np.ndarray,
                   k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(first, ok)``: first sample indices ``(n,)`` of packets and, per node, whether all its packets are in order.

    ``group`` (n,) the packets' node numbers 0..m-1, ascending (each node's packets consecutive, in arrival order);
    ``raw`` (n,) their counters (or sequence numbers); per node (m,): the newest in-order packet's ``last_raw`` and
    ``last_index``, the ``expected`` index after it, the counter's ``modulus``, the samples per count ``unit`` and
    the largest step allowed ``max_step`` (samples); ``k`` samples per packet. A node's ``first`` is what
    :meth:`~wsnmocap.io.recording.RecordingWriter.append_packet` gives packet by packet only where ``ok``.
    """
    n, m = group.shape[0], last_raw.shape[0]
    head = np.ones(n, bool)
    head[1:] = group[1:] != group[:-1]
    prev = np.empty(n, np.int64)
    prev[1:] = raw[:-1]
    prev[head] = last_raw[group[head]]
    mod = modulus[group]
    d = (raw - prev) % mod
    step = np.where(d > mod // 2, d - mod, d) * unit[group]
    # Cumulative sum restarted at each node's first packet, from that node's last index.
    total = np.cumsum(step)
    before = np.where(head, total - step, 0)
    np.maximum.accumulate(np.where(head, np.arange(n), 0), out=(at := np.empty(n, np.int64)))
    first = last_index[group] + total - before[at]
    exp = np.empty(n, np.int64)
    exp[1:] = first[:-1] + k
    exp[head] = expected[group[head]]
    bad = (np.abs(step) > max_step[group]) | (first < exp)
    ok = np.bincount(group[bad], minlength=m) == 0
    return first, ok


class ManyNodeRows:
    """:class:`~wsnmocap.io.recording.RecordingWriter`'s methods for rows of many nodes in one call (a mixin of it).

    They place and buffer through the writer's own :meth:`_buffer_placed` and
    :meth:`_advance`, as its per-node calls do: the same rows as one call per node.
    """

    def append_packets_of_nodes(self, node_ids: list, counts: np.ndarray, arrival: np.ndarray, seq: np.ndarray,
                                counter: np.ndarray, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray) -> list:
        """:meth:`append_packets` of ``counts[i]`` packets of each node ``node_ids[i]``, in that order, the packets of
        the nodes one after another (``(n,)`` and ``(n, k, 3)`` SI).

        The same rows as one call per node: nodes whose packets are all in order after their newest placed one (SI
        samples, a counter, a magnetometer) go in one cumulative sum and one buffer call per run of such nodes; any
        other node by its own ``append_packets``. Returns ``(node_id, ValueError)`` of the nodes that call refused
        (their packets not logged, as it leaves them).
        """
        try:
            states = [self._node(nid) for nid in node_ids]
        except ValueError:  # an unknown node: each node's own call says which
            states = [None] * len(node_ids)
        bounds = np.concatenate([[0], np.cumsum(counts)])
        k = gyr.shape[1]
        group = np.repeat(np.arange(len(states)), counts)
        fast = np.array([st is not None and st.last_raw is not None and not st.raw and st.has_mag for st in states], bool)
        sane = (np.all(np.isfinite(arrival)) and gyr.dtype.kind == acc.dtype.kind == mag.dtype.kind == "f"
                and gyr.shape == acc.shape == mag.shape == (len(group), k, 3) and 1 <= k <= _MAX_PACKET_SAMPLES)
        first = None
        if sane and fast.any():
            first = self._place_nodes_in_order(states, fast, group, seq, counter, k)
        else:
            fast[:] = False
        refused = []
        i = 0
        while i < len(states):
            j = i + 1
            while j < len(states) and fast[j] == fast[i]:
                j += 1
            a, b = int(bounds[i]), int(bounds[j])
            if fast[i]:
                self._buffer_placed(states[i:j], counts[i:j], arrival[a:b], seq[a:b], counter[a:b], first[a:b],
                                    np.full(b - a, PACKET_IN_ORDER, np.int8), gyr[a:b], acc[a:b], mag[a:b])
                self._advance(states[i:j], counts[i:j], counter[a:b], first[a:b], k)
            else:
                for m in range(i, j):
                    p, q = int(bounds[m]), int(bounds[m + 1])
                    try:
                        self.append_packets(node_ids[m], arrival[p:q], seq[p:q], counter[p:q], gyr[p:q], acc[p:q],
                                            mag[p:q])
                    except ValueError as exc:
                        refused.append((node_ids[m], exc))
            i = j
        self._maybe_flush()
        return refused

    @staticmethod
    def _place_nodes_in_order(states: list, fast: np.ndarray, group: np.ndarray, seq: np.ndarray, counter: np.ndarray,
                              k: int) -> np.ndarray:
        """First indices of all packets by :func:`place_in_order`; ``fast`` cleared (in place) where that is not
        the writer's placement (a counter or sequence number out of range, a packet not in order)."""
        cfg = [st.config for st in states]
        seq_mod = np.array([c["seq_modulus"] for c in cfg], np.int64)
        cnt_mod = np.array([c["counter_modulus"] for c in cfg], np.int64)
        in_range = (seq >= 0) & (seq < seq_mod[group]) & (counter >= 0) & (counter < cnt_mod[group])
        fast &= np.bincount(group[~in_range], minlength=len(states)) == 0
        last = np.array([st.last_raw if fast[i] else 0 for i, st in enumerate(states)], np.int64)
        first, ok = place_in_order(group, counter, last, np.array([st.last_index for st in states], np.int64),
                                   np.array([st.expected for st in states], np.int64), cnt_mod,
                                   np.ones(len(states), np.int64),
                                   np.array([c["max_jump_s"] * c["rate"] for c in cfg], np.float64), k)
        fast &= ok
        return first

    def append_estimates_of_nodes(self, node_ids: list, counts: np.ndarray, t: np.ndarray, q: np.ndarray,
                                  in_gap: np.ndarray, lam: np.ndarray) -> bool:
        """:meth:`append_estimates` of ``counts[i]`` rows of each node ``node_ids[i]``, in that order, in one buffer
        call; False (nothing logged) unless every row is valid, for the caller to log node by node (and count the
        refusals) as before. Quaternions Hamilton, scalar first [w, x, y, z], sensor→ENU."""
        try:
            states = [self._node(nid) for nid in node_ids]
        except ValueError:
            return False
        m = int(np.sum(counts))
        if not (t.shape == (m,) and q.shape == (m, 4) and in_gap.shape == (m,) and lam.shape == (m,)
                and in_gap.dtype.kind == "b" and lam.dtype.kind in "iu" and not np.any(lam < 0)):
            return False
        index = np.repeat(np.array([st.index for st in states], np.int64), counts)
        self._estimates.add(node=index, t=t.astype(np.float64), q=q.astype(np.float64), in_gap=in_gap,
                            lam=lam.astype(np.int64))
        self._maybe_flush()
        return True
