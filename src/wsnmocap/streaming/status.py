"""Live terminal status of a receiver (rich), and the final statistics table.

:class:`StatusBoard` is a receiver listener (it remembers each node's latest
λ) that renders, on demand, a header line (elapsed time, datagram rate,
decode errors, outputs, recording) and a table with one row per node: packets
received, lost, loss rate, current λ (samples lost before the latest
packet), a compact burst histogram, latency p50/p99 (arrival → published,
jitter-buffer hold included), duplicates, reordered, late, CRC errors,
restarts and packets held. The serve loop shows it in a :class:`rich.live.Live`
refreshed about 4 times a second. Bodies with many nodes show the nodes with
the highest loss rate and a totals row.

Burst histogram: lost-run lengths (packets) in the buckets
``1, 2, 3, 4, 5–8, 9–16, >16``, one block character each, height ∝
log(1 + count) relative to the largest bucket (blank: no run of that length).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

from rich.console import Group
from rich.table import Table
from rich.text import Text

from ..arrays import check_int

from .receiver import NodeStats, Receiver
from .updates import SegmentBatch, SegmentUpdate

__all__ = ["BURST_BUCKETS", "burst_sparkline", "StatusBoard", "statistics_table"]

#: Upper bounds (inclusive) of the burst-histogram buckets, in packets; the last is open.
BURST_BUCKETS = (1, 2, 3, 4, 8, 16, math.inf)
_BLOCKS = " ▁▂▃▄▅▆▇█"
_COLUMNS = ("node", "segment", "rcvd", "lost", "loss", "λ", "bursts", "p50 ms", "p99 ms",
            "dup", "reord", "late", "crc", "rst", "held", "confl")
_CAPTION = ("λ: samples lost before the latest packet; bursts: lost runs of 1, 2, 3, 4, ≤8, ≤16, >16 packets; "
            "p50/p99: arrival → published; rst: restarts + resyncs; held: in the jitter buffer; "
            "confl: datagrams from a source the node is not pinned to (dropped)")


def burst_sparkline(burst_lengths: Mapping) -> str:
    """One character per :data:`BURST_BUCKETS` bucket for a ``{run length: count}`` histogram."""
    counts = [0] * len(BURST_BUCKETS)
    for k, v in burst_lengths.items():
        k = int(k)
        for i, hi in enumerate(BURST_BUCKETS):
            if k <= hi:
                counts[i] += int(v)
                break
    top = max(counts)
    if top == 0:
        return "·" * len(counts)
    scale = math.log1p(top)
    out = []
    for c in counts:
        if c == 0:
            out.append(" ")
        else:
            out.append(_BLOCKS[max(1, round(math.log1p(c) / scale * (len(_BLOCKS) - 1)))])
    return "".join(out)


def _ms(x) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{1e3 * x:.1f}"


def _rate(lost: int, received: int) -> str:
    n = lost + received
    return "–" if n == 0 else f"{100.0 * lost / n:.1f}%"


#: Columns of a body with wire-v2 nodes (``bridge``/``bridge+fill``), from the node's ``v2`` statistics block.
_V2_COLUMNS = ("bridged", "fills", "refused")
_V2_CAPTION = ("; bridged: gaps bridged from the node's orientation / gaps; fills: gaps rebuilt (corrections sent); "
               "refused: histories that contradicted the node's orientation (ignored)")
_V2_KEYS = ("gaps", "bridged", "corrections", "history_inconsistent")


def _row(nid, segment: str, d: Mapping, lam_now, v2: bool = False) -> list[str]:
    row = [
        str(nid), segment, str(d["received"]), str(d["lost"]), _rate(d["lost"], d["received"]),
        "–" if lam_now is None else str(lam_now), burst_sparkline(d.get("burst_lengths", {})),
        _ms(d.get("latency_p50_s")), _ms(d.get("latency_p99_s")), str(d["duplicates"]), str(d["reordered"]),
        str(d["late"]), str(d["crc_errors"]), str(d.get("restarts", 0) + d.get("resyncs", 0)), str(d.get("pending", 0)),
        str(d.get("conflicts", 0)),
    ]
    if v2:
        c = d.get("v2")
        row += ["–"] * 3 if c is None else [f"{c['bridged']}/{c['gaps']}", str(c["corrections"]),
                                            str(c["history_inconsistent"])]
    return row


def _table(title: str | None = None, v2: bool = False) -> Table:
    t = Table(title=title, caption=_CAPTION + (_V2_CAPTION if v2 else ""), expand=False, pad_edge=False,
              header_style="bold")
    for c in _COLUMNS + (_V2_COLUMNS if v2 else ()):
        t.add_column(c, justify="left" if c in ("segment",) or c.startswith("bursts") else "right", no_wrap=True)
    return t


def _totals(nodes) -> dict:
    keys = ("received", "lost", "duplicates", "reordered", "late", "crc_errors", "restarts", "resyncs", "pending", "conflicts")
    out = {k: 0 for k in keys}
    bursts: dict[int, int] = {}
    v2: dict[str, int] | None = None
    for d in nodes:
        for k in keys:
            out[k] += int(d.get(k, 0))
        for k, v in d.get("burst_lengths", {}).items():
            bursts[int(k)] = bursts.get(int(k), 0) + int(v)
        if d.get("v2") is not None:
            v2 = v2 or dict.fromkeys(_V2_KEYS, 0)
            for k in _V2_KEYS:
                v2[k] += int(d["v2"].get(k, 0))
    out["burst_lengths"] = bursts
    if v2 is not None:
        out["v2"] = v2
    return out


class StatusBoard:
    """Receiver listener and renderer of the live status (see the module docstring).

    Parameters
    ----------
    receiver : Receiver
        Whose statistics to show (read from the thread that feeds it).
    max_rows : int
        Nodes shown at most; with more nodes the ones with the highest loss
        rate are shown, plus a totals row.
    info : callable, optional
        Returns extra ``{label: text}`` for the header (outputs, recording, ...).
    clock : callable
        Wall clock of the elapsed time and rates.
    """

    def __init__(self, receiver: Receiver, *, max_rows: int = 24, info: Callable[[], Mapping[str, str]] | None = None,
                 clock: Callable[[], float] = time.monotonic, title: str = "wsnmocap serve"):
        if not isinstance(receiver, Receiver):
            raise ValueError(f"receiver must be a Receiver, got {type(receiver).__name__}")
        check_int(max_rows, "max_rows", lo=1)
        self.receiver = receiver
        self.max_rows = max_rows
        self.info = info
        self.title = title
        self._clock = clock
        self._start = clock()
        self._last_t = self._start
        self._last_datagrams = 0
        self._rate = 0.0
        self.lam_now: dict[int, int] = {}
        self.renders = 0

    def on_segment(self, update: SegmentUpdate) -> None:
        self.lam_now[update.node_id] = int(update.lam)

    def on_segment_batch(self, batch: SegmentBatch) -> None:
        """As :meth:`on_segment` for each packet of the batch (the last packet of a node wins)."""
        self.lam_now.update(zip(batch.node_id.tolist(), batch.lam.tolist()))

    def _header(self) -> Text:
        rx = self.receiver
        s = rx.stats
        now = self._clock()
        if now - self._last_t >= 0.2:
            self._rate = (s.datagrams - self._last_datagrams) / (now - self._last_t)
            self._last_t, self._last_datagrams = now, s.datagrams
        parts = [
            f"{self.title}  {now - self._start:7.1f} s",
            f"datagrams {s.datagrams} ({self._rate:.0f}/s)",
            f"decode errors {sum(s.decode_errors.values())}",
            f"unknown ids {sum(s.unknown_nodes.values())}",
            f"updates {s.segment_updates}/{s.joint_updates}",
        ]
        if s.listener_errors or s.internal_errors:
            parts.append(f"errors {s.listener_errors}/{s.internal_errors}")
        if self.info is not None:
            try:
                parts += [f"{k} {v}" for k, v in self.info().items()]
            except Exception as exc:  # the status must never stop a session
                parts.append(f"(info failed: {exc!r})")
        return Text("  │  ".join(parts))

    def render(self):
        """The current status as a rich renderable (header and node table)."""
        rx = self.receiver
        self.renders += 1
        ids = list(rx.node_ids)
        stats: dict[int, NodeStats] = {nid: rx.node_stats(nid) for nid in ids}
        shown = ids
        if len(ids) > self.max_rows:
            def loss(nid):
                st = stats[nid]
                n = st.lost + st.received
                return st.lost / n if n else 0.0

            shown = sorted(sorted(ids, key=loss, reverse=True)[: self.max_rows])
        v2 = {nid: self.receiver.v2_counts(nid) for nid in ids}
        wide = any(c is not None for c in v2.values())
        table = _table(v2=wide)
        seg = {n.node_id: n.segment for n in rx.body.nodes}
        for nid in shown:
            d = {**stats[nid].as_dict(), "pending": rx.pending(nid), "v2": v2[nid]}
            table.add_row(*_row(nid, seg[nid], d, self.lam_now.get(nid), wide))
        if len(shown) < len(ids):
            table.add_row(f"+{len(ids) - len(shown)}", "more nodes", *[""] * (len(table.columns) - 2))
            tot = _totals({**vars(stats[n]), "pending": rx.pending(n), "v2": v2[n]} for n in ids)
            row = _row("all", f"{len(ids)} nodes", tot, None, wide)
            row[7] = row[8] = ""
            table.add_row(*row)
        return Group(self._header(), table)


def statistics_table(statistics: Mapping, *, max_rows: int = 64) -> Group:
    """The final statistics (``Receiver.statistics()``) as a rich renderable.

    With more than ``max_rows`` nodes the first ``max_rows`` are listed; with
    more than one node a totals row is added.
    """
    nodes = statistics.get("nodes", {})
    wide = any(d.get("v2") is not None for d in nodes.values())
    table = _table("receiver statistics", v2=wide)
    items = sorted(nodes.items(), key=lambda kv: int(kv[0]))
    for nid, d in items[:max_rows]:
        table.add_row(*_row(nid, d.get("segment", ""), d, None, wide))
    if len(items) > max_rows:
        table.add_row(f"+{len(items) - max_rows}", "more nodes", *[""] * (len(table.columns) - 2))
    if len(items) > 1:
        tot = _totals(d for _, d in items)
        row = _row("all", f"{len(items)} nodes", tot, None, wide)
        row[7] = row[8] = ""
        table.add_row(*row)
    dec = statistics.get("decode_errors", {})
    head = Text(
        f"datagrams {statistics.get('datagrams', 0)}  │  decode errors {sum(dec.values())} "
        f"({', '.join(f'{k} {v}' for k, v in dec.items() if v) or 'none'})  │  unknown ids "
        f"{sum(statistics.get('unknown_nodes', {}).values())}  │  segment/joint updates "
        f"{statistics.get('segment_updates', 0)}/{statistics.get('joint_updates', 0)}  │  listener/internal errors "
        f"{statistics.get('listener_errors', 0)}/{statistics.get('internal_errors', 0)}"
    )
    return Group(head, table)
