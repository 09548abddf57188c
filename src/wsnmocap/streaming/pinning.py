"""Source pinning: a node id belongs to the first source that sent a valid packet for it (or to the configured one).

The packet format has no authentication (see the threat model in
``docs/wire-format.md``): anyone who can send UDP to the receiver can send
valid-CRC packets with a configured node id. Without pinning such a sender,
one sequence number ahead, takes the node over (the real packets become
"stale" and the filter is reset). :class:`SourcePinning` is applied before
:meth:`~.receiver.Receiver.feed` and stops that for senders on another source:

* a datagram's source is what the transport reports
  (:attr:`~.transports.Datagram.source`: ``udp:HOST:PORT``,
  ``serial:NAME``);
* a node with ``source`` in its body-file table (``[[nodes]] source =
  "udp:10.0.0.5:40000"``, or ``"udp:10.0.0.5"`` for any port of that host, or
  ``"serial:/dev/ttyUSB0"``) is pinned to it from the start;
* any other node is pinned to the source of the first datagram that the
  receiver accepted as a valid packet of that node (its ``packets`` counter
  moved); a learned pin is given up once its source has been silent for
  ``resync_after`` s, as the receiver then starts a new session anyway;
* a datagram naming a pinned node from another source is dropped before the
  receiver sees it and counted in that node's ``conflicts`` (statistics and
  the status table's ``confl`` column).

A datagram is attributed to a node by its id byte (offset 1) before any
decoding, so junk from another source naming a pinned node is a conflict
too. Pinning cannot help against a sender that reaches the receiver first, or
that shares the node's source (a spoofed source address on the same network):
that is the radio link's job (802.15.4 MAC security).
"""

from __future__ import annotations

import math

from .body import BodyConfig
from .receiver import Receiver
from .transports import Datagram

__all__ = ["SourcePinning", "source_matches"]


def source_matches(pin: str, source: str) -> bool:
    """Whether ``source`` (``udp:HOST:PORT``, ``serial:NAME``) is the pinned ``pin`` (the same, or its host)."""
    return source == pin or (pin.startswith("udp:") and source.rpartition(":")[0] == pin)


class SourcePinning:
    """Wraps a :class:`~.receiver.Receiver`: ``feed_datagram``, ``feed_batch``, ``poll``, ``flush``, pins checked first.

    ``pins`` (node id → source) are fixed ahead (default: the body's
    ``NodeConfig.source`` values). :attr:`learned` holds the pins taken from
    traffic. Use the wrapper where the receiver was fed (it passes
    :func:`~.receiver.consume` for a receiver).
    """

    def __init__(self, receiver: Receiver, pins: dict[int, str] | None = None):
        if not isinstance(receiver, Receiver):
            raise ValueError(f"receiver must be a Receiver, got {type(receiver).__name__}")
        self.receiver = receiver
        body: BodyConfig = receiver.body
        configured = {n.node_id for n in body.nodes}
        fixed = {n.node_id: n.source for n in body.nodes if n.source} if pins is None else dict(pins)
        unknown = sorted(set(fixed) - configured)
        if unknown:
            raise ValueError(f"pins name node ids that are not in the body: {unknown}")
        self.fixed: dict[int, str] = fixed
        self.learned: dict[int, str] = {}
        self._last_seen: dict[int, float] = {}
        self._configured = configured
        self._release_after = float(body.receiver.resync_after)
        self._conflicts = {nid: receiver.node_stats(nid) for nid in configured}  # where conflicts are counted
        self._match_cache: dict[tuple[str, str], bool] = {}

    def owner(self, node_id: int) -> str | None:
        """The source node ``node_id`` is pinned to, or None."""
        return self.fixed.get(node_id) or self.learned.get(node_id)

    def _verdict(self, datagram: Datagram) -> str:
        """"pass" (to the receiver), "drop" (a conflict, counted) or "learn" (an unpinned node: feed it alone).

        Called for every datagram (10,000 junk datagrams a second in the soak benchmark): dictionary
        look-ups first, the owner's exact source before the host-only rule.
        """
        data = datagram.data
        if len(data) < 2:
            return "pass"  # too short to name a node: the receiver counts it
        nid = data[1]
        pin = self.fixed.get(nid)
        learned = pin is None
        if learned:
            pin = self.learned.get(nid)
            if pin is None:
                return "learn" if nid in self._configured else "pass"  # an unknown id: the receiver counts it
        t = float(datagram.arrival_time)
        src = datagram.source
        if src == pin or self._matches(pin, src):
            if math.isfinite(t):
                last = self._last_seen.get(nid, t)
                self._last_seen[nid] = t if t > last else last
            return "pass"
        if learned and t - self._last_seen[nid] > self._release_after:
            del self.learned[nid]  # the owner went silent: the next valid packet pins anew
            return "learn"
        self._conflicts[nid].conflicts += 1
        return "drop"

    def _matches(self, pin: str, source: str) -> bool:
        """:func:`source_matches`, remembered per (pin, source) pair (bounded)."""
        key = (pin, source)
        hit = self._match_cache.get(key)
        if hit is None:
            if len(self._match_cache) > 4096:
                self._match_cache.clear()
            hit = self._match_cache[key] = source_matches(pin, source)
        return hit

    def _learn(self, datagram: Datagram) -> int:
        nid = datagram.data[1]
        stats = self.receiver.node_stats(nid)
        before = stats.packets
        released = self.receiver.feed_datagram(datagram)
        if stats.packets > before:
            self.learned[nid] = datagram.source
            t = float(datagram.arrival_time)
            self._last_seen[nid] = t if math.isfinite(t) else 0.0
        return released

    def feed_datagram(self, datagram: Datagram) -> int:
        """Drop and count a datagram naming a node pinned to another source; feed the receiver otherwise."""
        verdict = self._verdict(datagram)
        if verdict == "drop":
            return 0
        return self._learn(datagram) if verdict == "learn" else self.receiver.feed_datagram(datagram)

    def feed_batch(self, datagrams) -> int:
        """:meth:`feed_datagram` for a batch: conflicts dropped, runs of the rest fed with ``Receiver.feed_batch``."""
        released, run = self.admit(datagrams)
        return released + (self.receiver.feed_batch(run) if run else 0)

    def admit(self, datagrams) -> tuple[int, list]:
        """:meth:`feed_batch` up to the last datagram that pins a node; ``(segment updates released, the datagrams after it that pass)``.

        Conflicts are dropped and counted; the runs before a datagram that pins
        a node (and that datagram) are fed here. What is returned is left for
        the caller to feed with ``Receiver.feed_batch`` (a
        :class:`~.receiver_group.ReceiverGroup` feeds many members' at once),
        in order, before anything else.
        """
        released, run = 0, []
        fixed, learned, last_seen, isfinite = self.fixed, self.learned, self._last_seen, math.isfinite
        for d in datagrams:
            data = d.data
            if len(data) >= 2:
                # The common case inline (a pinned node from its pin's exact source): _verdict's "pass" for it.
                nid = data[1]
                pin = fixed.get(nid)
                if pin is None:
                    pin = learned.get(nid)
                if pin is not None and d.source == pin:
                    t = float(d.arrival_time)
                    if isfinite(t):
                        last = last_seen.get(nid, t)
                        last_seen[nid] = t if t > last else last
                    run.append(d)
                    continue
            verdict = self._verdict(d)
            if verdict == "pass":
                run.append(d)
            elif verdict == "learn":
                if run:
                    released += self.receiver.feed_batch(run)
                    run = []
                released += self._learn(d)
        return released, run

    __call__ = feed_datagram

    def feed(self, data, arrival_time: float | None = None, source: str = "") -> int:
        """:meth:`feed_datagram` for bytes, arrival time and source."""
        t = self.receiver.clock() if arrival_time is None else arrival_time
        return self.feed_datagram(Datagram(bytes(data), t, source))

    def poll(self, now: float | None = None):
        return self.receiver.poll(now)

    def flush(self):
        return self.receiver.flush()

    def statistics(self, latency: bool = True) -> dict:
        """The receiver's statistics (see :meth:`~.receiver.Receiver.statistics`) plus ``source_conflicts`` (total) and ``sources`` (node id → pinned source)."""
        out = self.receiver.statistics(latency)
        out["source_conflicts"] = sum(int(n.get("conflicts", 0)) for n in out["nodes"].values())
        out["sources"] = {nid: self.owner(nid) for nid in self._configured if self.owner(nid)}
        return out
